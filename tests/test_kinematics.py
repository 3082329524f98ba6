"""Python kinematics against independent references: root finding, finite differences, round trips."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import brentq

from r4cosim.controllers import kinematics as kin

GEO = kin.GEOMETRY_NOMINAL


def workspace_points(n=40, seed=1):
    """Points of the paper's cylinder (r <= 0.3 m, 0.1 m high about z = -0.55 m) that are reachable."""
    rng = np.random.default_rng(seed)
    pts = []
    while len(pts) < n:
        r, a = 0.3 * np.sqrt(rng.random()), 2 * np.pi * rng.random()
        X = np.array([r * np.cos(a), r * np.sin(a), -0.6 + 0.1 * rng.random()])
        if kin.check_pose(X) is None:
            pts.append(X)
    return np.array(pts)


def ik_by_root_finding(X, i):
    """Arm angle of leg i from the constraint |B - A(q)| = L alone, by bracketing (elbow out)."""
    rb, rtp, l, L = GEO
    a = i * np.pi / 2
    u = np.array([np.cos(a), np.sin(a), 0.0])
    B = X + rtp * u

    def f(q):
        A = rb * u + l * (np.cos(q) * u - np.array([0, 0, np.sin(q)]))
        return np.linalg.norm(B - A) - L
    grid = np.linspace(-np.pi / 2, np.pi, 2000)
    vals = np.array([f(g) for g in grid])
    roots = [brentq(f, grid[j], grid[j + 1], xtol=1e-15) for j in range(len(grid) - 1) if vals[j] * vals[j + 1] < 0]
    # elbow out: the elbow farther from the axis, i.e. the smaller downward angle here
    return min(roots, key=lambda q: -np.cos(q))


def test_home_configuration():
    q = kin.inverse_kinematics([0, 0, -0.55])
    assert_allclose(q, q[0])
    JtJ = kin.jacobian([0, 0, -0.55]).T @ kin.jacobian([0, 0, -0.55])
    # diag(12.4, 12.4, 75.3): the x-y value sets the joint PID's gains (docs/interpretation.md)
    assert_allclose(np.diag(JtJ), [12.4, 12.4, 75.3], rtol=5e-3)
    assert_allclose(JtJ - np.diag(np.diag(JtJ)), 0, atol=1e-9)


def test_ik_against_root_finding():
    for X in workspace_points(12):
        q = kin.inverse_kinematics(X)
        for i in range(4):
            assert q[i] == pytest.approx(ik_by_root_finding(X, i), abs=1e-10)


def test_fk_round_trip_across_workspace():
    for X in workspace_points(60):
        q = kin.inverse_kinematics(X)
        X_back = kin.forward_kinematics(q, X_guess=[0, 0, -0.55])
        assert_allclose(X_back, X, atol=1e-11)


def test_fk_is_least_squares_for_inconsistent_angles():
    X = np.array([0.05, -0.08, -0.56])
    q = kin.inverse_kinematics(X) + np.array([1e-4, 0, 0, 0])
    Xf = kin.forward_kinematics(q, X)
    # perturbing the estimate in any direction must not reduce the sum of squared residuals
    rb, rtp, l, L = GEO

    def cost(Y):
        c = 0.0
        for i in range(4):
            a = i * np.pi / 2
            u = np.array([np.cos(a), np.sin(a), 0.0])
            A = rb * u + l * (np.cos(q[i]) * u - np.array([0, 0, np.sin(q[i])]))
            c += (np.sum((Y + rtp * u - A) ** 2) - L * L) ** 2
        return c
    c0 = cost(Xf)
    for d in np.eye(3):
        assert cost(Xf + 1e-7 * d) >= c0 and cost(Xf - 1e-7 * d) >= c0


def test_jacobian_against_finite_differences():
    eps = 1e-6
    for X in workspace_points(15):
        Jm = kin.jacobian(X)
        fd = np.column_stack([(kin.inverse_kinematics(X + eps * e) - kin.inverse_kinematics(X - eps * e)) / (2 * eps)
                              for e in np.eye(3)])
        assert_allclose(Jm, fd, rtol=1e-6, atol=1e-6)


def test_jacobian_dot_against_finite_differences():
    rng = np.random.default_rng(3)
    eps = 1e-6
    for X in workspace_points(15):
        V = rng.normal(size=3) * 2.0
        fd = (kin.jacobian(X + eps * V) - kin.jacobian(X - eps * V)) / (2 * eps) @ V
        assert_allclose(kin.jacobian_dot_times(X, V), fd, rtol=1e-5, atol=1e-5)


def test_second_order_kinematics_along_a_curve():
    # qdd = Jm Xdd + Jm_dot Xdot, checked against the second difference of IK along X(t)
    X0, V, A = np.array([0.02, 0.05, -0.57]), np.array([1.0, -0.5, 0.3]), np.array([20.0, 5.0, -10.0])
    X = lambda t: X0 + V * t + 0.5 * A * t * t  # noqa: E731
    dt = 1e-4
    qdd_fd = (kin.inverse_kinematics(X(dt)) - 2 * kin.inverse_kinematics(X(0)) + kin.inverse_kinematics(X(-dt))) / dt**2
    qdd = kin.jacobian(X0) @ A + kin.jacobian_dot_times(X0, V)
    assert_allclose(qdd, qdd_fd, rtol=1e-4)


def test_pseudo_inverse_and_internal_torque():
    Jm = kin.jacobian([0.1, -0.1, -0.53])
    H = kin.pseudo_inverse(Jm)
    assert_allclose(H @ Jm, np.eye(3), atol=1e-12)
    F = np.array([10.0, -3.0, 7.0])
    assert abs(kin.internal_torque(Jm, H.T @ F)) < 1e-10       # H^T F moves the plate only
    _, _, vt = np.linalg.svd(Jm.T)
    assert abs(kin.internal_torque(Jm, 5.0 * vt[-1])) == pytest.approx(5.0)
    assert kin.min_singular_value(Jm) > kin.SIGMA_MIN_BOUND


def test_unreachable_and_guards():
    with pytest.raises(kin.WorkspaceError, match="leg"):
        kin.inverse_kinematics([0.6, 0, -0.55])
    assert "leg" in kin.check_pose([0, 0, -0.9])
    assert kin.check_pose([np.nan, 0, -0.55]) == "position is not finite"
    assert kin.check_pose([0, 0, -0.55]) is None


def test_cartesian_mass_matrix_home():
    Meq = kin.cartesian_mass_matrix([0, 0, -0.55], 0.625, 0.012)
    assert np.max(np.linalg.eigvalsh(Meq)) == pytest.approx(0.625 + 0.012 * 75.49, rel=2e-3)
