"""The Model Exchange route: directional derivatives of the plant FMU at rest (FMI 2 and FMI 3).

Knowns: the continuous states and ``tau[1..4]``; unknowns: the state derivatives and the outputs
``q[1..4]`` (and ``x[1..3]`` when the FMU has them). fmpy's FMU2Model / FMU3Model do the calls;
the host's Plant loads, checks, parametrizes and initializes the instance; this module only picks
the value references and finds the rest point.
"""

import ctypes
import os

import numpy as np

from r4cosim.host.errors import ConfigError, PlantError
from r4cosim.stability.common import HOME, linearization_params, provides_directional_derivatives, read_description
from r4cosim.stability.rest import newton, position_indices

__all__ = ["MEPlant", "linearize_me"]


class MEPlant:
    """One Model Exchange instance of a plant FMU, initialized with the plate at rest at X0.

    The host's :class:`~r4cosim.host.plant.Plant` (``interface="me"``) does the loading, the
    contract and library checks, the parameters and the initialization; this class adds the value
    references and calls of the linearization."""

    def __init__(self, path, params=None, payload_kg=0.0, X0=HOME):
        from r4cosim.host.plant import Plant
        md = read_description(path)
        name = os.path.basename(path)
        if md.modelExchange is None:
            raise PlantError(f"plant FMU '{name}' has no Model Exchange interface: use the CS route (--method cs)")
        if not provides_directional_derivatives(md, path):
            raise PlantError(f"plant FMU '{name}' provides no directional derivatives: use --method cs")
        p = self.p = Plant.open(path, instance_name="r4stability", interface="me")
        try:
            self.fmi3, self.fmu = p.fmi3, p.slave
            self.der_refs = [d.variable.valueReference for d in p.md.derivatives]
            self.state_names = [d.variable.derivative.name for d in p.md.derivatives]
            self.state_refs = [d.variable.derivative.valueReference for d in p.md.derivatives]
            self.nx = len(self.der_refs)
            self.tau_refs = [p.vr[f"tau[{i}]"] for i in range(1, 5)]
            self.has_x = p.has("x")
            self.out_names = [f"q[{i}]" for i in range(1, 5)] + ([f"x[{i}]" for i in range(1, 4)] if self.has_x else [])
            self.out_refs = [p.vr[n] for n in self.out_names]
            self.pos = position_indices(self.state_names, name)
            pv, self.quantizer_bypassed = linearization_params(params, p.parameters)
            if p.has("x_start"):
                for i in range(3):
                    pv.setdefault(f"x_start[{i + 1}]", float(X0[i]))
            p.set_parameters(pv)
            p.initialize(0.0)
            if payload_kg:
                if not p.has("m_payload"):
                    raise ConfigError(f"plant '{name}' has no m_payload input")
                self._set_real([p.vr["m_payload"]], [float(payload_kg)])
        except BaseException:
            p.close()
            raise

    def _set_real(self, refs, values):
        (self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal)(refs, values)

    def real(self, names):
        return np.array(self.p.get_reals(names))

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
        self.p.close()
        self.fmu = None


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
