"""Speed of the R4HighFidelity plant beside R4Simplified (goal: the adaptive loop at RTF >= 20).

    python benchmarks/bench_highfidelity.py [--repeat N] [--no-dostep]

1. Cost of one 0.1 ms fmi2DoStep of each FMU through ctypes, with the effects switched on or off
   (the C driver of benchmarks/bench_dostep.py sets no parameters).
2. Real-time factor of closed-loop runs through the host (compiled loop): the adaptive
   pick-and-place (30 G, 0.74 s, the run a plant-swap check makes) and the
   20 s spiral with the Cartesian PID, on both plants; best of N + 1 repeats, the two plants
   interleaved (the first call warms up numba and the FMU build).
Not part of the test suite.
"""

from __future__ import annotations

import argparse
import ctypes
import functools
import sys
import time
from pathlib import Path

from r4cosim.bench import interleaved
from r4cosim.fmu.build import ensure_fmu
from r4cosim.host.run import run

HERE = Path(__file__).resolve().parent
SWITCHES = ("gravity_on", "rod_forearms", "friction_on", "geometry_errors_on", "drive_on", "quantization_on")


def dostep_us(model, switches=None, n=200_000):
    """Mean cost of fmi2DoStep (0.1 ms, constant small torques) called through ctypes."""
    from r4cosim.fmu.testing import open_instance
    inst = open_instance(ensure_fmu(model), start={}, initialize=False)
    for k, v in (switches or {}).items():
        inst.fmu.setInteger([inst.vr[k]], [v])
    inst.fmu.exitInitializationMode()
    dll, comp = inst.fmu.dll, inst.fmu.component
    do = dll.fmi2DoStep
    do.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
    inst.set([f"tau[{i}]" for i in range(1, 5)], [0.1, -0.1, 0.05, 0.0])
    h = 1e-4
    t0 = time.perf_counter()
    for k in range(n):
        do(comp, k * h, h, 1)
    t1 = time.perf_counter()
    for k in range(n):
        pass
    t2 = time.perf_counter()
    inst.fmu.terminate()
    inst.fmu.freeInstance()
    return ((t1 - t0) - (t2 - t1)) / n * 1e6


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--no-dostep", action="store_true", help="skip the C-driver doStep timing")
    a = p.parse_args(argv)
    plants = {"simplified": "R4Simplified", "highfidelity": "R4HighFidelity"}
    if not a.no_dostep:
        print("fmi2DoStep (0.1 ms) through ctypes, minus the empty Python loop (us per step; the ctypes call "
              "itself is part of it, so compare the rows, not the absolute values)")
        print(f"  R4Simplified                 {dostep_us('R4Simplified'):.2f}")
        print(f"  R4HighFidelity, all effects  {dostep_us('R4HighFidelity'):.2f}")
        print(f"  R4HighFidelity, all off      {dostep_us('R4HighFidelity', {s: 0 for s in SWITCHES}):.2f}")
    cases = [("pick_and_place", "adaptive", {}), ("spiral", "pid", {})]
    print("\n| run | plant | sim time (s) | wall (s) | RTF |\n|---|---|---|---|---|")
    def timed(traj, ctrl, name, kw):
        r = run(traj, ctrl, plant=name, **kw)
        return r.wall_time_s, r.summary()      # not the run: its recording would pile up over the repeats

    for traj, ctrl, kw in cases:
        runs = interleaved({name: functools.partial(timed, traj, ctrl, name, kw) for name in plants}, a.repeat + 1)
        for name in plants:
            wall, s = min(runs[name], key=lambda v: v[0])
            print(f"| {traj} {ctrl} | {name} | {s['sim_time_s']:.2f} | {wall:.4f} | "
                  f"{s['realtime_factor']:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
