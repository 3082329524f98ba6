"""Build the plant FMUs from their C sources with the machine's C compiler.

Each model of :data:`MODELS` lives in ``fmu/models/<Model>/`` (physics: ``<Model>.c``,
``config.h``; variables: ``variables.py``) and shares the FMI glue and kinematics of ``fmu/src/``.
The variable table generates both ``modelDescription.xml`` and the C header
``<Model>_vars.h`` (value references, GUID, start values), so the two cannot disagree.

The FMI headers are taken from the installed fmpy package (``<fmpy>/c-code``), not copied.
A hash of everything that goes into the binary (sources, generated files, FMI headers,
compiler and flags) is stored inside the FMU (``resources/r4cosim_build.json``); a stale FMU
is rebuilt.

Command line: ``python -m r4cosim.fmu.build [--out DIR] [--force] [--model NAME]``.
"""

from __future__ import annotations

import argparse
import ctypes
import hashlib
import importlib.util
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from r4cosim.fmu import vartable

__all__ = ["MODELS", "FMUBuildError", "default_build_dir", "build_fmu", "ensure_fmu", "fmi_include_dir",
           "load_variables", "main"]

#: Models that can be built (a new plant joins by adding its folder under models/ and its name here).
MODELS = ("R4Simplified",)

PACKAGE_DIR = Path(__file__).resolve().parent
SRC_DIR = PACKAGE_DIR / "src"
MODELS_DIR = PACKAGE_DIR / "models"

#: Compiler flags (besides -I and the sources); extra ones come from ``cflags_extra``.
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-fPIC", "-fvisibility=hidden", "-shared")
_BUILD_FORMAT = "1"  # bump when the layout of the FMU changes
_STAMP = "resources/r4cosim_build.json"


class FMUBuildError(RuntimeError):
    """The FMU could not be built; ``stderr`` holds the compiler's diagnostics (if any)."""

    def __init__(self, message: str, stderr: str = ""):
        super().__init__(message + (f"\n--- compiler output ---\n{stderr.strip()}" if stderr.strip() else ""))
        self.stderr = stderr


def default_build_dir() -> Path:
    """``<checkout>/build/fmu`` when the package sits in a source checkout (editable install or
    running from the repository), else ``$XDG_CACHE_HOME/r4cosim/fmu`` (default ``~/.cache``)."""
    checkout = PACKAGE_DIR.parent
    if (checkout / "pyproject.toml").is_file():
        return checkout / "build" / "fmu"
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "r4cosim" / "fmu"


def fmi_include_dir() -> Path:
    """The folder of the FMI 2 / 3 headers shipped with fmpy."""
    try:
        import fmpy
    except ImportError as e:  # pragma: no cover - fmpy is a dependency
        raise FMUBuildError("fmpy is not installed: it provides the FMI headers (pip install fmpy)") from e
    inc = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (inc / "fmi2Functions.h").is_file():
        raise FMUBuildError(f"the FMI headers are missing from {inc}: reinstall fmpy")
    return inc


def load_variables(model: str):
    """The module ``models/<model>/variables.py`` (MODEL_NAME, DESCRIPTION, VARIABLES)."""
    path = MODELS_DIR / model / "variables.py"
    spec = importlib.util.spec_from_file_location(f"r4cosim.fmu.models.{model}.variables", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _check_model(model: str) -> None:
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; known models: {', '.join(MODELS)}")


def _source_files(model: str) -> tuple[list[Path], list[Path]]:
    """(C sources, headers) of a model: the shared FMI 2 glue and kinematics, and the model folder."""
    shared_c = sorted(p for p in SRC_DIR.glob("*.c") if not p.name.startswith("fmi3"))
    shared_h = sorted(SRC_DIR.glob("*.h"))
    mdir = MODELS_DIR / model
    c_files = shared_c + sorted(mdir.glob("*.c"))
    h_files = shared_h + sorted(mdir.glob("*.h"))
    names = [p.name for p in c_files + h_files]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise FMUBuildError(f"source file names must be unique (sources/ is flat): {sorted(dup)}")
    return c_files, h_files


def _compiler() -> list[str]:
    cc = shlex.split(os.environ.get("CC") or "cc")
    if not cc or shutil.which(cc[0]) is None:
        raise FMUBuildError(f"no C compiler found (tried {cc[0] if cc else '$CC'!r}): install one "
                            "(e.g. apt-get install gcc) or set $CC to its path")
    return cc


def _platform() -> tuple[str, str]:
    if sys.platform.startswith("linux"):
        return "linux64", ".so"
    if sys.platform == "darwin":
        return "darwin64", ".dylib"
    raise FMUBuildError(f"building on {sys.platform} is not supported (Linux and macOS only)")


def _generated(model: str) -> tuple[str, str, list[str]]:
    mod = load_variables(model)
    c_files, h_files = _source_files(model)
    source_names = [p.name for p in c_files]
    xml = vartable.model_description_xml(mod.MODEL_NAME, mod.DESCRIPTION, mod.VARIABLES, source_names)
    header = vartable.c_header(mod.MODEL_NAME, mod.VARIABLES)
    return xml, header, source_names


def _stamp(model: str, cc: list[str], cflags_extra, xml: str, header: str) -> str:
    h = hashlib.sha256()
    h.update(f"format {_BUILD_FORMAT}\ncc {cc}\nflags {CFLAGS} {tuple(cflags_extra)}\n".encode())
    c_files, h_files = _source_files(model)
    inc = fmi_include_dir()
    for p in c_files + h_files + [inc / "fmi2Functions.h", inc / "fmi2FunctionTypes.h", inc / "fmi2TypesPlatform.h"]:
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    h.update(xml.encode() + b"\0" + header.encode())
    return h.hexdigest()


def _stored_stamp(fmu: Path) -> str | None:
    try:
        with zipfile.ZipFile(fmu) as zf:
            return json.loads(zf.read(_STAMP)).get("hash")
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def build_fmu(model: str = "R4Simplified", out_dir: str | os.PathLike | None = None, force: bool = False,
              cflags_extra=()) -> Path:
    """Build ``<out_dir>/<model>.fmu`` (FMI 2.0, Co-Simulation and Model Exchange) and return its path.

    Parameters
    ----------
    model : one of :data:`MODELS`.
    out_dir : folder for the FMU; default :func:`default_build_dir`.
    force : rebuild even if the FMU there is up to date.
    cflags_extra : more compiler flags (e.g. ``("-march=native",)``); part of the staleness hash.

    Raises
    ------
    FMUBuildError
        No C compiler, a compile error (the compiler's stderr is in the message and in ``.stderr``),
        or a binary that lacks the FMI functions.
    """
    _check_model(model)
    cflags_extra = tuple(str(f) for f in cflags_extra)
    out = Path(out_dir) if out_dir is not None else default_build_dir()
    out.mkdir(parents=True, exist_ok=True)
    fmu_path = out / f"{model}.fmu"
    cc = _compiler()
    xml, header, _ = _generated(model)
    stamp = _stamp(model, cc, cflags_extra, xml, header)
    if not force and fmu_path.is_file() and _stored_stamp(fmu_path) == stamp:
        return fmu_path

    platform, ext = _platform()
    c_files, h_files = _source_files(model)
    with tempfile.TemporaryDirectory(prefix=f"{model}-build-") as tmp:
        tmp = Path(tmp)
        gen_h = tmp / f"{model}_vars.h"
        gen_h.write_text(header)
        lib = tmp / f"{model}{ext}"
        cmd = [*cc, *CFLAGS, *cflags_extra, "-I", str(tmp), "-I", str(MODELS_DIR / model), "-I", str(SRC_DIR),
               "-I", str(fmi_include_dir()), *map(str, c_files), "-o", str(lib), "-lm"]
        try:
            res = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as e:
            raise FMUBuildError(f"could not run the C compiler {cc[0]!r}: {e}") from e
        if res.returncode != 0:
            raise FMUBuildError(f"compiling {model} failed (exit code {res.returncode}): {shlex.join(cmd)}",
                                res.stderr + res.stdout)
        _check_exports(lib)
        info = {"hash": stamp, "model": model, "compiler": shlex.join(cc),
                "cflags": list(CFLAGS + cflags_extra), "format": _BUILD_FORMAT}
        zpath = tmp / f"{model}.fmu"
        with zipfile.ZipFile(zpath, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", xml)
            zf.write(lib, f"binaries/{platform}/{model}{ext}")
            for p in c_files + h_files:
                zf.write(p, f"sources/{p.name}")
            zf.writestr(f"sources/{gen_h.name}", header)
            zf.writestr(_STAMP, json.dumps(info, indent=1))
        # atomic replacement: a concurrent reader never sees a half-written FMU
        part = out / f".{model}.fmu.{os.getpid()}.part"
        shutil.copyfile(zpath, part)
        os.replace(part, fmu_path)
    return fmu_path


_FMI2_FUNCTIONS = (
    "fmi2GetTypesPlatform fmi2GetVersion fmi2SetDebugLogging fmi2Instantiate fmi2FreeInstance "
    "fmi2SetupExperiment fmi2EnterInitializationMode fmi2ExitInitializationMode fmi2Terminate fmi2Reset "
    "fmi2GetReal fmi2GetInteger fmi2GetBoolean fmi2GetString fmi2SetReal fmi2SetInteger fmi2SetBoolean "
    "fmi2SetString fmi2GetFMUstate fmi2SetFMUstate fmi2FreeFMUstate fmi2SerializedFMUstateSize "
    "fmi2SerializeFMUstate fmi2DeSerializeFMUstate fmi2GetDirectionalDerivative fmi2EnterEventMode "
    "fmi2NewDiscreteStates fmi2EnterContinuousTimeMode fmi2CompletedIntegratorStep fmi2SetTime "
    "fmi2SetContinuousStates fmi2GetDerivatives fmi2GetEventIndicators fmi2GetContinuousStates "
    "fmi2GetNominalsOfContinuousStates fmi2SetRealInputDerivatives fmi2GetRealOutputDerivatives fmi2DoStep "
    "fmi2CancelStep fmi2GetStatus fmi2GetRealStatus fmi2GetIntegerStatus fmi2GetBooleanStatus "
    "fmi2GetStringStatus"
).split()


def _check_exports(lib: Path) -> None:
    try:
        dll = ctypes.CDLL(str(lib))
    except OSError as e:
        raise FMUBuildError(f"the built library {lib.name} cannot be loaded: {e}") from e
    missing = [f for f in _FMI2_FUNCTIONS if not hasattr(dll, f)]
    if missing:
        raise FMUBuildError(f"the built library lacks FMI functions {missing} (function-name prefix not "
                            "disabled?)")


def ensure_fmu(model: str = "R4Simplified") -> Path:
    """The built FMU of ``model`` in :func:`default_build_dir`, built when missing or stale."""
    return build_fmu(model)


def main(argv=None) -> int:
    """``python -m r4cosim.fmu.build [--out DIR] [--force] [--model NAME]``: build and print the paths."""
    p = argparse.ArgumentParser(prog="python -m r4cosim.fmu.build", description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None, help="output folder (default: %(default)s -> build/fmu in a checkout, "
                                               "else the user cache)")
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    p.add_argument("--model", action="append", choices=MODELS, help="model to build (repeatable; default: all)")
    args = p.parse_args(argv)
    try:
        for m in args.model or MODELS:
            print(build_fmu(m, out_dir=args.out, force=args.force))
    except FMUBuildError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
