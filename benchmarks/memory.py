"""Resident memory of the plant FMU and the host over instantiate/free loops and many
simultaneous instances (issue 7: "many instances at once and instantiate/free loops do not leak").

    python benchmarks/memory.py                 # 2000 cycles, 50 instances (C and Python), 200 runs
    python benchmarks/memory.py --cycles 20000 --instances 500

C level (tests/fuzz/fuzz_fmi2.c without sanitizers, dlopen of the plain FMU): RSS from
/proc/self/statm after cycle 100 (warm), at the middle and at the end of N instantiate /
initialize / 10 steps / FMU state round trip / terminate / free cycles; before, with all and
after freeing M simultaneous instances (1000 steps each). FMU allocations through the
callbacks are counted: none may be left.
Python level (the host): RSS around N Plant.open / initialize / close cycles, M Plants open at
once, and R short closed-loop runs (pick-and-place, adaptive, 0.74 s each).
"""

import argparse
import gc
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fuzz.tools import build_fuzz_driver, run_fuzz  # noqa: E402


def rss_kb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--instances", type=int, default=50)
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--model", default="R4Simplified")
    args = ap.parse_args(argv)
    from r4cosim.fmu.build import build_fmu
    from r4cosim.host.plant import Plant
    from r4cosim.host.run import run
    from r4cosim.host.trajectories import pick_and_place
    bad = []
    with tempfile.TemporaryDirectory(prefix="r4mem_") as tmp:
        fmu = str(build_fmu(args.model, out_dir=tmp))
        driver = build_fuzz_driver(tmp, sanitize=False)
        rc, _, err, rep = run_fuzz(driver, fmu, "cycles", args.cycles)
        print(f"C  {args.cycles} instantiate/free cycles: RSS {rep['rss_start_kb']} kB (after 100) -> "
              f"{rep['rss_mid_kb']} kB (middle) -> {rep['rss_end_kb']} kB (end); FMU allocations left "
              f"{rep['live_allocs']}; rc {rc}")
        if rc or int(rep["rss_end_kb"]) - int(rep["rss_start_kb"]) > 512:
            bad.append("C cycles")
        rc, _, err, rep = run_fuzz(driver, fmu, "many", args.instances)
        print(f"C  {args.instances} instances at once (1000 steps each): RSS {rep['rss_start_kb']} kB before, "
              f"{rep['rss_mid_kb']} kB with all, {rep['rss_end_kb']} kB after freeing; FMU allocations left "
              f"{rep['live_allocs']}; rc {rc}")
        if rc:
            bad.append("C many")

        for _ in range(50):
            p = Plant.open(fmu); p.initialize(); p.close()
        gc.collect()
        r0 = rss_kb()
        t0 = time.perf_counter()
        for i in range(args.cycles):
            p = Plant.open(fmu); p.initialize(); p.close()
            if i == args.cycles // 2:
                gc.collect(); r_mid = rss_kb()
        gc.collect()
        r1 = rss_kb()
        print(f"Py {args.cycles} Plant.open/initialize/close cycles: RSS {r0} kB -> {r_mid} kB -> {r1} kB "
              f"({(time.perf_counter() - t0) / args.cycles * 1e3:.2f} ms per cycle)")
        if r1 - r0 > 2048:
            bad.append("Python cycles")
        r0 = rss_kb()
        plants = [Plant.open(fmu, instance_name=f"p{i}") for i in range(args.instances)]
        for p in plants:
            p.initialize()
        r_all = rss_kb()
        for p in plants:
            p.close()
        del plants
        gc.collect()
        print(f"Py {args.instances} Plants open at once: RSS {r0} kB before, {r_all} kB with all, {rss_kb()} kB after")

        tr = pick_and_place(t_move=0.08, payload_schedule_kg=0.2)
        for _ in range(5):
            run(tr, "adaptive", plant=fmu)
        gc.collect()
        r0 = rss_kb()
        for i in range(args.runs):
            run(tr, "adaptive", plant=fmu)
            if i == args.runs // 2:
                gc.collect(); r_mid = rss_kb()
        gc.collect()
        r1 = rss_kb()
        print(f"Py {args.runs} closed-loop runs (adaptive pick-and-place, {tr.t.size} steps): RSS {r0} kB -> "
              f"{r_mid} kB -> {r1} kB")
        if r1 - r0 > 4096:
            bad.append("Python runs")
    print("FAILED: " + ", ".join(bad) if bad else "memory flat")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
