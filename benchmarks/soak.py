"""Soak: one hour of simulated time with the adaptive controller on a repeating pick-and-place
with payload changes (0.2 kg attached at each pick, released at each place), in one process.

    python benchmarks/soak.py                      # 60 segments of 60 s (1 h), about 3 min
    python benchmarks/soak.py --segments 5         # a quick look
    python benchmarks/soak.py --continuous 600     # one continuous run of 600 s (the estimator
                                                   # never reset); about 500 bytes per step of memory

A run records every step (about 410 bytes per 0.1 ms step), so one hour in one run would hold
15 GB; the hour is run as consecutive fresh segments in ONE process, which is what shows
whether memory stays flat (every segment opens the plant, compiles nothing new, records,
computes metrics and frees). Checked per segment: the run completes, the recorded time grid is
exactly t_k = k h (array equality, no accumulation), the estimates stay inside the projection
bounds [a - delta, b + delta], the tracking error and torques stay finite and bounded; the
resident memory (RSS, /proc/self/statm) after each segment is reported: start (after the first
segment, warm), end, and the largest. Exit code 1 if any check fails.
"""

import argparse
import gc
import json
import os
import sys
import time

import numpy as np


def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def pnp_trajectory(t_end, t_move=0.08, payload_kg=0.2, h=1e-4):
    """The paper's pick-and-place circuit repeated for ``t_end`` s, payload on every other move."""
    from r4cosim.host.trajectories import pick_and_place
    cycles = max(1, int(t_end / (4 * t_move)))
    return pick_and_place(h, t_move=t_move, cycles=cycles, t_end=t_end, payload_schedule_kg=payload_kg)


def check_segment(r, ctrl_gains, h=1e-4):
    """Problems (list of str) of one segment's result."""
    bad = []
    if not r.completed:
        bad.append(f"not completed: {r.status}")
    if not np.array_equal(r.t, np.arange(r.steps) * h):
        d = np.max(np.abs(r.t - np.arange(r.steps) * h))
        bad.append(f"time grid drifts from k h by up to {d:g} s")
    lo_m, hi_m = ctrl_gains["Mtot_bounds"]
    lo_i, hi_i = ctrl_gains["Itot_bounds"]
    d = ctrl_gains["delta"]
    dm, di = (d, d) if np.isscalar(d) else d
    M, I = r.signals["Mtot_hat"], r.signals["Itot_hat"]
    if not (np.all(np.isfinite(M)) and M.min() >= lo_m - dm - 1e-12 and M.max() <= hi_m + dm + 1e-12):
        bad.append(f"Mtot_hat leaves [{lo_m - dm}, {hi_m + dm}]: [{M.min()}, {M.max()}]")
    if not (np.all(np.isfinite(I)) and I.min() >= lo_i - di - 1e-12 and I.max() <= hi_i + di + 1e-12):
        bad.append(f"Itot_hat leaves [{lo_i - di}, {hi_i + di}]: [{I.min()}, {I.max()}]")
    e = np.linalg.norm(r.error, axis=1)
    if not (np.all(np.isfinite(e)) and e.max() < 0.01):
        bad.append(f"tracking error not bounded by 10 mm: max {e.max()}")
    if not np.all(np.isfinite(r.tau_cmd)):
        bad.append("non-finite torque")
    return bad


def segment_row(i, r, rss, wall):
    e = np.linalg.norm(r.error, axis=1)
    return {"segment": i, "steps": r.steps, "wall_s": round(wall, 2), "rss_mb": round(rss, 1),
            "rmse_mm": round(float(r.metrics.get("rmse_mm", float("nan"))), 4),
            "max_err_mm": round(1e3 * float(e.max()), 4),
            "Mtot_hat": [round(float(r.signals["Mtot_hat"].min()), 4), round(float(r.signals["Mtot_hat"].max()), 4)],
            "Itot_hat": [round(float(r.signals["Itot_hat"].min()), 5), round(float(r.signals["Itot_hat"].max()), 5)],
            "clamps": int(r.metrics.get("projection_clamps", 0) or 0),
            "payload_changes": int(np.count_nonzero(np.diff(r.payload))),
            "t_last": float(r.t[-1])}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--segments", type=int, default=60, help="number of segments (default 60)")
    ap.add_argument("--segment-s", type=float, default=60.0, help="simulated seconds per segment (default 60)")
    ap.add_argument("--continuous", type=float, default=None, metavar="S",
                    help="instead: one continuous run of S simulated seconds")
    ap.add_argument("--plant", default="simplified")
    ap.add_argument("--json", metavar="FILE", help="write the rows and the summary as JSON")
    args = ap.parse_args(argv)

    from r4cosim.controllers import make_controller
    from r4cosim.host.run import run

    gains = make_controller("adaptive").gains
    rows, problems = [], []
    # warm up: numba's cache, the FMU build check, the allocator
    run(pnp_trajectory(1.0), "adaptive", plant=args.plant)
    gc.collect()
    rss_before = rss_mb()
    t_all = time.perf_counter()
    n_seg = 1 if args.continuous else args.segments
    seg_s = args.continuous or args.segment_s
    for i in range(n_seg):
        t0 = time.perf_counter()
        traj = pnp_trajectory(seg_s)
        r = run(traj, "adaptive", plant=args.plant)
        wall = time.perf_counter() - t0
        bad = check_segment(r, gains)
        row = segment_row(i + 1, r, 0.0, wall)
        del r, traj
        gc.collect()
        row["rss_mb"] = round(rss_mb(), 1)
        rows.append(row)
        problems += [f"segment {i + 1}: {b}" for b in bad]
        print(f"segment {row['segment']:3d}: {row['steps']} steps in {row['wall_s']:6.2f} s, RSS {row['rss_mb']:7.1f} MB, "
              f"RMSE {row['rmse_mm']:.4f} mm, max |e| {row['max_err_mm']:.3f} mm, Mtot_hat {row['Mtot_hat']}, "
              f"Itot_hat {row['Itot_hat']}, payload changes {row['payload_changes']}"
              + (f"  PROBLEMS: {bad}" if bad else ""), flush=True)
    rss = [r["rss_mb"] for r in rows]
    summary = {
        "simulated_s": n_seg * seg_s, "segments": n_seg, "steps": int(sum(r["steps"] for r in rows)),
        "wall_s": round(time.perf_counter() - t_all, 1),
        "rss_before_mb": round(rss_before, 1), "rss_start_mb": rss[0], "rss_end_mb": rss[-1], "rss_max_mb": max(rss),
        "rss_growth_after_first_mb": round(rss[-1] - rss[0], 1),
        "Mtot_hat_range": [min(r["Mtot_hat"][0] for r in rows), max(r["Mtot_hat"][1] for r in rows)],
        "Itot_hat_range": [min(r["Itot_hat"][0] for r in rows), max(r["Itot_hat"][1] for r in rows)],
        "Mtot_bounds": gains["Mtot_bounds"], "Itot_bounds": gains["Itot_bounds"], "delta": gains["delta"],
        "max_err_mm": max(r["max_err_mm"] for r in rows),
        "rmse_mm_range": [min(r["rmse_mm"] for r in rows), max(r["rmse_mm"] for r in rows)],
        "time_grid_exact": not any("time grid" in p for p in problems),
        "problems": problems,
    }
    # memory flat: after the first segment, growth under 5 % of it (or 20 MB)
    if n_seg > 1 and summary["rss_growth_after_first_mb"] > max(20.0, 0.05 * rss[0]):
        problems.append(f"RSS grows by {summary['rss_growth_after_first_mb']} MB over the segments")
    print(json.dumps(summary, indent=1, default=str))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "summary": summary}, f, indent=1, default=str)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
