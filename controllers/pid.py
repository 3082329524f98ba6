"""Cartesian PID (eq. 3, Fig. 5): F = Kp ec + Ki int(ec) dt + Kd d(ec)/dt, tau = H^T F.

ec = H (qd - q) is the small-error map of eq. 2 with qd = IK(Xd) and H = pinv(Jm) at the
measured configuration (docs/interpretation.md). Gains of Table III, read as SI (N/m, N/(m s), N s/m).
"""

import numpy as np
from numba import carray, njit

from r4cosim.controllers._core import backward_difference, local_array, measure, transpose_times
from r4cosim.controllers.base import Controller, N_REF, step_cfunc

__all__ = ["CartesianPID", "pid_force"]

# params: geometry (4), h, Kp, Ki, Kd
N_PARAMS = 8
# state: X estimate (3), integral of ec (3), previous ec (3), first-sample flag, the two X
# estimates before the last (6, FK's warm start)
N_STATE = 16
N_SIG = 3


@njit(cache=True, nogil=True)
def pid_force(q, ref, params, state, Jm, H, F, ec):
    """The PID part shared by eqs. 3 and 8: fills Jm, H (measured), ec (eq. 2) and F (eq. 3).

    params[0:8] and state[0:16] follow this module's layout. Returns a status (0 = ok).
    """
    geo = params[0:4]
    h, Kp, Ki, Kd = params[4], params[5], params[6], params[7]
    X_est, integ, ec_prev = state[0:3], state[3:6], state[6:9]
    st = measure(q, geo, X_est, state[10:16], Jm, H)
    if st:
        return st
    qd = ref[9:13]                                      # IK(Xd), computed with the reference
    for r in range(3):                                  # eq. 2: ec = H (qd - q)
        ec[r] = (H[r, 0] * (qd[0] - q[0]) + H[r, 1] * (qd[1] - q[1])
                 + H[r, 2] * (qd[2] - q[2]) + H[r, 3] * (qd[3] - q[3]))
    dec = local_array(3)
    backward_difference(ec, ec_prev, state[9] != 0.0, h, dec)
    state[9] = 0.0
    for i in range(3):
        integ[i] += ec[i] * h                           # rectangular sum from the start
        F[i] = Kp * ec[i] + Ki * integ[i] + Kd * dec[i]  # eq. 3
    return 0


@njit(cache=True, nogil=True)
def pid_law(k, t, q, ref, params, state, tau, sig):
    Jm = local_array((4, 3)); H = local_array((3, 4)); F = local_array(3); ec = local_array(3)
    st = pid_force(q, ref, params, state, Jm, H, F, ec)
    if st:
        return st
    transpose_times(H, F, tau)                          # tau = H^T F
    sig[0:3] = ec
    return 0


@step_cfunc
def pid_step(k, t, q, ref, params, state, tau, sig):
    return pid_law(k, t, carray(q, 4), carray(ref, N_REF), carray(params, N_PARAMS),
                   carray(state, N_STATE), carray(tau, 4), carray(sig, N_SIG))


class CartesianPID(Controller):
    """Cartesian PID of eq. 3 with Table III's gains (compiled)."""

    name = "pid"
    GAINS = {"Kp": (8000.0, "N/m", "proportional gain"),
             "Ki": (600.0, "N/(m s)", "integral gain"),
             "Kd": (40.0, "N s/m", "derivative gain")}
    signal_names = ("ec_x", "ec_y", "ec_z")
    compiled_step = pid_step

    def pid_params(self):
        g = self.gains
        return np.r_[self.geometry, self.h, g["Kp"], g.get("Ki", 0.0), g["Kd"]].astype(np.float64)

    def pid_state(self):
        s = np.zeros(N_STATE)
        s[0:3] = s[10:13] = s[13:16] = self.X0
        s[9] = 1.0
        return s

    def reset(self, h=1e-4, geometry=None, X0=None):
        super().reset(h, geometry, X0)
        self.params = self.pid_params()
        self.state = self.pid_state()
