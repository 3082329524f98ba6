"""Linearized stability checks of the 10 kHz loop: ``r4 stability`` (issue 6).

From the plant FMU (not a hand-written copy of its equations) to poles, margins and maps.

Linearization (:func:`linearize_plant`)
    Around a rest point X* (plate at rest, v = 0) and the static torque tau* that holds it
    (zero on the simplified plant; for a plant with gravity, the minimum-norm torque with zero
    acceleration, which lies in the range of Jm: tau* = -pinv(B) f(x*, 0), iterated).

    * ``method="me"``: Model Exchange directional derivatives (``fmi2GetDirectionalDerivative``,
      knowns = continuous states and ``tau[1..4]``; unknowns = state derivatives and the outputs
      ``q[1..4]``, ``x[1..3]``): a continuous-time StateSpace.
    * ``method="cs"``: for a co-simulation-only FMU. The state of a CS FMU is opaque, so the
      state coordinates are the plate position and velocity read from its outputs (``x``, ``v``;
      or FK(q) and H w when only ``q``, ``w`` exist). Starting states around X* are made by
      torque pulses from the rest state and kept with ``fmi2GetFMUstate``; from each,
      ``fmi2SetFMUstate`` + one ``fmi2DoStep`` of h = 1e-4 s gives the next state. Central
      differences over symmetric pairs give the discrete-time Phi, Gamma, C directly (no ZOH
      needed). This assumes the FMU's state is (x, v): a plant with more internal states
      (flexible joints, motor electrics) needs the ME route.

Closed loop (:func:`closed_loop`), exactly as the host runs it (host/loop.py)
    ZOH discretization at h = 1e-4 s (``control.c2d``); tau_k is computed from q(t_k) (the
    controller has direct feedthrough D) and held over [t_k, t_k+1]; with ``delay`` = d it is
    applied d samples later (4 d delay states). Controllers as implemented, linearized at X*:

    * Cartesian PID (``pid``, ``ff`` and their numpy twins): ec = H (qd - q), H = pinv(Jm) at
      the measured configuration; the integral is the rectangular sum I_k = I_{k-1} + h ec_k
      (including the present sample), the derivative the backward difference
      (ec_k - ec_{k-1}) / h; F = Kp ec + Ki I + Kd dec; tau = H^T F. The feedforward terms of
      ``ff`` (Kffc Xdd_d, Kffa qdd_d) do not depend on q and vanish at rest: ``ff`` linearizes to
      the PID.
    * Adaptive (``adaptive``) with frozen estimates: ec = Xd - FK(q) (FK linearized by finite
      differences of the controller's own FK; on rigid-plant motions it equals H dq), PD without
      integral. At rest (Xdd_d = qdd_d = 0) the regressor is zero, so the adaptation law is
      decoupled from the loop in the linearization (its two poles sit at z = 1, left out).
    * Joint PID (``joint-pid``): the same discrete PID per joint on ej = qd - q, tau = PID(ej).
    * ``zero``: no feedback (the plant's own poles).

    When the plant needs a static torque tau* (gravity) the Cartesian laws hold it with
    F* = pinv(H^T) tau*, and H(q)^T F* adds a configuration-dependent stiffness
    d(H(q)^T)/dq F*, included by finite differences.

Margins (:func:`analyze`)
    * per-axis gain and phase margins (``control.stability_margins``), loop-at-a-time: the
      loop is broken at one channel of the Cartesian force F (before tau = H^T F) while the
      other two axes stay closed; for ``joint-pid`` at one motor torque. Both upper and lower
      gain margins are reported (the PID loop on a double integrator is conditionally stable:
      reducing the gain destabilizes it too); ``gain_margin_db`` is the smallest |GM| in dB.
    * MIMO disk margin at the plant input (the four torques, loop-at-a-time complex
      perturbations, balanced skew 0). ``control.disk_margins`` needs slycot (``ab13md``) for
      MIMO loops; when slycot is missing the same quantity is computed by its definition:
      alpha = 1 / max_w mu(S - I/2) with the mu upper bound inf_D sigma_max(D M D^-1)
      (D diagonal, minimized with scipy) on a frequency grid up to Nyquist. ``disk_method``
      says which was used.
    * delay margin in samples: the largest number of extra samples of delay for which the
      closed loop stays stable (delay states added, bisection), and the estimate
      PM / (w_c h) from the phase margin and crossover frequency.

Theorem 1 (:func:`theorem1`): both of its sufficient conditions (R4_PAPER.md sections 4 and 5b).
Maps (:func:`stability_map`, in :mod:`r4cosim.stability_map`): spectral radius and disk margin
over the workspace and the stable (Kp, Kd) region at the worst point.
"""

import json
import math
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field

import numpy as np
import control
import scipy.optimize

from r4cosim.controllers import make_controller, GainError
from r4cosim.controllers.adaptive import DualSpaceAdaptive
from r4cosim.controllers.joint_pid import JointPID
from r4cosim.controllers.kinematics import (GEOMETRY_NOMINAL, cartesian_mass_matrix,
                                            check_pose, forward_kinematics, inverse_kinematics,
                                            jacobian_into)
from r4cosim.controllers.open_loop import ZeroTorque
from r4cosim.controllers.pid import CartesianPID
from r4cosim.host.errors import ConfigError, PlantError

__all__ = ["H_S", "HOME", "linearize_plant", "controller_model", "LinearController", "closed_loop",
           "closed_loop_matrix", "analyze", "theorem1", "stability_map", "disk_margin", "register"]

H_S = 1e-4
HOME = (0.0, 0.0, -0.55)
#: identified parameter set (R4_PAPER.md 1), used when the plant FMU does not report Mtot/Itot
MTOT_DEFAULT, ITOT_DEFAULT = 0.625, 0.012
#: lambda0 of Table V (the adaptive controller), used by Theorem 1 for every controller
LAMBDA0_DEFAULT = 100.0
_OMEGA_N = 600
#: switch of a non-differentiable output effect (encoder quantization in R4HighFidelity): off for
#: the linearization unless the user sets it (a quantized q has no derivative; the FMU's finite
#: differences of it are multiples of one count over the step)
NONSMOOTH_SWITCH = "quantization_on"
QUANT_NOTE = ("encoder quantization switched off for the linearization (quantization_on = 0): a quantized q has "
              "no derivative; it acts on the loop as measurement noise of one count")


try:  # control.disk_margins needs slycot's ab13md for MIMO loops
    import slycot  # noqa: F401
    HAVE_SLYCOT = True
except ImportError:
    HAVE_SLYCOT = False


# ======================================================================== plant linearization

def _resolve(plant):
    from r4cosim.host.plant import resolve_plant
    try:
        return resolve_plant(plant)
    except ValueError as e:   # a built-in name whose FMU model is not part of this version
        raise PlantError(f"plant '{plant}' cannot be built here: {e}") from None


def _parse_params(params):
    from r4cosim.host.run import parse_param_values
    return parse_param_values(params)


def _check_rest_point(X, geo=None):
    try:
        X = np.asarray([float(v) for v in X], dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"rest point must be three numbers X,Y,Z in m, got {X!r}") from None
    if X.shape != (3,) or not np.all(np.isfinite(X)):
        raise ConfigError(f"rest point must be three finite numbers X,Y,Z in m, got {[float(v) for v in X]}")
    why = check_pose(X, geo)
    if why:
        raise ConfigError(f"rest point ({X[0]:g}, {X[1]:g}, {X[2]:g}) m is not a usable pose: {why}")
    return X


class _MEPlant:
    """A Model Exchange instance of a plant FMU, for directional derivatives (fmpy FMU2Model)."""

    def __init__(self, path, params=None, payload_kg=0.0, X0=HOME):
        from fmpy import read_model_description, extract
        from fmpy.fmi2 import FMU2Model
        from r4cosim.host.plant import _read_description
        self.path = path
        md, _ = _read_description(path)
        if md.modelExchange is None:
            raise PlantError(f"plant FMU '{path}' has no Model Exchange interface: use the CS route (--method cs)")
        if not md.modelExchange.providesDirectionalDerivative:
            raise PlantError(f"plant FMU '{path}' provides no directional derivatives: use --method cs")
        if md.fmiVersion != "2.0":
            raise PlantError(f"plant FMU '{path}' is FMI {md.fmiVersion}: the ME route reads FMI 2.0")
        self.md = md
        self.vars = {v.name: v for v in md.modelVariables}
        for n in [f"tau[{i}]" for i in range(1, 5)] + [f"q[{i}]" for i in range(1, 5)]:
            if n not in self.vars:
                raise PlantError(f"plant FMU '{path}' lacks {n} (R4 plant contract)")
        self.der_refs = [d.variable.valueReference for d in md.derivatives]
        self.state_names = [d.variable.derivative.name for d in md.derivatives]
        self.state_refs = [d.variable.derivative.valueReference for d in md.derivatives]
        self.nx = len(self.der_refs)
        self.tau_refs = [self.vars[f"tau[{i}]"].valueReference for i in range(1, 5)]
        self.out_names = [f"q[{i}]" for i in range(1, 5)]
        self.has_x = all(f"x[{i}]" in self.vars for i in range(1, 4))
        if self.has_x:
            self.out_names += [f"x[{i}]" for i in range(1, 4)]
        self.out_refs = [self.vars[n].valueReference for n in self.out_names]
        self.unzipdir = tempfile.mkdtemp(prefix="r4stab_")
        extract(path, self.unzipdir)
        self.fmu = FMU2Model(guid=md.guid, unzipDirectory=self.unzipdir,
                             modelIdentifier=md.modelExchange.modelIdentifier, instanceName="r4stability")
        self.fmu.instantiate()
        pv = _parse_params(params)
        self.notes = []
        if NONSMOOTH_SWITCH in self.vars and NONSMOOTH_SWITCH not in pv:
            pv[NONSMOOTH_SWITCH] = 0
            self.notes.append(QUANT_NOTE)
        if all(f"x_start[{i}]" in self.vars for i in range(1, 4)):
            for i in range(3):
                pv.setdefault(f"x_start[{i + 1}]", float(X0[i]))
        self._set_params(pv)
        try:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
            self.fmu.enterContinuousTimeMode()
        except Exception:
            raise PlantError(f"plant FMU '{os.path.basename(path)}' failed to initialize (Model Exchange)") from None
        if payload_kg:
            if "m_payload" not in self.vars:
                raise ConfigError(f"plant '{os.path.basename(path)}' has no m_payload input")
            self.fmu.setReal([self.vars["m_payload"].valueReference], [float(payload_kg)])

    def _set_params(self, pv):
        for name, value in pv.items():
            v = self.vars.get(name)
            if v is None or v.causality != "parameter":
                names = sorted(n for n, w in self.vars.items() if w.causality == "parameter")
                raise ConfigError(f"unknown plant parameter '{name}'; valid: {', '.join(names)}")
            try:
                val = float(value)
                if not math.isfinite(val):
                    raise ValueError
            except (TypeError, ValueError):
                raise ConfigError(f"plant parameter '{name}' needs a finite number, got '{value}'") from None
            try:
                if v.type == "Integer":
                    if val != int(val):
                        raise ConfigError(f"plant parameter '{name}' is an Integer, got '{value}'")
                    self.fmu.setInteger([v.valueReference], [int(val)])
                elif v.type == "Boolean":
                    self.fmu.setBoolean([v.valueReference], [bool(val)])
                else:
                    self.fmu.setReal([v.valueReference], [val])
            except ConfigError:
                raise
            except Exception:
                raise ConfigError(f"plant refused parameter {name} = {value}") from None

    def real(self, names):
        return np.array(self.fmu.getReal([self.vars[n].valueReference for n in names]))

    def set_state(self, X):
        """Plate at rest at X: position states from X, every other state (velocities) zero."""
        import ctypes
        x = np.zeros(self.nx)
        for k, n in enumerate(self.state_names):
            for i in range(3):
                if n == f"x[{i + 1}]":
                    x[k] = X[i]
        arr = (ctypes.c_double * self.nx)(*x)
        self.fmu.setContinuousStates(arr, self.nx)

    def set_tau(self, tau):
        self.fmu.setReal(self.tau_refs, [float(t) for t in tau])

    def derivatives(self):
        import ctypes
        arr = (ctypes.c_double * self.nx)()
        self.fmu.getDerivatives(arr, self.nx)
        return np.array(arr[:])

    def jac(self, unknown, known):
        return np.array([self.fmu.getDirectionalDerivative(unknown, [k], [1.0]) for k in known]).T

    def close(self):
        try:
            self.fmu.terminate()
            self.fmu.freeInstance()
        except Exception:
            pass
        shutil.rmtree(self.unzipdir, ignore_errors=True)


def _static_torque_me(me, X):
    """Equilibrium at rest at X: tau* and the states other than the plate position (velocities,
    drive states...) with zero state derivatives. Minimum-norm Newton steps on
    f(x_free, tau) = 0, so tau* lies in the range of Jm (no internal torque)."""
    import ctypes
    tau = np.zeros(4)
    me.set_tau(tau)
    pos = [k for k, n in enumerate(me.state_names) if n in ("x[1]", "x[2]", "x[3]")]
    free = [k for k in range(me.nx) if k not in pos]
    arr = (ctypes.c_double * me.nx)()
    me.fmu.getContinuousStates(arr, me.nx)
    x = np.array(arr[:])
    for _ in range(8):
        f = me.derivatives()
        if np.max(np.abs(f)) < 1e-11:
            break
        J = np.hstack([me.jac(me.der_refs, [me.state_refs[k] for k in free]), me.jac(me.der_refs, me.tau_refs)])
        step = np.linalg.pinv(J) @ f
        x[free] -= step[:len(free)]
        tau = tau - step[len(free):]
        me.fmu.setContinuousStates((ctypes.c_double * me.nx)(*x), me.nx)
        me.set_tau(tau)
    return tau


def _linearize_me(me, X):
    me.set_state(X)
    tau0 = _static_torque_me(me, X)
    A = me.jac(me.der_refs, me.state_refs)
    B = me.jac(me.der_refs, me.tau_refs)
    C = me.jac(me.out_refs, me.state_refs)
    D = me.jac(me.out_refs, me.tau_refs)
    q0 = me.real([f"q[{i}]" for i in range(1, 5)])
    resid = float(np.max(np.abs(me.derivatives())))
    return A, B, C, D, tau0, q0, resid


def _fk_jacobian(q0, geo, X_guess, eps=1e-7):
    """d FK / dq (3 x 4) of the controller's least-squares FK, by central differences."""
    J = np.empty((3, 4))
    for j in range(4):
        dq = np.zeros(4); dq[j] = eps
        J[:, j] = (forward_kinematics(q0 + dq, X_guess, geo) - forward_kinematics(q0 - dq, X_guess, geo)) / (2 * eps)
    return J


def _open_cs(path, params, payload_kg, X):
    from r4cosim.host.plant import Plant
    p = Plant.open(path, instance_name="r4stability")
    try:
        if not p.md.coSimulation.canGetAndSetFMUstate:
            raise PlantError(f"plant FMU '{path}' cannot get and set its state (canGetAndSetFMUstate=false): "
                             "the CS linearization needs fmi2GetFMUstate/fmi2SetFMUstate")
        pv = _parse_params(params)
        p.stability_notes = []
        if NONSMOOTH_SWITCH in p.parameters and NONSMOOTH_SWITCH not in pv:
            pv[NONSMOOTH_SWITCH] = 0
            p.stability_notes.append(QUANT_NOTE)
        if p.has("x_start"):
            for i in range(3):
                pv.setdefault(f"x_start[{i + 1}]", float(X[i]))
        else:
            raise PlantError(f"plant FMU '{path}' has no x_start parameter: the CS route cannot place it at rest at X*")
        p.set_parameters(pv)
        p.initialize(0.0)
        if payload_kg:
            if not p.has("m_payload"):
                raise ConfigError(f"plant '{os.path.basename(path)}' has no m_payload input")
            p.slave.setReal([p.vr["m_payload"]], [float(payload_kg)])
    except BaseException:
        p.close()
        raise
    return p


class _CSPlant:
    """Discrete-time finite differences on a co-simulation FMU through its saved states."""

    def __init__(self, plant, geo):
        self.p = plant
        s = plant.slave
        self.s = s
        self.tau_refs = [plant.vr[f"tau[{i}]"] for i in range(1, 5)]
        self.q_refs = [plant.vr[f"q[{i}]"] for i in range(1, 5)]
        self.geo = geo
        if plant.has("x") and plant.has("v"):
            self.z_refs = [plant.vr[f"x[{i}]"] for i in range(1, 4)] + [plant.vr[f"v[{i}]"] for i in range(1, 4)]
            self.mode = "x,v outputs"
        elif plant.has("w"):
            self.w_refs = [plant.vr[f"w[{i}]"] for i in range(1, 5)]
            self.mode = "FK(q), H w"
            self.z_refs = None
        else:
            raise PlantError("the CS route needs the outputs x[1..3], v[1..3] (or w[1..4]) to define the plant state")
        self.t = 0.0

    def z(self):
        if self.z_refs is not None:
            return np.array(self.s.getReal(self.z_refs))
        q = np.array(self.s.getReal(self.q_refs))
        w = np.array(self.s.getReal(self.w_refs))
        X = forward_kinematics(q, HOME, self.geo)
        Jm = np.empty((4, 3)); jacobian_into(X, q, self.geo, Jm)
        return np.r_[X, np.linalg.pinv(Jm) @ w]

    def q(self):
        return np.array(self.s.getReal(self.q_refs))

    def step(self, state, tau):
        """From the saved state, one communication step with tau held: (z+, q+)."""
        self.s.setFMUstate(state)
        self.s.setReal(self.tau_refs, [float(v) for v in tau])
        st = self.s.doStep(currentCommunicationPoint=self.t, communicationStepSize=H_S)
        if st not in (None, 0):
            raise PlantError("plant FMU refused a step during the CS linearization")
        return self.z(), self.q()

    def after(self, state, taus):
        """Saved state reached from ``state`` by the torque sequence ``taus`` (one step each)."""
        self.s.setFMUstate(state)
        t = self.t
        for tau in taus:
            self.s.setReal(self.tau_refs, [float(v) for v in tau])
            self.s.doStep(currentCommunicationPoint=t, communicationStepSize=H_S)
            t += H_S
        # the saved state keeps its own time: step from it at its time
        st = self.s.getFMUstate()
        return st, t


def _linearize_cs(cs, X, H_ctrl):
    s = cs.s
    s0 = s.getFMUstate()
    cs.t = 0.0
    z0 = cs.z()
    q0 = cs.q()
    # static torque: zero velocity after one step from rest (Newton on the one-step map)
    tau0 = np.zeros(4)
    d_tau = 1.0
    for _ in range(4):
        zp, _ = cs.step(s0, tau0)
        if np.max(np.abs(zp[3:])) < 1e-13:
            break
        G = np.column_stack([(cs.step(s0, tau0 + d_tau * e)[0][3:] - cs.step(s0, tau0 - d_tau * e)[0][3:]) / (2 * d_tau)
                             for e in np.eye(4)])
        tau0 = tau0 - np.linalg.pinv(G) @ zp[3:]
    # Gamma: central differences of the one-step map in the torques
    Gam = np.column_stack([(cs.step(s0, tau0 + d_tau * e)[0] - cs.step(s0, tau0 - d_tau * e)[0]) / (2 * d_tau)
                           for e in np.eye(4)])
    # six symmetric pairs of starting states: per Cartesian direction a pulse (velocity) and a
    # pulse pair (position at rest), torque H^T e_i scaled to about 10 N.m
    pairs = []
    states = []
    for i in range(3):
        tdir = 10.0 * H_ctrl.T[:, i] / np.max(np.abs(H_ctrl.T[:, i]))
        for seq in ([tdir], [tdir, -tdir]):
            plus = [tau0 + t for t in seq]
            minus = [tau0 - t for t in seq]
            sp, tp = cs.after(s0, plus)
            sm, tm = cs.after(s0, minus)
            states += [sp, sm]
            pairs.append(((sp, tp), (sm, tm)))
    dZ, dZp, dQ = [], [], []
    for (sp, tp), (sm, tm) in pairs:
        s.setFMUstate(sp); zp0, qp0 = cs.z(), cs.q()
        s.setFMUstate(sm); zm0, qm0 = cs.z(), cs.q()
        cs.t = tp; zp1, _ = cs.step(sp, tau0)
        cs.t = tm; zm1, _ = cs.step(sm, tau0)
        dZ.append(zp0 - zm0); dZp.append(zp1 - zm1); dQ.append(qp0 - qm0)
    cs.t = 0.0
    dZ, dZp, dQ = np.array(dZ).T, np.array(dZp).T, np.array(dQ).T
    Phi = np.linalg.solve(dZ.T, dZp.T).T
    Cq = np.linalg.solve(dZ.T, dQ.T).T
    s.setFMUstate(s0)
    for st in states + [s0]:
        try:
            s.freeFMUstate(st)
        except Exception:
            pass
    return Phi, Gam, Cq, tau0, q0, z0


def linearize_plant(plant_path, X=HOME, params=None, method="me", payload_kg=0.0, return_info=False,
                    geo=None):
    """Linearize the plant FMU at rest at X.

    Parameters
    ----------
    plant_path : str
        FMU path, or a built-in plant name (``simplified``, ``highfidelity``).
    X : sequence of 3 float
        Rest point of the plate, m.
    params : dict or list of 'NAME=VALUE', optional
        Plant parameters by their FMU names.
    method : {"me", "cs"}
        ``me``: Model Exchange directional derivatives, continuous time (s).
        ``cs``: finite differences on the co-simulation step through saved FMU states,
        discrete time with dt = 1e-4 s.
    payload_kg : float
        Constant payload (the FMU's ``m_payload`` input), kg.
    return_info : bool
        Also return a dict with the operating point (``tau0`` in N.m, ``q0`` in rad, ...).
    geo : array, optional
        Geometry (m) of the controller's model, used for FK when the FMU has no ``x`` output.

    Returns
    -------
    control.StateSpace
        States (m, m/s), inputs ``tau[1]``..``tau[4]`` (N.m, deviation from tau*), outputs
        ``q[1]``..``q[4]`` (rad) and ``x[1]``..``x[3]`` (m, plate position; linearized FK of q
        when the FMU has no ``x`` output). Continuous for ``me``, dt = 1e-4 s for ``cs``.
    """
    geo = GEOMETRY_NOMINAL if geo is None else np.asarray(geo, float)
    X = _check_rest_point(X, geo)
    path = _resolve(plant_path)
    if method == "me":
        me = _MEPlant(path, params, payload_kg, X)
        try:
            sys, info = _me_system(me, X, geo)
        finally:
            me.close()
    elif method == "cs":
        p = _open_cs(path, params, payload_kg, X)
        try:
            cs = _CSPlant(p, geo)
            q_nom = inverse_kinematics(X, geo)
            Jm = np.empty((4, 3)); jacobian_into(X, q_nom, geo, Jm)
            Phi, Gam, Cq, tau0, q0, z0 = _linearize_cs(cs, X, np.linalg.pinv(Jm))
            Cx = np.hstack([np.eye(3), np.zeros((3, 3))])
            C = np.vstack([Cq, Cx])
            states = ["x[1]", "x[2]", "x[3]", "v[1]", "v[2]", "v[3]"]
            sys = control.ss(Phi, Gam, C, np.zeros((7, 4)), H_S, inputs=[f"tau[{i}]" for i in range(1, 5)],
                             outputs=[f"q[{i}]" for i in range(1, 5)] + [f"x[{i}]" for i in range(1, 4)],
                             states=states, name="plant")
            info = {"method": "cs", "tau0": tau0, "q0": q0, "state_source": cs.mode,
                    "x_output": "state (x,v outputs)", "notes": list(getattr(p, "stability_notes", []))}
        finally:
            p.close()
    else:
        raise ConfigError(f"linearization method must be 'me' or 'cs', got '{method}'")
    info.update({"path": path, "X": X})
    return (sys, info) if return_info else sys


def _me_system(me, X, geo):
    A, B, C, D, tau0, q0, resid = _linearize_me(me, X)
    outs = list(me.out_names)
    x_out = "fmu output x"
    if not me.has_x:
        Jfk = _fk_jacobian(q0, geo, X)
        C = np.vstack([C, Jfk @ C[:4]]); D = np.vstack([D, Jfk @ D[:4]])
        outs += [f"x[{i}]" for i in range(1, 4)]
        x_out = "linearized FK of q (the FMU has no x output)"
    sys = control.ss(A, B, C, D, inputs=[f"tau[{i}]" for i in range(1, 5)], outputs=outs,
                     states=list(me.state_names), name="plant")
    return sys, {"method": "me", "tau0": tau0, "q0": q0, "static_residual": resid, "x_output": x_out,
                 "notes": list(me.notes)}


def discretize(plant, h=H_S):
    """ZOH discretization at h (s) with ``control.c2d``; a discrete plant is returned as is."""
    if plant.isdtime(strict=True):
        if abs(plant.dt - h) > 1e-15:
            raise ConfigError(f"plant model has dt = {plant.dt}, the loop runs at {h}")
        return plant
    return control.c2d(plant, h, "zoh")


# ======================================================================== controllers

@dataclass
class LinearController:
    """A controller linearized at the rest point.

    e = Rr r - Mq dq (the controller's error, m or rad), F = Kcore(e) (discrete StateSpace),
    tau = Hout F + Kg dq (N.m). ``kind`` names the law; ``channel`` names F's entries.
    """
    kind: str
    Kcore: object
    Mq: np.ndarray
    Rr: np.ndarray
    Hout: np.ndarray
    Kg: np.ndarray
    channel: list
    gains: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def pid_core(Kp, Ki, Kd, m, h=H_S, integral=True):
    """The host's discrete PID per channel as a StateSpace (dt = h), inputs e, outputs F.

    States: I_{k-1} (rectangular sum) and e_{k-1}. I_k = I_{k-1} + h e_k,
    F_k = Kp e_k + Ki I_k + Kd (e_k - e_{k-1}) / h: direct feedthrough Kp + Ki h + Kd / h.
    """
    Im = np.eye(m)
    Z = np.zeros((m, m))
    if integral:
        A = np.block([[Im, Z], [Z, Z]])
        B = np.vstack([h * Im, Im])
        C = np.hstack([Ki * Im, -(Kd / h) * Im])
        D = (Kp + Ki * h + Kd / h) * Im
        states = [f"I[{i + 1}]" for i in range(m)] + [f"e_prev[{i + 1}]" for i in range(m)]
    else:
        A, B, C, D = Z, Im, -(Kd / h) * Im, (Kp + Kd / h) * Im
        states = [f"e_prev[{i + 1}]" for i in range(m)]
    return control.ss(A, B, C, D, h, inputs=[f"e[{i + 1}]" for i in range(m)],
                      outputs=[f"F[{i + 1}]" for i in range(m)], states=states, name="pid")


def _H_of_q(q, geo, X_guess):
    X = forward_kinematics(q, X_guess, geo)
    Jm = np.empty((4, 3)); jacobian_into(X, q, geo, Jm)
    return np.linalg.pinv(Jm), Jm, X


def controller_model(controller="pid", gains=None, X=HOME, q0=None, tau0=None, geo=None, h=H_S):
    """Linearize a controller of :data:`r4cosim.controllers.CONTROLLERS` at rest at X.

    Parameters
    ----------
    controller : str
        Controller name (``pid``, ``ff``, ``adaptive``, ``joint-pid``, ``zero``, ...).
    gains : dict, optional
        Gains by the paper's names (defaults: the paper's, from ``make_controller(...).gains``).
    X : sequence of 3 float
        Rest point (m); the desired position Xd* = X.
    q0 : array (4,), optional
        Measured arm angles at rest (rad); default IK of X in the controller's geometry.
    tau0 : array (4,), optional
        Static torque (N.m) the loop holds at rest (gravity); default zero.
    geo : array, optional
        The controller's geometry (m).
    h : float
        Control period, s.

    Returns
    -------
    LinearController
    """
    try:
        ctrl = make_controller(controller, **(gains or {}))
    except GainError as e:
        raise ConfigError(str(e)) from None
    geo = ctrl.geometry if geo is None else np.asarray(geo, float)
    X = np.asarray(X, float)
    q0 = inverse_kinematics(X, geo) if q0 is None else np.asarray(q0, float)
    tau0 = np.zeros(4) if tau0 is None else np.asarray(tau0, float)
    H, Jm, Xm = _H_of_q(q0, geo, X)
    Jd = np.empty((4, 3)); jacobian_into(X, inverse_kinematics(X, geo), geo, Jd)   # dqd/dXd at Xd*
    g = dict(ctrl.gains)
    notes = []
    Kg = np.zeros((4, 4))
    if isinstance(ctrl, JointPID):
        # ej = Jm dXd - dq stays in range(Jm) in the linearization (rigid plant: dq = Jm dX), so
        # the integral's component along null(Jm^T) is constant: a mode at exactly z = 1 that
        # neither moves the plate (its torque is internal) nor is driven by it. Keep the integral
        # in an orthonormal basis U of range(Jm): I = U w (3 states instead of 4).
        Kp_, Ki_, Kd_ = g["Kp"], g["Ki"], g["Kd"]
        U = np.linalg.svd(Jm, full_matrices=False)[0]
        A = np.block([[np.eye(3), np.zeros((3, 4))], [np.zeros((4, 7))]])
        B = np.vstack([h * U.T, np.eye(4)])
        C = np.hstack([Ki_ * U, -(Kd_ / h) * np.eye(4)])
        D = (Kp_ + Kd_ / h) * np.eye(4) + Ki_ * h * U @ U.T
        core = control.ss(A, B, C, D, h, inputs=[f"e[{i}]" for i in range(1, 5)],
                          outputs=[f"F[{i}]" for i in range(1, 5)],
                          states=[f"I_range[{i}]" for i in range(1, 4)] + [f"e_prev[{i}]" for i in range(1, 5)],
                          name="joint_pid")
        notes.append("joint-pid: the integral's component along null(Jm^T) (internal torque) is a mode at "
                     "z = 1 that the linearized loop neither moves nor drives; it is left out. With a "
                     "geometry mismatch it winds up (Sec. II-C), which no linearization about a rest point shows")
        return LinearController("joint-pid", core, np.eye(4), Jd, np.eye(4), Kg,
                                [f"tau[{i}]" for i in range(1, 5)], g, notes)
    if isinstance(ctrl, ZeroTorque):
        core = control.ss([], [], [], np.zeros((3, 3)), h, inputs=[f"e[{i}]" for i in range(1, 4)],
                          outputs=[f"F[{i}]" for i in range(1, 4)], name="zero")
        return LinearController("zero", core, -H, H @ Jd, H.T, Kg, ["F_x", "F_y", "F_z"], g,
                                ["no feedback: the plant's own poles"])
    if isinstance(ctrl, DualSpaceAdaptive):
        core = pid_core(g["Kp"], 0.0, g["Kd"], 3, h, integral=False)
        Mq = _fk_jacobian(q0, geo, Xm)
        Rr = np.eye(3)
        kind = "adaptive (frozen estimates)"
        notes.append("adaptive: theta_hat frozen; at rest the regressor Y is zero, so the adaptation "
                     "does not enter the linearization (two decoupled poles at z = 1 left out)")
    elif isinstance(ctrl, CartesianPID):
        core = pid_core(g["Kp"], g["Ki"], g["Kd"], 3, h)
        Mq = H
        Rr = H @ Jd
        kind = "cartesian-pid"
        if "Kffc" in g:
            notes.append("ff: the feedforward terms Kffc Xdd_d and Kffa qdd_d do not depend on q and "
                         "vanish at rest: the loop is the PID's")
    else:
        raise ConfigError(f"controller '{controller}' has no linear model in r4 stability")
    if np.any(tau0 != 0.0):
        # tau = H(q)^T F: with F* = pinv(H^T) tau* != 0 the varying H adds a stiffness
        Fs = np.linalg.lstsq(H.T, tau0, rcond=None)[0]
        eps = 1e-7
        for j in range(4):
            dq = np.zeros(4); dq[j] = eps
            Hp = _H_of_q(q0 + dq, geo, Xm)[0]
            Hm = _H_of_q(q0 - dq, geo, Xm)[0]
            Kg[:, j] = (Hp.T - Hm.T) @ Fs / (2 * eps)
        notes.append(f"static force F* = {np.round(Fs, 4).tolist()} N held through H(q)^T: "
                     "its configuration-dependent stiffness is included")
    return LinearController(kind, core, Mq, Rr, H.T, Kg, ["F_x", "F_y", "F_z"], g, notes)


# ======================================================================== closed loop

def delay_block(d, n=4, h=H_S, inputs=None, outputs=None):
    """d samples of pure delay on n channels (4 d states), tau_applied_k = tau_{k-d}."""
    inputs = inputs or [f"tau[{i}]" for i in range(1, n + 1)]
    outputs = outputs or [f"u[{i}]" for i in range(1, n + 1)]
    if d == 0:
        return control.ss([], [], [], np.eye(n), h, inputs=inputs, outputs=outputs, name="delay")
    N = n * d
    A = np.zeros((N, N))
    A[n:, :-n] = np.eye(N - n)
    B = np.zeros((N, n)); B[:n] = np.eye(n)
    C = np.zeros((n, N)); C[:, -n:] = np.eye(n)
    return control.ss(A, B, C, np.zeros((n, n)), h, inputs=inputs, outputs=outputs, name="delay",
                      states=[f"buf{j}[{i}]" for j in range(1, d + 1) for i in range(1, n + 1)])


def _plant_u(plant_d):
    """The plant with its torque inputs renamed u[i] (the torque that reaches it)."""
    n_in = plant_d.ninputs
    P = control.ss(plant_d.A, plant_d.B, plant_d.C, plant_d.D, plant_d.dt,
                   inputs=[f"u[{i}]" for i in range(1, n_in + 1)],
                   outputs=list(plant_d.output_labels), states=list(plant_d.state_labels), name="plant")
    return P


def _controller_blocks(lc, nq, n_ref, F_in="F", F_out="F", h=H_S):
    """Controller as two named blocks: core (r, q -> F_out) and mixer (F_in, q -> tau)."""
    m = lc.Kcore.ninputs
    Kc = lc.Kcore
    E = np.hstack([lc.Rr, -lc.Mq])   # e = [Rr, -Mq] [r; q]
    ins = [f"r[{i}]" for i in range(1, n_ref + 1)] + [f"q[{i}]" for i in range(1, nq + 1)]
    core = control.ss(Kc.A, Kc.B @ E, Kc.C, Kc.D @ E, h, inputs=ins,
                      outputs=[f"{F_out}[{i}]" for i in range(1, m + 1)],
                      states=list(Kc.state_labels) if Kc.nstates else None, name="ctrl")
    mix = control.ss([], [], [], np.hstack([lc.Hout, lc.Kg]), h,
                     inputs=[f"{F_in}[{i}]" for i in range(1, m + 1)] + [f"q[{i}]" for i in range(1, nq + 1)],
                     outputs=[f"tau[{i}]" for i in range(1, lc.Hout.shape[0] + 1)], name="mix")
    return core, mix


def closed_loop(plant_d, lc, delay=0, h=H_S):
    """Closed loop of the host: the discrete plant, the delay line and the controller.

    Parameters
    ----------
    plant_d : control.StateSpace
        Discrete plant (dt = h) with inputs ``tau[i]`` and outputs ``q[i]`` (+ ``x[i]``).
    lc : LinearController
    delay : int
        Extra samples between the controller and the plant (host ``--delay``).

    Returns
    -------
    control.StateSpace
        Inputs ``r[1..3]`` (deviation of Xd, m); outputs ``x[..]`` (plate, m, if the plant has
        them), ``q[..]`` (rad), ``tau[..]`` (N.m, commanded).
    """
    nq = sum(1 for o in plant_d.output_labels if o.startswith("q["))
    n_ref = lc.Rr.shape[1]
    P = _plant_u(plant_d)
    Dl = delay_block(delay, P.ninputs, h)
    core, mix = _controller_blocks(lc, nq, n_ref, h=h)
    outs = [o for o in plant_d.output_labels if o.startswith("x[")] + [f"q[{i}]" for i in range(1, nq + 1)] \
        + [f"tau[{i}]" for i in range(1, P.ninputs + 1)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ins = [f"r[{i}]" for i in range(1, n_ref + 1)]
        T = control.interconnect([P, Dl, core, mix], inplist=ins, outlist=outs, inputs=ins, outputs=outs,
                                 name="closed_loop")
    return T


def loop_transfers(plant_d, lc, delay=0, h=H_S):
    """Loop transfers for margins (negative-feedback convention, u = -L u).

    Returns (L_F, L_u): L_F broken at the controller's channels F (Cartesian force for the
    Cartesian laws, motor torque for joint-pid), L_u at the plant input (the four torques).
    """
    nq = sum(1 for o in plant_d.output_labels if o.startswith("q["))
    n_ref = lc.Rr.shape[1]
    m = lc.Kcore.ninputs
    P = _plant_u(plant_d)
    Dl = delay_block(delay, P.ninputs, h)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        core, mix = _controller_blocks(lc, nq, n_ref, F_in="Fin", F_out="Fout", h=h)
        ins, outs = [f"Fin[{i}]" for i in range(1, m + 1)], [f"Fout[{i}]" for i in range(1, m + 1)]
        LF = -control.interconnect([P, Dl, core, mix], inplist=ins, outlist=outs, inputs=ins, outputs=outs,
                                   name="L_F")
        core, mix = _controller_blocks(lc, nq, n_ref, h=h)
        Dl2 = delay_block(delay, P.ninputs, h, outputs=[f"uout[{i}]" for i in range(1, P.ninputs + 1)])
        P2 = control.ss(P.A, P.B, P.C, P.D, h, inputs=[f"uin[{i}]" for i in range(1, P.ninputs + 1)],
                        outputs=list(P.output_labels), name="plant")
        ins, outs = [f"uin[{i}]" for i in range(1, P.ninputs + 1)], [f"uout[{i}]" for i in range(1, P.ninputs + 1)]
        Lu = -control.interconnect([P2, Dl2, core, mix], inplist=ins, outlist=outs, inputs=ins, outputs=outs,
                                   name="L_u")
    return LF, Lu


def closed_loop_matrix(Phi, Gam, Cq, lc, delay=0):
    """Closed-loop state matrix assembled with numpy (fast path for grids and delay sweeps).

    Same loop as :func:`closed_loop` (a test checks the poles agree). States: plant, controller,
    delay line (tau_{k-1} .. tau_{k-d}).
    """
    Kc = lc.Kcore
    n, nc, nu = Phi.shape[0], Kc.nstates, Gam.shape[1]
    Ac, Bc, Cc, Dc = (np.asarray(M, float) for M in (Kc.A, Kc.B, Kc.C, Kc.D))
    Ac = Ac.reshape(nc, nc); Bc = Bc.reshape(nc, -1); Cc = Cc.reshape(-1, nc)
    # tau_k = Ck s + Dk z
    Ck = lc.Hout @ Cc
    Dk = (-lc.Hout @ Dc @ lc.Mq + lc.Kg) @ Cq
    Asz = -Bc @ lc.Mq @ Cq
    N = n + nc + nu * delay
    A = np.zeros((N, N))
    A[:n, :n] = Phi
    A[n:n + nc, :n] = Asz
    A[n:n + nc, n:n + nc] = Ac
    if delay == 0:
        A[:n, :n] += Gam @ Dk
        A[:n, n:n + nc] = Gam @ Ck
    else:
        b0 = n + nc
        A[:n, N - nu:] = Gam                       # u_k = tau_{k-d}
        A[b0:b0 + nu, :n] = Dk                     # buffer 1 <- tau_k
        A[b0:b0 + nu, n:n + nc] = Ck
        for j in range(1, delay):
            A[b0 + j * nu:b0 + (j + 1) * nu, b0 + (j - 1) * nu:b0 + j * nu] = np.eye(nu)
    return A


def spectral_radius(A):
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def delay_margin_samples(Phi, Gam, Cq, lc, delay=0, d_max=100):
    """Largest number of extra samples of delay with the closed loop still stable.

    Returns -1 if the loop is unstable already, ``d_max`` (a floor: "at least") if still stable
    there; 100 samples (10 ms) is also the host's largest delay option.
    Bisection, assuming stability is lost once and for all as the delay grows (checked on
    both sides of the answer).
    """
    def stable(e):
        return spectral_radius(closed_loop_matrix(Phi, Gam, Cq, lc, delay + e)) < 1.0
    if not stable(0):
        return -1
    hi = 8
    while hi < d_max and stable(hi):
        hi *= 2
    if hi >= d_max:
        return d_max if stable(d_max) else _bisect(stable, hi // 2, d_max)
    return _bisect(stable, hi // 2 if hi > 8 else 0, hi)


def _bisect(stable, lo, hi):
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return lo


# ======================================================================== margins

def _omega(h=H_S, n=_OMEGA_N):
    return np.logspace(-1, math.log10(0.999 * math.pi / h), n)


def _mu_upper(M):
    """mu upper bound for scalar complex blocks: inf over diagonal D of sigma_max(D M D^-1)."""
    n = M.shape[0]
    s0 = np.linalg.norm(M, 2)
    if n == 1:
        return s0

    def f(ld):
        d = np.exp(np.r_[0.0, ld])
        return np.linalg.norm((d[:, None] * M) / d[None, :], 2)
    res = scipy.optimize.minimize(f, np.zeros(n - 1), method="Nelder-Mead",
                                  options={"xatol": 1e-5, "fatol": 1e-9 * max(s0, 1e-12), "maxiter": 2000})
    return min(s0, float(res.fun))


def disk_margin(L, omega=None, h=H_S):
    """Balanced (skew 0) disk margin of a square loop transfer L (u = -L u).

    Uses ``control.disk_margins`` when it can (SISO, or MIMO with slycot); else its definition:
    alpha = 1 / max_w mu(S - I/2), S = (I + L)^-1, with the D-scaled upper bound of mu
    (loop-at-a-time complex perturbations, as control.disk_margins' ab13md call).

    Returns
    -------
    dict
        ``alpha`` (disk margin), ``gain_margin_db``, ``phase_margin_deg`` (disk-based),
        ``omega_rad_s`` (worst frequency), ``method``.
    """
    omega = _omega(h) if omega is None else np.asarray(omega, float)
    if L.issiso() or HAVE_SLYCOT:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            DM, DGM, DPM = control.disk_margins(L, omega, skew=0.0, returnall=True)
        i = int(np.argmin(DM))
        return {"alpha": float(DM[i]), "gain_margin_db": float(np.min(DGM)), "phase_margin_deg": float(np.min(DPM)),
                "omega_rad_s": float(omega[i]),
                "method": "control.disk_margins" + (" (slycot ab13md)" if not L.issiso() else "")}
    n = L.ninputs
    fr = L.frequency_response(omega)
    Lj = np.asarray(fr.frdata if hasattr(fr, 'frdata') else fr.fresp).reshape(n, n, -1).transpose(2, 0, 1)
    I = np.eye(n)
    Ms = np.linalg.inv(I[None] + Lj) - 0.5 * I[None]
    sig = np.linalg.norm(Ms, 2, axis=(1, 2))
    order = np.argsort(sig)[::-1]
    best, i_best = 0.0, int(order[0])
    for i in order:                       # mu <= sigma_max: stop once no frequency can beat the best
        if sig[i] <= best:
            break
        mu = _mu_upper(Ms[i])
        if mu > best:
            best, i_best = mu, int(i)
    alpha = 1.0 / best if best > 0 else float("inf")
    gmin = (1 - 0.5 * alpha) / (1 + 0.5 * alpha)
    gmax = (1 + 0.5 * alpha) / (1 - 0.5 * alpha) if alpha < 2 else float("inf")
    gm_db = 20 * math.log10(min(1 / gmin, gmax)) if alpha < 2 else float("inf")
    if math.isinf(gmax):
        pm = 90.0
    else:
        c = (1 + gmin * gmax) / (gmin + gmax)
        pm = math.degrees(math.acos(c)) if abs(c) < 1 else float("inf")
    return {"alpha": alpha, "gain_margin_db": gm_db, "phase_margin_deg": pm, "omega_rad_s": float(omega[i_best]),
            "method": "definition: 1/max mu(S - I/2), D-scaled upper bound (slycot not installed)"}


def _db(g):
    return 20 * math.log10(g) if g and math.isfinite(g) and g > 0 else (float("inf") if g == float("inf") or
                                                                          (g is not None and not math.isfinite(g)) else None)


def axis_margins(LF, h=H_S, labels=None):
    """Loop-at-a-time classical margins per channel of L_F (other channels closed)."""
    m = LF.ninputs
    labels = labels or [f"ch{i + 1}" for i in range(m)]
    out = {}
    for i in range(m):
        mask = np.ones(m); mask[i] = 0.0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Lc = control.feedback(LF, np.diag(mask)) if m > 1 else LF
            Li = Lc[i, i]
            # frequency-response method: the polynomial one is ill-conditioned with the triple
            # pole at z = 1 (double integrator + integral) and poles near it
            Lfr = control.frd(Li, _omega(h, 1500), smooth=True)
            gm, pm, sm, wpc, wgc, wms = control.stability_margins(Lfr, returnall=True, method="frd")
        gm = np.atleast_1d(gm).astype(float); pm = np.atleast_1d(pm).astype(float)
        wpc = np.atleast_1d(wpc).astype(float); wgc = np.atleast_1d(wgc).astype(float)
        upper = [g for g in gm if g > 1]
        lower = [g for g in gm if g < 1]
        ipm = int(np.argmin(np.abs(pm))) if pm.size else None
        pm_min = float(pm[ipm]) if ipm is not None else float("inf")
        wc = float(wgc[ipm]) if ipm is not None else float("nan")
        dm = disk_margin(Li, h=h)
        out[labels[i]] = {
            "gain_margin_upper_db": _db(min(upper)) if upper else float("inf"),
            "gain_margin_lower_db": _db(max(lower)) if lower else None,
            "phase_margin_deg": pm_min,
            "crossover_rad_s": wc,
            "delay_margin_from_pm_samples": (math.radians(pm_min) / (wc * h)) if ipm is not None and wc > 0 else None,
            "stability_margin": float(np.min(np.atleast_1d(sm))) if np.size(sm) else None,
            "disk_margin": dm["alpha"],
        }
    return out


# ======================================================================== analysis

def _plant_mass(path, params):
    """(Mtot, Itot) of the plant for Theorem 1: the FMU's calculated parameters if it has them."""
    try:
        from fmpy import read_model_description
        md = read_model_description(path, validate=False)
        vs = {v.name: v for v in md.modelVariables}
        pv = {k: float(v) for k, v in _parse_params(params).items()}
        if all(n in vs for n in ("M_plate", "M_forearm", "I_act", "I_arm")):
            g = lambda n: pv.get(n, float(vs[n].start))  # noqa: E731
            return g("M_plate") + 2 * g("M_forearm"), g("I_act") + g("I_arm")
    except Exception:
        pass
    return MTOT_DEFAULT, ITOT_DEFAULT


def _auto_method(path):
    from r4cosim.host.plant import _read_description
    md, _ = _read_description(path)
    if md.modelExchange is not None and md.modelExchange.providesDirectionalDerivative and md.fmiVersion == "2.0":
        return "me"
    return "cs"


def _damping(T):
    p = control.poles(T)
    with np.errstate(all="ignore"):
        wn, zeta, _ = control.damp(T, doprint=False)
    zeta = np.asarray(zeta, float)
    keep = np.isfinite(zeta) & (np.abs(p) > 1e-9)
    return float(np.min(zeta[keep])) if keep.any() else None


def analyze(controller="pid", plant="simplified", at=HOME, params=None, gains=None, delay=0,
            method="auto", payload_kg=0.0, theorem=True, margins=True):
    """Linearized stability of one controller on one plant at one rest point.

    Parameters
    ----------
    controller : str
        Controller name; ``gains`` overrides the paper's gains (by the paper's names).
    plant : str
        ``simplified``, ``highfidelity`` or an FMU path.
    at : sequence of 3 float
        Rest point X*, m.
    params : dict or list of 'NAME=VALUE'
        Plant parameters.
    delay : int
        Host delay option, samples.
    method : {"auto", "me", "cs"}
        Linearization route (auto: ME when the FMU provides directional derivatives).
    payload_kg : float
        Constant payload, kg.

    Returns
    -------
    dict
        ``stable``, ``spectral_radius``, ``poles`` ([re, im]), ``min_damping``, ``disk_margin``
        (plant input, MIMO), ``gain_margin_db`` / ``phase_margin_deg`` (worst axis),
        ``axes`` (per-axis margins), ``delay_margin_samples``, ``theorem1``, ...
    """
    if not isinstance(delay, int) or delay < 0 or delay > 100:
        raise ConfigError(f"--delay must be a whole number of samples from 0 to 100, got {delay}")
    try:
        ctrl = make_controller(controller, **(gains or {}))
    except GainError as e:
        raise ConfigError(str(e)) from None
    geo = ctrl.geometry
    X = _check_rest_point(at, geo)
    path = _resolve(plant)
    if method == "auto":
        method = _auto_method(path)
    P, info = linearize_plant(path, X, params, method, payload_kg, return_info=True, geo=geo)
    Pd = discretize(P)
    lc = controller_model(controller, gains, X, q0=info["q0"], tau0=info["tau0"], geo=geo)
    res = _analyze_linear(Pd, lc, delay, margins)
    lc.notes.extend(info.get("notes", []))
    Jm_model = np.empty((4, 3)); jacobian_into(X, inverse_kinematics(X, geo), geo, Jm_model)
    iq = [list(Pd.output_labels).index(f"q[{i}]") for i in range(1, 5)]
    iX = [k for k, n in enumerate(P.state_labels) if n in ("x[1]", "x[2]", "x[3]")]
    dev = None
    if len(iX) == 3:
        dev = float(np.max(np.abs(P.C[np.ix_(iq, iX)] - Jm_model)) / np.max(np.abs(Jm_model)))
        if dev > 0.05:
            lc.notes.append(f"the plant's dq/dx differs from the controller model's Jm by {100 * dev:.1f} %: a geometry "
                            "mismatch, or an output that is not differentiable")
    if np.any(np.abs(info["tau0"]) > 1e-9):
        if lc.kind == "zero":
            res["stable"] = False
            lc.notes.append("the rest point needs a static torque (gravity) that the zero controller does not "
                            "apply: it is no equilibrium, whatever the poles say")
        elif lc.kind.startswith("adaptive"):
            Fs = np.linalg.lstsq(lc.Hout, info["tau0"], rcond=None)[0]
            lc.notes.append(f"adaptive (no integral) holds the static force with an error F*/Kp = "
                            f"{np.round(1e3 * Fs / lc.gains['Kp'], 3).tolist()} mm: its equilibrium is that far "
                            "from X*; the loop is linearized at X*")
    iv = [k for k, n in enumerate(P.state_labels) if n in ("v[1]", "v[2]", "v[3]")]
    if method == "me" and len(iv) == 3 and np.max(np.abs(P.A[np.ix_(iv, iv)])) > 1e-6:
        lc.notes.append("the plant has damping at rest (velocity block of A up to "
                        f"{np.max(np.abs(P.A[np.ix_(iv, iv)])):.3g} 1/s): friction linearized at w = 0 (a smoothed "
                        "Coulomb law has its steepest slope there), so the margins hold for small motions only; "
                        "try --param friction_on=0 for the loop without it")
    if P.nstates > 6:
        lc.notes.append(f"the plant has {P.nstates} states ({', '.join(P.state_labels[6:])} beyond x, v)")
    if res.get("delay_margin_samples") == 100:
        lc.notes.append("delay margin: still stable with 100 extra samples (10 ms), the largest checked")
    res.update({
        "controller": controller, "gains": lc.gains, "controller_model": lc.kind,
        "at": X.tolist(), "plant": {"argument": plant, "path": path, "method": method,
                                    "linearization": ("Model Exchange directional derivatives, ZOH at 1e-4 s"
                                                      if method == "me" else
                                                      "CS finite differences via fmi2Get/SetFMUstate, one 1e-4 s step"),
                                    "x_output": info.get("x_output"), "static_torque_Nm": info["tau0"].tolist(),
                                    "parameters_set": _parse_params(params), "payload_kg": payload_kg,
                                    "dq_dx_vs_model_rel": dev},
        "delay_samples": delay,
        "timing": ("tau_k from q(t_k) held over [t_k, t_k+1]" if delay == 0 else
                   f"tau_k from q(t_k) applied over [t_k+{delay}, t_k+{delay + 1}]"),
        "notes": lc.notes,
    })
    if theorem:
        Mtot, Itot = _plant_mass(path, params)
        Mtot += payload_kg
        res["theorem1"] = theorem1(Kp=lc.gains.get("Kp", 0.0) if lc.kind != "joint-pid" else None,
                                   Kd=lc.gains.get("Kd", 0.0) if lc.kind != "joint-pid" else None,
                                   lambda0=lc.gains.get("lambda0", LAMBDA0_DEFAULT), Mtot=Mtot, Itot=Itot,
                                   geo=geo, at=X)
    return res


def _analyze_linear(Pd, lc, delay=0, margins=True):
    T = closed_loop(Pd, lc, delay)
    p = control.poles(T)
    rho = float(np.max(np.abs(p))) if p.size else 0.0
    stable = bool(rho < 1.0)
    res = {"stable": stable, "spectral_radius": rho,
           "poles": [[float(z.real), float(z.imag)] for z in sorted(p, key=lambda z: (-abs(z), z.imag))],
           "n_states": int(T.nstates), "min_damping": _damping(T)}
    if not margins:
        return res
    if lc.kind == "zero":
        res.update({"disk_margin": 0.0, "gain_margin_db": None, "phase_margin_deg": None,
                    "delay_margin_samples": -1, "axes": {}})
        return res
    LF, Lu = loop_transfers(Pd, lc, delay)
    dm = disk_margin(Lu)
    labels = ["x", "y", "z"] if LF.ninputs == 3 else [f"motor{i}" for i in range(1, LF.ninputs + 1)]
    axes = axis_margins(LF, labels=labels)
    gms = [abs(a["gain_margin_upper_db"]) for a in axes.values() if a["gain_margin_upper_db"] is not None]
    gms += [abs(a["gain_margin_lower_db"]) for a in axes.values() if a["gain_margin_lower_db"] is not None]
    pms = [a["phase_margin_deg"] for a in axes.values()]
    nq = sum(1 for o in Pd.output_labels if o.startswith("q["))
    iq = [list(Pd.output_labels).index(f"q[{i}]") for i in range(1, nq + 1)]
    dms = delay_margin_samples(Pd.A, Pd.B, Pd.C[iq], lc, delay) if stable else -1
    dpm = [a["delay_margin_from_pm_samples"] for a in axes.values() if a["delay_margin_from_pm_samples"] is not None]
    res.update({
        "disk_margin": dm["alpha"], "disk_gain_margin_db": dm["gain_margin_db"],
        "disk_phase_margin_deg": dm["phase_margin_deg"], "disk_margin_omega_rad_s": dm["omega_rad_s"],
        "disk_method": dm["method"], "disk_margin_at": "plant input (4 torques), loop-at-a-time, skew 0",
        "gain_margin_db": min(gms) if gms else float("inf"),
        "phase_margin_deg": min(pms) if pms else float("inf"),
        "margins_broken_at": ("Cartesian force F (before tau = H^T F), one axis at a time, the others closed"
                              if LF.ninputs == 3 else "one motor torque at a time, the others closed"),
        "axes": axes,
        "delay_margin_samples": dms,
        "delay_margin_from_pm_samples": min(dpm) if dpm else None,
    })
    return res


# ======================================================================== Theorem 1

def meq_derivative_norm(X, Mtot, Itot, geo=None, eps=1e-6):
    """|M| = max over unit v of || sum_k v_k dMeq/dX_k ||_2 (kg/m) at X; dMeq/dX by central differences.

    The maximum over the sphere: a 256-point Fibonacci half-sphere (the norm is even in v), then
    Nelder-Mead on the two angles from the best point.
    """
    X = np.asarray(X, float)
    D = []
    for k in range(3):
        dx = np.zeros(3); dx[k] = eps
        D.append((cartesian_mass_matrix(X + dx, Mtot, Itot, geo) - cartesian_mass_matrix(X - dx, Mtot, Itot, geo)) / (2 * eps))
    D = np.array(D)
    D = 0.5 * (D + D.transpose(0, 2, 1))          # Meq is symmetric: so is each dMeq/dX_k
    n = 256
    i = np.arange(n) + 0.5
    th = np.arccos(1 - i / n)
    ph = math.pi * (1 + 5 ** 0.5) * i

    def unit(t, p):
        return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1)

    def norms(V):                                  # spectral norm of symmetric 3x3 = max |eig|
        return np.abs(np.linalg.eigvalsh(np.einsum("...k,kij->...ij", V, D))).max(-1)
    vals = norms(unit(th, ph))
    b = int(np.argmax(vals))
    r = scipy.optimize.minimize(lambda a: -norms(unit(a[0], a[1])), [th[b], ph[b]], method="Nelder-Mead",
                                options={"xatol": 1e-6, "fatol": 1e-10})
    return float(max(-r.fun, vals[b]))


def _region_points(traj, geo=None, n=(7, 7, 3)):
    """Grid of the region a trajectory visits: its bounding box, limited to the largest x-y radius
    it reaches (the pick-and-place box whole, the spiral's disk, the vertical's line), reachable."""
    lo, hi = traj.Xd.min(0), traj.Xd.max(0)
    rmax = float(np.max(np.hypot(traj.Xd[:, 0], traj.Xd[:, 1])))
    if hi[0] - lo[0] < 1e-9 and hi[1] - lo[1] < 1e-9:
        n = (1, 1, 11)                  # a vertical line: sample it finely
    axes = [np.linspace(lo[i], hi[i], n[i]) if hi[i] - lo[i] > 1e-9 else np.array([lo[i]]) for i in range(3)]
    pts = np.array(np.meshgrid(*axes, indexing="ij")).reshape(3, -1).T
    pts = [p for p in pts if math.hypot(p[0], p[1]) <= rmax * (1 + 1e-9) + 1e-12 and check_pose(p, geo) is None]
    return pts, (lo, hi, rmax)


def theorem1(Kp=8000.0, Kd=40.0, lambda0=LAMBDA0_DEFAULT, Mtot=MTOT_DEFAULT, Itot=ITOT_DEFAULT, geo=None,
             at=HOME, trajectories=None):
    """Both sufficient conditions of Theorem 1 (R4_PAPER.md sections 4 and 5b).

    (a) Q = [[lambda_min(Kpc), c], [c, lambda_min(Kdc) / (2 lambda0)]], c = (|Kdc| + 1.5 rho1 |M|) / 2,
        positive definite; rho1 = max |Xd_dot| (m/s) of the trajectory, |M| (kg/m) maximized
        over the trajectory's bounding box (reachable grid points; Ceq's part neglected).
    (b) Kpc > lambda0^2 lambda_max(Meq) (N/m), Meq = Mtot I + Itot Jm^T Jm, at the rest point and
        over each trajectory's region.

    Kpc = Kp I, Kdc = Kd I (scalar gains). Returns a dict; ``applies`` is False for joint-space
    gains (Kp is None).
    """
    if Kp is None:
        return {"applies": False, "reason": "Theorem 1 is stated for Cartesian PD gains (Kpc, Kdc); "
                                            "joint-pid has none"}
    from r4cosim.host import trajectories as trj
    if trajectories is None:
        trajectories = {"spiral": trj.spiral(), "pick_and_place_0.08s": trj.pick_and_place(t_move=0.08),
                        "vertical": trj.vertical()}
    lam_at = float(np.max(np.linalg.eigvalsh(cartesian_mass_matrix(at, Mtot, Itot, geo))))
    M_at = meq_derivative_norm(at, Mtot, Itot, geo)
    d_half = Kd / (2 * lambda0)
    M_pd = (2 * math.sqrt(Kp * d_half) - Kd) / 1.5     # Q PD iff 1.5 rho1 |M| < 2 sqrt(Kp Kd / (2 lambda0)) - Kd
    out = {"applies": True, "Kpc": Kp, "Kdc": Kd, "lambda0": lambda0, "Mtot_kg": Mtot, "Itot_kg_m2": Itot,
           "at": list(map(float, at)), "M_norm_at": M_at, "lambda_max_Meq_at_kg": lam_at,
           "condition_b_at": {"holds": bool(Kp > lambda0 ** 2 * lam_at), "needs_Kpc_above": lambda0 ** 2 * lam_at,
                              "margin_N_per_m": Kp - lambda0 ** 2 * lam_at},
           "M_norm_definition": "max over unit v of ||sum_k v_k dMeq/dX_k||_2, Meq = Mtot I + Itot Jm^T Jm, "
                                "central differences; Ceq's part neglected (R4_PAPER.md 5b)",
           "trajectories": {}}
    for name, tr in trajectories.items():
        rho1 = float(np.max(np.linalg.norm(tr.Xd_dot, axis=1)))
        pts, (lo, hi, rmax) = _region_points(tr, geo)
        Ms = [meq_derivative_norm(p, Mtot, Itot, geo) for p in pts]
        lams = [float(np.max(np.linalg.eigvalsh(cartesian_mass_matrix(p, Mtot, Itot, geo)))) for p in pts]
        Mn = max(Ms)
        c = (Kd + 1.5 * rho1 * Mn) / 2
        Q = np.array([[Kp, c], [c, d_half]])
        lmin = float(np.min(np.linalg.eigvalsh(Q)))
        lam = max(lams)
        out["trajectories"][name] = {
            "rho1_m_s": rho1, "region": {"box_min": lo.tolist(), "box_max": hi.tolist(), "max_xy_radius": rmax,
                                          "points": len(pts)},
            "M_norm": Mn, "Q": Q.tolist(),
            "condition_a": {"holds": bool(lmin > 0), "lambda_min_Q": lmin,
                            "M_norm_limit": M_pd / rho1 if rho1 > 0 else float("inf"),
                            "margin_M_norm": (M_pd / rho1 - Mn) if rho1 > 0 else float("inf")},
            "lambda_max_Meq_kg": lam,
            "condition_b": {"holds": bool(Kp > lambda0 ** 2 * lam), "needs_Kpc_above": lambda0 ** 2 * lam,
                            "margin_N_per_m": Kp - lambda0 ** 2 * lam},
        }
    out["note"] = ("Theorem 1 is sufficient, not necessary: a failed condition beside a stable linearized "
                   "loop (and a stable co-simulation) is a finding about the theorem's conservatism")
    return out


def stability_map(*args, **kwargs):
    """Maps over the workspace; see :func:`r4cosim.stability_map.stability_map`."""
    from r4cosim.stability_map import stability_map as _m
    return _m(*args, **kwargs)


# ======================================================================== command line

def _parse_at(s):
    try:
        v = [float(x) for x in s.split(",")]
    except ValueError:
        raise ConfigError(f"--at needs X,Y,Z in m (three numbers), got '{s}'") from None
    if len(v) != 3:
        raise ConfigError(f"--at needs X,Y,Z in m (three numbers), got '{s}'")
    return v


def register(subparsers):
    """Add ``r4 stability`` to the ``r4`` command."""
    from r4cosim.controllers import CONTROLLERS
    s = subparsers.add_parser("stability", help="linearized stability of a controller on the plant FMU: poles, "
                                                "margins, Theorem 1, maps")
    s.add_argument("--controller", default="pid", help=f"one of {', '.join(CONTROLLERS)}")
    s.add_argument("--plant", default="simplified",
                   help="simplified (default), highfidelity, or the path of any FMU that meets the plant contract")
    s.add_argument("--at", default="0,0,-0.55", metavar="X,Y,Z", help="rest point in m (default home 0,0,-0.55)")
    s.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="plant parameter (repeatable)")
    s.add_argument("--gain", action="append", default=[], metavar="NAME=VALUE",
                   help="controller gain by the paper's name (repeatable), e.g. --gain Kd=60")
    s.add_argument("--config", metavar="FILE", help="JSON or TOML file of gains")
    s.add_argument("--delay", type=int, default=0, metavar="N", help="host delay option, samples (default 0)")
    s.add_argument("--payload", type=float, default=0.0, metavar="KG", help="constant payload (kg)")
    s.add_argument("--method", default="auto", choices=("auto", "me", "cs"),
                   help="linearization: Model Exchange directional derivatives (me), CS finite differences (cs)")
    s.add_argument("--map", action="store_true", help="also draw the workspace and (Kp, Kd) maps (PNG + JSON)")
    s.add_argument("--grid", default="7,7,3", metavar="NX,NY,NZ", help="map grid (default 7,7,3)")
    s.add_argument("--out", default=None, metavar="DIR",
                   help="folder for stability.json (and the maps; default r4_stability with --map)")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    s.set_defaults(handler=_cmd_stability)


from r4cosim.host.run import _jsonable  # noqa: E402 - one JSON conversion for the product


def _cmd_stability(args):
    from r4cosim.host.config import load_gains
    gains = load_gains(args.config, args.gain)
    at = _parse_at(args.at)
    res = analyze(args.controller, args.plant, at, args.param, gains, args.delay, args.method, args.payload)
    out = args.out or ("r4_stability" if args.map else None)
    if out:
        from r4cosim.host.run import _check_writable
        _check_writable(out)
    if args.map:
        try:
            grid = tuple(int(v) for v in args.grid.split(","))
            if len(grid) != 3 or min(grid) < 1:
                raise ValueError
        except ValueError:
            raise ConfigError(f"--grid needs three whole numbers NX,NY,NZ, got '{args.grid}'") from None
        m = stability_map(args.controller, args.plant, args.param, gains, args.delay, grid=grid, out=out,
                          method=args.method, payload_kg=args.payload)
        res["map"] = {k: m[k] for k in ("files", "worst", "n_points", "all_stable", "elapsed_s")}
    if out:
        with open(os.path.join(out, "stability.json"), "w", encoding="utf-8") as f:
            json.dump(_jsonable(res), f, indent=2)
    if args.json:
        print(json.dumps(_jsonable(res)))
    else:
        print(format_report(res))
    return 0


def _f(v, fmt="{:.3f}"):
    return "n/a" if v is None else (fmt.format(v) if isinstance(v, (int, float)) and math.isfinite(v) else str(v))


def format_report(r):
    lines = [
        f"controller   {r['controller']} ({r['controller_model']})  gains {r['gains']}",
        f"plant        {r['plant']['argument']} ({r['plant']['linearization']}); rest point {r['at']} m; "
        f"static torque {np.round(r['plant']['static_torque_Nm'], 6).tolist()} N.m",
        f"timing       {r['timing']}",
        f"closed loop  {'STABLE' if r['stable'] else 'UNSTABLE'}: spectral radius {r['spectral_radius']:.6f}, "
        f"{r['n_states']} states, smallest damping ratio {_f(r['min_damping'])}",
    ]
    if "disk_margin" in r and r.get("axes"):
        lines.append(f"disk margin  {_f(r['disk_margin'], '{:.4f}')} at the plant input ({r['disk_method']}): "
                     f"+-{_f(r['disk_gain_margin_db'], '{:.2f}')} dB, +-{_f(r['disk_phase_margin_deg'], '{:.1f}')} deg")
        lines.append(f"margins      broken at {r['margins_broken_at']}")
        for ax, a in r["axes"].items():
            lines.append(f"  {ax:<7} GM +{_f(a['gain_margin_upper_db'], '{:.2f}')} dB / "
                         f"{_f(a['gain_margin_lower_db'], '{:.2f}')} dB, PM {_f(a['phase_margin_deg'], '{:.2f}')} deg "
                         f"at {_f(a['crossover_rad_s'], '{:.1f}')} rad/s, disk {_f(a['disk_margin'], '{:.4f}')}")
        lines.append(f"delay margin {r['delay_margin_samples']} extra samples (closed loop with delay states); "
                     f"PM / (w_c h) estimate {_f(r['delay_margin_from_pm_samples'], '{:.1f}')}")
    t = r.get("theorem1")
    if t and t.get("applies"):
        b = t["condition_b_at"]
        lines.append(f"Theorem 1    (sufficient only) lambda0 {t['lambda0']}, |M| at rest point {t['M_norm_at']:.3f} kg/m, "
                     f"lambda_max(Meq) {t['lambda_max_Meq_at_kg']:.3f} kg")
        lines.append(f"  (b) at the rest point: Kpc {t['Kpc']:.0f} > {b['needs_Kpc_above']:.0f}? "
                     f"{'holds' if b['holds'] else 'FAILS'} (margin {b['margin_N_per_m']:.0f} N/m)")
        for name, tr in t["trajectories"].items():
            a, bb = tr["condition_a"], tr["condition_b"]
            lines.append(f"  {name:<22} rho1 {tr['rho1_m_s']:.2f} m/s, |M| {tr['M_norm']:.3f}: (a) Q "
                         f"{'PD' if a['holds'] else 'NOT PD'}, lambda_min(Q) {a['lambda_min_Q']:.4f} "
                         f"(|M| limit {a['M_norm_limit']:.2f}); (b) {'holds' if bb['holds'] else 'FAILS'} "
                         f"(needs {bb['needs_Kpc_above']:.0f} N/m)")
    elif t:
        lines.append(f"Theorem 1    {t['reason']}")
    for n in r.get("notes", []):
        lines.append(f"note         {n}")
    if "map" in r:
        lines.append(f"map          {r['map']['n_points']} points, worst {r['map']['worst']}, files {r['map']['files']}")
    return "\n".join(lines)
