"""r4 stability: linearization of the plant FMU, the discrete closed loop, margins, Theorem 1, maps."""

import json
import os
import subprocess
import sys

import control
import numpy as np
import pytest

from r4cosim import stability as st
from r4cosim.stability import margins as stm
from r4cosim.controllers.kinematics import cartesian_mass_matrix, jacobian
from r4cosim.host.errors import ConfigError

H = 1e-4
OFF = (0.1, -0.05, -0.53)


@pytest.fixture(scope="module")
def fmu():
    from r4cosim.fmu.build import ensure_fmu
    return str(ensure_fmu("R4Simplified"))


@pytest.fixture(scope="module")
def plant_home(fmu):
    return st.linearize_plant(fmu, st.HOME, return_info=True)


def _one_axis(m):
    """Continuous double integrator 1/m (input tau[1], outputs q[1] and x[1])."""
    return control.ss([[0, 1], [0, 0]], [[0], [1 / m]], [[1, 0], [1, 0]], [[0], [0]],
                      inputs=["tau[1]"], outputs=["q[1]", "x[1]"], name="axis")


def _one_axis_controller(Kp, Ki, Kd):
    core = st.pid_core(Kp, Ki, Kd, 1, H, integral=Ki != 0)
    one = np.eye(1)
    return st.LinearController("pd", core, one, one, one, np.zeros((1, 1)), ["F"])


# ------------------------------------------------------------------ analytic case

@pytest.mark.parametrize("Ki,delay", [(0.0, 0), (0.0, 1), (600.0, 0)])
def test_analytic_one_axis_poles(Ki, delay):
    """ZOH double integrator h^2 (z+1) / (2 m (z-1)^2), host PID with backward difference:
    C(z) = Kp + Ki h z / (z-1) + Kd (z-1) / (h z), 1 + C P z^-d = 0 in closed form."""
    m, Kp, Kd = 0.774, 8000.0, 40.0
    Pd = st.discretize(_one_axis(m))
    T = st.closed_loop(Pd, _one_axis_controller(Kp, Ki, Kd), delay)
    # numerator and denominator of C P, multiplied out
    zm1 = np.array([1.0, -1.0])
    den_p = 2 * m * np.polymul(zm1, zm1)                      # 2 m (z - 1)^2
    num_p = H ** 2 * np.array([1.0, 1.0])                     # h^2 (z + 1)
    num_c = np.polyadd(np.polyadd(Kp * np.polymul([1.0, 0.0], zm1), Ki * H * np.array([1.0, 0.0, 0.0])),
                       (Kd / H) * np.polymul(zm1, zm1))       # z (z-1) C(z)
    den_c = np.polymul([1.0, 0.0], zm1)                       # z (z - 1)
    if Ki == 0.0:                                             # no integral: drop the (z - 1) factor
        num_c = np.polyadd(Kp * np.array([1.0, 0.0]), (Kd / H) * zm1)
        den_c = np.array([1.0, 0.0])
    den = np.polymul(np.polymul(den_p, den_c), [1.0] + [0.0] * delay)
    char = np.polyadd(den, np.polymul(num_p, num_c))
    expected = np.sort_complex(np.roots(char))
    got = np.sort_complex(control.poles(T))
    assert got.size == expected.size
    assert np.allclose(got, expected, atol=1e-9)
    # the numpy fast path gives the same loop
    fast = np.sort_complex(np.linalg.eigvals(st.closed_loop_matrix(Pd.A, Pd.B, Pd.C[:1],
                                                                   _one_axis_controller(Kp, Ki, Kd), delay)))
    assert np.allclose(fast, expected, atol=1e-9)


def test_disk_margin_fallback_matches_control_siso():
    """The definition-based disk margin (used for MIMO without slycot) equals
    control.disk_margins on a SISO loop, evaluated through a 1x1 MIMO wrapper."""
    m = 0.774
    Pd = st.discretize(_one_axis(m))
    LF, Lu = st.loop_transfers(Pd, _one_axis_controller(8000, 600, 40))
    ref = st.disk_margin(Lu)                          # SISO: control.disk_margins
    assert ref["method"].startswith("control.disk_margins")
    # force the fallback on the same loop
    import unittest.mock as um
    with um.patch.object(Lu.__class__, "issiso", return_value=False), um.patch.object(stm, "HAVE_SLYCOT", False):
        fb = st.disk_margin(Lu)
    assert fb["method"].startswith("definition")
    assert fb["alpha"] == pytest.approx(ref["alpha"], rel=1e-6)


def test_disk_margin_fallback_matches_slycot_mimo(fmu):
    """With slycot, control.disk_margins (ab13md) and the fallback agree on the 4x4 input loop
    (checked once by hand at home, (0.1, -0.05, -0.53) and (0, -0.3, -0.6): within 1e-11)."""
    pytest.importorskip("slycot")
    import unittest.mock as um
    P, info = st.linearize_plant(fmu, (0.0, -0.3, -0.6), return_info=True)
    lc = st.controller_model("pid", X=(0.0, -0.3, -0.6), q0=info["q0"])
    _, Lu = st.loop_transfers(st.discretize(P), lc)
    ref = st.disk_margin(Lu)
    with um.patch.object(stm, "HAVE_SLYCOT", False):
        fb = st.disk_margin(Lu)
    assert fb["alpha"] == pytest.approx(ref["alpha"], rel=1e-6)


# ------------------------------------------------------------------ linearization of the FMU

@pytest.mark.parametrize("X", [st.HOME, OFF])
def test_me_and_cs_routes_agree(fmu, X):
    Pme = st.discretize(st.linearize_plant(fmu, X, method="me"))
    Pcs = st.linearize_plant(fmu, X, method="cs")
    assert Pcs.dt == pytest.approx(H)
    assert list(Pcs.input_labels) == [f"tau[{i}]" for i in range(1, 5)]
    assert list(Pcs.output_labels)[:4] == [f"q[{i}]" for i in range(1, 5)]
    for name in "ABC":
        a, b = getattr(Pme, name), getattr(Pcs, name)
        assert np.max(np.abs(a - b)) <= 1e-6 * np.max(np.abs(a)), name


@pytest.mark.parametrize("X", [st.HOME, OFF])
def test_linear_plant_matches_physics(fmu, X):
    """Continuous A, B, C of the simplified plant at rest: A = [[0, I], [0, 0]],
    B = [0; Meq^-1 Jm^T], C_q = [Jm, 0], from the kinematics module."""
    P, info = st.linearize_plant(fmu, X, return_info=True)
    assert P.isctime()
    assert list(P.input_labels) == [f"tau[{i}]" for i in range(1, 5)]
    Jm = jacobian(X)
    Meq = cartesian_mass_matrix(X, 0.625, 0.012)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 6))]])
    B = np.vstack([np.zeros((3, 4)), np.linalg.solve(Meq, Jm.T)])
    assert np.allclose(P.A, A, atol=1e-7)
    assert np.allclose(P.B, B, rtol=1e-6, atol=1e-7)
    assert np.allclose(P.C[:4], np.hstack([Jm, np.zeros((4, 3))]), rtol=1e-6, atol=1e-7)
    assert np.allclose(P.C[4:7], np.hstack([np.eye(3), np.zeros((3, 3))]), atol=1e-9)
    assert np.allclose(info["tau0"], 0.0)           # no gravity in the simplified plant


# ------------------------------------------------------------------ analysis

def test_analyze_pid_home(fmu):
    r = st.analyze("pid", fmu, st.HOME, theorem=False)
    assert r["stable"] and r["spectral_radius"] < 1 and len(r["poles"]) == 12
    # at home the axes decouple: the MIMO disk margin at the input is the worst axis' (z)
    assert r["disk_margin"] == pytest.approx(min(a["disk_margin"] for a in r["axes"].values()), rel=1e-3)
    # phase margin and crossover against the PD estimate on m_z = lambda_max(Meq) = 1.53 kg
    z = r["axes"]["z"]
    assert 15 < z["phase_margin_deg"] < 25 and 60 < z["crossover_rad_s"] < 90
    # delay margin: states and phase-margin estimate agree within a few samples
    assert abs(r["delay_margin_samples"] - r["delay_margin_from_pm_samples"]) < 3
    assert r["min_damping"] == pytest.approx(0.18, abs=0.02)


def test_every_controller_answers(fmu):
    for c in ("ff", "adaptive", "joint-pid"):
        r = st.analyze(c, fmu, st.HOME, theorem=False, cross_check=False)
        assert r["stable"], c
        assert r["delay_margin_samples"] > 0
    z = st.analyze("zero", fmu, st.HOME, theorem=False, cross_check=False)
    assert not z["stable"] and z["spectral_radius"] == pytest.approx(1.0)
    assert z["disk_margin"] is None and z["delay_margin_samples"] is None


def test_delay_option_reduces_delay_margin(fmu):
    r0 = st.analyze("pid", fmu, st.HOME, theorem=False, cross_check=False)
    r1 = st.analyze("pid", fmu, st.HOME, theorem=False, delay=1, cross_check=False)
    assert r1["delay_margin_samples"] == r0["delay_margin_samples"] - 1
    assert r1["n_states"] == r0["n_states"] + 4
    # the commanded torque H^T F has no internal-torque part: that direction of the delay line is
    # never filled, a pole at z = 0 that no input reaches, set aside
    assert len(r1["poles"]) == len(r0["poles"]) + 3
    (a,) = r1["poles_set_aside"]
    assert abs(complex(*a["pole"])) < 1e-9 and a["no_input_reaches_it"] and all(s.startswith("delay_buf") for s in a["states"])


def test_interconnect_and_fast_path_agree_off_center(fmu):
    P, info = st.linearize_plant(fmu, OFF, return_info=True)
    Pd = st.discretize(P)
    for c in ("pid", "adaptive", "joint-pid"):
        lc = st.controller_model(c, X=OFF, q0=info["q0"])
        for d in (0, 2):
            a = np.sort_complex(control.poles(st.closed_loop(Pd, lc, d)))
            b = np.sort_complex(np.linalg.eigvals(st.closed_loop_matrix(Pd.A, Pd.B, Pd.C[:4], lc, d)))
            # poles at z = 0 (delay line, derivative memory) are defective: eigvals resolves them
            # to about eps^(1/3); the others agree to 1e-9
            big = np.abs(a) > 1e-3
            assert np.allclose(a[big], b[np.abs(b) > 1e-3], atol=1e-9), (c, d)
            assert np.allclose(a, b, atol=1e-5), (c, d)


def test_theorem1_numbers():
    t = st.theorem1()
    assert t["M_norm_at"] == pytest.approx(1.48, abs=0.01)
    assert t["lambda_max_Meq_at_kg"] == pytest.approx(1.53, abs=0.01)
    assert not t["condition_b_at"]["holds"] and t["condition_b_at"]["needs_Kpc_above"] == pytest.approx(15300, rel=0.01)
    pnp = t["trajectories"]["pick_and_place_0.08s"]
    assert pnp["rho1_m_s"] == pytest.approx(6.63, abs=0.01)
    assert pnp["M_norm"] == pytest.approx(2.42, abs=0.01)
    assert pnp["condition_a"]["holds"] and pnp["condition_a"]["lambda_min_Q"] == pytest.approx(0.072, abs=0.001)
    assert pnp["condition_a"]["M_norm_limit"] == pytest.approx(4.03, abs=0.02)
    assert t["trajectories"]["spiral"]["rho1_m_s"] == pytest.approx(5.1, abs=0.01)
    assert all(not tr["condition_b"]["holds"] for tr in t["trajectories"].values())


def test_bad_rest_point(fmu):
    with pytest.raises(ConfigError, match="not a usable pose"):
        st.analyze("pid", fmu, (0.0, 0.0, -0.2))
    with pytest.raises(ConfigError):
        st.linearize_plant(fmu, (0.0, 0.0, float("nan")))


# ------------------------------------------------------------------ maps

def test_map_paper_gains_stable_everywhere(fmu, tmp_path):
    m = st.stability_map("pid", fmu, grid=(5, 5, 3), gain_grid=(6, 6), out=str(tmp_path))
    assert m["n_points"] >= 30
    assert m["all_stable"]
    assert all(p["disk_margin"] > 0.15 for p in m["points"])
    for f in m["files"]:
        assert os.path.getsize(f) > 1000
    data = json.loads(open(m["files"][0]).read())
    assert data["worst"]["X"] == m["worst"]["X"]
    assert np.array(data["gain_region"]["stable"]).any() and not np.array(data["gain_region"]["stable"]).all()


# ------------------------------------------------------------------ against the co-simulation

def _step_traj(axis, size, t_end):
    from r4cosim.host.trajectories import Trajectory
    n = int(round(t_end / H))
    t = np.arange(n + 1) * H
    Xd = np.tile(np.array(st.HOME), (n + 1, 1))
    Xd[1:, axis] += size                      # the step reaches the controller at t_1 = h
    z = np.zeros_like(Xd)
    return Trajectory(f"step_{'xyz'[axis]}", t, Xd, z, z.copy(), (0.0, t_end))


def _kd_limit(Pd, lo=1e3, hi=1e5):
    """Kd at which the home loop loses stability (Kp, Ki of the paper), by bisection."""
    def rho(kd):
        lc = st.controller_model("pid", {"Kd": kd})
        return st.spectral_radius(st.closed_loop_matrix(Pd.A, Pd.B, Pd.C[:4], lc))
    assert rho(lo) < 1 < rho(hi)
    for _ in range(40):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if rho(mid) < 1 else (lo, mid)
    return lo, rho


def test_linear_verdict_against_cosimulation(fmu, plant_home):
    from r4cosim.host.run import run
    Pd = st.discretize(plant_home[0])
    kd_crit, rho = _kd_limit(Pd)
    kd_bad, kd_ok = 1.05 * kd_crit, 0.95 * kd_crit
    assert rho(kd_bad) > 1.0 and rho(kd_ok) < 1.0
    # small margin: the oscillatory pair (near z = +-j, a 4-sample period) sits at |z| = 0.975
    ev = np.linalg.eigvals(st.closed_loop_matrix(Pd.A, Pd.B, Pd.C[:4], st.controller_model("pid", {"Kd": kd_ok})))
    fast = np.abs(ev[np.abs(ev - 1) > 1e-3]).max()
    assert 0.95 < fast < 1.0
    tr = _step_traj(0, 1e-6, 0.05)
    guards = {"torque_limit_Nm": 120.0}
    bad = run(tr, "pid", plant=fmu, gains={"Kd": kd_bad}, guards=guards)
    assert not bad.completed and "emergency stop" in bad.status
    ok = run(tr, "pid", plant=fmu, gains={"Kd": kd_ok}, guards=guards)
    assert ok.completed, ok.status
    assert np.all(np.isfinite(ok.X)) and np.max(np.abs(ok.tau_cmd)) < 120.0
    # the near-Nyquist oscillation decays as the linear model says
    amp = np.abs(np.diff(ok.tau_cmd[:, 0]))
    assert amp[-50:].max() < amp[5:55].max()


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_step_linear_vs_cosimulation(fmu, plant_home, axis):
    """0.1 mm step of Xd on one axis with the paper's PID: peak and settling time of the
    linearized closed loop against the nonlinear co-simulation, within 5 %."""
    from r4cosim.host.run import run
    size, t_end = 1e-4, 0.4
    Pd = st.discretize(plant_home[0])
    lc = st.controller_model("pid", X=st.HOME, q0=plant_home[1]["q0"])
    T = st.closed_loop(Pd, lc)
    n = int(round(t_end / H))
    t = np.arange(n) * H
    U = np.zeros((3, n)); U[axis, 1:] = size
    lin = control.forced_response(T, t, U).outputs[list(T.output_labels).index(f"x[{axis + 1}]")]
    res = run(_step_traj(axis, size, t_end), "pid", plant=fmu)
    assert res.completed
    sim = res.X[:n, axis] - st.HOME[axis]
    si_lin = control.step_info(lin, t, final_output=size)
    si_sim = control.step_info(sim, t, final_output=size)
    assert si_sim["Peak"] == pytest.approx(si_lin["Peak"], rel=0.05)
    assert si_sim["SettlingTime"] == pytest.approx(si_lin["SettlingTime"], rel=0.05)
    assert np.max(np.abs(sim - lin)) < 0.05 * size


# ------------------------------------------------------------------ command line

def _r4(*args):
    exe = os.path.join(os.path.dirname(sys.executable), "r4")
    cmd = [exe] if os.path.exists(exe) else [sys.executable, "-m", "r4cosim.cli"]
    return subprocess.run(cmd + list(args), capture_output=True, text=True, timeout=120)


def test_cli_json(tmp_path):
    p = _r4("stability", "--controller", "pid", "--json", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    for k in ("stable", "spectral_radius", "poles", "disk_margin", "gain_margin_db", "phase_margin_deg",
              "delay_margin_samples", "controller", "at", "plant", "min_damping", "theorem1"):
        assert k in s, k
    assert s["stable"] is True and s["spectral_radius"] < 1 and len(s["poles"]) >= 12
    assert s["theorem1"] == {"applies": False, "why": s["theorem1"]["why"]} and "adaptive" in s["theorem1"]["why"]
    assert s["cross_check"]["method"] == "cs" and s["cross_check"]["agrees"] is True


@pytest.mark.parametrize("at,msg", [("0,0,-0.2", "not a usable pose"), ("0,0", "three numbers"),
                                    ("0,0,nan", "finite")])
def test_cli_bad_at_one_line(capsys, at, msg):
    from r4cosim.cli import main
    assert main(["stability", "--at", at]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("r4: error:") and msg in err[0], err


# ------------------------------------------------------------------ other plants

def test_cs_only_fmu_uses_the_cs_route(fmu, tmp_path):
    """A third-party FMU without Model Exchange: the CS route (saved FMU states) answers alike."""
    import re
    from conftest import rewrite_fmu
    cs_only = rewrite_fmu(fmu, tmp_path / "cs_only.fmu",
                          edit_xml=lambda x: re.sub(r"<ModelExchange\b[^>]*/>|<ModelExchange\b.*?</ModelExchange>", "", x,
                                                     flags=re.S))
    r_cs = st.analyze("pid", cs_only, OFF, theorem=False, margins=False)
    r_me = st.analyze("pid", fmu, OFF, theorem=False, margins=False)
    assert r_cs["plant"]["method"] == "cs" and r_me["plant"]["method"] == "me"
    assert np.allclose(np.array(r_cs["poles"]), np.array(r_me["poles"]), atol=1e-6)


def test_highfidelity_plant_with_gravity():
    r = st.analyze("pid", "highfidelity", st.HOME, theorem=False)
    assert r["stable"]
    tau0 = np.array(r["plant"]["static_torque_Nm"])
    # gravity: the static torque holds about (Mtot + arms' share) g upward, equal on the 4 motors
    assert np.all(tau0 < 0) and np.ptp(tau0) < 0.05 * np.abs(tau0).max()
