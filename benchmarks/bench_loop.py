"""The host loop's speed rows (same as ``r4 bench``): run ``python benchmarks/bench_loop.py``.

Rows are measured side by side in one process; read the ratios (targets: (c) RTF >= 50,
(c) >= 50x faster than (b), (c) within 3x of (a), (d) >= 1x real time, (f) RTF >= 50 and
>= 50x faster than (g)).
"""
import argparse
import json

from r4cosim.bench import format_bench, run_bench

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--plant", default="simplified")
    ap.add_argument("--t-end", type=float, default=2.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = run_bench(t_end=a.t_end, plant=a.plant)
    print(json.dumps(rows, indent=1) if a.json else format_bench(rows))
    by = {r["row"]: r for r in rows}
    checks = {
        "(c) RTF >= 50": by["c"]["realtime_factor"] >= 50,
        "(c) >= 50x (b)": by["ratios"]["c_vs_b_speedup"] >= 50,
        "(c) <= 3x (a)": by["ratios"]["c_over_a"] <= 3,
        "(d) >= 1x real time": by["d"]["realtime_factor"] >= 1,
        "(f) RTF >= 50": by["f"]["realtime_factor"] >= 50,
        "(f) >= 50x (g)": by["ratios"]["f_vs_g_speedup"] >= 50,
    }
    for k, ok in checks.items():
        print(f"  {'ok  ' if ok else 'MISS'} {k}")
