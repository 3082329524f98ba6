"""``r4 bench``: the speed of the 10 kHz loop, every row measured in the same process and run.

Rows (microseconds per 0.1 ms step and real-time factor = simulated time / wall time):

(a) floor      the host's loop playing back the PID's recorded torques (a compiled controller
               that only reads a table): FMU stepping through the host's own binding and
               recording along the same motion as (c), nothing else
(b) naive      what a user writes first: fmpy's FMU2Slave list API (setReal/doStep/getReal)
               and the numpy Cartesian PID (pinv every step) in a Python for-loop
(c) host       the host with the compiled Cartesian PID
(d) python     the host with a plain Python Cartesian PID (numpy + the product's kinematics
               functions) plugged in through the Python controller path
(e)-(g)        the same for the feedforward and adaptive laws (host compiled, naive numpy)

Machines here are shared and noisy: read the ratios, which are measured side by side, rather
than the absolute figures. Each row is the best of ``repeats`` runs.
"""

import time

import numpy as np

from r4cosim.controllers import make_controller
from r4cosim.controllers.open_loop import TorqueReplay
from r4cosim.host import trajectories as trj
from r4cosim.host.plant import resolve_plant
from r4cosim.host.run import run

__all__ = ["run_bench", "format_bench", "naive_fmpy_loop"]

H = 1e-4


def naive_fmpy_loop(fmu_path, controller, traj, n_steps):
    """The loop a user writes with fmpy's high-level API; returns wall seconds for n_steps."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(fmu_path)
    unzipdir = extract(fmu_path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="naive")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    if "x_start[1]" in vr:
        slave.setReal([vr[f"x_start[{i}]"] for i in (1, 2, 3)], list(traj.Xd[0]))
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    vr_tau = [vr[f"tau[{i}]"] for i in (1, 2, 3, 4)]
    vr_q = [vr[f"q[{i}]"] for i in (1, 2, 3, 4)]
    controller.reset(H, None, traj.Xd[0])
    ref = controller.reference(traj)
    tau, sig = np.zeros(4), np.zeros(max(len(controller.signal_names), 1))
    q = slave.getReal(vr_q)
    t0 = time.perf_counter()
    for k in range(n_steps):
        controller.step(k, k * H, np.array(q), ref[k], tau, sig)
        slave.setReal(vr_tau, list(tau))
        slave.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        q = slave.getReal(vr_q)
    wall = time.perf_counter() - t0
    slave.terminate()
    slave.freeInstance()
    return wall


def _row(label, what, wall, steps):
    us = wall / steps * 1e6
    return {"row": label, "what": what, "us_per_step": us, "realtime_factor": H * 1e6 / us, "steps": steps}


def run_bench(t_end=2.0, plant="simplified", repeats=3, naive_steps=4000, trajectory="spiral",
              rows=("a", "b", "c", "d", "e", "f", "g")):
    """Measure the rows; returns a list of dicts (row, what, us_per_step, realtime_factor, ...)."""
    path = resolve_plant(plant)
    traj = trj.build(trajectory, H, t_end=max(t_end, naive_steps * H + 0.01))

    def host(name):
        best = None
        for _ in range(repeats):
            r = run(traj, controller=name, plant=path, guards={"tracking_error_m": 0.0})
            if not r.completed:
                raise RuntimeError(f"bench run of {name} stopped: {r.status}")
            best = r.wall_time_s if best is None else min(best, r.wall_time_s)
        return best, r.steps

    def naive(name):
        return min(naive_fmpy_loop(path, make_controller(name), traj, naive_steps) for _ in range(max(1, repeats - 1))), naive_steps

    out = []
    def floor():
        # the PID's own torques played back: the same plant motion, no control cost (zero torque
        # would let the plate fall on a plant with gravity)
        r = run(traj, "pid", plant=path, guards={"tracking_error_m": 0.0})
        best = None
        for _ in range(repeats):
            rr = run(traj, TorqueReplay(r.tau_cmd), plant=path, guards={"tracking_error_m": 0.0})
            if not rr.completed:
                raise RuntimeError(f"bench floor run stopped: {rr.status}")
            best = rr.wall_time_s if best is None else min(best, rr.wall_time_s)
        return best, rr.steps

    spec = {"a": ("host loop + replayed torques (floor)", floor),
            "b": ("naive: fmpy list API + numpy PID", lambda: naive("pid-numpy")),
            "c": ("host + compiled Cartesian PID", lambda: host("pid")),
            "d": ("host + plain Python PID controller", lambda: _python_row(traj, path)),
            "e": ("host + compiled dual-space FF", lambda: host("ff")),
            "f": ("host + compiled dual-space adaptive", lambda: host("adaptive")),
            "g": ("naive: fmpy list API + numpy adaptive", lambda: naive("adaptive-numpy"))}
    for key in rows:
        what, fn = spec[key]
        wall, steps = fn()
        out.append(_row(key, what, wall, steps))
    by = {r["row"]: r for r in out}
    ratios = {}
    if "b" in by and "c" in by:
        ratios["c_vs_b_speedup"] = by["b"]["us_per_step"] / by["c"]["us_per_step"]
    if "a" in by and "c" in by:
        ratios["c_over_a"] = by["c"]["us_per_step"] / by["a"]["us_per_step"]
    if "g" in by and "f" in by:
        ratios["f_vs_g_speedup"] = by["g"]["us_per_step"] / by["f"]["us_per_step"]
    for r in out:
        r["plant"] = plant
    if ratios:
        out.append({"row": "ratios", "plant": plant, **ratios})
    return out


def _python_row(traj, path):
    # fewer steps: the Python path is ~40x slower and its per-step cost does not depend on length
    short = trj.Trajectory(traj.name, traj.t[:5001], traj.Xd[:5001], traj.Xd_dot[:5001], traj.Xd_ddot[:5001],
                           (0.0, 0.5))
    r = run(short, controller="pid-python", plant=path, guards={"tracking_error_m": 0.0})
    return r.wall_time_s, r.steps


def format_bench(rows):
    lines = [f"{'row':<4} {'what':<42} {'us/step':>9} {'RTF':>8}"]
    for r in rows:
        if r["row"] == "ratios":
            lines.append("ratios: " + ", ".join(f"{k} {v:.1f}" for k, v in r.items() if k not in ("row", "plant")))
        else:
            lines.append(f"({r['row']})  {r['what']:<42} {r['us_per_step']:9.2f} {r['realtime_factor']:8.1f}")
    return "\n".join(lines)
