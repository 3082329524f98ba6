"""Speed as the user sees it, every figure side by side in one run (optionally against another
checkout, interleaved): ``python benchmarks/bench_seen.py [--baseline PYTHON] [--repeats N]``.

Rows (best of ``--repeats``, wall time unless said; ``--baseline`` is the python of a virtualenv
that has another checkout installed, e.g. the commit before a change, measured the same way
right after this one in every round, so that the machine's load hits both alike):

- ``r4 --help`` and an argument error (``r4 run spirl``), each a fresh process;
- ``r4 run spiral --controller adaptive --json`` end to end (warm caches), its summary's loop
  cost and real-time factor;
- the floor: the FMU alone (set / doStep / get, the run's own torques replayed, see
  ``r4 bench``), measured with this checkout, and the loop over it on the moving 20 s spiral
  (process CPU time);
- ``run()``'s whole call against its own loop, the 20 s spiral (best of 3 in one process);
- a sweep of 48 pick-and-place runs on 1 Dask worker (runs per second, per-run time beyond a
  run's loop) and the same 48 on 2 workers (the speed-up);
- ``r4 reproduce`` (figures included) end to end.

Not part of the test suite. The machine is shared: read the ratios, and the load printed.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

IN_PROCESS = r"""
import json, sys, time
from r4cosim.host.run import run
from r4cosim.host import trajectories as trj
run("spiral", controller="adaptive")
best_call, best_loop, best_cpu = 9e9, 9e9, 9e9
for _ in range(3):
    t0 = time.perf_counter(); r = run("spiral", controller="adaptive"); t1 = time.perf_counter()
    best_call, best_loop = min(best_call, t1 - t0), min(best_loop, r.wall_time_s)
    best_cpu = min(best_cpu, r.metadata.get("stepping_cpu_s") or 9e9)
out = {"run_call_s": best_call, "loop_s": best_loop, "loop_cpu_us": 1e6 * best_cpu / r.steps, "steps": r.steps}
print("JSON" + json.dumps(out))
"""

FLOOR = r"""
import json
from r4cosim.bench import floor_replay, GUARDS
from r4cosim.host.run import run
from r4cosim.host import trajectories as trj
from r4cosim.host.plant import resolve_plant
tr = trj.build("spiral")
r = run(tr, "adaptive", guards=GUARDS)
best = min(floor_replay(resolve_plant("simplified"), tr, r)[1] for _ in range(5))
print("JSON" + json.dumps({"floor_cpu_us": 1e6 * best / (r.steps - 1)}))
"""

SWEEP = r"""
import json, sys, time
if __name__ == "__main__":
    from r4cosim import sweep as S
    from r4cosim.host.plant import resolve_plant
    path = resolve_plant("simplified")
    out = {}
    for n in (1, 2):
        res = S.sweep("pick_and_place", "ff", vary=["Kffc=0.4:1.0:48"], plant=path, workers=n, out=None,
                      progress=False, figures=False)
        out[n] = {"runs_per_s": res["runs_per_s"], "elapsed_s": res["elapsed_s"]}
    print("JSON" + json.dumps(out))
"""


def _wall(cmd, cwd, env=None):
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, env=env)
    return time.perf_counter() - t0, p


def _json_of(p):
    for line in p.stdout.splitlines():
        if line.startswith("JSON"):
            return json.loads(line[4:])
    raise RuntimeError(f"no result: {p.stderr[-800:]}")


def measure(python, work, rounds_done):
    """One round of every row for the installation of ``python``."""
    r4 = str(Path(python).with_name("r4"))
    row = {}
    row["help_s"], _ = _wall([r4, "--help"], work)
    row["arg_error_s"], _ = _wall([r4, "run", "spirl"], work)
    row["run_e2e_s"], p = _wall([r4, "run", "spiral", "--controller", "adaptive", "--json"], work)
    s = json.loads(p.stdout)
    row["summary_loop_us"] = 1e6 * s["wall_time_s"] / s["steps"]
    row["summary_rtf"] = s["realtime_factor"]
    _, p = _wall([python, "-c", IN_PROCESS], work)
    row.update(_json_of(p))
    if rounds_done == 0:            # the sweep and the reproduction take long: once, first round
        f = Path(work) / "sweep_bench.py"
        f.write_text(SWEEP)
        _, p = _wall([python, str(f)], work)
        row["sweep"] = _json_of(p)
        shutil.rmtree(Path(work) / "repro", ignore_errors=True)
        _wall([r4, "reproduce", "--out", "repro", "--quiet"], work)          # warms figures' caches
        shutil.rmtree(Path(work) / "repro", ignore_errors=True)
        row["reproduce_s"], _ = _wall([r4, "reproduce", "--out", "repro", "--quiet"], work)
        r = subprocess.run([python, "-c", "import json,sys;from r4cosim.host.run import run;"
                            "r=run('pick_and_place','ff');print('JSON'+json.dumps({'pnp_loop_s':r.wall_time_s}))"],
                           capture_output=True, text=True, cwd=work)
        row.update(_json_of(r))
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", help="python of a virtualenv with the other checkout installed")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    sides = {"this": sys.executable}
    if a.baseline:
        sides["baseline"] = a.baseline
    work = tempfile.mkdtemp(prefix="r4seen_")
    try:
        for py in sides.values():       # every cache warm before the first timing
            subprocess.run([str(Path(py).with_name("r4")), "run", "spiral", "--controller", "adaptive", "--json"],
                           capture_output=True, cwd=work)
        _, p = _wall([sys.executable, "-c", FLOOR], work)
        floor = _json_of(p)["floor_cpu_us"]
        rows = {k: [] for k in sides}
        for i in range(a.repeats):
            for k, py in sides.items():
                rows[k].append(measure(py, work, i))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    best = {}
    for k, rs in rows.items():
        b = {key: min(r[key] for r in rs if key in r) for key in rs[0] if key not in ("sweep", "summary_rtf")}
        b["summary_rtf"] = max(r["summary_rtf"] for r in rs)
        sw = rs[0]["sweep"]
        b["sweep_1_runs_per_s"], b["sweep_2_runs_per_s"] = sw["1"]["runs_per_s"], sw["2"]["runs_per_s"]
        b["sweep_overhead_ms"] = 1e3 * (1.0 / sw["1"]["runs_per_s"] - b["pnp_loop_s"])
        b["sweep_speedup"] = sw["2"]["runs_per_s"] / sw["1"]["runs_per_s"]
        b["loop_over_floor"] = b["loop_cpu_us"] / floor
        b["run_over_loop"] = b["run_call_s"] / b["loop_s"]
        best[k] = b
    load = os.getloadavg()
    doc = {"floor_cpu_us": floor, "best": best, "rounds": rows, "load_average": load, "cores": os.cpu_count()}
    if a.json:
        print(json.dumps(doc, indent=1))
        return 0
    lines = [("r4 --help", "help_s", "{:.2f} s"), ("r4 run spirl (argument error)", "arg_error_s", "{:.2f} s"),
             ("r4 run spiral --controller adaptive, end to end", "run_e2e_s", "{:.2f} s"),
             ("  its summary: loop us/step", "summary_loop_us", "{:.2f}"), ("  its summary: RTF", "summary_rtf", "{:.0f}"),
             ("loop CPU us/step, moving 20 s spiral (adaptive)", "loop_cpu_us", "{:.3f}"),
             (f"  over the floor ({floor:.3f} us/step, the FMU alone)", "loop_over_floor", "{:.2f}x"),
             ("run() whole call / its loop, 20 s spiral", "run_over_loop", "{:.2f}x"),
             ("  run() whole call", "run_call_s", "{:.3f} s"), ("  its loop", "loop_s", "{:.3f} s"),
             ("sweep, 48 pick-and-place runs, 1 worker", "sweep_1_runs_per_s", "{:.1f} runs/s"),
             ("  time per run beyond a run's loop", "sweep_overhead_ms", "{:.1f} ms"),
             ("  a pick-and-place run's loop", "pnp_loop_s", "{:.4f} s"),
             ("  2 workers / 1 worker", "sweep_speedup", "{:.2f}x"),
             ("r4 reproduce (figures), end to end", "reproduce_s", "{:.1f} s")]
    head = f"{'':52s}" + "".join(f"{k:>16s}" for k in sides)
    print(f"speed as seen: best of {a.repeats} interleaved rounds (sweep and reproduce: the first round), "
          f"{os.cpu_count()} cores, load average at the end {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
    print(head)
    for label, key, fmt in lines:
        print(f"{label:52s}" + "".join(f"{fmt.format(best[k][key]):>16s}" for k in sides))
    return 0


if __name__ == "__main__":
    sys.exit(main())
