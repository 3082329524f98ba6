"""Dual-space feedforward (Fig. 6, eq. 8):

    tau = H^T (F_PID + Kffc Xdd_d) + Kffa qdd_d,   qdd_d = Jm(Xd) Xdd_d + Jm_dot(Xd, Xd_dot) Xd_dot

F_PID is the Cartesian PID of eq. 3 (same gains, Table IV); Kffc (kg) is the Cartesian and
Kffa (kg m^2) the articular feedforward gain: 0.625 tuned for no load, 0.825 for 200 g; 0.012.

Option ``midstep`` = 1 (not the paper's form, never on by default): evaluate Xdd_d and qdd_d
at t_k + h/2 (the mean of samples k and k+1), which removes most of the zero-order hold's
lag on the simplified plant (docs/interpretation.md). Reported as an addition when used.
"""

import numpy as np
from numba import carray, njit

from r4cosim.controllers._core import local_array, transpose_times
from r4cosim.controllers.base import Controller, N_REF, REF_WIDTH, step_cfunc
from r4cosim.controllers.pid import CartesianPID, pid_force, N_PARAMS as N_PID_PARAMS, N_STATE

__all__ = ["DualSpaceFeedforward"]

# params: PID (8), Kffc, Kffa, midstep
N_PARAMS = N_PID_PARAMS + 3
N_SIG = 3


@njit(cache=True, nogil=True)
def ff_law(k, t, q, ref, params, state, tau, sig):
    Kffc, Kffa, midstep = params[8], params[9], params[10]
    Jm = local_array((4, 3)); H = local_array((3, 4)); F = local_array(3); ec = local_array(3)
    st = pid_force(q, ref, params, state, Jm, H, F, ec)
    if st:
        return st
    # Xdd_d = ref[6:9] and qdd_d = ref[13:17] at t_k (at t_k + h/2 with the midstep option)
    w1 = 0.5 if midstep != 0.0 else 0.0
    w0 = 1.0 - w1
    W = REF_WIDTH
    for i in range(3):
        F[i] += Kffc * (w0 * ref[6 + i] + w1 * ref[W + 6 + i])       # Cartesian feedforward
    transpose_times(H, F, tau)
    for i in range(4):
        tau[i] += Kffa * (w0 * ref[13 + i] + w1 * ref[W + 13 + i])  # eq. 8
    sig[0:3] = ec
    return 0


@step_cfunc
def ff_step(k, t, q, ref, params, state, tau, sig):
    return ff_law(k, t, carray(q, 4), carray(ref, N_REF), carray(params, N_PARAMS),
                  carray(state, N_STATE), carray(tau, 4), carray(sig, N_SIG))


class DualSpaceFeedforward(CartesianPID):
    """Dual-space feedforward of eq. 8 with Table IV's gains (compiled)."""

    name = "ff"
    GAINS = {**CartesianPID.GAINS,
             "Kffc": (0.625, "kg", "Cartesian feedforward gain (Table IV: 0.625 no load, 0.825 with 200 g)"),
             "Kffa": (0.012, "kg m^2", "articular feedforward gain (Table IV)"),
             "midstep": (0.0, "-", "1: feedforward at t_k + h/2 (an addition, not the paper's form)")}
    compiled_step = ff_step

    def validate(self):
        super().validate()
        if self.gains["midstep"] not in (0.0, 1.0):
            from r4cosim.controllers.base import GainError
            raise GainError(f"gain midstep of controller 'ff' is 0 or 1, got {self.gains['midstep']}")

    def reset(self, h=1e-4, geometry=None, X0=None):
        Controller.reset(self, h, geometry, X0)
        g = self.gains
        self.params = np.r_[self.pid_params(), g["Kffc"], g["Kffa"], g["midstep"]].astype(np.float64)
        self.state = self.pid_state()
