"""Numba helpers the dual-space laws share: the measurement step of Secs. III-C and V-A.

Each period a controller that reads only encoders computes X = FK(q) (Gauss-Newton warm-started
from its previous estimate), Jm at that measured configuration and H = pinv(Jm) (eq. 2).
The laws' small matrices and vectors live on the stack (:func:`local_array`), since an
``np.empty`` costs about 20 ns, and a law needs five of them every 0.1 ms period.
"""

import math

import numpy as np
from numba import carray, njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from r4cosim.controllers.kinematics import (FK_ITER, FK_TOL, fk_jacobian_into, gram4x3, ik_into, inv3_sym,
                                            jacobian_jdot_into)


@intrinsic(prefer_literal=True)
def _stack_float64(typingctx, shape):
    """Pointer to room for prod(shape) float64 in the calling function's stack frame (its entry
    block: one slot per call site, however often the site runs); shape: literal ints."""
    dims = shape.types if isinstance(shape, types.BaseTuple) else (shape,)
    if not all(isinstance(d, types.IntegerLiteral) for d in dims):
        return None
    size = math.prod(d.literal_value for d in dims)

    def codegen(context, builder, sig, args):
        return cgutils.alloca_once(builder, context.get_value_type(types.float64), size=size)
    return types.CPointer(types.float64)(shape), codegen


@njit(inline="always")
def local_array(shape):
    """An uninitialized float64 array of a literal ``shape``, like np.empty(shape), living in the
    frame of the function that calls this (inlined there): valid until that function returns,
    which a law never outlives. No allocation, no reference count."""
    return carray(_stack_float64(shape), shape)


@njit(cache=True, nogil=True)
def measure(q, geo, X_est, X_past, Jm, H):
    """Update X_est (3,) = FK(q), Jm (4x3) and H = (Jm^T Jm)^-1 Jm^T (3x4) in place.

    X_est holds the previous period's estimate on entry and X_past (6,) the two before it: FK
    starts from their quadratic extrapolation, nanometres from the answer at the paper's speeds,
    where it takes 1.75 Gauss-Newton iterations per period on average instead of 2.5 from the
    previous estimate. Returns 0, or 1 if FK did not converge, 3 if Jm^T Jm is singular.
    """
    guess = local_array(3)
    X = local_array(3)
    for j in range(3):
        guess[j] = 3.0 * X_est[j] - 3.0 * X_past[j] + X_past[3 + j]
    if fk_jacobian_into(q, geo, guess, X, Jm, FK_ITER, FK_TOL) < 0:
        return 1
    for j in range(3):
        X_past[3 + j] = X_past[j]
        X_past[j] = X_est[j]
        X_est[j] = X[j]
    a00, a01, a02, a11, a12, a22 = gram4x3(Jm)
    # H = (Jm^T Jm)^-1 Jm^T: the symmetric inverse once, then column c = (Jm^T Jm)^-1 Jm[c, :]^T
    i00, i01, i02, i11, i12, i22, det = inv3_sym(a00, a01, a02, a11, a12, a22)
    if abs(det) < 1e-12:
        return 3
    for c in range(4):
        H[0, c] = i00 * Jm[c, 0] + i01 * Jm[c, 1] + i02 * Jm[c, 2]
        H[1, c] = i01 * Jm[c, 0] + i11 * Jm[c, 1] + i12 * Jm[c, 2]
        H[2, c] = i02 * Jm[c, 0] + i12 * Jm[c, 1] + i22 * Jm[c, 2]
    return 0


@njit(cache=True, nogil=True)
def joint_reference(ref, geo, qd, qdd_d):
    """qd = IK(Xd) and qdd_d = Jm(Xd) Xdd_d + Jm_dot(Xd, Xd_dot) Xd_dot (eq. 8's joint-space term; docs/interpretation.md).

    Returns 0, or 2 if Xd is out of reach.
    """
    Xd = ref[0:3]
    if ik_into(Xd, geo, qd) != 0:
        return 2
    Jd = local_array((4, 3))
    jacobian_jdot_into(Xd, qd, ref[3:6], geo, Jd, qdd_d)
    for i in range(4):
        qdd_d[i] += Jd[i, 0] * ref[6] + Jd[i, 1] * ref[7] + Jd[i, 2] * ref[8]
    return 0


@njit(cache=True, nogil=True)
def joint_reference_rows(cart, geo, rows):
    """Fill rows[:, 9:13] = qd and rows[:, 13:17] = qdd_d from cart[:, 0:9] (see joint_reference).

    Returns -1, or the first row whose Xd is out of reach."""
    qd = np.empty(4)
    qdd = np.empty(4)
    for k in range(cart.shape[0]):
        if joint_reference(cart[k], geo, qd, qdd):
            return k
        for i in range(4):
            rows[k, 9 + i] = qd[i]
            rows[k, 13 + i] = qdd[i]
    return -1


@njit(cache=True, nogil=True)
def backward_difference(ec, ec_prev, first, h, out):
    """d(ec)/dt over one period; on the first sample the previous value is the present one."""
    for i in range(3):
        out[i] = 0.0 if first else (ec[i] - ec_prev[i]) / h
        ec_prev[i] = ec[i]


@njit(cache=True, nogil=True)
def transpose_times(H, F, tau):
    """tau (4,) = H^T F for H (3 x 4): written out, since numba sends ``@`` to BLAS, whose call
    overhead is most of the cost at this size."""
    for i in range(4):
        tau[i] = H[0, i] * F[0] + H[1, i] * F[1] + H[2, i] * F[2]
