"""Bad input never crashes the R4Simplified FMU nor propagates NaN: every case returns fmi2Error
with a message that names what was wrong."""

import ctypes
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from r4cosim.fmu.testing import TAU, Q  # the contract's variable names
from r4cosim.fmu.build import build_fmu
from r4cosim.fmu.testing import open_instance

ERROR = 3
XV = ["x[1]", "x[2]", "x[3]", "v[1]", "v[2]", "v[3]"]


@pytest.fixture(scope="session")
def fmu(tmp_path_factory):
    return build_fmu(out_dir=tmp_path_factory.getbasetemp() / "fmu")


def refused(s, fn, *args, match=None):
    """fn(*args) raises (fmpy turns fmi2Error into an exception) and the FMU logged `match`."""
    n = len(s.log)
    with pytest.raises(Exception):
        fn(*args)
    msgs = "\n".join(m for st, m in s.log[n:] if st == ERROR)
    assert msgs, "no error message logged"
    if match is not None:
        assert match in msgs, msgs
    return msgs


def raw(s, name):
    """The FMU's C function with fmpy's argtypes, returning the status instead of raising."""
    f = getattr(s.fmu.dll, name)
    return f


# ---------------------------------------------------------------- inputs

@pytest.mark.parametrize("name,value,match", [
    ("tau[1]", math.nan, "tau[1] = nan"),
    ("tau[3]", math.inf, "tau[3] = inf"),
    ("tau[4]", -math.inf, "tau[4] = -inf"),
    ("m_payload", math.nan, "m_payload = nan"),
    ("m_payload", -0.1, "m_payload = -0.1"),
])
def test_bad_input_refuses_the_step(fmu, name, value, match):
    s = open_instance(fmu)
    h = 1e-4
    s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
    before = s.get(*Q, *XV)
    s.fmu.setReal([s.vr[name]], [value])
    refused(s, s.fmu.doStep, h, h, match=match)
    assert s.get(*Q, *XV) == before  # unchanged, finite
    assert all(math.isfinite(x) for x in before)
    # the instance stays usable: fix the input and go on from the same time
    s.fmu.setReal([s.vr[name]], [0.0])
    s.fmu.doStep(currentCommunicationPoint=h, communicationStepSize=h)


def test_bad_input_in_model_exchange(fmu):
    m = open_instance(fmu, kind="me")
    m.fmu.enterContinuousTimeMode()
    m.fmu.setReal([m.vr["tau[2]"]], [math.nan])
    buf = (ctypes.c_double * 6)()
    assert raw(m, "fmi2GetDerivatives")(m.fmu.component, buf, 6) == ERROR
    assert "tau[2] = nan" in m.messages()
    refused(m, m.fmu.getReal, [m.vr["a[1]"]], match="tau[2] = nan")
    m.fmu.setReal([m.vr["tau[2]"]], [0.0])
    m.fmu.setReal([m.vr["m_payload"]], [-1.0])
    refused(m, m.fmu.getDerivatives, buf, 6, match="m_payload = -1")
    refused(m, m.fmu.getDirectionalDerivative, [m.vr["der(v[1])"]], [m.vr["v[1]"]], [1.0], match="m_payload")


def test_nan_torque_in_a_fresh_process_is_refused(fmu):
    """The acceptance probe: NaN torque, doStep refused, no crash."""
    import subprocess
    import sys
    code = (
        "import sys, math\n"
        "from r4cosim.fmu.testing import open_instance\n"
        "s = open_instance(sys.argv[1])\n"
        "s.fmu.setReal([s.vr['tau[1]']], [math.nan])\n"
        "try:\n    s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-4); print('accepted')\n"
        "except Exception as e:\n    print('refused')\n")
    r = subprocess.run([sys.executable, "-c", code, str(fmu)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "refused", r.stderr


# ---------------------------------------------------------------- workspace

def _unreachable_legs(x):
    """Legs i (1-based) for which E cos q + F sin q = G has no solution (|G| > sqrt(E^2 + F^2))."""
    legs = []
    for i in range(4):
        u = np.array([math.cos(i * math.pi / 2), math.sin(i * math.pi / 2), 0.0])
        p = np.asarray(x, float) + (0.05 - 0.135) * u
        e, f, g = p @ u, -p[2], (p @ p + 0.2 ** 2 - 0.53 ** 2) / (2 * 0.2)
        if not abs(g) <= math.hypot(e, f):
            legs.append(i + 1)
    return legs


@pytest.mark.parametrize("x_start", [(0.0, 0.0, -0.9), (0.6, 0.0, -0.55), (0.0, -0.34, -0.6), (0.0, 0.0, -0.1),
                                     (math.nan, 0.0, -0.55), (0.44, 0.0, -0.5)])
def test_unreachable_x_start(fmu, x_start):
    legs = _unreachable_legs(x_start)
    assert legs
    s = open_instance(fmu, initialize=False, start=dict(zip(["x_start[1]", "x_start[2]", "x_start[3]"], x_start)))
    expect = ("legs " if len(legs) > 1 else "leg ") + " ".join(map(str, legs)) + " cannot reach"
    msgs = refused(s, s.fmu.exitInitializationMode, match=expect)
    assert "x_start" in msgs


def test_leaving_the_workspace_is_an_error_not_garbage(fmu):
    """Without its mechanical stops (stops_on = 0) the plate can be pushed out of reach: the step
    fails with a message, never with NaN (with the stops it cannot get there: test_fmu_stops.py)."""
    h = 1e-4
    s = open_instance(fmu, initialize=False, start={"x_start[3]": -0.70})
    s.fmu.setInteger([s.vr["stops_on"]], [0])
    s.fmu.exitInitializationMode()
    state = s.fmu.getFMUstate()
    vt = s.refs(*TAU)
    k = 0
    with pytest.raises(Exception):
        for k in range(5000):
            s.fmu.setReal(vt, [50.0] * 4)  # all arms down: the plate is pushed out of reach below
            s.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    assert k < 4999
    assert "cannot reach" in s.messages() and "error state" in s.messages()
    assert all(math.isfinite(x) for x in s.get(*Q, *XV))
    refused(s, s.fmu.doStep, k * h, h, match="state 'error")
    s.fmu.setFMUstate(state)  # recovers
    s.fmu.setReal(vt, [0.0] * 4)
    s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
    s.fmu.freeFMUstate(state)


# ---------------------------------------------------------------- step size and time

@pytest.mark.parametrize("h,match", [(0.0, "must be positive"), (-1e-4, "must be positive"),
                                     (math.nan, "must be positive"), (math.inf, "must be positive")])
def test_bad_communication_step(fmu, h, match):
    s = open_instance(fmu)
    refused(s, s.fmu.doStep, 0.0, h, match=match)
    s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.5e-4)  # any positive step is fine


def test_communication_point_must_follow(fmu):
    s = open_instance(fmu)
    refused(s, s.fmu.doStep, 0.5, 1e-4, match="does not match the FMU's time")


def test_stop_time(fmu):
    s = open_instance(fmu, initialize=False)
    s.fmu.reset()
    s.fmu.setupExperiment(startTime=0.0, stopTime=2e-4)
    s.fmu.enterInitializationMode()
    s.fmu.exitInitializationMode()
    s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=2e-4)
    refused(s, s.fmu.doStep, 2e-4, 1e-4, match="after stopTime")


# ---------------------------------------------------------------- state machine

def test_calls_in_the_wrong_state(fmu):
    s = open_instance(fmu, initialize=False)  # instantiated
    refused(s, s.fmu.doStep, 0.0, 1e-4, match="must not be called in state 'instantiated'")
    refused(s, s.fmu.getReal, [s.vr["q[1]"]], match="fmi2GetReal must not be called")
    refused(s, s.fmu.exitInitializationMode, match="fmi2ExitInitializationMode must not be called")
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()
    refused(s, s.fmu.enterInitializationMode, match="initialization mode")
    s.fmu.exitInitializationMode()
    refused(s, s.fmu.setupExperiment, None, 0.0, match="fmi2SetupExperiment")
    f = raw(s, "fmi2SetTime")
    f.argtypes, f.restype = [ctypes.c_void_p, ctypes.c_double], ctypes.c_int
    assert f(s.fmu.component, 0.0) == ERROR
    assert "fmi2SetTime must not be called in state 'step complete'" in s.messages()
    s.fmu.terminate()
    refused(s, s.fmu.doStep, 0.0, 1e-4, match="terminated")
    s.fmu.reset()  # back to instantiated
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()
    s.fmu.exitInitializationMode()
    s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-4)


def test_model_exchange_state_machine(fmu):
    m = open_instance(fmu, kind="me")  # event mode
    buf = (ctypes.c_double * 6)(0.0, 0.0, -0.55, 0, 0, 0)
    refused(m, m.fmu.setContinuousStates, buf, 6, match="event mode")
    f = raw(m, "fmi2DoStep")
    f.argtypes, f.restype = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int], ctypes.c_int
    assert f(m.fmu.component, 0.0, 1e-4, 1) == ERROR
    assert "must not be called in state 'event mode'" in m.messages()
    m.fmu.enterContinuousTimeMode()
    refused(m, m.fmu.setContinuousStates, buf, 5, match="nx = 5")
    refused(m, m.fmu.getEventIndicators, buf, 2, match="no event indicators")
    refused(m, m.fmu.setReal, [m.vr["tau_peak"]], [100.0], match="continuous-time mode")
    m.fmu.enterEventMode()
    m.fmu.setReal([m.vr["tau_peak"]], [100.0])  # tunable: fine in event mode


# ---------------------------------------------------------------- arguments

def test_null_pointers_and_instance(fmu):
    s = open_instance(fmu)
    c = s.fmu.component
    assert raw(s, "fmi2GetReal")(c, None, 2, None) == ERROR
    assert "is NULL" in s.messages()
    vr = (ctypes.c_uint * 1)(s.vr["q[1]"])
    assert raw(s, "fmi2GetReal")(c, vr, 1, None) == ERROR
    assert raw(s, "fmi2SetReal")(c, None, 1, None) == ERROR
    assert raw(s, "fmi2GetInteger")(c, None, 1, None) == ERROR
    assert raw(s, "fmi2GetReal")(c, None, 0, None) == 0  # nothing asked, nothing wrong
    assert raw(s, "fmi2DoStep")(None, 0.0, 1e-4, 1) == ERROR
    assert raw(s, "fmi2GetReal")(None, vr, 1, None) == ERROR
    assert raw(s, "fmi2GetFMUstate")(c, None) == ERROR
    assert raw(s, "fmi2SetFMUstate")(c, None) == ERROR
    f = raw(s, "fmi2GetDerivatives")  # a model-exchange function: fmpy's slave sets no argtypes on it
    f.argtypes, f.restype = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t], ctypes.c_int
    assert f(c, None, 6) == ERROR
    raw(s, "fmi2FreeInstance")(None)  # no crash


def test_value_references(fmu):
    s = open_instance(fmu)
    refused(s, s.fmu.getReal, [999], match="unknown value reference 999")
    refused(s, s.fmu.getReal, [s.vr["q[1]"], 7], match="unknown value reference 7")
    refused(s, s.fmu.getInteger, [s.vr["q[1]"]], match="not of type Integer")
    refused(s, s.fmu.getReal, [s.vr["n_clipped"]], match="not of type Real")
    refused(s, s.fmu.setInteger, [s.vr["n_clipped"]], [3], match="is an output")
    refused(s, s.fmu.getBoolean, [0], match="no Boolean variables")
    refused(s, s.fmu.getString, [0], match="no String variables")
    refused(s, s.fmu.setReal, [s.vr["q[1]"]], [0.3], match="q[1] is an output")
    refused(s, s.fmu.setReal, [s.vr["Mtot"]], [0.3], match="calculated parameter")
    refused(s, s.fmu.setReal, [s.vr["der(v[1])"]], [0.3], match="local variable")
    # a refused multi-value set changes nothing
    before = s.get("tau[1]")
    refused(s, s.fmu.setReal, [s.vr["tau[1]"], 999], [5.0, 1.0])
    assert s.get("tau[1]") == before


def test_fixed_parameters_after_initialization(fmu):
    s = open_instance(fmu)
    refused(s, s.fmu.setReal, [s.vr["x_start[1]"]], [0.1], match="x_start[1] is a fixed parameter")
    refused(s, s.fmu.setReal, [s.vr["h_internal"]], [1e-3], match="h_internal is a fixed parameter")
    s.fmu.setReal([s.vr["tau_peak"]], [100.0])  # tunable
    s.fmu.setReal([s.vr["M_plate"]], [0.2])
    assert s.get("Mtot") == [0.2 + 2 * 0.065]


@pytest.mark.parametrize("name,value,match", [
    ("w_corner", 60.0, "need w_corner < w_max"), ("M_plate", -0.1, "M_plate = -0.1"),
    ("l_arm", 0.0, "l_arm = 0"), ("I_arm", math.nan, "I_arm = nan"), ("h_internal", -1e-4, "h_internal"),
])
def test_bad_parameters(fmu, name, value, match):
    s = open_instance(fmu, initialize=False, start={name: value})
    refused(s, s.fmu.exitInitializationMode, match=match)


def test_bad_tunable_parameter_during_the_run(fmu):
    s = open_instance(fmu)
    s.fmu.setReal([s.vr["tau_peak"]], [-5.0])
    refused(s, s.fmu.doStep, 0.0, 1e-4, match="tau_peak = -5")
    s.fmu.setReal([s.vr["tau_peak"]], [127.0])
    s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-4)


def test_h_internal_sets_the_grid(fmu):
    """A communication step shorter than h_internal is one partial RK4 step of its own length: the
    state is that of an FMU whose h_internal is that length (bit for bit), and the time follows."""
    coarse = open_instance(fmu, initialize=False, start={"h_internal": 1e-3}, name="coarse")
    coarse.fmu.exitInitializationMode()
    fine = open_instance(fmu, name="fine")
    for s in (coarse, fine):
        s.set(TAU, [3.0, -1.0, 2.0, 0.5])
        for k in range(3):
            s.fmu.doStep(currentCommunicationPoint=k * 1e-4, communicationStepSize=1e-4)
    assert coarse.get(*XV) == fine.get(*XV)
    refused(coarse, coarse.fmu.doStep, 0.0, 1e-4, match="does not match the FMU's time 0.0003")
    coarse.fmu.doStep(currentCommunicationPoint=3e-4, communicationStepSize=2e-3)   # 2 full steps, one partial
    fine.fmu.doStep(currentCommunicationPoint=3e-4, communicationStepSize=2e-3)
    assert_allclose(coarse.get(*XV), fine.get(*XV), rtol=0, atol=1e-9)


def test_guid_mismatch_and_serialization(fmu):
    from fmpy.fmi2 import FMU2Slave
    s = open_instance(fmu)
    bad = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}", unzipDirectory=s.fmu.unzipDirectory,
                    modelIdentifier="R4Simplified", instanceName="bad")
    with pytest.raises(Exception):
        bad.instantiate()
    size = ctypes.c_size_t()
    st = s.fmu.getFMUstate()
    assert raw(s, "fmi2SerializedFMUstateSize")(s.fmu.component, st, None) == ERROR
    assert "argument 'size' is NULL" in s.messages()
    assert raw(s, "fmi2SerializedFMUstateSize")(s.fmu.component, None, ctypes.byref(size)) == ERROR
    assert "FMUstate is NULL or not a state made by fmi2GetFMUstate" in s.messages()
    assert raw(s, "fmi2SerializedFMUstateSize")(s.fmu.component, st, ctypes.byref(size)) == 0
    buf = ctypes.create_string_buffer(size.value - 1)
    assert raw(s, "fmi2SerializeFMUstate")(s.fmu.component, st, buf, size.value - 1) == ERROR
    assert "is smaller than the serialized state" in s.messages()
    s.fmu.freeFMUstate(st)
    refused(s, s.fmu.setDebugLogging, True, ["logNonsense"], match="unknown log category")
    s.fmu.setDebugLogging(True, ["logEvents"])


def test_outputs_never_nan_after_errors(fmu):
    s = open_instance(fmu)
    for name in TAU + ["m_payload"]:
        s.fmu.setReal([s.vr[name]], [math.nan])
        with pytest.raises(Exception):
            s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-4)
        s.fmu.setReal([s.vr[name]], [0.0])
    out = s.get(*Q, *XV, "a[1]", "a[2]", "a[3]", "tau_applied[1]")
    assert np.all(np.isfinite(out))


def test_percent_signs_in_user_strings_are_safe(fmu):
    """A user string with printf directives reaches fmpy's formatting logger proxy escaped."""
    import subprocess
    import sys
    code = (
        "import sys\n"
        "from fmpy import read_model_description, extract\n"
        "from fmpy.fmi2 import FMU2Slave\n"
        "md = read_model_description(sys.argv[1])\n"
        "s = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]), modelIdentifier='R4Simplified',"
        " instanceName='p')\n"
        "s.instantiate()\n"
        "try:\n    s.setDebugLogging(True, ['log%s%n%s'])\n"
        "except Exception:\n    print('refused')\n")
    r = subprocess.run([sys.executable, "-c", code, str(fmu)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "refused" in r.stdout, (r.returncode, r.stderr[-300:])
    assert "log%s%n%s" in r.stdout


# ---------------------------------------------------------------- Integer parameters

@pytest.mark.parametrize("value", [2 ** 32, 2 ** 31, -2 ** 31 - 1, 0.9, 1.9, -0.5, math.nan, math.inf, "0.9",
                                   "4294967296", "one", None])
def test_integer_parameter_needs_a_whole_int32(fmu, value):
    """The host refuses, naming the parameter, any value of an Integer parameter that is not a whole
    number inside int32, before the FMU sees it: int() would truncate 0.9 to 0 and ctypes would wrap
    2**32 to 0 (stops off!) and 2**31 to -2**31, silently."""
    from r4cosim.host.errors import ConfigError
    from r4cosim.host.plant import Plant
    p = Plant.open(fmu)
    try:
        with pytest.raises(ConfigError, match=r"plant parameter 'stops_on' needs a whole number from -2147483648 "
                                              r"to 2147483647 \(an FMI Integer\), got '"):
            p.set_parameters({"stops_on": value})
        for ok in (1, 1.0, "1", np.int64(1), True):                    # whole numbers, however written
            p.set_parameters({"stops_on": ok})
        p.initialize()
        assert p.slave.getInteger([p.vr["stops_on"]]) == [1]
    finally:
        p.close()


@pytest.mark.parametrize("value", [-1, 2, 2 ** 31 - 1, -2 ** 31])
def test_the_fmu_refuses_switches_other_than_0_and_1(fmu, value):
    """The FMU's own side: every int32 but 0 and 1 is refused for a switch, naming it."""
    s = open_instance(fmu, initialize=False, start={})
    s.fmu.setInteger([s.vr["stops_on"]], [value])
    refused(s, s.fmu.exitInitializationMode, match=f"parameter stops_on = {value} is invalid: a switch is 0 (off) or 1")


def test_a_failed_steps_line_carries_the_fmus_cause_only(fmu):
    """The host's one-line error for a failed step is the FMU's cause (the state, the legs), without
    the failed call's follow-up and its advice to FMI importers (fmi2SetFMUstate, fmi2Reset), which
    the FMU's log keeps."""
    from r4cosim.controllers import Controller
    from r4cosim.host import trajectories as trj
    from r4cosim.host.run import run

    class Push(Controller):
        name = "push"

        def step(self, k, t, q, ref, tau, sig):
            tau[:] = [120.0] * 4
            return 0
    r = run(trj.spiral(t_end=1.0), Push(), plant=fmu, params={"stops_on": 0}, isolate=False,
            guards={"workspace_radius_m": 0, "z_min_m": -math.inf, "z_max_m": math.inf, "tracking_error_m": 0})
    assert not r.completed
    assert "fmi2DoStep returned an error at t = " in r.status and "cannot reach it" in r.status
    assert "fmi2Reset" not in r.status and "see the previous message" not in r.status
    log = "\n".join(r.metadata["fmu_messages"])
    assert "restore a state with fmi2SetFMUstate or call fmi2Reset" in log
