"""The paper's trajectories: peak accelerations computed from the paper's trajectory definitions, analytic derivatives."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from r4cosim.host import trajectories as trj


@pytest.mark.parametrize("make, peak_G", [
    (lambda: trj.spiral(), 21.3),
    (lambda: trj.vertical(), 97.4),
    (lambda: trj.pick_and_place(t_move=0.08), 26.4),
    (lambda: trj.pick_and_place(t_move=0.1), 16.9),
    (lambda: trj.pick_and_place(t_move=0.125), 10.8),
    (lambda: trj.pick_and_place(t_move=0.15), 7.5),
])
def test_peak_acceleration_matches_spec(make, peak_G):
    assert make().peak_accel_G == pytest.approx(peak_G, abs=0.05)


@pytest.mark.parametrize("make", [trj.spiral, trj.vertical, lambda h: trj.pick_and_place(h, t_move=0.1)])
def test_derivatives_are_analytic(make):
    tr = make(1e-4)
    h = 1e-4
    # trapezoid rule: the integral of the analytic derivative over a step is the increment,
    # up to h^3/12 |x'''| (1.1e-8 m for the 22 Hz vertical)
    dX = np.diff(tr.Xd, axis=0)
    assert_allclose(dX, 0.5 * h * (tr.Xd_dot[1:] + tr.Xd_dot[:-1]), atol=2e-8)
    dV = np.diff(tr.Xd_dot, axis=0)
    # Kmod is only C1 at 3 s and 18 s and the bump's acceleration jumps at mid-move: allow those
    err = np.abs(dV - 0.5 * h * (tr.Xd_ddot[1:] + tr.Xd_ddot[:-1]))
    assert np.quantile(err, 0.999) < 1e-5


def test_modulation():
    K, K1, _ = trj.kmod(np.array([0.0, 3.0, 10.5, 18.0, 19.0]))
    assert_allclose(K, [0, 0, 1, 0, 0], atol=1e-12)
    assert_allclose(K1[[1, 2, 3]], 0, atol=1e-12)


def test_pick_and_place_geometry_and_schedule():
    tf = 0.1
    tr = trj.pick_and_place(t_move=tf, payload_schedule_kg=0.2)
    t0 = trj.PNP_HOLD_S
    k = lambda t: int(round((t0 + t) / 1e-4))  # noqa: E731
    assert np.all(tr.Xd[:k(0)] == tr.Xd[0]) and np.all(tr.Xd_dot[:k(0)] == 0)   # the hold
    corners = [[(-0.1, 0.1), (0.1, -0.1), (0.1, 0.1), (-0.1, -0.1)][m % 4] for m in range(9)]
    for m in range(9):
        assert_allclose(tr.Xd[k(m * tf), :2], corners[m], atol=1e-12)
        assert tr.Xd[k(m * tf), 2] == pytest.approx(-0.55)
    assert tr.Xd[k(0.5 * tf), 2] == pytest.approx(-0.525)
    assert np.max(tr.Xd[:, 2]) == pytest.approx(-0.525)
    assert tr.window == pytest.approx((t0, t0 + 8 * tf))
    # payload on during moves 1, 3, 5, 7 (pick at their start, place at their end)
    for m in range(8):
        assert tr.payload_kg[k((m + 0.5) * tf)] == (0.2 if m % 2 == 0 else 0.0)
    assert tr.payload_kg[-1] == 0.0


def test_csv_trajectory(tmp_path):
    t = np.linspace(0, 1, 201)
    X = np.column_stack([t, 0.05 * np.sin(2 * np.pi * t), 0.02 * np.sin(2 * np.pi * t), -0.55 + 0 * t])
    p = tmp_path / "traj.csv"
    np.savetxt(p, X, delimiter=",", header="t,x,y,z", comments="")
    tr = trj.from_csv(str(p))
    assert tr.numerical_derivatives
    tt = tr.t
    v_exact = 0.05 * 2 * np.pi * np.cos(2 * np.pi * tt)
    inner = (tt > 0.05) & (tt < 0.95)
    assert_allclose(tr.Xd_dot[inner, 0], v_exact[inner], atol=2e-3)
    trj.check_workspace(tr)


@pytest.mark.parametrize("content, match", [
    ("t,x,y,z\n", "fewer than two rows"),
    ("t,x,y,z\n0,0,0,-0.55\n0.1,nan,0,-0.55\n", "non-finite"),
    ("t,x,y,z\n0,0,0,-0.55\n0.2,0,0,-0.55\n0.1,0,0,-0.55\n", "not strictly increasing"),
    ("t,x,y\n0,0,0\n0.1,0,0\n", "columns"),
    ("t,x,y,z\n0,0,0,-0.55\n0.1,abc,0,-0.55\n", "not a CSV of numbers"),
])
def test_bad_csv_refused(tmp_path, content, match):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    with pytest.raises(trj.TrajectoryError, match=match):
        trj.from_csv(str(p))


def test_trajectory_leaving_workspace_refused(tmp_path):
    p = tmp_path / "far.csv"
    p.write_text("t,x,y,z\n0,0,0,-0.55\n0.5,0.6,0,-0.55\n")
    tr = trj.from_csv(str(p))
    with pytest.raises(trj.TrajectoryError, match=r"leaves the workspace at t = 0\.\d+ s"):
        trj.check_workspace(tr)


def test_unknown_trajectory():
    with pytest.raises(trj.TrajectoryError, match="unknown trajectory 'circle'"):
        trj.build("circle")
