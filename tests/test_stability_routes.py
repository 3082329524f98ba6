"""r4 stability across routes and plants: Model Exchange against co-simulation on every built-in
plant (FMI 2 and 3), hidden poles, margins of unstable loops, the co-simulation check, Theorem 1
only where it applies, bounded maps."""

import json

import control
import numpy as np
import pytest

from r4cosim import stability as st
from r4cosim.stability import hidden, theorem
from r4cosim.stability.analysis import analyze_linear
from r4cosim.host.errors import ConfigError

SWITCHES = ("gravity_on", "rod_forearms", "friction_on", "geometry_errors_on", "drive_on", "quantization_on")
#: the co-simulation step integrates with RK4 at h_internal: at 1e-6 s its error on the fastest
#: state (the 0.1 ms drive lag, |lambda h| = 0.01) is 1e-12, so both routes model the same flow
FINE = {"h_internal": 1e-6}


def _alone(effect):
    return {**{s: int(s == effect) for s in SWITCHES}, **FINE}


def _loop(plant, method, params, controller="pid"):
    P, info = st.linearize_plant(plant, st.HOME, params, method, return_info=True)
    lc = st.controller_model(controller, X=st.HOME, q0=info["q0"], tau0=info["tau0"])
    return analyze_linear(st.discretize(P), lc, margins=False, pbh_tol=info["pbh_tol"]), info, P


def _paired(a, b):
    import scipy.optimize
    a, b = np.array([complex(*p) for p in a]), np.array([complex(*p) for p in b])
    assert a.size == b.size, (a.size, b.size)
    cost = np.abs(a[:, None] - b[None, :])
    i, j = scipy.optimize.linear_sum_assignment(cost)
    return cost[i, j].max()


CASES = [("simplified", {}), ("simplified-fmi3", {}), ("highfidelity", FINE), ("highfidelity-fmi3", FINE)] + \
        [("highfidelity", _alone(e)) for e in SWITCHES]


@pytest.mark.parametrize("plant,params", CASES, ids=[f"{p}-{next((k for k, v in q.items() if v == 1), 'all')}"
                                                     for p, q in CASES])
@pytest.mark.parametrize("controller", ["pid", "adaptive"])
def test_me_and_cs_give_the_same_poles(plant, params, controller):
    """Every pole the verdict uses, drive states included, to 1e-6; the same static torque."""
    me, ime, Pme = _loop(plant, "me", params, controller)
    cs, ics, Pcs = _loop(plant, "cs", params, controller)
    assert _paired(me["poles"], cs["poles"]) < 1e-6
    assert me["stable"] == cs["stable"] and abs(me["spectral_radius"] - cs["spectral_radius"]) < 1e-6
    assert np.max(np.abs(ime["tau0"] - ics["tau0"])) < 1e-8      # N.m, of 0.69 under gravity
    # the CS route sees every state a torque reaches: all of the ME model's but those it sets aside
    unreached = set(ics["unreached"])
    assert set(Pcs.state_labels) | unreached == set(Pme.state_labels)
    if plant.startswith("highfidelity") and params.get("drive_on", 1):
        assert {f"tau_m[{i}]" for i in range(1, 5)} <= set(Pcs.state_labels)


def test_cs_step_is_the_fmus_rk4_at_default_step():
    """At the default internal step (1e-4 s, 1.09 times the drive's time constant) the routes differ by the
    FMU's integrator only: each discrete CS pole is RK4's amplification of an ME eigenvalue,
    R(lambda h) = 1 + lambda h + ... + (lambda h)^4 / 24, and the verdict agrees."""
    Pme, ime = st.linearize_plant("highfidelity", st.HOME, method="me", return_info=True)
    Pcs = st.linearize_plant("highfidelity", st.HOME, method="cs")
    lam = np.linalg.eigvals(Pme.A) * st.H_S
    rk4 = 1 + lam + lam ** 2 / 2 + lam ** 3 / 6 + lam ** 4 / 24
    cs = np.linalg.eigvals(Pcs.A)
    fast = np.abs(lam) > 1e-3      # the plate's poles at z = 1 are a defective cluster: compare the rest
    assert _paired([[z.real, z.imag] for z in rk4[fast]],
                   [[z.real, z.imag] for z in cs[np.abs(cs - 1) > 1e-3]]) < 1e-6
    assert np.max(np.abs(np.exp(lam) - rk4)) > 5e-3        # the difference is real: 0.337 against 0.348
    me = st.analyze("pid", "highfidelity", theorem=False, margins=False)
    assert me["cross_check"]["agrees"] and me["cross_check"]["spectral_radius_difference"] < 1e-6
    assert me["cross_check"]["poles_apart"] and "integrator" in me["cross_check"]["why_poles_apart"]


def test_fmi3_routes_match_fmi2():
    a = st.analyze("pid", "simplified", theorem=False, margins=False, cross_check=False)
    for m in ("me", "cs"):
        b = st.analyze("pid", "simplified-fmi3", method=m, theorem=False, margins=False, cross_check=False)
        assert _paired(a["poles"], b["poles"]) < 1e-6


# ------------------------------------------------------------------ hidden poles

def test_hidden_modes_of_a_constructed_system():
    """A mode no input reaches (state 3) and one no output sees (state 4) beside a minimal pair;
    against control.minreal where slycot is installed."""
    A = np.array([[0.9, 0.1, 0, 0.0], [0, 0.8, 0, 0.0], [0, 0, 1.0, 0], [0, 0.2, 0, 0.5]])
    B = np.array([[0.0], [1.0], [0.0], [0.0]])
    C = np.array([[1.0, 0.0, 3.0, 0.0]])
    kept, aside = hidden.hidden_modes(A, B, C, ["a", "b", "c", "d"])
    assert np.allclose(np.sort(kept.real), [0.8, 0.9])
    got = {(round(a["pole"].real, 9), a["unreached"], a["unseen"]) for a in aside}
    assert got == {(1.0, True, False), (0.5, False, True)}
    assert [a["states"][0] for a in sorted(aside, key=lambda a: a["pole"].real)] == ["d", "c"]
    pytest.importorskip("slycot")
    m = control.minreal(control.ss(A, B, C, 0, 1.0), verbose=False)
    assert np.allclose(np.sort(control.poles(m).real), np.sort(kept.real))


def test_drive_off_sets_its_poles_aside():
    """drive_on = 0: the drive states' derivative is zero whatever happens, four poles at exactly
    z = 1 that no input reaches and no output sees; they do not make the loop 'unstable'."""
    r = st.analyze("pid", "highfidelity", params=["drive_on=0"], theorem=False, margins=False)
    assert r["stable"] and r["spectral_radius"] < 1
    aside = r["poles_set_aside"]
    assert len(aside) == 4 and all(abs(complex(*a["pole"]) - 1) < 1e-12 for a in aside)
    assert all(a["no_input_reaches_it"] and a["no_output_sees_it"] for a in aside)
    assert all(set(a["states"]) <= {f"tau_m[{i}]" for i in range(1, 5)} for a in aside)
    assert r["cross_check"]["agrees"]


def test_unstable_loop_has_no_margins(capsys):
    from r4cosim.cli import main
    assert main(["stability", "--gain", "Kd=30000", "--json"]) == 0
    u = json.loads(capsys.readouterr().out)
    assert u["stable"] is False and u["spectral_radius"] > 1
    for k in ("disk_margin", "gain_margin_db", "phase_margin_deg", "delay_margin_samples", "axes"):
        assert u[k] is None, k
    assert main(["stability", "--gain", "Kd=30000"]) == 0
    text = capsys.readouterr().out
    assert "not defined: the loop is unstable" in text and "disk margin" not in text


# ------------------------------------------------------------------ the co-simulation check

@pytest.mark.parametrize("gains,stable", [({}, True), ({"Kd": 30000.0}, False)])
def test_verify_agrees_on_both_verdicts(gains, stable):
    r = st.analyze("pid", "simplified", gains=gains, theorem=False, margins=False, cross_check=False, verify=True)
    v = r["verification"]
    assert r["stable"] is stable and v["method"] == "co-simulation" and v["agrees"] is True, v
    if stable:
        assert v["max_deviation_m"] < 1e-3 * v["peak_deviation_m"] and v["co_simulation_completed"]
    else:   # the co-simulation diverges as fast as the linear model says
        assert v["growth_per_step"] == pytest.approx(r["spectral_radius"], rel=0.01)
        assert v["peak_deviation_m"] > 100 * v["perturbation_m"][0]


# ------------------------------------------------------------------ Theorem 1

def test_theorem1_only_for_the_adaptive_law():
    for c in ("pid", "ff", "joint-pid"):
        t = st.analyze(c, "simplified", margins=False, cross_check=False)["theorem1"]
        assert t["applies"] is False and "adaptive" in t["why"]


def test_disturbance_eq25_against_time_differences():
    """|d| of eq. 25 on a pick-and-place run, against Jm_dot(X, X_dot) taken as the time
    difference of Jm along the recorded motion (an independent route)."""
    from r4cosim.host.run import run
    from r4cosim.host import trajectories as trj
    from r4cosim.controllers.kinematics import jacobian, jacobian_dot_times
    tr = trj.pick_and_place(t_move=0.08)
    res = run(tr, "adaptive")
    t, d, e = theorem.disturbance_eq25(res, tr, every=1)
    h = st.H_S
    i0 = int(round(tr.window[0] / h))
    for k in (200, 1500, 4000):
        i = i0 + k
        Jx = jacobian(res.X[i])
        Jdot = (jacobian(res.X[i + 1]) - jacobian(res.X[i - 1])) / (2 * h)
        qdd = jacobian(tr.Xd[i]) @ tr.Xd_ddot[i] + jacobian_dot_times(tr.Xd[i], tr.Xd_dot[i])
        ref = np.linalg.norm(Jx.T @ (res.signals["Itot_hat"][i] * (qdd - Jx @ tr.Xd_ddot[i] - Jdot @ tr.Xd_dot[i])))
        assert d[k] == pytest.approx(ref, rel=2e-3, abs=1e-6)
    assert np.allclose(e, np.linalg.norm(res.Xd[i0:i0 + e.size] - res.X[i0:i0 + e.size], axis=1))


def test_theorem1_conclusion_fields():
    """The conclusion on one short trajectory at the paper's gains: eq. 39's ball from d_max, and
    no residual bound (condition (b) fails, so V is not positive definite)."""
    from r4cosim.host.run import run
    from r4cosim.host import trajectories as trj
    tr = {"pick_and_place_0.08s": trj.pick_and_place(t_move=0.08)}
    cond = st.theorem1(trajectories=tr)
    c = theorem.conclusion(cond, {k: run(v, "adaptive") for k, v in tr.items()}, tr, 100.0)
    v = c["pick_and_place_0.08s"]
    lam = 100.0 / (1 + v["tracking_error_peak_m"])
    assert v["ball_radius_SI"] == pytest.approx(np.sqrt(1 + lam ** 2) * v["d_peak_N"] / (lam * 0.0717), rel=0.01)
    assert v["residual_bound_m"] is None and v["holds"] is None and v["factor"] is None
    assert "condition (b) fails" in v["why"]
    assert 0 < v["d_rms_N"] < v["d_peak_N"]


# ------------------------------------------------------------------ maps

def test_map_grid_is_bounded():
    from r4cosim.stability.command import parse_grid, MAX_GRID_POINTS
    with pytest.raises(ConfigError, match="--large-grid"):
        parse_grid("1000,1000,1000")
    assert parse_grid("1000,1000,1000", large=True) == (1000, 1000, 1000)
    assert parse_grid("7,7,3") == (7, 7, 3) and 7 * 7 * 3 < MAX_GRID_POINTS


def test_map_colours_progress_and_sample_verify(tmp_path, capsys):
    m = st.stability_map("pid", "simplified", grid=(3, 3, 1), gain_grid=(4, 4), out=str(tmp_path), progress=True,
                         verify_sample=1)
    assert "map: " in capsys.readouterr().err
    rho = np.array([p["spectral_radius"] for p in m["points"]])
    assert np.allclose([p["log10_one_minus_rho"] for p in m["points"]], np.log10(1 - rho))
    assert m["gain_region"]["units"] == {"Kp": "N/m", "Kd": "N.s/m"}
    (v,) = m["verified"]
    assert v["X"] == m["worst"]["X"] and v["verification"]["agrees"] is True


def test_cs_route_without_declared_states(tmp_path):
    """A co-simulation-only FMU that declares no continuous states: the CS route falls back on the
    plate position and velocity of its outputs, says that internal states are then invisible, and
    (the simplified plant has no others) gives the ME route's poles."""
    import re
    from conftest import rewrite_fmu
    from r4cosim.fmu.build import ensure_fmu
    fmu = str(ensure_fmu("R4Simplified"))

    def edit(x):
        x = re.sub(r"<ModelExchange\b[^>]*/>|<ModelExchange\b.*?</ModelExchange>", "", x, flags=re.S)
        return re.sub(r"<Derivatives>.*?</Derivatives>", "", x, flags=re.S)
    bare = rewrite_fmu(fmu, tmp_path / "bare.fmu", edit_xml=edit)
    r = st.analyze("pid", bare, theorem=False, margins=False)
    me = st.analyze("pid", fmu, theorem=False, margins=False, cross_check=False)
    assert r["plant"]["method"] == "cs" and r["cross_check"] is None
    assert "outputs x, v" in r["plant"]["state_source"]
    assert any("invisible" in n for n in r["notes"])
    assert _paired(r["poles"], me["poles"]) < 1e-6


# ------------------------------------------------------------------ the ME route's FMI glue is the host's

def _one_error_line(capsys, args):
    from r4cosim.cli import main
    assert main(args) != 0
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("r4: error:"), (out, err)
    assert "[ERROR]" not in out + err          # the FMU's log goes to the host's logger, not to stdout
    return lines[0]


@pytest.mark.parametrize("plant", ["simplified", "simplified-fmi3"])
def test_me_route_parameter_error_carries_the_fmus_message(capsys, plant):
    """A parameter the FMU refuses at initialization: the ME route's one line says why, in the
    FMU's words (it once said only 'failed to initialize (Model Exchange)')."""
    line = _one_error_line(capsys, ["stability", "--plant", plant, "--controller", "pid", "--method", "me",
                                    "--param", "l_arm=-1"])
    assert "failed to initialize (Model Exchange)" in line and "ExitInitializationMode returned" in line
    assert "parameter l_arm = -1 is invalid: it must be finite and > 0" in line


@pytest.mark.parametrize("value", [2 ** 32 + 1, 2 ** 31, 0.9])
def test_me_route_refuses_an_integer_outside_int32_as_the_cs_route(capsys, value):
    """The ME route once wrapped stops_on = 2**32 + 1 through ctypes to 1 (linearize_plant answered
    for stops on; only the CLI's CS cross-check refused it later) and passed 2**31 to the FMU as
    -2**31; both routes now refuse every such value with the host's one message."""
    msg = f"plant parameter 'stops_on' needs a whole number from -2147483648 to 2147483647 (an FMI Integer), got '{value}'"
    with pytest.raises(ConfigError) as e:
        st.linearize_plant("highfidelity", st.HOME, {"stops_on": value}, "me")
    assert str(e.value) == msg
    lines = {m: _one_error_line(capsys, ["stability", "--plant", "highfidelity", "--controller", "pid",
                                         "--method", m, "--param", f"stops_on={value}"]) for m in ("me", "cs")}
    assert lines["me"] == lines["cs"] == f"r4: error: {msg}"


def test_me_route_checks_the_library_path_like_the_host(tmp_path):
    """The Model Exchange library goes through the host's checks: a modelIdentifier that names a
    file outside the FMU is refused before anything is loaded."""
    import re
    from conftest import rewrite_fmu
    from r4cosim.host.errors import ContractError
    from r4cosim.host.plant import resolve_plant
    bad = rewrite_fmu(resolve_plant("simplified"), tmp_path / "me_outside.fmu",
                      edit_xml=lambda x: re.sub(r'(<ModelExchange\b[^>]*?modelIdentifier=")[^"]*"', r'\1../../evil"', x))
    with pytest.raises(ContractError, match=r"modelIdentifier '\.\./\.\./evil' is not a plain C identifier"):
        st.linearize_plant(bad, st.HOME, method="me")
