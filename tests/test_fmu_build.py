"""Building the plant FMU: validation, layout, staleness, errors, sources that rebuild."""

import ctypes
import re
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from r4cosim.fmu import build
from r4cosim.fmu.build import FMUBuildError, MODELS, build_fmu, default_build_dir, ensure_fmu


@pytest.fixture(scope="session")
def fmu(tmp_path_factory):
    return build_fmu(out_dir=tmp_path_factory.getbasetemp() / "fmu")


def test_validates_without_problems(fmu):
    assert validate_fmu(str(fmu)) == []


def test_model_description(fmu):
    md = read_model_description(str(fmu))
    assert md.fmiVersion == "2.0"
    assert md.coSimulation.modelIdentifier == md.modelExchange.modelIdentifier == "R4Simplified"
    assert md.coSimulation.canGetAndSetFMUstate and md.modelExchange.providesDirectionalDerivative
    assert md.defaultExperiment.stopTime == "1" or float(md.defaultExperiment.stopTime) == 1.0
    assert float(md.defaultExperiment.stepSize) == 1e-4
    assert {u.name for u in md.unitDefinitions} >= {"m", "rad", "rad/s", "m/s", "m/s2", "N.m", "kg", "kg.m2", "s"}
    v = {x.name: x for x in md.modelVariables}
    for i in range(1, 5):
        assert v[f"tau[{i}]"].causality == "input" and v[f"tau[{i}]"].unit == "N.m"
        assert v[f"q[{i}]"].causality == "output" and v[f"q[{i}]"].unit == "rad"
        assert v[f"tau_applied[{i}]"].causality == "output"
    assert v["n_clipped"].type == "Integer" and v["n_clipped"].causality == "output"
    assert v["m_payload"].causality == "input" and v["m_payload"].unit == "kg"
    assert v["x_start[3]"].variability == "fixed" and float(v["x_start[3]"].start) == -0.55
    assert v["h_internal"].variability == "fixed"
    assert v["tau_peak"].variability == "tunable" and float(v["tau_peak"].start) == 127.0
    assert float(v["w_corner"].start) == pytest.approx(28.797932657906436, rel=1e-15)
    assert float(v["w_max"].start) == pytest.approx(57.59586531581287, rel=1e-15)
    assert float(v["M_plate"].start) + 2 * float(v["M_forearm"].start) == pytest.approx(0.625)
    assert float(v["I_act"].start) + float(v["I_arm"].start) == pytest.approx(0.012)
    assert [d.variable.name for d in md.derivatives] == ["der(x[1])", "der(x[2])", "der(x[3])",
                                                          "der(v[1])", "der(v[2])", "der(v[3])"]
    assert md.numberOfEventIndicators == 0


def test_c_header_agrees_with_xml(fmu):
    md = read_model_description(str(fmu))
    with zipfile.ZipFile(fmu) as zf:
        header = zf.read("sources/R4Simplified_vars.h").decode()
    enum = {name: int(vr) for name, vr in re.findall(r"(VR_\w+) = (\d+),", header)}
    for v in md.modelVariables:
        assert enum["VR_" + re.sub(r"[^0-9A-Za-z]+", "_", v.name).strip("_")] == v.valueReference
    assert md.guid in header


def test_layout_and_exports(fmu):
    with zipfile.ZipFile(fmu) as zf:
        names = set(zf.namelist())
    assert {"modelDescription.xml", "binaries/linux64/R4Simplified.so", "sources/fmi2_glue.c",
            "sources/r4_kinematics.c", "sources/R4Simplified.c", "sources/config.h"} <= names
    if shutil.which("nm"):
        d = extract(str(fmu))
        out = subprocess.run(["nm", "-D", "--defined-only", f"{d}/binaries/linux64/R4Simplified.so"],
                             capture_output=True, text=True).stdout
        syms = [line.split()[-1] for line in out.splitlines() if line.split()[1:2] == ["T"]]
        assert "fmi2DoStep" in syms and all(s.startswith("fmi2") for s in syms), syms


@pytest.mark.parametrize("fmi_type", ["CoSimulation", "ModelExchange"])
def test_simulate_default_experiment(fmu, fmi_type):
    """The default experiment (1 s, tau[1] = 2 N.m from its start value) shows the plant: arm 1 swings
    down and comes to rest on its lower stop."""
    res = simulate_fmu(str(fmu), fmi_type=fmi_type, output=["q[1]", "x[3]", "n_at_stop"])
    assert res["time"][-1] == pytest.approx(1.0)
    assert np.all(np.isfinite(res["q[1]"])) and res["n_at_stop"][-1] == 1
    assert res["q[1]"][-1] == pytest.approx(np.radians(110.0), abs=1e-3)   # on the stop, 2 N.m compresses it


def test_sources_rebuild_the_binary(fmu, tmp_path):
    """sources/ is complete: the C files alone (with fmpy's FMI headers) give a working binary."""
    d = extract(str(fmu), unzipdir=str(tmp_path / "x"))
    md = read_model_description(str(fmu))
    srcs = [f"{d}/sources/{f}" for f in md.buildConfigurations[0].sourceFileSets[0].sourceFiles]
    lib = tmp_path / "rebuilt.so"
    subprocess.run(["cc", *build.CFLAGS, "-I", f"{d}/sources", "-I", str(build.fmi_include_dir()), *srcs,
                    "-o", str(lib), "-lm"], check=True, capture_output=True)
    dll = ctypes.CDLL(str(lib))
    dll.fmi2GetVersion.restype = ctypes.c_char_p
    assert dll.fmi2GetVersion() == b"2.0" and hasattr(dll, "fmi2DoStep")


@pytest.mark.skipif(shutil.which("cmake") is None, reason="fmpy's source build needs cmake")
def test_fmpy_builds_from_sources(fmu, tmp_path):
    from fmpy.build import build_platform_binary
    d = extract(str(fmu), unzipdir=str((tmp_path / "x").absolute()))
    shutil.rmtree(f"{d}/binaries")
    build_platform_binary(d)
    assert list((tmp_path / "x" / "binaries").rglob("R4Simplified.*"))


def test_up_to_date_build_is_reused_and_stale_is_rebuilt(tmp_path):
    p = build_fmu(out_dir=tmp_path)
    t0 = p.stat().st_mtime_ns
    assert build_fmu(out_dir=tmp_path) == p and p.stat().st_mtime_ns == t0
    build_fmu(out_dir=tmp_path, cflags_extra=("-DR4_SOMETHING=1",))  # different flags: stale
    t1 = p.stat().st_mtime_ns
    assert t1 != t0
    p.write_bytes(b"not a zip")  # damaged: rebuilt
    build_fmu(out_dir=tmp_path, cflags_extra=("-DR4_SOMETHING=1",))
    assert validate_fmu(str(p)) == []
    build_fmu(out_dir=tmp_path, cflags_extra=("-DR4_SOMETHING=1",), force=True)
    assert p.stat().st_mtime_ns != t1


def test_compile_error_is_reported(tmp_path):
    bad = tmp_path / "bad.h"
    bad.write_text("#error this is the compiler talking\n")
    with pytest.raises(FMUBuildError) as e:
        build_fmu(out_dir=tmp_path / "out", cflags_extra=("-include", str(bad)))
    assert "this is the compiler talking" in e.value.stderr and "compiling R4Simplified failed" in str(e.value)
    assert not (tmp_path / "out" / "R4Simplified.fmu").exists()


def test_missing_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.raises(FMUBuildError, match="no C compiler"):
        build_fmu(out_dir=tmp_path)


def test_unknown_model(tmp_path):
    assert MODELS[0] == "R4Simplified" and "R4HighFidelity" in MODELS
    with pytest.raises(ValueError, match="known models: R4Simplified"):
        build_fmu("R4Nothing", out_dir=tmp_path)


def test_default_build_dir(tmp_path, monkeypatch):
    assert default_build_dir() == build.PACKAGE_DIR.parent / "build" / "fmu"  # running from the checkout
    monkeypatch.setattr(build, "PACKAGE_DIR", tmp_path / "site-packages" / "r4cosim" / "fmu")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert default_build_dir() == tmp_path / "cache" / "r4cosim" / "fmu"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert str(default_build_dir()).endswith(".cache/r4cosim/fmu")


def test_ensure_fmu_and_command_line(tmp_path):
    p = ensure_fmu()
    assert p == default_build_dir() / "R4Simplified.fmu" and p.is_file()
    r = subprocess.run([sys.executable, "-m", "r4cosim.fmu.build", "--out", str(tmp_path),
                        "--model", "R4Simplified"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(tmp_path / "R4Simplified.fmu")
