"""``--verify``: the verdict checked by the nonlinear co-simulation (the host's ``run()``).

Every probe is the difference of two co-simulations, perturbed minus unperturbed, started alike:
what both share (the drive torques starting at zero, a slow creep of the integral) cancels, and
the difference is the loop's response to the perturbation alone. The linear closed loop
(:func:`r4cosim.stability.loop.closed_loop`) predicts that response from its rest state.

The rest (:func:`rest_setup`). A law with an integral (Cartesian PID, FF, joint PID): plate and
reference at X*, the integral preloaded so that the first torque is tau* (I* = F* / Ki for the
Cartesian PID). Where the plant's encoders read other angles at rest than the model's IK (the
built robot's offsets), the law's error at X* is not zero and its integral then creeps, at
speeds far below anything nonlinear; the difference of the two runs cancels that. A law
without integral (adaptive) holds tau* only with an error F*/Kp: its reference is offset by
that (found by Gauss-Newton on the host law's own first torque), the plate starts at that
reference (a run starts its plate where its reference starts, or it pre-positions it), and the
run holds still (``hold_steps``) until the linear model's prediction of that start has fallen
below 5 % of the perturbation. In both cases one step of the host's controller at the rest
measurement must give the linear model's torque, or nothing is run.

The probes (stable verdict).
``reference``: a move of the reference by ``delta`` = 0.1 mm on each axis after the hold, smooth
(quintic over 10 ms: a step's one-sample derivative kick, Kd delta / h, would throw the arms far
beyond the friction's w_eps, outside the range the linearization describes).
``integral`` (laws with an integral): the integral preloaded with I* + dI instead, dI sized so
that the predicted response peaks at delta. A reference move barely reaches the integral's
slow poles (its amplitude in the response is Ki/Kp times the move's short error integral, 4e-4
of it for the paper's PID), and those poles decide the verdict (1 - rho = Ki h / Kp = 7.5e-6).
This probe puts the slow mode at the size of the response and runs for about 3 / (1 - rho)
steps when affordable (at most 2e5 steps, 20 s of plant time; 4e3 for a Python controller).
A law without integral runs its reference probe that long instead. The decay per step (a
log-linear fit over the window's second half, of the distance from the final value) is compared
with the same fit of the prediction; the deciding pole is resolved when rho ** n <= 0.9.

Agreement (stable verdict): every probe within ``tol = 5 % of its predicted peak + 3 encoder
counts at the plate (quantizer on) + 1 nm``, both runs completed, and, when the window resolves
the deciding pole, the fitted decays within 10 % in 1 - g. Unstable verdict: no hold (there is
no rest to reach), a reference step at sample 1 sized so that the first torques stay below
0.01 N.m (room for a thousandfold growth), the quantizer bypassed (its single counts times Kd / h
saturate the torque at once), and the verdict confirmed only by a deviation that grows at least
thirtyfold at a rate within 10 % of rho in ln g (the running maximum's log-linear fit): a
transient that any verdict would show does not confirm it. Every comparison stops before either
run's torque reaches half the motors' 127 N.m. The runs' emergency-stop guards are off.
"""

import math

import numpy as np

from r4cosim.stability.common import H_S, NONSMOOTH_SWITCH, param_value, parse_params

__all__ = ["verify", "rest_setup", "PERTURBATION_M", "RAMP_S", "N_MAX"]

PERTURBATION_M = 1e-4
#: duration of the reference move (quintic), s
RAMP_S = 0.01
#: shortest probe window, steps (0.2 s)
N_MIN = 2000
#: longest window of a compiled controller (20 s of plant time, about 0.4-0.8 s of host time) and
#: of a Python one (about 100 us per step)
N_MAX = 200_000
N_MAX_PYTHON = 4_000
#: longest settling hold, steps
HOLD_MAX = 50_000
#: the hold ends when the predicted start transient stays below this share of the perturbation
HOLD_SHARE = 0.05
#: largest first-sample torque (N.m) the perturbation of an unstable loop may cause: small, so
#: that the deviation can grow a thousandfold before the torque nears the motors' limit
TAU_START_NM = 0.01
#: relative tolerance of the response, and of the fitted decay (1 - g) or growth (ln g)
RESPONSE_TOL = 0.05
RATE_TOL = 0.1
#: a pole is resolved by a window of n steps when |z| ** n is at most this
RESOLVED = 0.9
#: full-rate linear prediction up to this many steps, every DECIMATE steps beyond
N_FULL = 20_000
DECIMATE = 100


# ----------------------------------------------------------------- the rest state

def _rest(lc, tau0):
    """The linear controller's rest: (state xc, error e, torque) with xc still and the torque as
    close to tau* as the law's H^T at the measured angles allows, at dq = 0; e as small as the law
    allows (zero with an integral; F*/Kp for a PD)."""
    nc = lc.Kcore.nstates
    Ac, Bc, Cc, Dc = lc.core()
    M = np.block([[Ac - np.eye(nc), Bc], [lc.Hout @ Cc, lc.Hout @ Dc]])
    sol = np.linalg.lstsq(M, np.r_[np.zeros(nc), tau0], rcond=None)[0]
    return sol[:nc], sol[nc:], (M @ sol)[nc:]


def _integral_slots(lc):
    """Indices of the controller states that are integrals, and the map from them to the host's
    integral (Cartesian: the same numbers; joint-pid: I = U w in joint space, Kcore.C = [Ki U, ...])."""
    names = list(lc.Kcore.state_labels)
    idx = [k for k, s in enumerate(names) if s.startswith("I[") or s.startswith("I_range[")]
    if not idx:
        return [], None
    if names[idx[0]].startswith("I_range["):
        Cc = lc.core()[2]
        return idx, Cc[:, idx] / lc.gains["Ki"]
    return idx, np.eye(len(idx))


def _preloaded(controller, gains, I_host):
    """The host's law with its integral preloaded to I_host (the layouts of controllers/)."""
    from r4cosim.controllers import CONTROLLERS
    from r4cosim.controllers.joint_pid import JointPID
    base = CONTROLLERS[controller]
    I_host = np.asarray(I_host, float)

    class Preloaded(base):
        def reset(self, h=1e-4, geometry=None, X0=None):
            super().reset(h, geometry, X0)
            if hasattr(self, "_integ"):             # the numpy / Python twins keep it as an attribute
                self._integ = I_host.copy()
            elif isinstance(self, JointPID):        # integral of ej (4), previous ej (4), first flag
                self.state[0:4] = I_host
            else:                                   # Cartesian PID and FF: X estimate (3), integral (3), ...
                self.state[3:6] = I_host
    Preloaded.__name__ = Preloaded.__qualname__ = f"{base.__name__}AtRest"
    return Preloaded(**(gains or {}))


def _still(Xd, name="verify"):
    """The reference positions Xd (n, 3) as a Trajectory at rest (zero velocity and acceleration)."""
    from r4cosim.host.trajectories import Trajectory
    t = np.arange(Xd.shape[0]) * H_S
    z = np.zeros_like(Xd)
    return Trajectory(name, t, Xd, z, z.copy(), (0.0, t[-1]))


def host_torques(ctrl, geo, X, q0, Xd, dq=None, k_dq=0):
    """The host controller's step (``Controller.step``) from a reset at X over the still reference
    positions Xd (n, 3), measuring q0 at every sample (q0 + dq at sample ``k_dq``): (commanded
    torques (n, 4), status). A nonzero status ends the torques at that sample."""
    ctrl.reset(H_S, geo, X)
    ref = np.ascontiguousarray(ctrl.reference(_still(np.atleast_2d(Xd))))
    tau, sig = np.zeros(4), np.zeros(max(1, len(ctrl.signal_names)))
    out = np.empty((ref.shape[0], 4))
    for k in range(ref.shape[0]):
        q = np.array(q0, float)
        if dq is not None and k == k_dq:
            q = q + dq
        st = ctrl.step(k, k * H_S, q, ref[k], tau, sig)
        out[k] = tau
        if st:
            return out[:k + 1], st
    return out, 0


def _rest_torque(ctrl, geo, X, q0, Xd):
    """The host controller's first torque at the rest measurement q0 with the reference at Xd."""
    taus, status = host_torques(ctrl, geo, X, q0, Xd)
    return taus[0], status


# ----------------------------------------------------------------- the linear prediction

def _simulate(A, B, x0, u_head, u_tail, n):
    """States of x+ = A x + B u over k = 0..n-1 (u_head[k] for k < len(u_head), u_tail after):
    every step up to N_FULL, every DECIMATE steps beyond (an augmented matrix power).
    Returns (indices, states)."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    nf = min(n, max(N_FULL, len(u_head)))
    x = np.asarray(x0, float).copy()
    out = np.empty((nf, x.size))
    for k in range(nf):
        out[k] = x
        x = A @ x + B @ (u_head[k] if k < len(u_head) else u_tail)
    idx = np.arange(nf)
    if n > nf:
        na = x.size
        Aa = np.block([[A, (B @ u_tail)[:, None]], [np.zeros((1, na)), np.ones((1, 1))]])
        Am = np.linalg.matrix_power(Aa, DECIMATE)
        ks = np.arange(nf, n, DECIMATE)
        xa = np.r_[x, 1.0]
        tail = np.empty((ks.size, na))
        for i in range(ks.size):
            tail[i] = xa[:na]
            xa = Am @ xa
        idx, out = np.r_[idx, ks], np.vstack([out, tail])
    return idx, out


def _decay(idx, dev, lin, lo, final=0.0, floor=0.0):
    """Fitted growth per step of |dev - final| and of |lin - final| (log-linear least squares) over
    the samples from index ``lo`` on where the linear response stays ``floor`` (m) or more away
    from its final value ``final``; (None, None) with fewer than 4 such samples."""
    keep = (idx >= lo) & (np.linalg.norm(lin - final, axis=1) >= max(floor, 1e-300))
    if keep.sum() < 4:
        return None, None
    k = idx[keep].astype(float)
    out = []
    for y in (dev, lin):
        a = np.linalg.norm(y[keep] - final, axis=1)
        out.append(float(math.exp(np.polyfit(k - k[0], np.log(np.maximum(a, 1e-300)), 1)[0])) if np.all(a > 0)
                   else None)
    return tuple(out)


def _growth(idx, dev):
    """Growth per step of a diverging (and maybe oscillating) deviation sampled at ``idx``: the
    log-linear fit of its running maximum over the second half of the samples; None when too short."""
    if idx.size < 8:
        return None
    a = np.maximum.accumulate(np.linalg.norm(dev, axis=1))
    h = idx >= idx[-1] / 2
    if h.sum() < 4 or a[h][0] <= 0:
        return None
    k = idx[h].astype(float)
    return float(math.exp(np.polyfit(k - k[0], np.log(a[h]), 1)[0]))


# ----------------------------------------------------------------- the co-simulation

def _run(controller_obj, path, pv, Xd, gains, payload_kg, delay):
    from r4cosim.host.run import run
    traj = _still(Xd)
    p = dict(pv)
    for i in range(3):      # the plate starts at the reference (run() would pre-position it otherwise)
        p[f"x_start[{i + 1}]"] = float(Xd[0, i])
    # guards off: a diverging probe is short, the FMU's envelope limits the torque, and the
    # comparison stops before half the torque limit anyway
    off = {g: 0.0 for g in ("torque_limit_Nm", "workspace_radius_m", "tracking_error_m", "min_singular_value")}
    off.update(z_min_m=-math.inf, z_max_m=math.inf)
    return run(traj, controller_obj, plant=path, params=p, payload_kg=payload_kg, delay=delay, guards=off)


def _quintic(n):
    from r4cosim.host.trajectories import _quintic as q
    return q(np.minimum(np.arange(n) / max(n, 1), 1.0))[0] if n else np.ones(0)


class _Loop:
    """The linear closed loop of the host, as matrices for the predictions."""

    def __init__(self, Pd, lc, delay):
        from r4cosim.stability.loop import closed_loop
        T = closed_loop(Pd, lc, delay)
        self.A, self.Br = np.asarray(T.A, float), np.asarray(T.B, float)[:, :3]
        outs, self.labels = list(T.output_labels), list(T.state_labels)
        C, D = np.asarray(T.C, float), np.asarray(T.D, float)
        self.Cx = C[[outs.index(f"x[{i}]") for i in range(1, 4)]]
        it = [outs.index(f"tau[{i}]") for i in range(1, 5)]
        self.Ct, self.Dt = C[it], D[it, :3]
        self.n = self.A.shape[0]
        self.ctrl = {s: self.labels.index(f"ctrl_{s}") for s in lc.Kcore.state_labels}

    def response(self, x0=None, u_head=(), u_tail=None, n=1):
        """(indices, plate deviation (m), torque deviation (N.m)) of :func:`_simulate`."""
        u_tail = np.zeros(3) if u_tail is None else u_tail
        u_head = np.asarray(u_head, float).reshape(-1, 3)
        idx, xs = _simulate(self.A, self.Br, np.zeros(self.n) if x0 is None else x0, u_head, u_tail, n)
        u = np.array([u_head[k] if k < len(u_head) else u_tail for k in idx]) if idx.size else np.zeros((0, 3))
        return idx, xs @ self.Cx.T, xs @ self.Ct.T + u @ self.Dt.T

    def final(self, u):
        """The plate's final deviation under a constant reference deviation u (a stable loop)."""
        return self.Cx @ np.linalg.solve(np.eye(self.n) - self.A, self.Br @ u)


def rest_setup(lc, info, X, geo, controller, gains):
    """The host's law at the rest of the linear model (module docstring): returns (X_ref, the
    integral states' indices in the model, a factory ``law(dI=None)`` of the preloaded host
    controller, the ``rest`` report, (ok, status, host torque, model torque))."""
    from r4cosim.controllers import make_controller
    tau0 = np.asarray(info["tau0"], float)
    scale = max(1.0, float(np.max(np.abs(tau0))))
    e_rest = np.zeros(lc.Kcore.ninputs) if lc.e_rest is None else np.asarray(lc.e_rest, float)
    islots, to_host = _integral_slots(lc)
    if islots:
        # plate and reference at X*; the integral such that the first torque, with the law's error
        # there (e_rest: encoder offsets), is tau*
        X_ref = X.copy()
        _, _, Cc, Dc = lc.core()
        xc = np.zeros(lc.Kcore.nstates)
        for k, name in enumerate(lc.Kcore.state_labels):
            if name.startswith("e_prev"):          # the host's first sample takes no derivative
                xc[k] = e_rest[int(name.split("[")[1][:-1]) - 1]
        xc[islots] = np.linalg.lstsq(lc.Hout @ Cc[:, islots], tau0 - lc.Hout @ (Cc @ xc + Dc @ e_rest),
                                     rcond=None)[0]
        tau_lin = lc.Hout @ (Cc @ xc + Dc @ e_rest)
        I_rest = to_host @ xc[islots]
    else:
        _, e_needed, tau_lin = _rest(lc, tau0)
        X_ref = X + np.linalg.lstsq(lc.Rr, e_needed - e_rest, rcond=None)[0]
        I_rest = None

    def law(dI=None):
        if I_rest is None:
            return make_controller(controller, **(gains or {}))
        return _preloaded(controller, gains, I_rest + (0 if dI is None else to_host @ dI))

    tau_rest, st = _rest_torque(law(), geo, X, info["q0"], X_ref)
    if not islots:
        # the reference the host's law rests at: Gauss-Newton on its own first torque (finite
        # differences) towards the linear model's rest torque
        for _ in range(4):
            if st or np.max(np.abs(tau_rest - tau_lin)) <= 1e-12 * scale:
                break
            J = np.empty((4, 3))
            for j in range(3):
                dX = np.zeros(3); dX[j] = 1e-7
                J[:, j] = (_rest_torque(law(), geo, X, info["q0"], X_ref + dX)[0] - tau_rest) / 1e-7
            X_ref = X_ref + np.linalg.lstsq(J, tau_lin - tau_rest, rcond=None)[0]
            tau_rest, st = _rest_torque(law(), geo, X, info["q0"], X_ref)
    ok = st == 0 and float(np.max(np.abs(tau_rest - tau_lin))) <= 1e-6 * scale
    rest = {"reference_m": X_ref.tolist(), "reference_offset_m": (X_ref - X).tolist(),
            "integral_preloaded": None if I_rest is None else I_rest.tolist(),
            "host_torque_at_rest_Nm": tau_rest.tolist(), "linear_model_torque_at_rest_Nm": tau_lin.tolist(),
            "static_torque_Nm": tau0.tolist(),
            "static_torque_the_law_cannot_hold_Nm": float(np.max(np.abs(tau_lin - tau0))),
            "host_holds_the_rest": bool(ok)}
    return X_ref, islots, law, rest, (ok, st, tau_rest, tau_lin)


def _start_transient(L, lc, Pd, info, r_rest):
    """Deviation from the rest, in the loop's states, of the start both runs share for a law
    without integral: the plate at X_ref (r_rest off X*), the FMU's other states at their start
    values, the controller's first sample, an empty delay line."""
    plant = [k for k, s in enumerate(L.labels) if s.startswith("plant_")]
    dz = np.zeros(len(plant))
    so = np.asarray(info.get("start_offset", np.zeros(len(plant))), float)
    dz[:so.size] = so
    for i in range(3):
        dz[L.labels.index(f"plant_x[{i + 1}]")] += r_rest[i]
    x0 = np.zeros(L.n)
    x0[plant] = dz
    iq = [list(Pd.output_labels).index(f"q[{i}]") for i in range(1, 5)]
    e0 = -lc.Mq @ (np.asarray(Pd.C, float)[iq] @ dz)
    for name, k in L.ctrl.items():
        if name.startswith("e_prev"):
            x0[k] = e0[int(name.split("[")[1][:-1]) - 1]
    for k, name in enumerate(L.labels):
        if name.startswith("delay_buf"):       # the host applies nothing until the line has filled
            x0[k] = -info["tau0"][int(name.split("[")[1][:-1]) - 1]
    return x0


def _plan(L, lc, info, Pd, stable, rho, islots, r_rest, size_m, n_max):
    """The probes (module docstring) and the hold, in steps."""
    delta = np.full(3, float(size_m))
    if not stable:
        _, _, tau1 = L.response(u_tail=delta, n=3)
        first = float(np.max(np.abs(tau1)))
        if first > TAU_START_NM:
            delta = delta * TAU_START_NM / first
        n = int(min(n_max, 100 + 3 * math.log(1e3) / math.log(max(rho, 1.0 + 1e-6))))
        i1, x1, _ = L.response(u_tail=delta, n=n)
        grown = np.flatnonzero(np.linalg.norm(x1, axis=1) > 1e3 * np.linalg.norm(delta))
        n = max(100, int(i1[grown[0]]) + 20) if grown.size else n
        # the step at sample 1: a run starts its plate at the reference's first sample
        return [{"name": "reference step", "n": n, "start": 1, "u_head": np.zeros((0, 3)), "u_tail": delta,
                 "perturbation": f"reference step of {delta[0]:.3g} m per axis at step 1"}], 0, delta
    n_slow = int(min(n_max, max(N_MIN, math.ceil(3.0 / max(1.0 - rho, 1e-300)))))
    n_hold = 0
    if not islots:      # a law without integral starts its plate off X* (at X_ref): hold
        idx, xs, _ = L.response(_start_transient(L, lc, Pd, info, r_rest), n=HOLD_MAX + N_MIN)
        big = np.flatnonzero(np.linalg.norm(xs, axis=1) > HOLD_SHARE * np.linalg.norm(delta))
        n_hold = int(min(HOLD_MAX, idx[big[-1]] + 1)) if big.size else 0
    ramp = _quintic(int(round(RAMP_S / H_S)))
    probes = [{"name": "reference", "n": n_slow if not islots else N_MIN, "start": max(1, n_hold),
               "u_head": delta[None, :] * ramp[:, None], "u_tail": delta, "rate": not islots,
               "perturbation": f"reference move of {delta[0]:.3g} m per axis, quintic over {RAMP_S:g} s, "
                               f"from step {max(1, n_hold)}"}]
    if islots:
        # dI along the integrals, sized so that the predicted plate response peaks at |delta|
        x0 = np.zeros(L.n)
        for k in islots:
            x0[L.ctrl[lc.Kcore.state_labels[k]]] = 1.0
        _, x1, _ = L.response(x0, n=n_slow)
        peak = float(np.max(np.abs(x1)))
        if peak > 0:
            dI = float(size_m) / peak
            probes.append({"name": "integral", "n": n_slow, "start": 0, "x0": x0 * dI,
                           "dI": np.full(len(islots), dI), "rate": True,
                           "perturbation": f"integral preloaded with I* + {dI:.3g} (the law's units: m s for the "
                                           "Cartesian PID) on each axis"})
    return probes, n_hold, delta


def _compare(p, rP, rB, L, stable, rho, delta, counts):
    """One probe's co-simulated response (rP - rB) against the linear prediction."""
    from r4cosim.host.run import DEFAULT_GUARDS
    k0, n = p["start"], p["n"]
    idx, x_lin, tau_lin = L.response(p.get("x0"), p.get("u_head", ()), p.get("u_tail"), n)
    m = max(0, min(rP.steps, rB.steps) - k0)
    lim = 0.5 * DEFAULT_GUARDS["torque_limit_Nm"]
    sat = np.flatnonzero((np.max(np.abs(rP.tau_cmd[k0:k0 + m]), axis=1) > lim) |
                         (np.max(np.abs(rB.tau_cmd[k0:k0 + m]), axis=1) > lim))
    stop = min(n, m, int(sat[0]) if sat.size else n)
    sel = idx < stop
    ii, lin = idx[sel], x_lin[sel]
    dev = rP.X[k0 + ii] - rB.X[k0 + ii]
    diff = float(np.max(np.abs(dev - lin))) if ii.size else None
    peak_lin = float(np.max(np.abs(lin))) if ii.size else 0.0
    q = {"name": p["name"], "perturbation": p["perturbation"], "steps": int(n), "compared_steps": int(stop),
         "torque_half_limit_at_step": int(sat[0]) if sat.size else None,
         "peak_torque_linear_Nm": float(np.max(np.abs(tau_lin))) if tau_lin.size else None,
         "max_deviation_m": diff, "tolerance_m": RESPONSE_TOL * peak_lin + counts + 1e-9 if stable else None,
         "peak_response_m": float(np.max(np.abs(dev))) if dev.size else None, "peak_response_linear_m": peak_lin,
         "co_simulation_completed": bool(rP.completed), "co_simulation_status": rP.status}
    if not stable:
        gc, gl = _growth(ii, dev), _growth(ii, lin)
        grew = bool(dev.size and np.linalg.norm(dev, axis=1).max() >= 30 * np.linalg.norm(delta))
        q.update(growth_per_step=gc, growth_per_step_linear=gl, grew=grew,
                 agrees=bool(grew and gc is not None and gc > 1
                             and abs(math.log(gc) - math.log(rho)) <= RATE_TOL * math.log(rho)))
        return q
    lo = stop // 2
    # a reference move ends displaced: the decay is of the distance from the final value, fitted
    # where the prediction stays five encoder counts or more away from it
    final = L.final(p["u_tail"]) if "x0" not in p else 0.0
    q["decay_per_step"], q["decay_per_step_linear"] = _decay(ii, dev, lin, lo, final, 5 * counts / 3)
    q["decay_fit_from_step"] = int(lo)
    q["resolves_deciding_pole"] = bool(stop > 0 and rho ** stop <= RESOLVED)
    ok = bool(rP.completed and rB.completed and stop == n and diff is not None and diff <= q["tolerance_m"])
    if ok and p["rate"] and q["resolves_deciding_pole"]:
        gc, gl = q["decay_per_step"], q["decay_per_step_linear"]
        ok = bool(gc is not None and gl is not None and abs((1 - gc) - (1 - gl)) <= RATE_TOL * abs(1 - gl))
    q["agrees"] = ok
    return q


def _why(out, stable, rho):
    bad = [q for q in out if not q["agrees"]]
    if not bad:
        return None
    if not stable:
        q = bad[0]
        return (f"the verdict says unstable with rho = {rho:.6g}, but the co-simulated deviation "
                + ("did not grow thirtyfold" if not q["grew"] else
                   f"grows by {_fmt(q['growth_per_step'], '{:.6f}')} per step") + ": not confirmed")
    parts = []
    for q in bad:
        if not q["co_simulation_completed"]:
            parts.append(f"the {q['name']} probe's run ended early ({q['co_simulation_status']})")
        elif q["torque_half_limit_at_step"] is not None:
            parts.append(f"the {q['name']} probe's torque reached half the motors' limit at step "
                         f"{q['torque_half_limit_at_step']}, where the linear model predicts at most "
                         f"{_fmt(q['peak_torque_linear_Nm'])} N.m")
        elif q["max_deviation_m"] is not None and q["max_deviation_m"] > q["tolerance_m"]:
            parts.append(f"the {q['name']} probe's response differs from the linear model's by "
                         f"{q['max_deviation_m']:.3g} m, more than its tolerance {q['tolerance_m']:.3g} m "
                         f"(peak {q['peak_response_linear_m']:.3g} m predicted, {_fmt(q['peak_response_m'])} m "
                         "co-simulated)")
        else:
            parts.append(f"the {q['name']} probe decays by {_fmt(q['decay_per_step'], '{:.9f}')} per step, the "
                         f"linear model by {_fmt(q['decay_per_step_linear'], '{:.9f}')}: the slow poles differ")
    return "; ".join(parts)


def verify(res, P, Pd, lc, info, path, params, gains, payload_kg, delay, size_m=PERTURBATION_M):
    """Co-simulate the perturbed rest point and compare with the linear prediction (module docstring).

    ``res``: the linear verdict (``stable``, ``spectral_radius``, ``poles``, ``controller``,
    ``at``); ``P``, ``Pd``, ``info``: the plant model and its operating point; ``lc``: the
    controller model. Returns the ``verification`` dict."""
    from r4cosim.controllers import make_controller
    X = np.asarray(res["at"], float)
    stable, rho, controller = bool(res["stable"]), float(res["spectral_radius"]), res["controller"]
    base = {"method": "co-simulation", "deciding_pole": rho,
            "route": "host run() of the plant FMU (nonlinear): perturbed minus unperturbed run, against the linear "
                     "closed loop from its rest"}
    if lc.kind == "zero":
        return {**base, "agrees": None, "why": "no feedback: the zero controller has no loop to verify",
                "max_deviation_m": None, "growth_per_step": None, "probes": []}
    ctrl0 = make_controller(controller, **(gains or {}))
    L = _Loop(Pd, lc, delay)
    X_ref, islots, law, rest, (ok, st, tau_rest, tau_lin) = rest_setup(lc, info, X, ctrl0.geometry, controller,
                                                                       gains)
    base["rest"] = rest
    if not ok:
        return {**base, "agrees": False, "max_deviation_m": None, "tolerance_m": None, "growth_per_step": None,
                "growth_per_step_linear": None, "perturbation_m": [float(size_m)] * 3, "compared_steps": 0,
                "co_simulation_status": "not run", "probes": [],
                "why": (f"the host's controller, placed at the linear model's rest state, commands "
                        f"{np.round(tau_rest, 6).tolist()} N.m instead of the model's "
                        f"{np.round(tau_lin, 6).tolist()} N.m (status {st}): the linear controller model is not the "
                        "host's law")}
    pv = parse_params(params)
    quantizer = _has_quantizer(path, pv)
    counts = 3 * _count_m(path, pv, lc) if quantizer and stable else 0.0
    if quantizer and not stable:
        pv[NONSMOOTH_SWITCH] = 0
    n_max = N_MAX_PYTHON if ctrl0.compiled_step is None else N_MAX
    probes, n_hold, delta = _plan(L, lc, info, Pd, stable, rho, islots, X_ref - X, size_m, n_max)

    # the runs: B (unperturbed) as long as the longest probe, then one per probe
    rB = _run(law(), path, pv, np.tile(X_ref, (max(p["start"] + p["n"] for p in probes) + 1, 1)), gains,
              payload_kg, delay)
    out = []
    for p in probes:
        Xd = np.tile(X_ref, (p["start"] + p["n"] + 1, 1))
        if "x0" in p:
            rP = _run(law(p["dI"]), path, pv, Xd, gains, payload_kg, delay)
        else:
            u = np.vstack([p["u_head"], np.tile(p["u_tail"], (p["n"] + 1, 1))])[:p["n"] + 1]
            Xd[p["start"]:] += u
            rP = _run(law(), path, pv, Xd, gains, payload_kg, delay)
        out.append(_compare(p, rP, rB, L, stable, rho, delta, counts))

    main, slow = out[0], out[-1]
    n_res = slow["compared_steps"]
    kept = np.array([complex(*z) for z in res["poles"]])
    return {**base, "agrees": all(q["agrees"] for q in out), "why": _why(out, stable, rho),
            "max_deviation_m": main["max_deviation_m"], "tolerance_m": main["tolerance_m"],
            "growth_per_step": slow.get("decay_per_step", slow.get("growth_per_step")),
            "growth_per_step_linear": slow.get("decay_per_step_linear", slow.get("growth_per_step_linear")),
            "resolves": {"window_steps": int(n_res), "deciding_pole_abs": rho,
                         "deciding_pole_to_the_window": float(rho ** n_res) if rho > 0 else 0.0,
                         "deciding_pole_resolved": bool(rho ** n_res <= RESOLVED),
                         "poles_resolved": int(np.sum(np.abs(kept) ** n_res <= RESOLVED)), "poles": int(kept.size),
                         "rule": f"a pole z is resolved by a window of n steps when |z| ** n <= {RESOLVED}"},
            "hold_steps": int(n_hold), "probes": out, "perturbation_m": delta.tolist(),
            "plate_at_probe_start_m": float(np.linalg.norm(rB.X[min(n_hold, rB.steps - 1)] - X)) if rB.steps else None,
            "steps": int(max(q["steps"] for q in out)), "compared_steps": int(main["compared_steps"]),
            "co_simulation_completed": bool(rB.completed and all(q["co_simulation_completed"] for q in out)),
            "co_simulation_status": rB.status if not rB.completed else
            next((q["co_simulation_status"] for q in out if not q["co_simulation_completed"]), rB.status),
            "peak_deviation_m": main["peak_response_m"],
            "quantizer": ("none" if not quantizer else "on, as set" if stable else
                          "bypassed for the growth measurement (its counts times Kd / h saturate the torque at once)")}


def _fmt(v, f="{:.3g}"):
    return "n/a" if v is None else f.format(v)


def _has_quantizer(path, pv):
    return param_value(path, pv, NONSMOOTH_SWITCH, 0.0) != 0.0


def _count_m(path, pv, lc):
    counts = param_value(path, pv, "counts_per_rev")
    if not counts:
        return 0.0
    dx_dq = lc.Mq if lc.Mq.shape[0] == 3 else np.linalg.pinv(lc.Rr)     # m per rad of one encoder
    return 2 * math.pi / counts * float(np.max(np.abs(dx_dq)))
