"""Physics of the R4Simplified FMU against independent references: inverse kinematics by root
finding on |B - A| = L, Jm by finite differences of that IK, eq. 1 written again in numpy, the
power balance, the envelope, ME against CS, and FMU states."""

import ctypes
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from r4cosim.fmu.testing import TAU, Q, W, X, V, A, TA, XS  # the contract's variable names
from r4cosim.fmu.build import build_fmu
from r4cosim.fmu.testing import open_instance

RB, RTP, L_ARM, L_FORE = 0.135, 0.05, 0.2, 0.53
MTOT0, ITOT = 0.495 + 2 * 0.065, 0.003 + 0.009
TAU_PEAK, W_CORNER, W_MAX = 127.0, 275 * math.pi / 30, 550 * math.pi / 30


@pytest.fixture(scope="session")
def fmu(tmp_path_factory):
    return build_fmu(out_dir=tmp_path_factory.getbasetemp() / "fmu")


# ---------------------------------------------------------------- independent reference

def _u(i):
    a = i * math.pi / 2
    return np.array([math.cos(a), math.sin(a), 0.0])


def ref_ik(x, rb=RB, rtp=RTP, l_arm=L_ARM, l_fore=L_FORE):
    """Arm angles by root finding on |B_i - A_i(q)|^2 - L^2; elbow-out = the root whose elbow is
    farther from the axis (larger cos q). None if a leg cannot reach."""
    x = np.asarray(x, float)
    q = []
    for i in range(4):
        u = _u(i)
        B = x + rtp * u

        def f(qq):
            Aq = rb * u + l_arm * (math.cos(qq) * u - math.sin(qq) * np.array([0, 0, 1.0]))
            return float(np.sum((B - Aq) ** 2) - l_fore ** 2)

        grid = np.linspace(-math.pi, math.pi, 721)
        vals = [f(g) for g in grid]
        roots = [brentq(f, grid[k], grid[k + 1], xtol=1e-15, rtol=1e-15)
                 for k in range(len(grid) - 1) if vals[k] * vals[k + 1] < 0]
        if not roots:
            return None
        q.append(max(roots, key=math.cos))
    return np.array(q)


def ref_jm(x, eps=1e-6):
    x = np.asarray(x, float)
    cols = [(ref_ik(x + eps * e) - ref_ik(x - eps * e)) / (2 * eps) for e in np.eye(3)]
    return np.array(cols).T


def ref_envelope(tau, w):
    avail = TAU_PEAK
    if tau * w > 0:
        aw = abs(w)
        avail = TAU_PEAK if aw <= W_CORNER else (TAU_PEAK * (W_MAX - aw) / (W_MAX - W_CORNER) if aw < W_MAX else 0.0)
    return max(-avail, min(avail, tau))


def ref_accel(x, v, tau, m_payload=0.0, eps=1e-5):
    """Eq. 1 with Jm from the IK above and Jm_dot v = d/dt(Jm(x + t v)) v by central differences."""
    x, v = np.asarray(x, float), np.asarray(v, float)
    J = ref_jm(x)
    w = J @ v
    ta = np.array([ref_envelope(t, wi) for t, wi in zip(tau, w)])
    jdv = (ref_jm(x + eps * v) - ref_jm(x - eps * v)) @ v / (2 * eps)
    M = (MTOT0 + m_payload) * np.eye(3) + ITOT * J.T @ J
    return np.linalg.solve(M, J.T @ (ta - ITOT * jdv)), ta


def _set_states(m, x, v):
    m.fmu.setContinuousStates((ctypes.c_double * 6)(*x, *v), 6)


def _derivatives(m):
    buf = (ctypes.c_double * 6)()
    m.fmu.getDerivatives(buf, 6)
    return np.array(buf)


# ---------------------------------------------------------------- kinematics

def test_home_configuration(fmu):
    s = open_instance(fmu)
    q = np.array(s.get(*Q))
    assert_allclose(q, 0.4675, atol=5e-4)  # "q ~ 0.4675" of the brief
    assert_allclose(q, ref_ik([0, 0, -0.55]), atol=1e-12)
    J = np.array([[s.fmu.getDirectionalDerivative([s.vr[w]], [s.vr[v]], [1.0])[0] for v in V] for w in W])
    # the brief quotes diag(12.4, 12.4, 75.3); both the FMU and the reference give 75.487 for z
    assert_allclose(J.T @ J, np.diag([12.4, 12.4, 75.3]), rtol=3e-3, atol=1e-12)
    assert_allclose(J, ref_jm([0, 0, -0.55]), rtol=1e-6, atol=1e-7)


def test_ik_across_workspace(fmu):
    rng = np.random.default_rng(1)
    s = open_instance(fmu, initialize=False, start={})
    n_checked = 0
    pts = [(0.3 * math.sqrt(r) * math.cos(t), 0.3 * math.sqrt(r) * math.sin(t), z)
           for r, t, z in zip(rng.random(30), 2 * math.pi * rng.random(30), rng.uniform(-0.6, -0.5, 30))]
    pts += [(0.3, 0, -0.55), (0, -0.3, -0.5), (0.212, 0.212, -0.6)]
    for p in pts:
        qref = ref_ik(p)
        if qref is None:
            continue
        s.fmu.reset()
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        s.set(XS, p)
        s.fmu.exitInitializationMode()
        assert_allclose(s.get(*Q), qref, atol=1e-11, err_msg=f"x_start = {p}")
        assert_allclose(s.get(*X), p, atol=0)
        n_checked += 1
    assert n_checked >= 25


def test_jm_and_speeds_at_random_states(fmu):
    """w = Jm v (ME outputs at a set state) against finite differences of the reference IK."""
    rng = np.random.default_rng(2)
    m = open_instance(fmu, kind="me")
    m.fmu.enterContinuousTimeMode()
    for _ in range(8):
        x = np.array([*rng.uniform(-0.15, 0.15, 2), rng.uniform(-0.6, -0.5)])
        v = rng.normal(0, 1.0, 3)
        _set_states(m, x, v)
        J = ref_jm(x)
        assert_allclose(m.get(*Q), ref_ik(x), atol=1e-11)
        assert_allclose(m.get(*W), J @ v, rtol=1e-7, atol=1e-8)
        Jdd = np.array([[m.fmu.getDirectionalDerivative([m.vr[w]], [m.vr[k]], [1.0])[0] for k in V] for w in W])
        assert_allclose(Jdd, J, rtol=1e-6, atol=1e-7)


def test_eq1_against_numpy_reference(fmu):
    rng = np.random.default_rng(3)
    m = open_instance(fmu, kind="me")
    m.fmu.enterContinuousTimeMode()
    for k in range(8):
        x = np.array([*rng.uniform(-0.15, 0.15, 2), rng.uniform(-0.6, -0.5)])
        v = rng.normal(0, 2.0, 3)
        tau = rng.normal(0, 20.0, 4)
        mp = 0.2 * (k % 2)
        _set_states(m, x, v)
        m.set(TAU + ["m_payload"], [*tau, mp])
        a_ref, ta_ref = ref_accel(x, v, tau, mp)
        assert_allclose(m.get(*A), a_ref, rtol=1e-6, atol=1e-6 * np.abs(a_ref).max())
        assert_allclose(m.get(*TA), ta_ref, atol=1e-9)
        der = _derivatives(m)
        assert_allclose(der[:3], v, atol=0)
        assert_allclose(der[3:], m.get(*A), atol=0)


def test_tunable_geometry_takes_effect(fmu):
    """A geometry change between steps is used at once (no stale kinematics): at rest with zero
    torque the state stays put, so only the new geometry can change q."""
    s = open_instance(fmu)
    s.set(TAU, [0.0] * 4)
    s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-4)
    s.set(["rb", "l_arm"], [0.14, 0.21])
    s.fmu.doStep(currentCommunicationPoint=1e-4, communicationStepSize=1e-4)
    assert_allclose(s.get(*Q), ref_ik([0, 0, -0.55], rb=0.14, l_arm=0.21), atol=1e-11)
    m = open_instance(fmu, kind="me")
    m.set(["L_forearm"], [0.54])
    assert_allclose(m.get(*Q), ref_ik([0, 0, -0.55], l_fore=0.54), atol=1e-11)


# ---------------------------------------------------------------- energy

def _kinetic(s, m_payload=0.0):
    v = np.array(s.get(*V))
    w = np.array(s.get(*W))
    return 0.5 * (MTOT0 + m_payload) * v @ v + 0.5 * ITOT * w @ w


def _smooth_torques(rng, n_steps, h, amp=0.5):
    t = np.arange(n_steps) * h
    tau = np.zeros((n_steps, 4))
    for i in range(4):
        for _ in range(3):
            f, ph = rng.uniform(3, 20), rng.uniform(0, 2 * math.pi)
            tau[:, i] += amp / 3 * np.sin(2 * math.pi * f * t + ph)
    return tau


@pytest.mark.parametrize("m_payload", [0.0, 0.2])
def test_power_balance(fmu, m_payload):
    """sum over steps of tau_applied . (q(t+h) - q(t)) (= integral of tau_applied . w dt for a torque
    held over the step) equals the change of 0.5 Mtot |v|^2 + 0.5 Itot |w|^2."""
    h, n = 1e-4, 5000
    rng = np.random.default_rng(4)
    tau = _smooth_torques(rng, n, h)
    s = open_instance(fmu, start={"m_payload": m_payload})
    vt, vta, vq, vw = s.refs(*TAU), s.refs(*TA), s.refs(*Q), s.refs(*W)
    q0 = np.array(s.fmu.getReal(vq))
    w0 = np.array(s.fmu.getReal(vw))
    ke0 = _kinetic(s, m_payload)
    work = work_trap = 0.0
    ke_max = 0.0
    for k in range(n):
        s.fmu.setReal(vt, list(tau[k]))
        s.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        ta = np.array(s.fmu.getReal(vta))
        q1 = np.array(s.fmu.getReal(vq))
        w1 = np.array(s.fmu.getReal(vw))
        work += ta @ (q1 - q0)
        work_trap += ta @ (w0 + w1) * h / 2
        q0, w0 = q1, w1
        ke_max = max(ke_max, _kinetic(s, m_payload))
    assert s.fmu.getInteger([s.vr["n_clipped"]])[0] == 0
    dke = _kinetic(s, m_payload) - ke0
    assert ke_max > 1e-3
    assert abs(work - dke) <= 1e-6 * ke_max, (work, dke, ke_max)
    assert abs(work_trap - dke) <= 1e-4 * ke_max, (work_trap, dke, ke_max)


def test_zero_torque_conserves_kinetic_energy(fmu):
    h = 1e-4
    s = open_instance(fmu)
    vt = s.refs(*TAU)
    k = 0
    for k in range(100):  # 10 ms torque pulse
        s.fmu.setReal(vt, [1.0, -0.5, 0.3, 0.2])
        s.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    s.fmu.setReal(vt, [0.0] * 4)
    ke0 = _kinetic(s)
    assert ke0 > 1e-3
    kes = []
    for j in range(100, 3100, 10):
        s.fmu.doStep(currentCommunicationPoint=j * h, communicationStepSize=10 * h)
        kes.append(_kinetic(s))
    assert np.max(np.abs(np.array(kes) - ke0)) <= 1e-6 * ke0
    assert np.linalg.norm(s.get(*V)) > 0.02  # it moved


# ---------------------------------------------------------------- envelope

def test_envelope_at_set_speeds(fmu):
    """ME outputs at chosen states: applied torque vs the envelope formula at w = Jm v."""
    m = open_instance(fmu, kind="me")
    m.fmu.enterContinuousTimeMode()
    x = np.array([0.0, 0.0, -0.55])
    J = ref_jm(x)
    for vz in [0.0, -3.0, -5.0, -8.0, -12.0, -16.0, 6.0, 9.0]:
        v = np.array([0.0, 0.0, vz])
        w = J @ v
        _set_states(m, x, v)
        for tau in ([200.0] * 4, [-200.0] * 4, [100.0] * 4, [-100.0] * 4, [30.0, -30.0, 126.0, -126.0]):
            m.set(TAU, tau)
            ta = np.array(m.get(*TA))
            ref = np.array([ref_envelope(t, wi) for t, wi in zip(tau, w)])
            assert_allclose(ta, ref, atol=1e-9, err_msg=f"v = {v}, w = {w}, tau = {tau}")
            assert m.fmu.getInteger([m.vr["n_clipped"]])[0] == int(np.sum(np.abs(ref - tau) > 0))
            # braking is never clipped below the peak torque
            for t, wi, a in zip(tau, w, ta):
                if t * wi < 0:
                    assert abs(a) == min(abs(t), TAU_PEAK)


def test_envelope_in_cosimulation(fmu):
    """All motors push the same way: clipped at the peak, then cut by speed above the corner."""
    h = 1e-4
    s = open_instance(fmu)
    vt, vta, vw = s.refs(*TAU), s.refs(*TA), s.refs(*W)
    w_prev = np.array(s.fmu.getReal(vw))
    seen_above = False
    for k in range(400):
        s.fmu.setReal(vt, [200.0] * 4)
        s.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        ta = np.array(s.fmu.getReal(vta))
        w = np.array(s.fmu.getReal(vw))
        assert np.all(ta <= TAU_PEAK + 1e-12)
        assert s.fmu.getInteger([s.vr["n_clipped"]])[0] == 4
        # Simpson's rule over the step (the RK4 weights) of the envelope along the speed
        env = [np.array([ref_envelope(200.0, wi) for wi in ww]) for ww in (w_prev, (w + w_prev) / 2, w)]
        assert_allclose(ta, (env[0] + 4 * env[1] + env[2]) / 6, atol=0.05)
        if np.min(np.abs(w)) > 1.3 * W_CORNER:
            seen_above = True
            assert np.all(ta < TAU_PEAK - 10)
            break
        w_prev = w
    assert seen_above


# ---------------------------------------------------------------- ME vs CS, FMU states

def test_model_exchange_matches_cosimulation(fmu):
    tau = [0.4, -0.2, 0.1, 0.3]
    t_end, h = 0.1, 1e-4
    s = open_instance(fmu, start={"x_start[1]": 0.05, "x_start[3]": -0.56})
    s.set(TAU, tau)
    s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=t_end)  # 1000 internal steps
    cs = np.array(s.get(*X, *V))

    m = open_instance(fmu, kind="me", start={"x_start[1]": 0.05, "x_start[3]": -0.56, **dict(zip(TAU, tau))})
    m.fmu.enterContinuousTimeMode()

    def rhs(t, y):
        _set_states(m, y[:3], y[3:])
        return _derivatives(m)

    buf = (ctypes.c_double * 6)()
    m.fmu.getContinuousStates(buf, 6)
    y0 = np.array(buf)
    sol = solve_ivp(rhs, (0, t_end), y0, method="DOP853", rtol=1e-12, atol=1e-13)
    assert_allclose(sol.y[:, -1], cs, rtol=0, atol=1e-10)
    assert np.linalg.norm(cs[3:]) > 0.05


def test_fmu_state_round_trip_is_exact(fmu):
    h = 1e-4
    s = open_instance(fmu)
    vt = s.refs(*TAU)
    for k in range(50):
        s.fmu.setReal(vt, [2.0, -1.0, 0.5, 1.5])
        s.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    state = s.fmu.getFMUstate()
    names = Q + W + X + V + A + TA
    outs = []
    for _ in range(2):
        s.fmu.setFMUstate(state)
        for k in range(50, 60):
            s.fmu.setReal(vt, [150.0, -3.0, 2.0, 1.0])
            s.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        outs.append((s.get(*names), s.fmu.getInteger([s.vr["n_clipped"]])))
    s.fmu.freeFMUstate(state)
    assert outs[0] == outs[1]  # bitwise
    assert outs[0][1][0] >= 1


def test_time_grid_and_variable_step(fmu):
    """Steps of 1, 10 and 3 internal steps land on the same state as single steps."""
    s1 = open_instance(fmu, name="a")
    s2 = open_instance(fmu, name="b")
    tau = [1.0, 0.5, -0.5, 0.2]
    s1.set(TAU, tau)
    s2.set(TAU, tau)
    h = 1e-4
    for k in range(14):
        s1.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    t = 0.0
    for n in (1, 10, 3):
        s2.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=n * h)
        t += n * h
    assert_allclose(s2.get(*X, *V), s1.get(*X, *V), rtol=0, atol=1e-15)
