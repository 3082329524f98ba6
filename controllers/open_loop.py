"""Open-loop 'controllers': zero torque, and a recorded torque sequence played back."""

import numpy as np
from numba import carray

from r4cosim.controllers.base import Controller, step_cfunc

__all__ = ["ZeroTorque", "TorqueReplay"]


@step_cfunc
def zero_step(k, t, q, ref, params, state, tau, sig):
    out = carray(tau, 4)
    for i in range(4):
        out[i] = 0.0
    return 0


class ZeroTorque(Controller):
    """tau = 0 at every period: the plate coasts (it falls on a plant with gravity)."""

    name = "zero"
    compiled_step = zero_step

    def reset(self, h=1e-4, geometry=None, X0=None):
        super().reset(h, geometry, X0)
        self.params = np.zeros(1)
        self.state = np.zeros(1)


@step_cfunc
def replay_step(k, t, q, ref, params, state, tau, sig):
    n = int(carray(params, 1)[0])
    if k >= n:
        return 4
    table = carray(state, n * 4)
    out = carray(tau, 4)
    for i in range(4):
        out[i] = table[4 * k + i]
    return 0


class TorqueReplay(Controller):
    """Plays back a recorded torque sequence (N, 4) in N.m, one row per period, ignoring q.

    Fed with the torques another controller commanded, it drives the plant along the same
    motion at no control cost: the benchmark's floor row on a plant with gravity, where zero
    torque would let the plate fall out of the workspace.
    """

    name = "replay"
    compiled_step = replay_step

    def __init__(self, torques_Nm=None, **gains):
        super().__init__(**gains)
        self.torques = np.zeros((1, 4)) if torques_Nm is None else np.ascontiguousarray(torques_Nm, float)
        if self.torques.ndim != 2 or self.torques.shape[1] != 4 or not np.all(np.isfinite(self.torques)):
            raise ValueError("TorqueReplay needs a finite (N, 4) array of torques in N.m")

    def reset(self, h=1e-4, geometry=None, X0=None):
        super().reset(h, geometry, X0)
        self.params = np.array([float(self.torques.shape[0])])
        self.state = self.torques.ravel().copy()
