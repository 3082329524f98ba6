"""The host loop's speed rows (same as ``r4 bench``): run ``python benchmarks/bench_loop.py``.

Rows are measured side by side in one process, on the moving 20 s spiral and the pick-and-place
cycle; read the ratios, on process CPU time (targets: the compiled laws' loop (c), (e), (f)
within 1.5 x of the FMU alone (a); the whole run() (h) within 1.3 x of its loop (f) on the
spiral; (c) >= 50 x faster than the naive loop (b), (f) >= 50 x faster than (g); (d) >= 1 x
real time).
"""
import argparse
import json

from r4cosim.bench import format_bench, run_bench

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--plant", default="simplified")
    ap.add_argument("--t-end", type=float, default=None, help="length of the spiral column (default 20 s)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = run_bench(t_end=a.t_end, plant=a.plant)
    print(json.dumps(rows, indent=1) if a.json else format_bench(rows))
    by = {r["row"]: r for r in rows}
    q = by["ratios"]
    checks = {
        "(c) <= 1.5 x (a)": q["c_over_a"] <= 1.5,
        "(e) <= 1.5 x (a)": q["e_over_a"] <= 1.5,
        "(f) <= 1.5 x (a)": q["f_over_a"] <= 1.5,
        "(h) <= 1.3 x (f)": q["h_over_f"] <= 1.3,
        "(c) >= 50 x (b)": q["c_vs_b_speedup"] >= 50,
        "(f) >= 50 x (g)": q["f_vs_g_speedup"] >= 50,
        "(d) >= 1 x real time": by["d"]["realtime_factor"] >= 1,
    }
    for k, ok in checks.items():
        print(f"  {'ok  ' if ok else 'MISS'} {k}")
