"""FMI 3.0 plants: built from the same sources as the FMI 2.0 ones, validated and simulated by fmpy,
accepted by the host, and giving the FMI 2.0 trajectories bit for bit in the closed loop."""

import ctypes
import math
import zipfile
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from r4cosim.fmu.testing import TAU, Q  # the contract's variable names
from r4cosim.fmu.build import MODELS, MODELS_DIR, build_all, build_fmu, fmu_file_name, parse_fmi_option

ERROR = 3
PLANTS = [m for m in ("R4Simplified", "R4HighFidelity") if m in MODELS and (MODELS_DIR / m).is_dir()]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """{model: (FMI 2 path, FMI 3 path)} built into one folder."""
    out = tmp_path_factory.getbasetemp() / "fmu"     # shared by the FMU tests: each FMU is built once
    return {m: (str(build_fmu(m, out_dir=out)), str(build_fmu(m, out_dir=out, fmi_version="3.0"))) for m in PLANTS}


class Inst:
    """An fmpy FMU3Slave (or FMU3Model) with the messages it logged."""

    def __init__(self, path, kind="cs", initialize=True):
        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3Model, FMU3Slave
        self.md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.log = []

        def logger(env, status, category, message):
            self.log.append((status, message.decode("utf-8", "replace")))

        cls = FMU3Slave if kind == "cs" else FMU3Model
        ident = (self.md.coSimulation if kind == "cs" else self.md.modelExchange).modelIdentifier
        self.fmu = cls(guid=self.md.guid, unzipDirectory=extract(path), modelIdentifier=ident, instanceName="t3")
        self.fmu.instantiate(logMessage=logger)
        if initialize:
            self.fmu.enterInitializationMode(startTime=0.0)
            self.fmu.exitInitializationMode()

    def refs(self, *names):
        return [self.vr[n] for n in names]

    def errors_since(self, n):
        return "\n".join(m for st, m in self.log[n:] if st == ERROR)

    def close(self):
        try:
            self.fmu.terminate()       # refused (fmi3Error) in the instantiated state
        except Exception:
            pass
        self.fmu.freeInstance()


def refused(inst, fn, *args, match):
    n = len(inst.log)
    with pytest.raises(Exception):
        fn(*args)
    msgs = inst.errors_since(n)
    assert match in msgs, msgs
    return msgs


# ---------------------------------------------------------------------- build and validation

@pytest.mark.parametrize("model", PLANTS)
def test_fmi3_fmu_builds_and_validates(built, model):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu
    p2, p3 = built[model]
    assert p3.endswith(f"{model}_fmi3.fmu") and p3.rsplit("/", 1)[0] == p2.rsplit("/", 1)[0]
    assert validate_fmu(p3) == []
    md2, md3 = read_model_description(p2), read_model_description(p3, validate=True)
    assert md3.fmiVersion == "3.0" and md3.guid == md2.guid
    assert md3.coSimulation is not None and md3.modelExchange is not None
    # the same contract names, value references and causalities; Real -> Float64, Integer -> Int32
    v2 = {v.name: (v.valueReference, v.causality, v.variability) for v in md2.modelVariables}
    v3 = {v.name: (v.valueReference, v.causality, v.variability) for v in md3.modelVariables if v.name != "time"}
    assert v2 == v3
    types3 = {v.name: v.type for v in md3.modelVariables}
    assert types3["tau[1]"] == "Float64" and types3["q[4]"] == "Float64" and types3["n_clipped"] == "Int32"
    assert types3["time"] == "Float64"
    assert [u.variable.name for u in md3.outputs] == [u.variable.name for u in md2.outputs]
    assert [u.variable.name for u in md3.derivatives] == [u.variable.name for u in md2.derivatives]
    assert {u.variable.name for u in md3.initialUnknowns} == {u.variable.name for u in md2.initialUnknowns}
    with zipfile.ZipFile(p3) as z:
        names = set(z.namelist())
        bd = ET.fromstring(z.read("sources/buildDescription.xml"))
    assert f"binaries/x86_64-linux/{model}.so" in names
    listed = [f.get("name") for f in bd.iter("SourceFile")]
    assert "fmi3_glue.c" in listed and "fmu_core.c" in listed and f"{model}.c" in listed
    assert "fmi2_glue.c" not in listed
    assert all(f"sources/{f}" in names for f in listed)


@pytest.mark.parametrize("model", PLANTS)
def test_fmpy_simulates_fmi3_as_fmi2(built, model):
    """fmpy's own simulate_fmu (co-simulation and model exchange) gives the FMI 2 results."""
    from fmpy import simulate_fmu
    p2, p3 = built[model]
    inputs = np.array([(0.0, 2.0, -1.0, 0.5, 1.5), (0.02, 2.0, -1.0, 0.5, 1.5)],
                      dtype=[("time", float)] + [(n, float) for n in TAU])
    for kw in ({}, {"fmi_type": "ModelExchange", "solver": "Euler"}):
        r2 = simulate_fmu(p2, stop_time=0.02, step_size=1e-4, output_interval=1e-4, input=inputs, **kw)
        r3 = simulate_fmu(p3, stop_time=0.02, step_size=1e-4, output_interval=1e-4, input=inputs, **kw)
        assert r2.dtype.names == r3.dtype.names
        for n in r2.dtype.names:
            np.testing.assert_allclose(r3[n], r2[n], rtol=0, atol=1e-12, err_msg=f"{kw} {n}")
        assert not np.allclose(r3["x[3]"], r3["x[3]"][0])   # the plate moved


def test_build_helpers(tmp_path):
    assert fmu_file_name("R4Simplified", "3.0") == "R4Simplified_fmi3.fmu"
    assert fmu_file_name("R4Simplified") == "R4Simplified.fmu"
    assert parse_fmi_option("all") == ("2.0", "3.0") and parse_fmi_option("3") == ("3.0",)
    with pytest.raises(ValueError):
        parse_fmi_option("4")
    with pytest.raises(ValueError):
        build_fmu("R4Simplified", out_dir=tmp_path, fmi_version="1.0")
    paths = build_all(("3.0",), models=["R4Simplified"], out_dir=tmp_path)
    assert [p.name for p in paths] == ["R4Simplified_fmi3.fmu"]
    mtime = paths[0].stat().st_mtime_ns
    assert build_fmu("R4Simplified", out_dir=tmp_path, fmi_version="3.0").stat().st_mtime_ns == mtime  # up to date


# ---------------------------------------------------------------------- the FMI 3 API

def test_fmi3_step_outputs_and_states(built):
    p3 = built["R4Simplified"][1]
    s = Inst(p3)
    try:
        h = 1e-4
        s.fmu.setFloat64(s.refs(*TAU), [30.0, -20.0, 10.0, 40.0])
        out = s.fmu.doStep(0.0, h)
        assert out == (False, False, False, pytest.approx(h, abs=1e-15))
        state = s.fmu.getFMUState()
        for k in range(1, 20):
            s.fmu.doStep(k * h, h)
        q_a = s.fmu.getFloat64(s.refs(*Q))
        assert s.fmu.getFloat64([s.vr["time"]])[0] == pytest.approx(20 * h, abs=1e-15)
        assert s.fmu.getInt32([s.vr["n_clipped"]])[0] in range(0, 5)
        s.fmu.setFMUState(state)                       # back to t = h: the same steps again
        for k in range(1, 20):
            s.fmu.doStep(k * h, h)
        assert s.fmu.getFloat64(s.refs(*Q)) == q_a
        s.fmu.freeFMUState(state)
        # time and values together, in any order
        t_q = s.fmu.getFloat64([s.vr["q[2]"], s.vr["time"], s.vr["q[1]"]])
        assert t_q == [q_a[1], pytest.approx(20 * h, abs=1e-15), q_a[0]]
    finally:
        s.close()


def test_fmi3_nan_torque_refused_and_instance_usable(built):
    p3 = built["R4Simplified"][1]
    s = Inst(p3)
    try:
        h = 1e-4
        s.fmu.doStep(0.0, h)
        q0 = s.fmu.getFloat64(s.refs(*Q))
        s.fmu.setFloat64(s.refs(*TAU), [0.0, math.nan, 0.0, 0.0])
        # status fmi3Error straight from the C function, and a message naming the input
        f = s.fmu.dll.fmi3DoStep
        flags = [ctypes.c_bool(True), ctypes.c_bool(True), ctypes.c_bool(True)]
        last = ctypes.c_double(-1.0)
        n = len(s.log)
        st = f(s.fmu.component, ctypes.c_double(h), ctypes.c_double(h), ctypes.c_bool(True),
               *[ctypes.byref(b) for b in flags], ctypes.byref(last))
        assert st == ERROR
        msgs = s.errors_since(n)
        assert "tau[2] = nan" in msgs and "fmi3DoStep" in msgs, msgs
        assert [b.value for b in flags] == [False, False, False]
        assert last.value == pytest.approx(h, abs=1e-15)             # lastSuccessfulTime: unchanged
        assert s.fmu.getFloat64(s.refs(*Q)) == q0                    # the state is unchanged
        s.fmu.setFloat64(s.refs(*TAU), [1.0, 1.0, 1.0, 1.0])
        s.fmu.doStep(h, h)                                           # usable again
        assert s.fmu.getFloat64([s.vr["time"]])[0] == pytest.approx(2 * h, abs=1e-15)
        s.fmu.setFloat64([s.vr["m_payload"]], [-1.0])
        refused(s, s.fmu.doStep, 2 * h, h, match="m_payload = -1")
        s.fmu.setFloat64([s.vr["tau[3]"], s.vr["m_payload"]], [math.inf, 0.0])
        refused(s, s.fmu.doStep, 2 * h, h, match="tau[3] = inf")
    finally:
        s.close()


def test_fmi3_errors_name_the_problem(built):
    p3 = built["R4Simplified"][1]
    s = Inst(p3, initialize=False)
    try:
        refused(s, s.fmu.doStep, 0.0, 1e-4, match="fmi3DoStep must not be called in state 'instantiated'")
        s.fmu.enterInitializationMode(startTime=0.0)
        s.fmu.exitInitializationMode()
        refused(s, s.fmu.getFloat64, [999], match="unknown value reference 999")
        refused(s, s.fmu.getInt32, [s.vr["q[1]"]], match="not of type Int32")
        refused(s, s.fmu.getFloat64, [s.vr["n_clipped"]], match="not of type Float64")
        refused(s, s.fmu.setFloat64, [s.vr["q[1]"]], [0.3], match="q[1] is an output")
        refused(s, s.fmu.setFloat64, [s.vr["x_start[1]"]], [0.1], match="before fmi3ExitInitializationMode")
        refused(s, s.fmu.getBoolean, [1], match="no Boolean variables")
        refused(s, s.fmu.doStep, 0.5, 1e-4, match="does not match the FMU's time")
        refused(s, s.fmu.doStep, 0.0, -1e-4, match="must be positive")
        refused(s, s.fmu.enterConfigurationMode, match="not supported")
        refused(s, s.fmu.enterStepMode, match="not supported")
        refused(s, s.fmu.serializeFMUState, None, match="FMUstate is NULL or not a state made by fmi3GetFMUState")
        refused(s, s.fmu.enterInitializationMode, match="'step mode'")
        s.fmu.reset()                                                 # back to instantiated
        refused(s, s.fmu.getFloat64, [s.vr["q[1]"]], match="fmi3GetFloat64 must not be called")
    finally:
        s.close()


def test_fmi3_model_exchange_derivatives(built):
    p2, p3 = built["R4Simplified"]
    m = Inst(p3, kind="me")
    try:
        assert m.fmu.getNumberOfContinuousStates() == 6 and m.fmu.getNumberOfEventIndicators() == 0
        m.fmu.updateDiscreteStates()
        m.fmu.enterContinuousTimeMode()
        m.fmu.setFloat64(m.refs(*TAU), [5.0, -5.0, 5.0, -5.0])
        der = (ctypes.c_double * 6)()
        m.fmu.getContinuousStateDerivatives(der, 6)
        dd = m.fmu.getDirectionalDerivative([m.vr["der(v[1])"]], [m.vr["tau[1]"]], [1.0])
        assert np.all(np.isfinite(list(der))) and np.isfinite(dd[0])
    finally:
        m.close()
    from r4cosim.fmu.testing import open_instance
    m2 = open_instance(p2, kind="me")
    m2.fmu.newDiscreteStates()
    m2.fmu.enterContinuousTimeMode()
    m2.set(TAU, [5.0, -5.0, 5.0, -5.0])
    der2 = (ctypes.c_double * 6)()
    m2.fmu.getDerivatives(der2, 6)
    assert list(der) == list(der2)
    assert dd == m2.fmu.getDirectionalDerivative([m2.vr["der(v[1])"]], [m2.vr["tau[1]"]], [1.0])


# ---------------------------------------------------------------------- the host

@pytest.mark.parametrize("model", PLANTS)
def test_host_contract_accepts_fmi3(built, model):
    from fmpy import read_model_description
    from r4cosim.host.plant import Plant, check_contract
    p3 = built[model][1]
    assert check_contract(read_model_description(p3)) == []
    p = Plant.open(p3)
    try:
        assert p.fmi3 and p.has("x") and p.has("tau_applied") and p.has("m_payload")
        p.set_parameters({"M_plate": 0.4})
        p.initialize(0.0)
        assert len(p.get_reals(Q)) == 4
        names = [f.__name__ for f in p.entry_points()]
        assert names == ["fmi3SetFloat64", "fmi3GetFloat64", "fmi3DoStep", "fmi3GetInt32"]
    finally:
        p.close()


@pytest.mark.parametrize("model", PLANTS)
def test_closed_loop_fmi3_identical_to_fmi2(built, model):
    from r4cosim.host.run import run
    p2, p3 = built[model]
    kw = {} if model == "R4Simplified" else {"t_end": 0.3}
    r2 = run("pick_and_place", "adaptive", plant=p2, payload_kg=0.2, **kw)
    r3 = run("pick_and_place", "adaptive", plant=p3, payload_kg=0.2, **kw)
    assert r2.completed and r3.completed, (r2.status, r3.status)
    for k in ("t", "X", "q", "tau_cmd", "tau_applied", "w", "payload", "clipped"):
        a, b = getattr(r2, k), getattr(r3, k)
        assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True), k
    assert r3.summary()["rmse_mm"] == r2.summary()["rmse_mm"]
    assert r3.metadata["plant"]["fmiVersion"] == "3.0" and r2.metadata["plant"]["fmiVersion"] == "2.0"


def test_fmpy_rebuilds_fmi3_from_sources(built, tmp_path):
    """sources/ + buildDescription.xml are complete: fmpy's CMake build makes a working binary."""
    import shutil
    from fmpy import simulate_fmu
    from fmpy.build import build_platform_binary
    from fmpy.model_description import read_build_description
    if shutil.which("cmake") is None:
        pytest.skip("cmake is not installed")
    p3 = built["R4Simplified"][1]
    (cfg,) = read_build_description(p3, validate=True)     # schema-valid, one configuration
    assert cfg.modelIdentifier == "R4Simplified" and cfg.sourceFileSets[0].language == "C99"
    d = tmp_path / "unzipped"
    with zipfile.ZipFile(p3) as z:
        z.extractall(d)
    lib = d / "binaries" / "x86_64-linux" / "R4Simplified.so"
    lib.unlink()
    build_platform_binary(d)
    assert lib.is_file()
    r = simulate_fmu(str(d), stop_time=0.002, step_size=1e-4, output_interval=1e-4)
    ref = simulate_fmu(p3, stop_time=0.002, step_size=1e-4, output_interval=1e-4)
    assert np.array_equal(r["q[1]"], ref["q[1]"])


def test_builtin_fmi3_plant_names():
    """--plant simplified-fmi3 / highfidelity-fmi3 build and run the FMI 3.0 FMUs by name, and a
    failing step names the FMI 3 call."""
    from fmpy import read_model_description
    from r4cosim.host.plant import resolve_plant
    from r4cosim.host.run import run
    from r4cosim.host import trajectories as trj
    path = resolve_plant("simplified-fmi3")
    assert read_model_description(path).fmiVersion.startswith("3.")
    r = run(trj.pick_and_place(t_move=0.1, t_end=0.3), "ff", plant="simplified-fmi3")
    assert r.completed and r.metadata["plant"]["fmiVersion"].startswith("3.")

    from r4cosim.controllers import Controller

    class Push(Controller):
        name = "push"

        def step(self, k, t, q, ref, tau, sig):
            tau[:] = [120.0] * 4
            return 0
    off = {"workspace_radius_m": 0, "z_min_m": -math.inf, "z_max_m": math.inf, "tracking_error_m": 0,
           "min_singular_value": 0}
    # without its mechanical stops the plate is pushed out of the workspace
    bad = run(trj.spiral(t_end=1.0), Push(), plant="simplified-fmi3", guards=off, params={"stops_on": 0})
    assert not bad.completed and "fmi3DoStep" in bad.status and "fmi2" not in bad.status.split(":")[0]
