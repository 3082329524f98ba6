"""Modelica version of the R4 plant (package ``R4`` in the folder ``R4/``).

``R4.SimplifiedPlant`` has the variable names of the C FMU ``R4Simplified`` (the README's plant contract).
This module keeps the tool-specific glue: where the package lives, and how to simulate a model
that uses it with rumoca (the Modelica compiler on PyPI, optional dependency ``r4cosim[modelica]``).
``export_fmu.mos`` (beside this file) exports the same model as an FMU with OpenModelica.

rumoca 0.10.2 facts that shape this module (measured when it was written):
- it has no ``inputs=`` option for simulate(): drive the plant's inputs from a small wrapper model
  whose equations give them as functions of ``time`` (see :func:`wrapper_source`);
- it bundles no Modelica Standard Library: the R4 package is self-contained;
- its session reads sibling .mo files of a compiled file (for a bare file name: those of the
  working directory), so wrappers are compiled from a string (``Session.loads``) named inside an
  empty temporary folder, with this folder as the library root.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

MODELICA_DIR: Path = Path(__file__).resolve().parent
"""The folder that holds the Modelica package folder ``R4/`` (the library root for tools)."""

PACKAGE_DIR: Path = MODELICA_DIR / "R4"
"""The package folder ``R4/`` itself (package.mo, package.order, one file per class)."""

EXPORT_SCRIPT: Path = MODELICA_DIR / "export_fmu.mos"
"""OpenModelica script that exports ``R4.SimplifiedPlant`` as the FMU ``R4Simplified_OM``."""

#: Tight tolerances: rumoca's defaults gave about 4e-7 m of plate-position error over 0.2 s.
DEFAULT_RTOL = 1e-12
DEFAULT_ATOL = 1e-14


def rumoca_available() -> bool:
    """True if the rumoca Modelica compiler can be imported."""
    try:
        import rumoca  # noqa: F401
    except Exception:
        return False
    return True


def _fmt(value: float) -> str:
    return repr(float(value))


def wrapper_source(
    amplitudes: Sequence[float],
    frequencies: Sequence[float],
    phases: Sequence[float],
    *,
    offsets: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
    m_payload: float = 0.0,
    parameters: Mapping[str, float | Sequence[float]] | None = None,
    name: str = "R4SineDrive",
    instance: str = "plant",
) -> str:
    """Modelica source of a wrapper that drives ``R4.SimplifiedPlant`` with sinusoidal torques.

    tau[i] = offsets[i] + amplitudes[i] * sin(2 pi frequencies[i] time + phases[i])
    (N.m, Hz, rad), m_payload constant (kg). ``parameters`` are modifiers of the plant
    (e.g. ``{"x_start": [...]}``). The plant's variables appear in the result as
    ``<instance>.x[1]`` etc.
    """
    if not (len(amplitudes) == len(frequencies) == len(phases) == len(offsets) == 4):
        raise ValueError("need four amplitudes, frequencies, phases and offsets (one per motor)")
    mods = []
    for key, val in (parameters or {}).items():
        if np.ndim(val) == 0:
            mods.append(f"{key} = {_fmt(val)}")  # type: ignore[arg-type]
        else:
            items = ", ".join(_fmt(v) for v in val)  # type: ignore[union-attr]
            mods.append(f"{key} = {{{items}}}")
    modifier = f"({', '.join(mods)})" if mods else ""
    vec = lambda xs: "{" + ", ".join(_fmt(v) for v in xs) + "}"  # noqa: E731
    return f"""model {name} "Drives R4.SimplifiedPlant with sinusoidal torques of time"
  parameter Real A[4](each unit = "N.m") = {vec(amplitudes)};
  parameter Real f[4](each unit = "Hz") = {vec(frequencies)};
  parameter Real phi[4](each unit = "rad") = {vec(phases)};
  parameter Real tau0[4](each unit = "N.m") = {vec(offsets)};
  R4.SimplifiedPlant {instance}{modifier};
equation
  for i in 1:4 loop
    {instance}.tau[i] = tau0[i] + A[i]*sin(2*R4.pi*f[i]*time + phi[i]);
  end for;
  {instance}.m_payload = {_fmt(m_payload)};
end {name};
"""


def simulate_with_rumoca(
    source: str,
    stop_time: float,
    *,
    model: str | None = None,
    dt: float = 1e-3,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    solver: str | None = None,
    names: Sequence[str] | None = None,
) -> dict[str, np.ndarray]:
    """Compile a Modelica model that uses the R4 package and simulate it with rumoca.

    ``source`` is the model text (typically from :func:`wrapper_source`); ``model`` its name
    (default: the name after the first ``model`` keyword). Returns ``{"time": t, name: values}``
    for every result variable (or only ``names``), sampled every ``dt`` from 0 to ``stop_time``.
    Raises ImportError if rumoca is missing and rumoca's own errors (CompileError,
    SimulationError) with their diagnostics if the model fails.
    """
    import rumoca as rm

    if model is None:
        tokens = source.split()
        model = tokens[tokens.index("model") + 1]
    import tempfile

    # rumoca reads the sibling .mo files of the file it compiles, and a bare filename means
    # "in the working directory": name the source inside an empty folder of its own, so that
    # .mo files lying around (a user's folder, a CI checkout) cannot clash with it.
    with tempfile.TemporaryDirectory(prefix="r4-rumoca-") as tmp:
        session = rm.Session(roots=[str(MODELICA_DIR)])
        compiled = session.loads(source, model=model, filename=str(Path(tmp) / f"{model}.mo"))
    config = rm.SimConfig(rtol=rtol, atol=atol, dt=dt, solver=solver)
    result = compiled.simulate(t=(0.0, float(stop_time)), dt=dt, config=config)
    out: dict[str, np.ndarray] = {"time": np.asarray(result.time, dtype=float)}
    for key in (names if names is not None else result.names):
        out[key] = np.asarray(result[key], dtype=float)
    return out


def plant_interface(model: str = "R4.SimplifiedPlant") -> dict[str, dict[str, object]]:
    """Interface of a plant model of the package, as rumoca compiles it, in FMI's scalar names.

    Returns ``{"tau[1]": {"causality": "input", "unit": "N.m", "start": None}, ...}`` for every
    input, output (the states x, v are outputs too) and parameter; ``start`` is the default
    value of a scalar parameter (None for arrays: rumoca does not report array defaults).
    """
    import rumoca as rm

    session = rm.Session(roots=[str(MODELICA_DIR)])
    compiled = session.load(str(PACKAGE_DIR / "package.mo"), model=model)
    out: dict[str, dict[str, object]] = {}

    def add(info, causality: str, start=None) -> None:
        dims = list(info.dims)
        if not dims:
            names = [info.name]
        elif len(dims) == 1:
            names = [f"{info.name}[{i}]" for i in range(1, dims[0] + 1)]
        else:
            raise ValueError(f"{info.name}: interface arrays of rank > 1 are not expected")
        for name in names:
            out[name] = {"causality": causality, "unit": info.unit, "start": start}

    for info in compiled.inputs:
        add(info, "input")
    for info in list(compiled.outputs) + list(compiled.states):
        add(info, "output")
    for info in compiled.parameters:
        add(info, "parameter", info.value if not info.dims else None)
    return out


def find_omc() -> str | None:
    """Path of OpenModelica's ``omc`` (env var ``OMC`` or PATH), or None."""
    import os
    import shutil

    return os.environ.get("OMC") or shutil.which("omc")


def export_fmu_with_openmodelica(out_dir: str | Path, *, omc: str | None = None,
                                 timeout: float = 900.0) -> Path:
    """Run ``export_fmu.mos`` with OpenModelica in ``out_dir``; return the path of
    ``R4Simplified_OM.fmu``. Raises FileNotFoundError if omc is missing, RuntimeError (with
    omc's output) if the export fails."""
    import os
    import subprocess

    omc = omc or find_omc()
    if not omc:
        raise FileNotFoundError("OpenModelica's omc not found (set OMC or put omc on PATH)")
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, R4_MODELICA_DIR=str(MODELICA_DIR))
    proc = subprocess.run([omc, str(EXPORT_SCRIPT)], cwd=out, env=env, capture_output=True,
                          text=True, timeout=timeout)
    fmu = out / "R4Simplified_OM.fmu"
    if proc.returncode != 0 or not fmu.is_file():
        raise RuntimeError(f"OpenModelica export failed (exit {proc.returncode}):\n"
                           f"{proc.stdout}\n{proc.stderr}")
    return fmu


__all__ = [
    "MODELICA_DIR",
    "PACKAGE_DIR",
    "EXPORT_SCRIPT",
    "DEFAULT_RTOL",
    "DEFAULT_ATOL",
    "rumoca_available",
    "wrapper_source",
    "simulate_with_rumoca",
    "plant_interface",
    "find_omc",
    "export_fmu_with_openmodelica",
]
