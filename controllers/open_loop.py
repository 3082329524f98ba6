"""Zero torque: the open-loop 'controller' (for plant checks and the benchmark's floor row)."""

import numpy as np
from numba import cfunc, carray

from r4cosim.controllers.base import Controller, STEP_SIGNATURE

__all__ = ["ZeroTorque"]


@cfunc(STEP_SIGNATURE, cache=True)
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
