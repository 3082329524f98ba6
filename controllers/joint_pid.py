"""Joint-space PID baseline (not in the paper; shows its Sec. II-C and Fig. 4):

    tau = Kp ej + Ki int(ej) dt + Kd d(ej)/dt,   ej = qd - q,  qd = IK(Xd)

With four motors and three degrees of freedom the four joint targets are consistent only if the
controller's geometry is exactly the plant's. When it is not (one arm 0.5 mm longer, say), no
plate position zeroes all four errors, so the integral terms wind up against each other and the
internal torque (the part of tau in the null space of Jm^T, which moves nothing) grows. The
Cartesian PID maps errors through H first, so its torque has no such component.
Default gains: Table III's divided by 12.4, the x-y entry of Jm^T Jm at home, which gives the
Cartesian PID's x-y stiffness there (docs/interpretation.md, The controllers).
"""

import numpy as np
from numba import carray, njit

from r4cosim.controllers.base import Controller, N_REF, step_cfunc

__all__ = ["JointPID"]

JTJ_XY_HOME = 12.4
# params: geometry (4), h, Kp, Ki, Kd
N_PARAMS = 8
# state: integral of ej (4), previous ej (4), first flag
N_STATE = 9
N_SIG = 4


@njit(cache=True, nogil=True)
def joint_pid_law(k, t, q, ref, params, state, tau, sig):
    h, Kp, Ki, Kd = params[4], params[5], params[6], params[7]
    qd = ref[9:13]                      # IK(Xd), computed with the reference
    first = state[8] != 0.0
    state[8] = 0.0
    for i in range(4):
        ej = qd[i] - q[i]
        dej = 0.0 if first else (ej - state[4 + i]) / h
        state[4 + i] = ej
        state[i] += ej * h
        tau[i] = Kp * ej + Ki * state[i] + Kd * dej
        sig[i] = state[i]
    return 0


@step_cfunc
def joint_pid_step(k, t, q, ref, params, state, tau, sig):
    return joint_pid_law(k, t, carray(q, 4), carray(ref, N_REF), carray(params, N_PARAMS),
                         carray(state, N_STATE), carray(tau, 4), carray(sig, N_SIG))


class JointPID(Controller):
    """Independent joint PIDs on the four motors (compiled)."""

    name = "joint-pid"
    GAINS = {"Kp": (8000.0 / JTJ_XY_HOME, "N.m/rad", "joint proportional gain"),
             "Ki": (600.0 / JTJ_XY_HOME, "N.m/(rad s)", "joint integral gain"),
             "Kd": (40.0 / JTJ_XY_HOME, "N.m s/rad", "joint derivative gain")}
    signal_names = ("int_ej1", "int_ej2", "int_ej3", "int_ej4")
    compiled_step = joint_pid_step

    def reset(self, h=1e-4, geometry=None, X0=None):
        super().reset(h, geometry, X0)
        g = self.gains
        self.params = np.r_[self.geometry, self.h, g["Kp"], g["Ki"], g["Kd"]].astype(np.float64)
        self.state = np.zeros(N_STATE)
        self.state[8] = 1.0
