"""Reference results of the plant FMUs in the layout of the FMI Cross-Check rules.

For each model: ``<Model>_in.csv`` (the open-loop input: small torque sinusoids and a
payload), ``<Model>_ref.csv`` (all outputs, simulated through fmpy) and ``<Model>_ref.opt``
(StartTime, StopTime, StepSize, RelTol, OutputInterval), in ``fmu/reference/``.

Regenerate with ``python -m r4cosim.fmu.reference [--out DIR]`` after a deliberate change of
the physics; the test suite checks that a fresh simulation still matches the stored files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

__all__ = ["REFERENCE_DIR", "OPTIONS", "make_input", "simulate", "write_reference", "main"]

REFERENCE_DIR = Path(__file__).resolve().parent / "reference"

#: Experiment of the reference run. StepSize is the communication step (10 internal steps of
#: 1e-4 s); fmpy's co-simulation loop outputs once per communication step.
OPTIONS = {"StartTime": 0.0, "StopTime": 0.5, "StepSize": 1e-3, "RelTol": 1e-6, "OutputInterval": 1e-3}


def make_input(model: str = "R4Simplified") -> np.ndarray:
    """Open-loop input: tau_i = 0.5 sin(2 pi f_i t + phi_i) N.m (f = 3, 4, 5, 6 Hz) and a 0.1 kg
    payload, sampled every 1 ms (fmpy interpolates linearly between samples)."""
    t = np.arange(0.0, OPTIONS["StopTime"] + 1e-12, 1e-3)
    names = ["time"] + [f"tau[{i}]" for i in range(1, 5)] + ["m_payload"]
    arr = np.zeros(len(t), dtype=[(n, np.float64) for n in names])
    arr["time"] = t
    for i, (f, ph) in enumerate(zip((3.0, 4.0, 5.0, 6.0), (0.0, 1.0, 2.0, 3.0)), start=1):
        arr[f"tau[{i}]"] = 0.5 * np.sin(2 * np.pi * f * t + ph)
    arr["m_payload"] = 0.1
    return arr


def simulate(fmu_path, input_signal: np.ndarray) -> np.ndarray:
    """Simulate the reference experiment (co-simulation) and return fmpy's result with all outputs."""
    from fmpy import read_model_description, simulate_fmu
    md = read_model_description(str(fmu_path))
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    return simulate_fmu(str(fmu_path), fmi_type="CoSimulation", start_time=OPTIONS["StartTime"],
                        stop_time=OPTIONS["StopTime"], output_interval=OPTIONS["OutputInterval"],
                        input=input_signal, output=outputs)


def write_reference(model: str = "R4Simplified", out_dir=None, fmu_path=None) -> list[Path]:
    """Build (if needed) and simulate ``model``; write its _in.csv, _ref.csv and _ref.opt."""
    from fmpy.util import write_csv
    from r4cosim.fmu.build import ensure_fmu
    out = Path(out_dir) if out_dir is not None else REFERENCE_DIR
    out.mkdir(parents=True, exist_ok=True)
    fmu_path = fmu_path or ensure_fmu(model)
    inp = make_input(model)
    res = simulate(fmu_path, inp)
    paths = [out / f"{model}_in.csv", out / f"{model}_ref.csv", out / f"{model}_ref.opt"]
    write_csv(str(paths[0]), inp)
    write_csv(str(paths[1]), res)
    paths[2].write_text("".join(f"{k}, {v!r}\n" for k, v in OPTIONS.items()))
    return paths


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m r4cosim.fmu.reference", description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None, help=f"output folder (default {REFERENCE_DIR})")
    p.add_argument("--model", default="R4Simplified")
    args = p.parse_args(argv)
    for path in write_reference(args.model, args.out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
