"""Cross-check of three implementations of the simplified R4 plant (paper eq. 1 + envelope).

1. the Modelica package R4 (``R4.SimplifiedPlant``), simulated by rumoca;
2. the C FMU ``R4Simplified``, stepped with fmpy;
3. an independent scipy ``solve_ivp`` integration of the same equations, written here from
   R4_PAPER.md / PLANT_CONTRACT.md (not from either implementation).

All three are driven by the same torques tau_i(t) = A_i sin(2 pi f_i t + phi_i) (a few N.m,
plate starting at rest near home) for 0.2 s, and their plate positions must agree within 1e-6 m.
Each pair has its own test, so a failure tells which implementation disagrees.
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

# ---- the experiment ---------------------------------------------------------------------------
STOP = 0.2  # s
GRID_DT = 1e-3  # s, comparison grid
AMP = np.array([3.0, -2.0, 2.5, 1.5])  # N.m
FREQ = np.array([4.0, 5.5, 7.0, 3.0])  # Hz
PHASE = np.array([0.3, 1.1, 2.0, -0.7])  # rad
M_PAYLOAD = 0.1  # kg
X_START = np.array([0.01, -0.02, -0.54])  # m, near home, so x_start is exercised too
TOL = 1e-6  # m, required agreement of plate positions

# FMU stepping. The FMU holds its inputs over each communication step (zero-order hold) while
# rumoca and scipy see the continuous torque. We step with H = 1e-5 s (h_internal = H, one RK4
# step per communication step) and sample the torque at the MIDDLE of each step, t_k + H/2.
# Why the sampling error is far below TOL: over one step the held value tau(t_k + H/2) differs
# from tau(t) by -tau'(t_mid)(t - t_mid) - tau''(t_mid)(t - t_mid)^2/2 - ...
#  * the mean of the first term over the step is zero, so the velocity error it leaves at the end
#    of a step is zero; its first moment leaves a position error of tau' H^3/12 per unit inertia
#    per step, i.e. at most T F' H^2 / (12 M) after T = 0.2 s. With F' <= |Jm^T| max|tau'|
#    ~ 3.5 m^-1 * 2 pi 7 Hz * 3 N.m ~ 460 N/s and an effective mass M >= 0.7 kg:
#    0.2 * 460 * 1e-10 / (12 * 0.7) ~ 1e-9 m.
#  * the second term has a nonzero mean tau'' H^2/24 ~ (2 pi 7)^2 * 3 * 1e-10 / 24 ~ 2.5e-8 N.m,
#    a relative torque error of ~1e-8, hence a position error ~1e-8 of the ~0.1 m excursion: 1e-9 m.
# Held at the start of the step instead (tau(t_k)), the error would be a delay of H/2, about
# |v| H/2 ~ 0.5 m/s * 5e-6 s ~ 2.5e-6 m: above TOL, hence the mid-step sample.
# RK4 with H = 1e-5 s has a global error of order (H * 30 /s)^4 * 0.1 m ~ 1e-17 m.
FMU_H = 1e-5

# ---- geometry and parameters (R4_PAPER.md, identified set; names as in the FMU) ----------------
RB, RTP, L_ARM, L_FORE = 0.135, 0.05, 0.2, 0.53
M_PLATE, M_FOREARM, I_ACT, I_ARM = 0.495, 0.065, 0.003, 0.009
TAU_PEAK, W_CORNER, W_MAX = 127.0, 275 * 2 * np.pi / 60, 550 * 2 * np.pi / 60
ALPHA = np.arange(4) * np.pi / 2
U = np.stack([np.cos(ALPHA), np.sin(ALPHA), np.zeros(4)], axis=1)  # (4, 3), rows u_i
EZ = np.array([0.0, 0.0, 1.0])


def torque(t):
    """Commanded torques at time(s) t, shape (..., 4)."""
    t = np.asarray(t, dtype=float)[..., None]
    return AMP * np.sin(2 * np.pi * FREQ * t + PHASE)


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


def _rhs(t, y):
    x, v = y[:3], y[3:]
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
    mtot = M_PLATE + 2 * M_FOREARM + M_PAYLOAD
    itot = I_ACT + I_ARM
    tau_app = _envelope(torque(t), w)
    a = np.linalg.solve(mtot * np.eye(3) + itot * jm.T @ jm, jm.T @ (tau_app - itot * jdv))
    return np.concatenate([v, a])


@pytest.fixture(scope="module")
def grid():
    return np.linspace(0.0, STOP, int(round(STOP / GRID_DT)) + 1)


@pytest.fixture(scope="module")
def scipy_x(grid):
    from scipy.integrate import solve_ivp

    sol = solve_ivp(
        _rhs, (0.0, STOP), np.concatenate([X_START, np.zeros(3)]), method="DOP853",
        t_eval=grid, rtol=1e-12, atol=1e-14,
    )
    assert sol.success, sol.message
    return sol.y[:3].T  # (n, 3)


@pytest.fixture(scope="module")
def rumoca_run(grid):
    src = wrapper_source(AMP, FREQ, PHASE, m_payload=M_PAYLOAD, parameters={"x_start": X_START})
    t0 = time.perf_counter()
    res = simulate_with_rumoca(src, STOP, dt=GRID_DT)  # tight rtol/atol by default
    elapsed = time.perf_counter() - t0
    assert np.allclose(res["time"], grid, atol=1e-12, rtol=0), "rumoca output grid differs"
    return res, elapsed


@pytest.fixture(scope="module")
def rumoca_x(rumoca_run):
    res, _ = rumoca_run
    return np.stack([res[f"plant.x[{k}]"] for k in (1, 2, 3)], axis=1)


@pytest.fixture(scope="module")
def fmu_x(grid, tmp_path_factory):
    try:
        from r4cosim.fmu.build import build_fmu
    except ImportError as exc:  # the C FMU is built by another part of the project
        pytest.skip(f"r4cosim.fmu.build not available ({exc})")
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    path = build_fmu("R4Simplified", out_dir=tmp_path_factory.mktemp("fmu"))
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = extract(str(path))
    fmu = FMU2Slave(
        guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="crosscheck",
    )
    vr_tau = [vr[f"tau[{i}]"] for i in range(1, 5)]
    vr_x = [vr[f"x[{k}]"] for k in range(1, 4)]
    n_steps = int(round(STOP / FMU_H))
    every = int(round(GRID_DT / FMU_H))
    out = np.empty((n_steps // every + 1, 3))
    fmu.instantiate()
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.setReal(
            [vr[f"x_start[{k}]"] for k in range(1, 4)] + [vr["h_internal"], vr["m_payload"]],
            list(X_START) + [FMU_H, M_PAYLOAD],
        )
        fmu.setReal(vr_tau, list(torque(0.5 * FMU_H)))
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        out[0] = fmu.getReal(vr_x)
        for k in range(n_steps):
            t = k * FMU_H
            fmu.setReal(vr_tau, list(torque(t + 0.5 * FMU_H)))  # mid-step sample, see FMU_H
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=FMU_H)
            if (k + 1) % every == 0:
                out[(k + 1) // every] = fmu.getReal(vr_x)
        fmu.terminate()
    finally:
        fmu.freeInstance()
    return out


def _maxdiff(a, b):
    return float(np.max(np.abs(a - b)))


def test_rumoca_home_kinematics(rumoca_run):
    """Sanity: rumoca's IK of the start position matches the spec's closed form (elbow out)."""
    res, _ = rumoca_run
    q0 = np.array([res[f"plant.q[{i}]"][0] for i in range(1, 5)])
    np.testing.assert_allclose(q0, _ik(X_START), atol=1e-12)
    np.testing.assert_allclose(_ik(np.array([0.0, 0.0, -0.55])), 0.4675, atol=5e-4)


def test_rumoca_vs_scipy(rumoca_x, scipy_x, rumoca_run):
    diff = _maxdiff(rumoca_x, scipy_x)
    print(f"max |x_rumoca - x_scipy| = {diff:.3e} m (rumoca {rumoca_run[1]:.3f} s)")
    assert np.max(np.abs(scipy_x - X_START)) > 1e-2, "the test motion is too small to be a check"
    assert diff < TOL


def test_fmu_vs_scipy(fmu_x, scipy_x):
    diff = _maxdiff(fmu_x, scipy_x)
    print(f"max |x_fmu - x_scipy| = {diff:.3e} m")
    assert diff < TOL


def test_rumoca_vs_fmu(rumoca_x, fmu_x):
    diff = _maxdiff(rumoca_x, fmu_x)
    print(f"max |x_rumoca - x_fmu| = {diff:.3e} m")
    assert diff < TOL
