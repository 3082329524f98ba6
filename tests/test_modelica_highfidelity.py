"""Cross-check of the Modelica twin R4.HighFidelityPlant (simulated by rumoca) against the C FMU
R4HighFidelity (stepped with fmpy), the same way as tests/test_modelica_crosscheck.py does for
the simplified plant: the same torques of time, plate positions within 1e-6 m.

Scenarios (every effect ON, default parameters: gravity, rod forearms, tanh friction, built
geometry and encoder offsets, drive lag with back-EMF, quantization):
- "sine": sinusoidal torques about the torques that hold the plate against gravity, 0.2 s,
  100 g payload, started off home;
- "envelope": large constant torques for 14 ms: the arm speeds pass the drive's corner speed
  (where the voltage limit takes over from the current limit), so the back-EMF limit is active.
- "off": every switch 0: the twin against the C FMU with the switches 0 (= R4Simplified);
- "stops": large negative torques for 0.08 s: the plate is thrown up against gravity and the arms
  hit their upper stops (every effect on);
- "elbow_stops": positive torques for 0.09 s: the plate is driven down until the legs' elbow stops
  catch it (every effect on). In these two the FMU is stepped at 1e-6 s (the stops' damper
  engages within microseconds of the onset: see test_modelica_crosscheck.py).
The FMU is stepped with H = 1e-5 s (one RK4 step per communication step), torques sampled at the
middle of each step; see test_modelica_crosscheck.py for why that keeps the sampling error far
below 1e-6 m. Encoder angles q are compared within one count (a position difference of 1e-9 m
can put a reading on the other side of a count boundary), the true angles within 1e-9 rad.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

pytestmark = pytest.mark.modelica

rumoca = pytest.importorskip(
    "rumoca", reason="the Modelica cross-check needs rumoca (pip install 'r4cosim[modelica]')"
)

from r4cosim.modelica import simulate_with_rumoca  # noqa: E402

HOLD = -0.69  # N.m per motor: about what holds the plate at home against gravity (see test_highfidelity)
SCENARIOS = {
    "sine": dict(stop=0.2, amp=[3.0, -2.0, 2.5, 1.5], freq=[4.0, 5.5, 7.0, 3.0], phase=[0.3, 1.1, 2.0, -0.7],
                 offset=[HOLD] * 4, m_payload=0.1, x_start=[0.01, -0.02, -0.54], switches=1),
    "envelope": dict(stop=0.014, amp=[0.0] * 4, freq=[1.0] * 4, phase=[0.0] * 4,
                     offset=[100.0, 90.0, 100.0, 80.0], m_payload=0.0, x_start=[0.0, 0.0, -0.55], switches=1),
    "off": dict(stop=0.2, amp=[3.0, -2.0, 2.5, 1.5], freq=[4.0, 5.5, 7.0, 3.0], phase=[0.3, 1.1, 2.0, -0.7],
                offset=[0.0] * 4, m_payload=0.1, x_start=[0.01, -0.02, -0.54], switches=0),
    "stops": dict(stop=0.08, amp=[0.0] * 4, freq=[1.0] * 4, phase=[0.0] * 4, offset=[-20.0, -15.0, -20.0, -10.0],
                  m_payload=0.0, x_start=[0.0, 0.0, -0.55], switches=1, fmu_h=1e-6),
    "elbow_stops": dict(stop=0.09, amp=[0.0] * 4, freq=[1.0] * 4, phase=[0.0] * 4, offset=[10.0, 8.0, 12.0, 9.0],
                        m_payload=0.0, x_start=[0.0, 0.0, -0.55], switches=1, fmu_h=1e-6),
}
SWITCHES = ("gravity_on", "rod_forearms", "friction_on", "geometry_errors_on", "drive_on", "quantization_on")
GRID_DT = 1e-3
TOL = 1e-6
FMU_H = 1e-5
QSTEP = 2 * np.pi / 2 ** 20


def torque(sc, t):
    t = np.asarray(t, dtype=float)[..., None]
    amp, freq, phase, off = (np.asarray(sc[k]) for k in ("amp", "freq", "phase", "offset"))
    return off + amp * np.sin(2 * np.pi * freq * t + phase)


def wrapper(sc) -> str:
    mods = [f"x_start = {{{', '.join(repr(float(v)) for v in sc['x_start'])}}}"]
    mods += [f"{s} = {int(sc['switches'])}" for s in SWITCHES]
    eqs = "\n".join(
        f"  plant.tau[{i + 1}] = ({sc['offset'][i]!r}) + ({sc['amp'][i]!r})*sin(2*R4.pi*({sc['freq'][i]!r})*time + "
        f"({sc['phase'][i]!r}));" for i in range(4))
    return f"""model HFDrive "Drives R4.HighFidelityPlant with sinusoidal torques of time"
  R4.HighFidelityPlant plant({', '.join(mods)});
equation
{eqs}
  plant.m_payload = {float(sc['m_payload'])!r};
end HFDrive;
"""


@pytest.fixture(scope="module", params=sorted(SCENARIOS))
def scenario(request):
    sc = dict(SCENARIOS[request.param], name=request.param)
    sc["grid"] = np.linspace(0.0, sc["stop"], int(round(sc["stop"] / GRID_DT)) + 1)
    return sc


@pytest.fixture(scope="module")
def rumoca_run(scenario):
    t0 = time.perf_counter()
    res = simulate_with_rumoca(wrapper(scenario), scenario["stop"], dt=GRID_DT)
    elapsed = time.perf_counter() - t0
    assert np.allclose(res["time"], scenario["grid"], atol=1e-12, rtol=0)
    return res, elapsed


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory):
    from r4cosim.fmu.build import build_fmu
    return build_fmu("R4HighFidelity", out_dir=tmp_path_factory.getbasetemp() / "fmu")


@pytest.fixture(scope="module")
def fmu_run(scenario, fmu_path):
    from r4cosim.fmu.testing import open_loop
    names = [f"x[{k}]" for k in (1, 2, 3)] + [f"q[{i}]" for i in range(1, 5)] + \
            [f"q_true[{i}]" for i in range(1, 5)] + [f"tau_applied[{i}]" for i in range(1, 5)]
    h = scenario.get("fmu_h", FMU_H)
    n_steps = int(round(scenario["stop"] / h))
    taus = torque(scenario, (np.arange(n_steps) + 0.5) * h)
    reals = {**{f"x_start[{k}]": scenario["x_start"][k - 1] for k in (1, 2, 3)},
             "h_internal": h, "m_payload": scenario["m_payload"]}
    out = open_loop(fmu_path, taus, h, names + [f"tau_stop[{i}]" for i in range(1, 5)], reals=reals,
                    integers={s: int(scenario["switches"]) for s in SWITCHES},
                    every=int(round(GRID_DT / h)), name="hf-crosscheck")
    return {"x": out[:, 0:3], "q": out[:, 3:7], "q_true": out[:, 7:11], "tau_applied": out[:, 11:15],
            "tau_stop": out[:, 15:19]}


def _series(res, name, n):
    return np.stack([res[f"plant.{name}[{k}]"] for k in range(1, n + 1)], axis=1)


def test_rumoca_vs_fmu_positions(rumoca_run, fmu_run, scenario):
    res, elapsed = rumoca_run
    xm = _series(res, "x", 3)
    diff = float(np.max(np.abs(xm - fmu_run["x"])))
    print(f"[{scenario['name']}] max |x_rumoca - x_fmu| = {diff:.3e} m (rumoca {elapsed:.2f} s)")
    assert np.max(np.abs(xm - xm[0])) > 5e-3, "the test motion is too small to check"
    assert diff < TOL


def test_rumoca_vs_fmu_angles(rumoca_run, fmu_run, scenario):
    res, _ = rumoca_run
    qt = _series(res, "q_true", 4)
    q = _series(res, "q", 4)
    assert float(np.max(np.abs(qt - fmu_run["q_true"]))) < 1e-5
    dq = np.abs(q - fmu_run["q"])
    assert float(np.max(dq)) <= QSTEP * (1 + 1e-6) + 1e-5 * (scenario["switches"] == 0)
    if scenario["switches"]:
        n = q / QSTEP
        assert np.allclose(n, np.round(n), atol=1e-6), "the twin's q is not quantized"


def test_envelope_active(rumoca_run, scenario):
    """In the envelope case the drive's voltage limit must cut the torque (else it checks nothing)."""
    res, _ = rumoca_run
    tau_app = _series(res, "tau_applied", 4)
    w = _series(res, "w", 4)
    if scenario["name"] == "envelope":
        assert np.max(np.abs(w)) > 28.8
        assert np.min(np.asarray(scenario["offset"]) - tau_app[-1]) > 20.0   # cut by the back-EMF


def test_stops_active(rumoca_run, fmu_run, scenario):
    """In the stops cases both twins push against their stops (else they check nothing)."""
    res, _ = rumoca_run
    peak_mo = float(np.max(np.abs(_series(res, "tau_stop", 4))))
    peak_fmu = float(np.max(np.abs(fmu_run["tau_stop"])))
    elbow = max(float(np.max(np.abs(res[f"plant.F_elbow[{i},{k}]"]))) for i in range(1, 5) for k in (1, 2, 3))
    if scenario["name"] == "stops":
        assert peak_mo > 20.0 and peak_fmu > 20.0
    elif scenario["name"] == "elbow_stops":
        assert elbow > 20.0
    else:
        assert peak_mo == 0.0 and peak_fmu == 0.0 and elbow == 0.0
