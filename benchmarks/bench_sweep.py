"""Throughput of ``r4 sweep`` on this machine: runs per second with 1 and 2 Dask workers, in one run.

Run ``python benchmarks/bench_sweep.py`` (options: ``--runs``, ``--repeat``, ``--workers 1 2 4``).
One LocalCluster of single-threaded worker processes (as ``r4 sweep`` starts them) is started
and warmed with one short run per worker (FMU loaded, compiled loop loaded from numba's cache)
before any timing, so cluster start-up is not timed. Then the same sweep (``--runs``
pick-and-place runs of FF with Kffc over 0.425..1.025) runs on the first worker, then on the
first two (``sweep(..., on_workers=...)``), timed from the first submission to the last result,
``--repeat`` interleaved rounds (load from other processes on the machine hits every worker
count alike); the best round of each count is kept. Target: 2 workers >= 1.8x the throughput of 1 worker.
"""
import argparse
import json
import os
import sys


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=16, help="pick-and-place runs per sweep (default 16)")
    ap.add_argument("--repeat", type=int, default=5, help="timed rounds, best kept (default 5)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts (default 1 2)")
    ap.add_argument("--plant", default="simplified")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from r4cosim import sweep as S
    from r4cosim.host.plant import resolve_plant
    plant_path = resolve_plant(a.plant)
    kffc = S.parse_vary(f"Kffc=0.425:1.025:{a.runs}")[1]
    # one cluster of max(workers) processes; a round with n workers runs on the first n of them,
    # so every count sees the same processes, and the rounds interleave (load from other
    # processes on the machine hits every count alike)
    cluster, client = S.start_local_cluster(max(a.workers))
    try:
        S.prepare_workers(client, plant_path, "ff", owned=True)
        addrs = sorted(client.scheduler_info(n_workers=-1)["workers"])
        times = {n: [] for n in a.workers}
        rmse = {}
        for _ in range(a.repeat):
            for n in a.workers:
                res = S.sweep("pick_and_place", "ff", vary={"Kffc": kffc}, plant=plant_path, client=client,
                              on_workers=addrs[:n], out=None, progress=False, figures=False)
                if res["n_completed"] != a.runs:
                    raise SystemExit(f"{a.runs - res['n_completed']} runs failed: {res['runs'][0].get('error')}")
                used = {r["worker"] for r in res["runs"]}
                if len(used) > n:
                    raise SystemExit(f"a round meant for {n} worker(s) ran on {len(used)}")
                times[n].append(res["runs_s"])
                rmse[n] = [r["metrics"]["rmse_mm"] for r in res["runs"]]
    finally:
        client.close()
        cluster.close()
    load = os.getloadavg()
    rows = [{"workers": n, "runs": a.runs, "best_s": min(times[n]), "times_s": times[n],
             "runs_per_s": a.runs / min(times[n])} for n in a.workers]
    for r in rows:
        r["speedup"] = r["runs_per_s"] / rows[0]["runs_per_s"]
    same = all(rmse[n] == rmse[a.workers[0]] for n in a.workers)
    if a.json:
        print(json.dumps({"cores": os.cpu_count(), "load_average": load, "rows": rows, "identical_results": same},
                         indent=1))
    else:
        print(f"r4 sweep throughput: {a.runs} pick-and-place runs (FF, Kffc sweep), best of {a.repeat} "
              f"interleaved rounds, {os.cpu_count()} cores")
        for r in rows:
            print(f"  {r['workers']} worker(s): {r['runs_per_s']:6.2f} runs/s  (best {r['best_s']:.3f} s, "
                  f"rounds {', '.join(f'{t:.2f}' for t in r['times_s'])})  speedup {r['speedup']:.2f}x")
        print(f"  same RMSE values with every worker count: {same}")
        print(f"  machine load average (1, 5, 15 min) at the end: {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f} "
              f"on {os.cpu_count()} cores (other processes take cores from the workers)")
    by = {r["workers"]: r for r in rows}
    if 1 in by and 2 in by:
        ratio = by[2]["runs_per_s"] / by[1]["runs_per_s"]
        print(f"  {'ok  ' if ratio >= 1.8 else 'MISS'} 2 workers / 1 worker = {ratio:.2f}x (target >= 1.8x)",
              file=sys.stderr if a.json else sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
