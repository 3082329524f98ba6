"""The fast paths of the speed work give what the slow ones gave: the guard's exact test against an
eigenvalue solver, the shared-trig measurement against FK then Jacobian, the stack arrays."""

import numpy as np
import pytest
from numba import njit

from r4cosim.controllers import kinematics as kin
from r4cosim.controllers._core import local_array
from r4cosim.host.loop import _sigma_min_above


def test_singularity_guard_test_agrees_with_eigenvalues():
    rng = np.random.default_rng(3)
    decided = 0
    for _ in range(4000):
        Jm = rng.normal(size=(4, 3)) * rng.uniform(0.1, 10.0, size=3)
        smin = np.sqrt(max(np.linalg.eigvalsh(Jm.T @ Jm)[0], 0.0))
        bound = smin * rng.choice([0.5, 0.9, 0.999, 1.001, 1.1, 2.0])
        if abs(smin / bound - 1.0) < 1e-9:
            continue
        assert _sigma_min_above(Jm, bound) == (smin > bound), (Jm, bound, smin)
        decided += 1
    assert decided > 3900
    assert not _sigma_min_above(np.full((4, 3), np.nan), 1.0)   # NaN goes to the eigenvalue call


def test_fk_jacobian_equals_fk_then_jacobian():
    rng = np.random.default_rng(5)
    for _ in range(200):
        X = np.array([0.2 * rng.uniform(-1, 1), 0.2 * rng.uniform(-1, 1), rng.uniform(-0.6, -0.5)])
        if kin.check_pose(X) is not None:
            continue
        q = kin.inverse_kinematics(X)
        guess = X + rng.normal(scale=3e-4, size=3)
        X1, X2 = np.empty(3), np.empty(3)
        J1, J2 = np.empty((4, 3)), np.empty((4, 3))
        n1 = kin.fk_into(q, kin.GEOMETRY_NOMINAL, guess, X1, 20, 1e-12)
        kin.jacobian_into(X1, q, kin.GEOMETRY_NOMINAL, J1)
        n2 = kin.fk_jacobian_into(q, kin.GEOMETRY_NOMINAL, guess, X2, J2, 20, 1e-12)
        assert n1 == n2 > 0
        assert np.array_equal(X1, X2) and np.array_equal(J1, J2)
        np.testing.assert_allclose(X2, X, atol=1e-12)


@njit
def _two_frames(n):
    out = np.empty(n)
    for k in range(n):
        a = local_array((2, 3))
        b = local_array(3)
        for i in range(2):
            for j in range(3):
                a[i, j] = k * 10.0 + i * 3 + j
        for j in range(3):
            b[j] = a[1, j] - a[0, j]
        out[k] = a[1, 2] + b.sum()
    return out


def test_local_arrays_hold_their_values_and_shape():
    out = _two_frames(5)
    np.testing.assert_array_equal(out, np.arange(5) * 10.0 + 5 + 9)
    with pytest.raises(Exception):
        njit(lambda n: local_array(n))(3)       # a shape known only at run time is refused
