"""Cross-check of three implementations of the simplified R4 plant (paper eq. 1 + envelope).

1. the Modelica package R4 (``R4.SimplifiedPlant``), simulated by rumoca;
2. the C FMU ``R4Simplified``, stepped with fmpy;
3. an independent scipy ``solve_ivp`` integration of the same equations, written here from
   the paper's equations and the plant contract (not from either implementation).

All three are driven by the same torques, tau_i(t) = tau0_i + A_i sin(2 pi f_i t + phi_i), in three
scenarios (small sinusoids for 0.2 s; large constant torques that run into the torque-speed
envelope; moderate constant torques that drive two arms onto their lower mechanical stops), and
their plate positions must agree within 1e-6 m. Each pair has its own test, so a
failure tells which implementation disagrees. Further tests: the Modelica outputs against the
spec's formulas, the Modelica interface against the C FMU's, and (only where OpenModelica's omc
is installed) the FMU exported by ``modelica/export_fmu.mos``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

pytestmark = pytest.mark.modelica

rumoca = pytest.importorskip(
    "rumoca", reason="the Modelica cross-check needs rumoca (pip install 'r4cosim[modelica]')"
)

from r4cosim.modelica import simulate_with_rumoca, wrapper_source  # noqa: E402

# ---- the experiments ---------------------------------------------------------------------------
# "sine": small sinusoidal torques about a start point near home (0.2 s, ~0.1 m of motion);
#         no clipping. x_start differs from home so that the parameter is exercised too.
# "envelope": large constant torques (80-100 N.m) for 14 ms: the arm speeds pass the corner
#         speed (28.8 rad/s) at about 6 ms and approach 550 rpm, so the torque-speed envelope
#         clips the torques (checked) inside the dynamics of all three implementations.
SCENARIOS = {
    "sine": dict(
        stop=0.2, amp=[3.0, -2.0, 2.5, 1.5], freq=[4.0, 5.5, 7.0, 3.0], phase=[0.3, 1.1, 2.0, -0.7],
        offset=[0.0, 0.0, 0.0, 0.0], m_payload=0.1, x_start=[0.01, -0.02, -0.54],
    ),
    "envelope": dict(
        stop=0.014, amp=[0.0, 0.0, 0.0, 0.0], freq=[1.0, 1.0, 1.0, 1.0], phase=[0.0, 0.0, 0.0, 0.0],
        offset=[100.0, 90.0, 100.0, 80.0], m_payload=0.0, x_start=[0.0, 0.0, -0.55],
    ),
    # "elbow_stops": constant torques for 0.15 s: the plate runs sideways and down until a leg's
    #         transmission angle reaches its elbow stop (70 ms), bounces, and an arm its stop;
    # "arm_stops": negative torques for 0.1 s: the plate is thrown up and every arm hits its upper
    #         stop (50 ms). The stops are a spring and a ramped damper that never pulls, in all
    #         three implementations. Their damper engages within microseconds of the onset, which a
    #         fixed-step RK4 resolves only with steps of about a microsecond: the FMU is stepped at
    #         fmu_h = 1e-6 s in these two (measured against scipy through the elbow impacts: 1.9e-4 m
    #         at 1e-4 s, 5.2e-6 m at 1e-5 s, 4.7e-7 m at 1e-6 s).
    "elbow_stops": dict(
        stop=0.15, amp=[0.0, 0.0, 0.0, 0.0], freq=[1.0, 1.0, 1.0, 1.0], phase=[0.0, 0.0, 0.0, 0.0],
        offset=[12.0, 8.0, -4.0, 10.0], m_payload=0.0, x_start=[0.0, 0.0, -0.55], fmu_h=1e-6,
    ),
    "arm_stops": dict(
        stop=0.1, amp=[0.0, 0.0, 0.0, 0.0], freq=[1.0, 1.0, 1.0, 1.0], phase=[0.0, 0.0, 0.0, 0.0],
        offset=[-15.0, -10.0, -15.0, -5.0], m_payload=0.0, x_start=[0.0, 0.0, -0.55], fmu_h=1e-6,
    ),
}
GRID_DT = 1e-3  # s, comparison grid
TOL = 1e-6  # m, required agreement of plate positions

# FMU stepping. The FMU holds its inputs over each communication step (zero-order hold) while
# rumoca and scipy see the continuous torque. We step with H = 1e-5 s (h_internal = H, one RK4
# step per communication step) and sample the torque at the MIDDLE of each step, t_k + H/2.
# Why the sampling error is far below TOL (sine case; the envelope case has constant commands):
# over one step the held value tau(t_mid) differs from tau(t) by
# -tau'(t_mid)(t - t_mid) - tau''(t_mid)(t - t_mid)^2/2 - ...
#  * the first term has zero mean over the step, so it leaves no velocity error at the end of a
#    step; its first moment leaves a position error of F' H^3/(12 M) per step, at most
#    T F' H^2 / (12 M) after T = 0.2 s. With F' <= |Jm^T| max|tau'| ~ 3.5 m^-1 * 2 pi 7 Hz *
#    3 N.m ~ 460 N/s and an effective mass M >= 0.7 kg: 0.2 * 460 * 1e-10 / 8.4 ~ 1e-9 m;
#  * the second term has a mean tau'' H^2/24 ~ (2 pi 7)^2 * 3 * 1e-10 / 24 ~ 2.5e-8 N.m, a
#    relative torque error ~1e-8, hence ~1e-8 of the ~0.1 m excursion: ~1e-9 m.
# Held at the start of the step instead (tau(t_k)), the error would be a delay of H/2, about
# |v| H/2 ~ 1.3 m/s * 5e-6 s ~ 7e-6 m: above TOL, hence the mid-step sample.
# Measured against scipy (sine case), max position error, mid-step / start-of-step sample:
# H = 1e-4: 3.0e-8 / 6.8e-5 m; 2e-5: 1.2e-9 / 1.4e-5 m; 1e-5: 3.0e-10 / 6.8e-6 m;
# 5e-6: 7.4e-11 / 3.4e-6 m: O(H^2) and O(H) as argued.
# RK4 with H = 1e-5 s: global error of order (H * 30 /s)^4 * 0.1 m, negligible, plus O(H^2)
# local errors at the envelope's corner (one step), ~1e-10 m.
FMU_H = 1e-5

# ---- geometry and parameters (the paper's identified set; names as in the FMU) ----------------
RB, RTP, L_ARM, L_FORE = 0.135, 0.05, 0.2, 0.53
M_PLATE, M_FOREARM, I_ACT, I_ARM = 0.495, 0.065, 0.003, 0.009
TAU_PEAK, W_CORNER, W_MAX = 127.0, 275 * 2 * np.pi / 60, 550 * 2 * np.pi / 60
Q_STOP_MIN, Q_STOP_MAX = np.radians(-20.0), np.radians(110.0)      # the arms' stops (fmu/README.md)
K_STOP, D_STOP, RAMP_STOP = 2.0e4, 15.0, 1.0e-4
BETA_STOP = np.radians(15.0)                                        # the elbows' stops, same k, d, ramp
ALPHA = np.arange(4) * np.pi / 2
U = np.stack([np.cos(ALPHA), np.sin(ALPHA), np.zeros(4)], axis=1)  # (4, 3), rows u_i
EZ = np.array([0.0, 0.0, 1.0])


def torque(sc, t):
    """Commanded torques of scenario sc at time(s) t, shape (..., 4)."""
    t = np.asarray(t, dtype=float)[..., None]
    amp, freq, phase, off = (np.asarray(sc[k]) for k in ("amp", "freq", "phase", "offset"))
    return off + amp * np.sin(2 * np.pi * freq * t + phase)


# ---- independent reference: the equations of the spec, integrated by scipy ---------------------
def _ik(x):
    p = x[None, :] + (RTP - RB) * U  # (4, 3)
    e = np.einsum("ij,ij->i", p, U)
    f = -p[:, 2]
    g = (np.einsum("ij,ij->i", p, p) + L_ARM**2 - L_FORE**2) / (2 * L_ARM)
    return np.arctan2(f, e) - np.arccos(g / np.hypot(e, f))


def _envelope(tau, w):
    motoring = tau * w > 0
    wa = np.abs(w)
    falling = np.clip((W_MAX - wa) / (W_MAX - W_CORNER), 0.0, 1.0)
    avail = np.where(motoring, TAU_PEAK * np.where(wa <= W_CORNER, 1.0, falling), TAU_PEAK)
    return np.clip(tau, -avail, avail)


def _stop(q, w):
    """Torque of the arms' stops: beyond a stop by p, f = k p + d min(1, p / ramp) dp/dt >= 0 pushes back."""
    p_low, p_up = q - Q_STOP_MAX, Q_STOP_MIN - q
    f_low = np.maximum(0.0, K_STOP * p_low + D_STOP * np.minimum(1.0, p_low / RAMP_STOP) * w)
    f_up = np.maximum(0.0, K_STOP * p_up - D_STOP * np.minimum(1.0, p_up / RAMP_STOP) * w)
    return np.where(p_low > 0, -f_low, np.where(p_up > 0, f_up, 0.0))


def _elbow(d, r, ss, jm, v):
    """Plate force of the elbow stops: for each leg with transmission angle beta = asin(|d.r| / (l L))
    below beta_stop, f = k p + d min(1, p / ramp) dp/dt >= 0 (p = beta_stop - beta) along dbeta/dx,
    dbeta/dx = sign(d.r) (r + J (s.d - l^2)) / (l L cos beta)."""
    force = np.zeros(3)
    for i in range(4):
        D = d[i] @ r[i]
        mu = abs(D) / (L_ARM * L_FORE)
        if mu >= np.sin(BETA_STOP):
            continue
        beta = np.arcsin(mu)
        g = np.sign(D) * (r[i] + jm[i] * (ss[i] @ d[i] - L_ARM ** 2)) / (L_ARM * L_FORE * np.cos(beta))
        p = BETA_STOP - beta
        force += max(0.0, K_STOP * p + D_STOP * min(1.0, p / RAMP_STOP) * -(g @ v)) * g
    return force


def _plant(x, v, tau, m_payload):
    """The simplified plant's outputs at state (x, v) under commanded torques tau."""
    q = _ik(x)
    c, s = np.cos(q)[:, None], np.sin(q)[:, None]
    d = x[None, :] + (RTP - RB) * U - L_ARM * (c * U - s * EZ)  # B_i - A_i
    r = L_ARM * (-s * U - c * EZ)  # dA_i/dq_i
    ss = L_ARM * (-c * U + s * EZ)  # d2A_i/dq_i2
    dr = np.einsum("ij,ij->i", d, r)
    jm = d / dr[:, None]
    w = jm @ v
    dd = v[None, :] - r * w[:, None]
    jdv = (np.einsum("ij,ij->i", dd, dd) - np.einsum("ij,ij->i", d, ss) * w**2) / dr
    mtot = M_PLATE + 2 * M_FOREARM + m_payload
    itot = I_ACT + I_ARM
    tau_app = _envelope(np.asarray(tau, dtype=float), w)
    tau_stop = _stop(q, w)
    a = np.linalg.solve(mtot * np.eye(3) + itot * jm.T @ jm,
                        jm.T @ (tau_app + tau_stop - itot * jdv) + _elbow(d, r, ss, jm, v))
    return {"q": q, "w": w, "a": a, "tau_applied": tau_app, "tau_stop": tau_stop}


def _rhs(t, y, sc):
    return np.concatenate([y[3:], _plant(y[:3], y[3:], torque(sc, t), sc["m_payload"])["a"]])


@pytest.fixture(scope="module", params=sorted(SCENARIOS))
def scenario(request):
    sc = dict(SCENARIOS[request.param], name=request.param)
    sc["grid"] = np.linspace(0.0, sc["stop"], int(round(sc["stop"] / GRID_DT)) + 1)
    return sc


@pytest.fixture(scope="module")
def scipy_x(scenario):
    from scipy.integrate import solve_ivp

    sol = solve_ivp(
        _rhs, (0.0, scenario["stop"]), np.concatenate([scenario["x_start"], np.zeros(3)]),
        method="DOP853", t_eval=scenario["grid"], rtol=1e-12, atol=1e-14, args=(scenario,),
    )
    assert sol.success, sol.message
    return sol.y[:3].T  # (n, 3)


@pytest.fixture(scope="module")
def rumoca_run(scenario):
    src = wrapper_source(
        scenario["amp"], scenario["freq"], scenario["phase"], offsets=scenario["offset"],
        m_payload=scenario["m_payload"], parameters={"x_start": scenario["x_start"]},
    )
    t0 = time.perf_counter()
    res = simulate_with_rumoca(src, scenario["stop"], dt=GRID_DT)  # tight rtol/atol by default
    elapsed = time.perf_counter() - t0
    assert np.allclose(res["time"], scenario["grid"], atol=1e-12, rtol=0), "rumoca's grid differs"
    return res, elapsed


@pytest.fixture(scope="module")
def rumoca_x(rumoca_run):
    res, _ = rumoca_run
    return np.stack([res[f"plant.x[{k}]"] for k in (1, 2, 3)], axis=1)


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory):
    try:
        from r4cosim.fmu.build import build_fmu
    except ImportError as exc:  # the C FMU is built by another part of the project
        pytest.skip(f"r4cosim.fmu.build not available ({exc})")
    return build_fmu("R4Simplified", out_dir=tmp_path_factory.getbasetemp() / "fmu")


@pytest.fixture(scope="module")
def fmu_x(scenario, fmu_path):
    from r4cosim.fmu.testing import open_loop
    h = scenario.get("fmu_h", FMU_H)
    n_steps = int(round(scenario["stop"] / h))
    # all commands at once: tau at the middle of each communication step (see FMU_H)
    taus = torque(scenario, (np.arange(n_steps) + 0.5) * h)
    reals = {**{f"x_start[{k}]": scenario["x_start"][k - 1] for k in range(1, 4)},
             "h_internal": h, "m_payload": scenario["m_payload"]}
    return open_loop(fmu_path, taus, h, [f"x[{k}]" for k in range(1, 4)], reals=reals,
                     every=int(round(GRID_DT / h)), name="crosscheck")


def _maxdiff(a, b):
    return float(np.max(np.abs(a - b)))


def test_rumoca_home_kinematics(rumoca_run, scenario):
    """Sanity: rumoca's IK of the start position matches the spec's closed form (elbow out)."""
    res, _ = rumoca_run
    q0 = np.array([res[f"plant.q[{i}]"][0] for i in range(1, 5)])
    np.testing.assert_allclose(q0, _ik(np.asarray(scenario["x_start"])), atol=1e-12)
    np.testing.assert_allclose(_ik(np.array([0.0, 0.0, -0.55])), 0.4675, atol=5e-4)


def test_rumoca_envelope_active(rumoca_run, scenario):
    """The envelope case must clip (else it checks nothing), the sine case must not."""
    res, _ = rumoca_run
    cut = max(
        float(np.max(np.abs(res[f"plant.tau[{i}]"] - res[f"plant.tau_applied[{i}]"])))
        for i in range(1, 5)
    )
    w_peak = max(float(np.max(np.abs(res[f"plant.w[{i}]"]))) for i in range(1, 5))
    print(f"[{scenario['name']}] peak |w| = {w_peak:.2f} rad/s, max clipped torque = {cut:.2f} N.m")
    if scenario["name"] == "envelope":
        assert w_peak > W_CORNER and cut > 20.0
    else:
        assert cut == 0.0


def test_rumoca_stops_active(rumoca_run, scenario):
    """The stops cases must hit their stops (else they check nothing), the others must not."""
    res, _ = rumoca_run
    arm = max(float(np.max(np.abs(res[f"plant.tau_stop[{i}]"]))) for i in range(1, 5))
    elbow = max(float(np.max(np.abs(res[f"plant.F_elbow[{i},{k}]"]))) for i in range(1, 5) for k in (1, 2, 3))
    if scenario["name"] == "arm_stops":
        assert arm > 20.0
    elif scenario["name"] == "elbow_stops":                 # (an arm reaches its stop there too)
        assert elbow > 20.0
    else:
        assert arm == 0.0 and elbow == 0.0


def test_rumoca_vs_scipy(rumoca_x, scipy_x, rumoca_run, scenario):
    diff = _maxdiff(rumoca_x, scipy_x)
    print(f"[{scenario['name']}] max |x_rumoca - x_scipy| = {diff:.3e} m "
          f"(rumoca compile+simulate {rumoca_run[1]:.3f} s)")
    assert np.max(np.abs(scipy_x - scipy_x[0])) > 1e-2, "the test motion is too small to check"
    assert diff < TOL


def test_fmu_vs_scipy(fmu_x, scipy_x, scenario):
    diff = _maxdiff(fmu_x, scipy_x)
    print(f"[{scenario['name']}] max |x_fmu - x_scipy| = {diff:.3e} m")
    assert diff < TOL


def test_rumoca_vs_fmu(rumoca_x, fmu_x, scenario):
    diff = _maxdiff(rumoca_x, fmu_x)
    print(f"[{scenario['name']}] max |x_rumoca - x_fmu| = {diff:.3e} m")
    assert diff < TOL


def test_interface_matches_fmu(fmu_path):
    """Every input, output and parameter of R4.SimplifiedPlant exists in the C FMU with the same
    causality, unit and default; the FMU may offer more (e.g. h_internal, n_clipped)."""
    from fmpy import read_model_description

    from r4cosim.modelica import plant_interface

    mo = plant_interface()
    fmu_vars = {v.name: v for v in read_model_description(str(fmu_path)).modelVariables}
    problems = []
    for name, spec in mo.items():
        var = fmu_vars.get(name)
        if var is None:
            problems.append(f"{name}: missing in the FMU")
            continue
        if var.causality != spec["causality"]:
            problems.append(
                f"{name}: causality {var.causality} in the FMU, {spec['causality']} in Modelica"
            )
        unit = var.unit or (var.declaredType.unit if var.declaredType is not None else None)
        if unit != spec["unit"]:
            problems.append(f"{name}: unit {unit!r} in the FMU, {spec['unit']!r} in Modelica")
        start = spec["start"]
        if start is not None and (var.start is None or abs(float(var.start) - start) > 1e-15):
            problems.append(f"{name}: default {var.start} in the FMU, {start} in Modelica")
    assert not problems, "\n".join(problems)
    # array defaults (not reported by rumoca): x_start, seen as the initial plate position
    res = simulate_with_rumoca(wrapper_source([0.0] * 4, [1.0] * 4, [0.0] * 4), 1e-3, dt=1e-3)
    x0_mo = [res[f"plant.x[{k}]"][0] for k in (1, 2, 3)]
    x0_fmu = [float(fmu_vars[f"x_start[{k}]"].start) for k in (1, 2, 3)]
    assert x0_mo == pytest.approx(x0_fmu, abs=1e-15) == [0.0, 0.0, -0.55]


def test_rumoca_outputs_match_reference(rumoca_run, scenario):
    """q, w, a and tau_applied of the Modelica plant along its own trajectory equal the spec's
    formulas evaluated at its states (checks the output equations, not only the positions)."""
    res, _ = rumoca_run
    worst = 0.0
    for k, t in enumerate(res["time"]):
        x = np.array([res[f"plant.x[{j}]"][k] for j in (1, 2, 3)])
        v = np.array([res[f"plant.v[{j}]"][k] for j in (1, 2, 3)])
        ref = _plant(x, v, torque(scenario, t), scenario["m_payload"])
        for name, n in (("q", 4), ("w", 4), ("a", 3), ("tau_applied", 4), ("tau_stop", 4)):
            got = np.array([res[f"plant.{name}[{j}]"][k] for j in range(1, n + 1)])
            err = np.max(np.abs(got - ref[name]) / (1.0 + np.abs(ref[name])))
            worst = max(worst, float(err))
    print(f"[{scenario['name']}] worst relative output error {worst:.2e}")
    assert worst < 1e-9


# ---- the FMU exported by OpenModelica (export_fmu.mos); skipped where omc is not installed ----
@pytest.fixture(scope="module")
def om_fmu(tmp_path_factory):
    from r4cosim.modelica import export_fmu_with_openmodelica, find_omc

    if find_omc() is None:
        pytest.skip("OpenModelica (omc) not installed: the export_fmu.mos export is not checked")
    return export_fmu_with_openmodelica(tmp_path_factory.mktemp("om"))


def test_om_fmu_interface(om_fmu):
    """The OpenModelica FMU offers every variable of R4.SimplifiedPlant with its causality."""
    from fmpy import read_model_description

    from r4cosim.modelica import plant_interface

    md = read_model_description(str(om_fmu))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    fmu_vars = {v.name: v for v in md.modelVariables}
    problems = [
        f"{name}: {'missing' if name not in fmu_vars else fmu_vars[name].causality}"
        for name, spec in plant_interface().items()
        if name not in fmu_vars or fmu_vars[name].causality != spec["causality"]
    ]
    assert not problems, "\n".join(problems)


def test_om_fmu_derivatives_match_reference(om_fmu):
    """Model-exchange side of the OpenModelica FMU: outputs and derivatives at random states
    (some beyond the corner speed, so the envelope clips) equal the spec's formulas."""
    import ctypes

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Model

    md = read_model_description(str(om_fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    states = [d.variable.derivative.name for d in md.derivatives]
    assert sorted(states) == sorted([f"x[{k}]" for k in (1, 2, 3)] + [f"v[{k}]" for k in (1, 2, 3)])
    fmu = FMU2Model(guid=md.guid, unzipDirectory=extract(str(om_fmu)),
                    modelIdentifier=md.modelExchange.modelIdentifier, instanceName="om_me")
    rng = np.random.default_rng(4)
    nx = len(states)
    xs = np.zeros(nx)
    dxs = np.zeros(nx)
    p_x = xs.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
    p_dx = dxs.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
    fmu.instantiate()
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        for _ in range(100):  # event iteration at the initial time (FMI 2 event mode)
            if not fmu.newDiscreteStates()[0]:
                break
        fmu.enterContinuousTimeMode()
        worst = 0.0
        for _ in range(40):
            x = np.array([0.0, 0.0, -0.55]) + rng.uniform(-0.05, 0.05, 3)
            v = rng.uniform(-10.0, 10.0, 3)
            tau = rng.uniform(-120.0, 120.0, 4)
            m_payload = rng.uniform(0.0, 0.3)
            val = {f"x[{k}]": x[k - 1] for k in (1, 2, 3)}
            val |= {f"v[{k}]": v[k - 1] for k in (1, 2, 3)}
            xs[:] = [val[name] for name in states]
            fmu.setTime(0.0)
            fmu.setReal([vr[f"tau[{i}]"] for i in range(1, 5)] + [vr["m_payload"]],
                        list(tau) + [m_payload])
            fmu.setContinuousStates(p_x, nx)
            fmu.getDerivatives(p_dx, nx)
            ref = _plant(x, v, tau, m_payload)
            ref_der = {f"x[{k}]": v[k - 1] for k in (1, 2, 3)}  # der(x) = v, der(v) = a
            ref_der |= {f"v[{k}]": ref["a"][k - 1] for k in (1, 2, 3)}
            errs = [abs(dxs[j] - ref_der[name]) / (1 + abs(ref_der[name]))
                    for j, name in enumerate(states)]
            for name, n in (("q", 4), ("w", 4), ("a", 3), ("tau_applied", 4), ("tau_stop", 4)):
                got = np.array(fmu.getReal([vr[f"{name}[{j}]"] for j in range(1, n + 1)]))
                errs.extend(np.abs(got - ref[name]) / (1 + np.abs(ref[name])))
            worst = max(worst, float(max(errs)))
        fmu.terminate()
    finally:
        fmu.freeInstance()
    print(f"OpenModelica FMU: worst relative error of derivatives/outputs {worst:.2e}")
    assert worst < 1e-9


def test_om_fmu_cosimulation_vs_scipy(om_fmu):
    """Co-simulation side (CVODE inside, selected by export_fmu.mos), sine case, 1e-4 s steps
    with mid-step torque samples (ZOH error ~3e-8 m, see FMU_H); the bound 1e-5 m leaves room
    for CVODE's own tolerance, which the OpenModelica FMU chooses."""
    sc = dict(SCENARIOS["sine"])
    grid = np.linspace(0.0, sc["stop"], int(round(sc["stop"] / GRID_DT)) + 1)
    from scipy.integrate import solve_ivp

    ref = solve_ivp(_rhs, (0.0, sc["stop"]), np.concatenate([sc["x_start"], np.zeros(3)]),
                    method="DOP853", t_eval=grid, rtol=1e-12, atol=1e-14, args=(sc,)).y[:3].T
    from r4cosim.fmu.testing import open_loop
    h = 1e-4
    n_steps = int(round(sc["stop"] / h))
    taus = torque(sc, (np.arange(n_steps) + 0.5) * h)
    reals = {**{f"x_start[{k}]": sc["x_start"][k - 1] for k in (1, 2, 3)}, "m_payload": sc["m_payload"]}
    out = open_loop(om_fmu, taus, h, [f"x[{k}]" for k in (1, 2, 3)], reals=reals,
                    every=int(round(GRID_DT / h)), stop_time=sc["stop"], name="om_cs")
    diff = _maxdiff(out, ref)
    print(f"max |x_om_fmu - x_scipy| = {diff:.3e} m")
    assert diff < 1e-5
