"""r4 stability's verdicts against the ways they were once wrong: hidden modes that hide an
instability or a weak coupling, a co-simulation check that confirmed any verdict or missed the
deciding pole, a controller model never checked against the host's, Theorem 1's conclusion."""

import numpy as np
import control
import pytest

from r4cosim import stability as st
from r4cosim.stability import hidden
from r4cosim.stability.analysis import analyze_linear


# ------------------------------------------------------------------ hidden modes (W3)

def test_a_hidden_unstable_mode_decides_the_verdict():
    """Exactly decoupled, the pole 1.5 is set aside, but it still counts; weakly coupled (1e-9)
    it is kept."""
    A = np.diag([1.5, 0.5])
    kept, aside = hidden.hidden_modes(A, [[0.0], [1.0]], [[0.0, 1.0]])
    assert np.allclose(kept, [0.5]) and len(aside) == 1 and aside[0]["counts"]
    kept, aside = hidden.hidden_modes(A, [[1e-9], [1.0]], [[1e-9, 1.0]])
    assert np.allclose(np.sort(kept.real), [0.5, 1.5]) and not aside
    # a constant nothing moves (drive_on = 0) may stay aside; half-hidden on the circle may not
    assert not hidden.counts_in_verdict(1.0, True, True)
    assert hidden.counts_in_verdict(1.0, False, True) and hidden.counts_in_verdict(-1.0, True, True)
    assert not hidden.counts_in_verdict(0.999, True, False)


def test_loop_with_a_hidden_unstable_plant_state_is_unstable():
    """The simplified plant with one more state x' = 1.002 x that no torque moves and no output
    shows: the loop is UNSTABLE (internal stability), and says which mode decides."""
    P = st.discretize(st.linearize_plant("simplified", st.HOME))
    n = P.nstates
    A = np.block([[np.asarray(P.A), np.zeros((n, 1))], [np.zeros((1, n)), np.array([[1.002]])]])
    Pd = control.ss(A, np.vstack([P.B, np.zeros((1, P.ninputs))]), np.hstack([P.C, np.zeros((P.noutputs, 1))]),
                    P.D, P.dt, inputs=list(P.input_labels), outputs=list(P.output_labels),
                    states=list(P.state_labels) + ["rogue"])
    lc = st.controller_model("pid")
    r = analyze_linear(Pd, lc)
    assert r["stable"] is False and r["spectral_radius"] == pytest.approx(1.002)
    assert r["hidden_modes_deciding"] == [[pytest.approx(1.002), 0.0]]
    (a,) = r["poles_set_aside"]
    assert a["decides_verdict"] and a["states"] == ["rogue"] and a["pbh_margin"]["see"] < 1e-12
    assert r["disk_margin"] is None and r["delay_margin_samples"] is None


@pytest.mark.parametrize("method", ["me", "cs"])
def test_weak_integral_is_not_set_aside(method):
    """--gain Ki=0.01: the three integral poles (1 - 1.25e-10) are seen through the torque with
    gain Ki; weakly coupled is not uncoupled, so they are the loop's slowest poles."""
    r = st.analyze("pid", "simplified", gains={"Ki": 0.01}, method=method, theorem=False, margins=False,
                   cross_check=False)
    assert not r["poles_set_aside"] and len(r["poles"]) == 12
    assert 1 - r["spectral_radius"] == pytest.approx(0.01 / 8000 * 1e-4, rel=1e-3)
    w = r["pbh_margin_smallest_kept"]
    assert w["see"] > 3 * r["pbh_tolerance"]


def test_hidden_drive_mode_margins_are_reported():
    """The drive's internal-torque mode of the high-fidelity plant: set aside on both routes, with
    its PBH margin far below the weakest kept pole's."""
    for m in ("me", "cs"):
        r = st.analyze("pid", "highfidelity", method=m, theorem=False, margins=False, cross_check=False)
        (a,) = r["poles_set_aside"]
        assert not a["decides_verdict"] and a["no_output_sees_it"]
        assert a["pbh_margin"]["see"] < r["pbh_tolerance"]
        assert min(r["pbh_margin_smallest_kept"]["reach"], r["pbh_margin_smallest_kept"]["see"]) > \
            1e3 * a["pbh_margin"]["see"]


# ------------------------------------------------------------------ --verify (W1, W2)

def _linear(plant, controller="pid", gains=None, params=None):
    from r4cosim.stability.common import resolve
    path = resolve(plant)
    P, info = st.linearize_plant(path, st.HOME, params, "me", return_info=True)
    Pd = st.discretize(P)
    lc = st.controller_model(controller, gains, st.HOME, q0=info["q0"], tau0=info["tau0"])
    res = analyze_linear(Pd, lc, margins=False)
    res.update(controller=controller, at=list(st.HOME))
    return res, P, Pd, lc, info, path


@pytest.mark.parametrize("plant", ["simplified", "highfidelity"])
def test_verify_refutes_a_relabelled_verdict(plant):
    """The paper's PID is stable; relabelled 'unstable, rho 1.01' the co-simulation must refute
    it on both plants (it once agreed on highfidelity: a gravity sag from a start off the rest
    point grew like any verdict's transient)."""
    from r4cosim.stability.verify import verify
    res, P, Pd, lc, info, path = _linear(plant)
    assert res["stable"]
    v = verify(dict(res, stable=False, spectral_radius=1.01), P, Pd, lc, info, path, None, None, 0.0, 0)
    assert v["agrees"] is False and "not confirmed" in v["why"], v


@pytest.mark.parametrize("Ki_model", [3000.0, 0.01])
def test_verify_sees_the_deciding_pole(Ki_model):
    """Linear models with the wrong integral gain (the co-simulation runs Ki = 600): the integral
    probe, run for 3 / (1 - rho) steps, must disagree (a 0.2 s reference response did not)."""
    from r4cosim.stability.verify import verify
    res, P, Pd, lc, info, path = _linear("simplified", gains={"Ki": Ki_model})
    v = verify(res, P, Pd, lc, info, path, None, {"Ki": 600.0}, 0.0, 0)
    assert v["agrees"] is False, v
    assert [q["name"] for q in v["probes"]] == ["reference", "integral"]
    assert v["probes"][0]["agrees"] and not v["probes"][1]["agrees"]


def test_verify_resolves_the_paper_pids_slow_pole():
    """The right model agrees, and the integral probe measures the deciding pole's decay."""
    r = st.analyze("pid", "simplified", theorem=False, margins=False, cross_check=False, verify=True)
    v = r["verification"]
    assert v["agrees"] is True and v["resolves"]["deciding_pole_resolved"], v
    assert 1 - v["growth_per_step"] == pytest.approx(1 - r["spectral_radius"], rel=1e-3)
    assert 1 - v["growth_per_step_linear"] == pytest.approx(1 - r["spectral_radius"], rel=1e-3)


@pytest.mark.parametrize("controller", ["pid", "adaptive"])
def test_verify_from_rest_on_highfidelity(controller):
    """All effects on (friction, quantizer, gravity, encoder offsets): the probes start from the
    rest (the host's controller holds tau*, checked), and the co-simulation agrees."""
    r = st.analyze(controller, "highfidelity", theorem=False, margins=False, cross_check=False, verify=True)
    v = r["verification"]
    assert v["rest"]["host_holds_the_rest"] and v["agrees"] is True, v
    assert v["resolves"]["deciding_pole_resolved"]
    if controller == "adaptive":     # no integral: its plate starts at the reference, and is held
        assert v["hold_steps"] > 0 and v["plate_at_probe_start_m"] < 0.05 * v["perturbation_m"][0]
    else:
        # about F*_z / Ki (12 N of weight at home over Ki = 600); the encoder offsets' rest error
        # times Kp takes a few per cent of F*, so the integral holds the rest
        assert v["rest"]["integral_preloaded"][2] == pytest.approx(12.0 / 600, rel=0.05)


# ------------------------------------------------------------------ the controller model (M4)

@pytest.mark.parametrize("plant", ["simplified", "highfidelity"])
@pytest.mark.parametrize("controller", ["pid", "adaptive"])
def test_linear_controller_matches_the_host_step(plant, controller):
    """Finite differences of the host's compiled controller step at rest against the linear
    controller's impulse response, lag by lag. On highfidelity the encoders read other angles at
    rest than the model's IK, so ec = H(q) (qd - q) moves with H too: a term the model once left
    out (6e-4 of the lag-0 gain)."""
    from r4cosim.stability.controller_check import check_controller
    P, info = st.linearize_plant(plant, st.HOME, return_info=True)
    lc = st.controller_model(controller, None, st.HOME, q0=info["q0"], tau0=info["tau0"])
    c = check_controller(controller, None, st.HOME, lc, info)
    assert c["agrees"] and c["host_holds_the_rest"] and c["max_rel_difference"] < 1e-5, c


def test_controller_check_catches_a_wrong_integral_gain():
    from r4cosim.stability.controller_check import check_controller
    P, info = st.linearize_plant("simplified", st.HOME, return_info=True)
    lc = st.controller_model("pid", {"Ki": 3000.0}, st.HOME, q0=info["q0"], tau0=info["tau0"])
    c = check_controller("pid", None, st.HOME, lc, info)
    assert not c["agrees"] and c["worst"]["lag"] >= 2      # the integral's lags, not the kick


def test_cross_check_says_what_it_covers():
    r = st.analyze("pid", "simplified", theorem=False, margins=False)
    assert "plant's linearization only" in r["cross_check"]["covers"]
    assert r["controller_check"]["agrees"]


# ------------------------------------------------------------------ Theorem 1's conclusion (M1-M3)

def test_residual_bound_where_condition_b_holds():
    """Kpc = 33000 N/m (condition (b) holds): the residual bound is eq. 39's ball times the
    level-set factor sqrt(lambda_max(P) / lambda_min(P)) of eq. 31's P, which is at least its
    value at the rest point, computed here directly."""
    from r4cosim.host.run import run
    from r4cosim.host import trajectories as trj
    from r4cosim.controllers.kinematics import cartesian_mass_matrix
    from r4cosim.stability import theorem
    tr = {"pick_and_place_0.08s": trj.pick_and_place(t_move=0.08)}
    cond = st.theorem1(Kp=33000.0, trajectories=tr)
    v = theorem.conclusion(cond, {k: run(x, "adaptive", gains={"Kp": 33000.0}) for k, x in tr.items()}, tr,
                           100.0)["pick_and_place_0.08s"]
    M = cartesian_mass_matrix(np.array(st.HOME), 0.625, 0.012)
    w = np.linalg.eigvalsh(np.block([[33000.0 * np.eye(3), 100.0 * M], [100.0 * M, M]]))
    assert w[0] > 0 and v["level_set_factor"] >= np.sqrt(w[-1] / w[0]) * (1 - 1e-9)
    assert v["residual_bound_m"] == pytest.approx(v["ball_radius_SI"] * v["level_set_factor"])
    assert v["holds"] is True and v["factor"] == pytest.approx(v["residual_bound_m"] / v["tracking_error_peak_m"])


def test_disturbance_beyond_eq1():
    """On the simplified plant (eq. 1 itself) the residual of eq. 19 along a run is the integration
    error, far below eq. 25's term; on the high-fidelity plant with gravity alone, held at home, it
    is the static force F* that holds the plate (from the linearization's own static solve)."""
    from r4cosim.host.run import run
    from r4cosim.host import trajectories as trj
    from r4cosim.host.trajectories import Trajectory
    from r4cosim.stability import theorem
    tr = trj.pick_and_place(t_move=0.08)
    d = theorem.disturbance(run(tr, "adaptive"), tr, 0.625, 0.012)
    beyond = np.linalg.norm(d["mechanics"] + d["drive"], axis=1)
    assert beyond.max() < 1e-3 * np.linalg.norm(d["d25"], axis=1).max()
    only_g = {"gravity_on": 1, "rod_forearms": 0, "friction_on": 0, "geometry_errors_on": 0, "drive_on": 0,
              "quantization_on": 0}
    n = 3000
    t = np.arange(n + 1) * st.H_S
    Xd = np.tile(st.HOME, (n + 1, 1))
    z = np.zeros_like(Xd)
    hold = Trajectory("hold", t, Xd, z, z.copy(), (0.2, t[-1]))
    r = run(hold, "adaptive", plant="highfidelity", params=only_g)
    from r4cosim.stability.analysis import _plant_mass
    from r4cosim.stability.common import resolve
    d = theorem.disturbance(r, hold, *_plant_mass(resolve("highfidelity"), only_g))
    P, info = st.linearize_plant("highfidelity", st.HOME, only_g, return_info=True)
    lc = st.controller_model("adaptive", X=st.HOME, q0=info["q0"], tau0=info["tau0"])
    F_static = np.linalg.norm(np.linalg.lstsq(lc.Hout, info["tau0"], rcond=None)[0])
    assert np.linalg.norm(d["mechanics"], axis=1).mean() == pytest.approx(F_static, rel=0.01)
