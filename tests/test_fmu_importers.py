"""The plant FMUs as an FMI importer that no one here wrote uses them: fmpy's own simulation loop
(``simulate_fmu``), FMI 2 and FMI 3, co-simulation and model exchange.

- every communication step size the FMUs accept (canHandleVariableCommunicationStepSize) gives
  the result of a fine reference: full internal steps and one partial step;
- serialized FMU states: a bit-identical round trip into a new instance, and every malformed blob
  (size, version, model, checksum, interface) refused with a message;
- each FMU's own default experiment completes in co-simulation and model exchange (fmpy's CVODE)
  and shows the plant: the high-fidelity plate falls onto its stops, the simplified plant's
  arm 1 swings onto its stop under the 1 N.m start value of tau[1];
- model exchange with CVODE and inputs held between output points gives the co-simulation result;
- the host's error lines carry the FMU's logged cause.
"""

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from numpy.testing import assert_allclose

from r4cosim.fmu.build import MODELS, build_fmu

FMI = ("2.0", "3.0")
ALL = [(m, v) for m in MODELS for v in FMI]
X3 = ["x[1]", "x[2]", "x[3]"]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """{(model, fmi version): path} of the four FMUs, built into one folder."""
    out = tmp_path_factory.getbasetemp() / "fmu"     # shared by the FMU tests: each FMU is built once
    return {(m, v): str(build_fmu(m, out_dir=out, fmi_version=v)) for m, v in ALL}


def _torque_table(rows):
    """fmpy input table (time, tau[1..4]); fmpy holds each row until the next row's time."""
    return np.array([tuple(r) for r in rows], dtype=[("time", float)] + [(f"tau[{i}]", float) for i in range(1, 5)])


def _ident(name):
    return name.replace(".", "_")


# ---------------------------------------------------------------- default experiments

#: output intervals an importer picks (None: fmpy's default); in model exchange fmpy's CVODE takes
#: its own steps between them, and its trial states during an elbow-stop impact lie beyond the
#: stretched legs (the plant must evaluate them: the kinematics' continuation, r4_kinematics.h)
INTERVALS = (None, 1.23e-3, 0.01, 0.0123, 0.05)


@pytest.mark.parametrize("interval", INTERVALS, ids=[f"out{i}" for i in INTERVALS])
@pytest.mark.parametrize("model,fmi", ALL, ids=[f"{m}-fmi{v[0]}" for m, v in ALL])
def test_default_experiment_completes_and_shows_the_plant(built, model, fmi, interval):
    """simulate_fmu with nothing but the FMU (and an output interval), as an importer runs it: CS
    and ME (CVODE) reach the stop time, agree, and end with the plate held by a stop after moving
    a long way."""
    path = built[(model, fmi)]
    md = read_model_description(path)
    stop = float(md.defaultExperiment.stopTime)
    assert stop == 1.0
    out = ["x[1]", "x[2]", "x[3]", "n_at_stop"]
    ends = {}
    for kind in ("CoSimulation", "ModelExchange"):
        r = simulate_fmu(path, fmi_type=kind, output=out, output_interval=interval)
        assert r["time"][-1] >= stop - 1e-9, kind
        xs = np.stack([r[v] for v in X3], axis=1)
        assert np.all(np.isfinite(xs))
        assert np.max(np.linalg.norm(xs - xs[0], axis=1)) > 0.1, kind       # it travels 0.1 m or more
        assert r["n_at_stop"][-1] >= 1, kind                                # and ends on a stop
        ends[kind] = xs[-1]
    # the two interfaces agree to the ME solver's default tolerance after a dozen impacts (and the
    # CS to its step's impact error at 1.23 ms: 6e-4 m measured)
    assert np.max(np.abs(ends["CoSimulation"] - ends["ModelExchange"])) < 2e-3


@pytest.mark.parametrize("fmi", FMI)
def test_explicit_euler_on_the_stops(built, fmi):
    """fmpy's fixed-step Euler (which steps at the output interval) on the simplified default
    experiment: at 0.1 ms it completes and ends on the stop; at 1 ms it is unstable on the arm
    stop's contact (explicit Euler needs h < 2 zeta / omega = 0.74 ms there: omega = sqrt(k_stop /
    Itot) = 1291 rad/s, zeta = d_stop / (2 sqrt(k_stop Itot)) = 0.48), and the FMU says that the
    state diverged rather than only which legs cannot reach it."""
    path = built[("R4Simplified", fmi)]
    r = simulate_fmu(path, fmi_type="ModelExchange", solver="Euler", step_size=1e-4, output_interval=1e-4,
                     output=X3 + ["n_at_stop"])
    assert r["time"][-1] >= 1.0 - 1e-9 and r["n_at_stop"][-1] >= 1
    assert r["x[1]"][-1] == pytest.approx(-0.309, abs=0.03)
    log = []                                  # the FMU's messages (FMI 2 and 3 loggers: the message last)
    with pytest.raises(Exception):
        simulate_fmu(path, fmi_type="ModelExchange", solver="Euler", step_size=1e-3, output_interval=1e-3,
                     logger=lambda *args: log.append(args[-1].decode()))
    assert any("far outside the robot: the state diverged" in m for m in log), log


# ---------------------------------------------------------------- model exchange with CVODE

def _piecewise_constant(seg_s, n, seed=1, amp=3.0):
    """fmpy input table holding random torques for seg_s each: a repeated time is a step, which
    fmpy's model-exchange loop handles as an input event."""
    vals = np.random.default_rng(seed).uniform(-amp, amp, (n, 4))
    rows = []
    for k in range(n):
        if k > 0:
            rows.append((k * seg_s, *vals[k - 1]))
        rows.append((k * seg_s, *vals[k]))
    rows.append((n * seg_s, *vals[-1]))
    return _torque_table(rows)


@pytest.mark.parametrize("model", MODELS)
def test_model_exchange_cvode_gives_the_cosimulation_result(built, model):
    """fmpy's model-exchange loop (CVODE, rtol 1e-10) with torques held piecewise constant (changing
    every 5 ms, as a host that holds its inputs between output points) ends where the co-simulation
    FMU does. The simplified plant against the FMU's RK4 at 0.1 ms (1e-9 m measured); the
    high-fidelity plant, whose 0.1 ms drive lag makes RK4 at 0.1 ms err by 2e-8 m, against
    h_internal = 0.01 ms (3e-10 m measured)."""
    path = built[(model, "2.0")]
    inp = _piecewise_constant(5e-3, 20)
    kw = dict(stop_time=0.1, input=inp, output=X3)
    sv = {"h_internal": 1e-5} if model == "R4HighFidelity" else {}
    cs = simulate_fmu(path, fmi_type="CoSimulation", output_interval=1e-4, start_values=sv, **kw)
    me = simulate_fmu(path, fmi_type="ModelExchange", output_interval=1e-3, relative_tolerance=1e-10, **kw)
    idx = np.searchsorted(cs["time"], me["time"] - 1e-12)
    assert_allclose(cs["time"][idx], me["time"], atol=1e-12)
    d = max(np.max(np.abs(me[v] - cs[v][idx])) for v in X3)
    assert np.ptp(cs["x[1]"]) > 1e-3 and d < 1e-8, d


# ---------------------------------------------------------------- any communication step size

@pytest.mark.parametrize("model", MODELS)
def test_any_communication_step(built, model):
    """Steps that are no multiple of h_internal (1.5e-4, 1.23e-3, 0.0123 s) end at the same time and
    plate position as a reference with steps of h_internal / 10, to the RK4 error of h_internal;
    the FMI 3 twin gives the FMI 2 numbers bit for bit."""
    path = built[(model, "2.0")]
    assert read_model_description(path).coSimulation.canHandleVariableCommunicationStepSize
    tau = _torque_table([(0.0, 1.0, -0.5, 0.7, -0.2)])
    kw = dict(fmi_type="CoSimulation", stop_time=0.0369, input=tau, output=X3,
              start_values={"gravity_on": 0} if "HighFidelity" in model else {})
    ref = simulate_fmu(path, output_interval=1e-5, **kw)
    assert abs(ref["x[1]"][-1]) > 1e-4          # the test means something: the plate moves 0.1 mm+
    for h in (1e-4, 1.5e-4, 1.23e-3, 0.0123):
        r = simulate_fmu(path, output_interval=h, **kw)
        assert abs(r["time"][-1] - ref["time"][-1]) < 1e-12
        d = max(abs(r[v][-1] - ref[v][-1]) for v in X3)
        # the simplified plant is smooth (RK4 error 1e-15 m); the drive's 0.1 ms lag and the
        # friction's w_eps make the high-fidelity plant's RK4 error at h_internal about 1e-10 m
        assert d < (1e-13 if model == "R4Simplified" else 1e-9), (h, d)
    r2 = simulate_fmu(path, output_interval=1.23e-3, **kw)
    r3 = simulate_fmu(built[(model, "3.0")], output_interval=1.23e-3, **kw)
    assert [r3[v][-1] for v in X3] == [r2[v][-1] for v in X3]


# ---------------------------------------------------------------- serialized FMU states

class Slave:
    """A co-simulation (or model-exchange) instance of an FMI 2 or FMI 3 FMU through fmpy's classes,
    with its log, initialized at t = 0; the same methods for both versions."""

    def __init__(self, path, kind="cs", name="s"):
        from fmpy import extract
        from fmpy.fmi2 import FMU2Model, FMU2Slave
        from fmpy.fmi3 import FMU3Model, FMU3Slave
        self.md = read_model_description(path)
        self.v3 = self.md.fmiVersion.startswith("3")
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.log = []
        iface = self.md.coSimulation if kind == "cs" else self.md.modelExchange
        cls = {(False, "cs"): FMU2Slave, (False, "me"): FMU2Model, (True, "cs"): FMU3Slave,
               (True, "me"): FMU3Model}[(self.v3, kind)]
        self.fmu = cls(guid=self.md.guid, unzipDirectory=_extracted(path), modelIdentifier=iface.modelIdentifier,
                       instanceName=name)
        if self.v3:
            self.fmu.instantiate(logMessage=lambda env, st, cat, msg: self.log.append((st, msg.decode())))
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2CallbackAllocateMemoryTYPE, \
                fmi2CallbackFreeMemoryTYPE
            from fmpy import calloc, free
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(lambda env, n, st, cat, msg: self.log.append((st, msg.decode())))
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            self._cb = cb
            self.fmu.instantiate(callbacks=cb)
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.reals = [v.valueReference for v in self.md.modelVariables
                      if v.type in ("Real", "Float64") and v.causality != "independent"]
        self.ints = [v.valueReference for v in self.md.modelVariables if v.type in ("Integer", "Int32")]

    def set(self, names, values):
        refs = [self.vr[n] for n in names]
        (self.fmu.setFloat64 if self.v3 else self.fmu.setReal)(refs, [float(v) for v in values])

    def everything(self):
        """Every Real and Integer variable's value (outputs, states, parameters...)."""
        get_r = self.fmu.getFloat64 if self.v3 else self.fmu.getReal
        get_i = self.fmu.getInt32 if self.v3 else self.fmu.getInteger
        return list(get_r(self.reals)) + list(get_i(self.ints))

    def errors_of(self, fn, *args):
        """fn(*args) fails; the error messages it logged."""
        n = len(self.log)
        with pytest.raises(Exception):
            fn(*args)
        msgs = "\n".join(m for st, m in self.log[n:] if st == 3)
        assert msgs, "no error message logged"
        return msgs


_EXTRACTED = {}


def _extracted(path):
    from fmpy import extract
    if path not in _EXTRACTED:
        _EXTRACTED[path] = extract(path)
    return _EXTRACTED[path]


TAU = [f"tau[{i}]" for i in range(1, 5)]


def _steps(s, t0, sizes, tau=(1.0, -0.5, 0.7, -0.2)):
    """doStep with each size in turn from t0 (mixed sizes exercise the partial steps); end time."""
    s.set(TAU, tau)
    t = t0
    for h in sizes:
        s.fmu.doStep(t, h)
        t += h
    return t


@pytest.mark.parametrize("model,fmi", ALL, ids=[f"{m}-fmi{v[0]}" for m, v in ALL])
def test_serialized_state_round_trip_is_bit_identical(built, model, fmi):
    """Step, serialize, step on; deserialize into a new instance, step the same: every variable
    equal bit for bit (also after partial steps, whose time the state carries)."""
    path = built[(model, fmi)]
    a = Slave(path, name="a")
    t = _steps(a, 0.0, [1e-4] * 200 + [1.5e-4] * 3)
    blob = a.fmu.serializeFMUState(a.fmu.getFMUState())
    assert blob[:4] == b"R4FS"
    _steps(a, t, [1e-4] * 100 + [2.5e-5], tau=(-2.0, 1.0, 3.0, 0.5))
    b = Slave(path, name="b")
    b.fmu.setFMUState(b.fmu.deserializeFMUState(blob))
    _steps(b, t, [1e-4] * 100 + [2.5e-5], tau=(-2.0, 1.0, 3.0, 0.5))
    assert b.everything() == a.everything()
    # an FMI 2 state restores into the FMI 3 twin and back: the same model, the same format
    other = built[(model, "3.0" if fmi == "2.0" else "2.0")]
    c = Slave(other, name="c")
    c.fmu.setFMUState(c.fmu.deserializeFMUState(blob))
    _steps(c, t, [1e-4] * 100 + [2.5e-5], tau=(-2.0, 1.0, 3.0, 0.5))
    assert c.everything() == a.everything()


@pytest.mark.parametrize("fmi", FMI)
def test_serialized_state_checked_on_the_way_in(built, fmi):
    """Truncated, padded, another version, another model, corrupted, another interface: refused,
    each with a message that says which."""
    simp, hf = built[("R4Simplified", fmi)], built[("R4HighFidelity", fmi)]
    a = Slave(simp)
    _steps(a, 0.0, [1e-4] * 10)
    blob = a.fmu.serializeFMUState(a.fmu.getFMUState())
    b = Slave(simp, name="b")
    des = b.fmu.deserializeFMUState

    def patched(offset, value):
        return blob[:offset] + value + blob[offset + len(value):]

    n = len(blob)
    assert f"is {n} bytes" in b.errors_of(des, blob[:-1]) and "truncated" in b.errors_of(des, blob[:-1])
    assert f"has {n + 1} bytes" in b.errors_of(des, blob + b"\0")
    assert "format version 2; this FMU reads version 1" in b.errors_of(des, patched(4, b"\2"))
    assert "no 'R4FS' header" in b.errors_of(des, b"PK\3\4" + blob[4:])
    assert "corrupted" in b.errors_of(des, patched(200, bytes([blob[200] ^ 1])))
    h = Slave(hf, name="h")
    hf_blob = h.fmu.serializeFMUState(h.fmu.getFMUState())
    msg = b.errors_of(des, hf_blob)
    assert f"has {len(hf_blob)} bytes" in msg and f"a state of R4Simplified is {n} bytes" in msg
    guid = a.md.guid.encode()
    other = patched(12, b"{" + b"0" * (len(guid) - 2) + b"}")
    assert "not by this R4Simplified" in b.errors_of(des, other)
    me = Slave(simp, kind="me", name="m")
    me_blob = me.fmu.serializeFMUState(me.fmu.getFMUState())
    assert "saved by a model-exchange instance; this one is co-simulation" in b.errors_of(des, me_blob)
    # and the instance is still usable, at its own time
    _steps(b, 0.0, [1e-4])


# ---------------------------------------------------------------- the FMU's messages reach the user

@pytest.mark.parametrize("fmi", FMI)
def test_host_errors_carry_the_fmus_cause(built, fmi):
    """Every FMU failure the host reports carries the FMU's own logged cause: a refused parameter
    at initialization names the parameter, a refused step names the input, a refused set names the
    variable."""
    from r4cosim.host.errors import R4Error
    from r4cosim.host.plant import Plant
    path = built[("R4Simplified", fmi)]
    p = Plant.open(path)
    try:
        p.set_parameters({"l_arm": -1})
        with pytest.raises(R4Error, match=r"parameter l_arm = -1 is invalid.*initialization failed"):
            p.initialize()
    finally:
        p.close()
    p = Plant.open(path)
    try:
        p.initialize()
        s = p.slave
        set_real = s.setFloat64 if p.fmi3 else s.setReal
        set_real([p.vr["tau[2]"]], [float("nan")])
        with pytest.raises(Exception):
            s.doStep(0.0, 1e-4)
        assert "input tau[2] = nan N.m is not a finite number; " in p.last_message()
        assert "DoStep: step from t = 0 s refused" in p.last_message()
        with pytest.raises(Exception):
            set_real([p.vr["q[1]"]], [0.3])
        assert p.last_message().endswith("q[1] is an output and cannot be set")
    finally:
        p.close()
