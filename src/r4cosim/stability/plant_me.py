"""The Model Exchange route: directional derivatives of the plant FMU at rest (FMI 2 and FMI 3).

Knowns: the continuous states and ``tau[1..4]``; unknowns: the state derivatives and the outputs
``q[1..4]`` (and ``x[1..3]`` when the FMU has them). fmpy's FMU2Model / FMU3Model do the calls;
this module only picks the value references, sets the parameters and finds the rest point.
"""

import ctypes
import math
import os
import shutil
import tempfile

import numpy as np

from r4cosim.host.errors import ConfigError, PlantError
from r4cosim.stability.common import (is_fmi3, linearization_params, provides_directional_derivatives,
                                      read_description)
from r4cosim.stability.rest import newton, position_indices

__all__ = ["MEPlant", "linearize_me"]


class MEPlant:
    """One Model Exchange instance of a plant FMU, initialized with the plate at rest at X0."""

    def __init__(self, path, params=None, payload_kg=0.0, X0=(0.0, 0.0, -0.55)):
        from fmpy import extract
        md = read_description(path)
        name = os.path.basename(path)
        if md.modelExchange is None:
            raise PlantError(f"plant FMU '{name}' has no Model Exchange interface: use the CS route (--method cs)")
        if not provides_directional_derivatives(md, path):
            raise PlantError(f"plant FMU '{name}' provides no directional derivatives: use --method cs")
        self.path, self.md, self.fmi3 = path, md, is_fmi3(md)
        self.vars = {v.name: v for v in md.modelVariables}
        for n in [f"tau[{i}]" for i in range(1, 5)] + [f"q[{i}]" for i in range(1, 5)]:
            if n not in self.vars:
                raise PlantError(f"plant FMU '{name}' lacks {n} (R4 plant contract)")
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
        self.pos = position_indices(self.state_names, name)
        pnames = {n for n, v in self.vars.items() if v.causality == "parameter"}
        pv, self.quantizer_bypassed = linearization_params(params, pnames)
        if all(f"x_start[{i}]" in self.vars for i in range(1, 4)):
            for i in range(3):
                pv.setdefault(f"x_start[{i + 1}]", float(X0[i]))
        self.unzipdir = tempfile.mkdtemp(prefix="r4stab_")
        try:
            extract(path, self.unzipdir)
            self._instantiate()
            self._set_params(pv)
            self._initialize(name)
            if payload_kg:
                if "m_payload" not in self.vars:
                    raise ConfigError(f"plant '{name}' has no m_payload input")
                self._set_real([self.vars["m_payload"].valueReference], [float(payload_kg)])
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ FMI 2 / FMI 3 calls
    def _instantiate(self):
        mi = self.md.modelExchange.modelIdentifier
        if self.fmi3:
            from fmpy.fmi3 import FMU3Model
            self.fmu = FMU3Model(guid=self.md.guid, unzipDirectory=self.unzipdir, modelIdentifier=mi,
                                 instanceName="r4stability")
        else:
            from fmpy.fmi2 import FMU2Model
            self.fmu = FMU2Model(guid=self.md.guid, unzipDirectory=self.unzipdir, modelIdentifier=mi,
                                 instanceName="r4stability")
        self.fmu.instantiate()

    def _initialize(self, name):
        f = self.fmu
        try:
            if self.fmi3:
                f.enterInitializationMode(startTime=0.0)
                f.exitInitializationMode()
                f.updateDiscreteStates()
            else:
                f.setupExperiment(startTime=0.0)
                f.enterInitializationMode()
                f.exitInitializationMode()
            f.enterContinuousTimeMode()
        except Exception:
            raise PlantError(f"plant FMU '{name}' failed to initialize (Model Exchange)") from None

    def _set_real(self, refs, values):
        (self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal)(refs, values)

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
                if v.type in ("Integer", "Int32"):
                    if val != int(val):
                        raise ConfigError(f"plant parameter '{name}' is an Integer, got '{value}'")
                    (self.fmu.setInt32 if self.fmi3 else self.fmu.setInteger)([v.valueReference], [int(val)])
                elif v.type == "Boolean":
                    self.fmu.setBoolean([v.valueReference], [bool(val)])
                else:
                    self._set_real([v.valueReference], [val])
            except ConfigError:
                raise
            except Exception:
                raise ConfigError(f"plant refused parameter {name} = {value}") from None

    def real(self, names):
        refs = [self.vars[n].valueReference for n in names]
        return np.array(self.fmu.getFloat64(refs) if self.fmi3 else self.fmu.getReal(refs))

    def get_states(self):
        arr = (ctypes.c_double * self.nx)()
        self.fmu.getContinuousStates(arr, self.nx)
        return np.array(arr[:])

    def set_states(self, x):
        self.fmu.setContinuousStates((ctypes.c_double * self.nx)(*[float(v) for v in x]), self.nx)

    def set_tau(self, tau):
        self._set_real(self.tau_refs, [float(t) for t in tau])

    def derivatives(self):
        arr = (ctypes.c_double * self.nx)()
        if self.fmi3:
            self.fmu.getContinuousStateDerivatives(arr, self.nx)
        else:
            self.fmu.getDerivatives(arr, self.nx)
        return np.array(arr[:])

    def jac(self, unknown, known):
        """d unknown / d known (len(unknown) x len(known)), one directional derivative per known."""
        return np.array([self.fmu.getDirectionalDerivative(unknown, [k], [1.0]) for k in known]).T

    def close(self):
        fmu = getattr(self, "fmu", None)
        if fmu is not None:
            try:
                fmu.terminate()
                fmu.freeInstance()
            except Exception:
                pass
            self.fmu = None
        shutil.rmtree(self.unzipdir, ignore_errors=True)


def rest_point_me(me, X, T):
    """The rest point at X (:mod:`r4cosim.stability.rest`): states other than the plate position
    and the force F* with tau* = T F*, so that every state derivative is zero (Newton on the
    directional derivatives). Leaves the instance at that point; returns (tau*, residual)."""
    x = me.get_states()
    x[me.pos] = X
    free = [k for k in range(me.nx) if k not in me.pos]
    F = np.zeros(T.shape[1])

    def at(z):
        xx = x.copy()
        xx[free] = z[:len(free)]
        me.set_states(xx)
        me.set_tau(T @ z[len(free):])
        return xx

    def residual(z):
        at(z)
        return me.derivatives()

    def jacobian(z):
        at(z)
        return np.hstack([me.jac(me.der_refs, [me.state_refs[k] for k in free]),
                          me.jac(me.der_refs, me.tau_refs) @ T])

    z, res = newton(residual, np.r_[x[free], F], jacobian)
    at(z)
    return T @ z[len(free):], res


def linearize_me(me, X, T):
    """Continuous-time (A, B, C, D) at the rest point, and (tau*, q*, residual)."""
    tau0, resid = rest_point_me(me, X, T)
    A = me.jac(me.der_refs, me.state_refs)
    B = me.jac(me.der_refs, me.tau_refs)
    C = me.jac(me.out_refs, me.state_refs)
    D = me.jac(me.out_refs, me.tau_refs)
    q0 = me.real([f"q[{i}]" for i in range(1, 5)])
    return A, B, C, D, tau0, q0, resid
