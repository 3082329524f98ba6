"""One closed-loop co-simulation run: plant + controller + trajectory -> recorded result.

:func:`run` is the Python call behind ``r4 run``. It loads the plant by path (or built-in name),
checks the trajectory before stepping, prepares the recording arrays, steps the loop of
:mod:`r4cosim.host.loop` in chunks (progress, Ctrl-C) and computes the metrics. A run that
stops midway (FMU error, controller error, non-finite values, emergency stop, Ctrl-C) keeps
every sample recorded up to the stop; ``RunResult.status`` says why it stopped.
"""

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from r4cosim.controllers import make_controller, Controller, GainError
from r4cosim.controllers.base import STATUS_MESSAGES
from r4cosim.controllers.kinematics import WorkspaceError, forward_kinematics
from r4cosim.host import trajectories as trj
from r4cosim.host.errors import ConfigError, RunError
from r4cosim.host.loop import STATUS, GUARD_NAMES, monotonic_clock, step_chunk
from r4cosim.host.metrics import compute_metrics
from r4cosim.host.plant import Plant, resolve_plant

__all__ = ["run", "RunResult", "DEFAULT_GUARDS", "PREPOSITION_MOVE_S", "PREPOSITION_SETTLE_S"]

H_S = 1e-4
#: duration of the quintic that brings the plate to the trajectory's start when the FMU has no
#: x_start, and of the settling after it (s); metrics exclude both.
PREPOSITION_MOVE_S = 0.5
PREPOSITION_SETTLE_S = 0.5
#: emergency-stop bounds (see GUARD_NAMES); 0 disables a guard.
DEFAULT_GUARDS = {"torque_limit_Nm": 127.0, "workspace_radius_m": 0.4, "z_min_m": -0.8,
                  "z_max_m": -0.3, "tracking_error_m": 0.1, "min_singular_value": 1.0}
CHUNK = 20000    # steps per call into the compiled loop: each call costs ~0.5 ms of argument typing


@dataclass
class RunResult:
    """Everything a run recorded (SI units; arrays have one row per completed step)."""
    t: np.ndarray
    Xd: np.ndarray
    X: np.ndarray
    q: np.ndarray
    tau_cmd: np.ndarray
    tau_applied: np.ndarray
    w: np.ndarray
    payload: np.ndarray
    clipped: np.ndarray
    signals: dict
    status: str
    completed: bool
    metadata: dict
    metrics: dict = field(default_factory=dict)
    wall_time_s: float = 0.0

    @property
    def steps(self):
        return int(self.t.size)

    @property
    def error(self):
        return self.Xd - self.X

    def summary(self):
        m = self.metrics
        sim = self.steps * H_S
        s = {
            "rmse_mm": m.get("rmse_mm", float("nan")),
            "peaks_mm": m.get("peaks_mm", {}),
            # the robot's own measurement: forward kinematics of the encoders, nominal geometry
            "rmse_mm_measured": m.get("rmse_mm_measured", float("nan")),
            "peaks_mm_measured": m.get("peaks_mm_measured", {}),
            "tau_peak_Nm": m.get("tau_peak_Nm", []),
            "clipped_steps": m.get("clipped_steps", 0),
            "steps": self.steps,
            "sim_time_s": sim,
            "wall_time_s": self.wall_time_s,
            "realtime_factor": sim / self.wall_time_s if self.wall_time_s > 0 else float("inf"),
            "completed": self.completed,
            "status": self.status,
        }
        s["metrics"] = m
        s["trajectory"] = self.metadata.get("trajectory")
        s["controller"] = self.metadata.get("controller")
        s["plant"] = self.metadata.get("plant")
        s["x_source"] = self.metadata.get("x_source")
        s["delay_samples"] = self.metadata.get("delay_samples")
        if "realtime_latency" in m:
            s["realtime_latency"] = m["realtime_latency"]
        return s

    def save(self, out_dir, stem="run", csv=True):
        """Write ``stem.npz`` (+ ``stem.csv`` readable by fmpy.util.read_csv) and ``stem.json``."""
        os.makedirs(out_dir, exist_ok=True)
        arrays = dict(t=self.t, Xd=self.Xd, X=self.X, error=self.error, q=self.q, tau_cmd=self.tau_cmd,
                      tau_applied=self.tau_applied, w=self.w, payload=self.payload, clipped=self.clipped,
                      **{f"sig_{k}": v for k, v in self.signals.items()})
        meta = json.dumps(_jsonable({"metadata": self.metadata, "summary": self.summary()}))
        paths = {"npz": os.path.join(out_dir, stem + ".npz"), "json": os.path.join(out_dir, stem + ".json")}
        np.savez_compressed(paths["npz"], metadata=np.array(meta), **arrays)
        with open(paths["json"], "w", encoding="utf-8") as f:
            f.write(json.dumps(_jsonable({"metadata": self.metadata, "summary": self.summary()}), indent=2))
        if csv:
            paths["csv"] = os.path.join(out_dir, stem + ".csv")
            self._write_csv(paths["csv"])
        return paths

    def _write_csv(self, path):
        # The FMI cross-check CSV form that fmpy.util.read_csv reads: quoted names, first column
        # "time", one scalar per column. fmpy.util.write_csv writes it row by row in Python,
        # about 100x slower than numpy.savetxt for 200 000 rows, so we write the same form here.
        cols, names = [self.t[:, None]], ["time"]
        for key, arr, labels in (("xd", self.Xd, 3), ("x", self.X, 3), ("e", self.error, 3), ("q", self.q, 4),
                                 ("tau", self.tau_cmd, 4), ("tau_applied", self.tau_applied, 4),
                                 ("w", self.w, 4)):
            cols.append(arr)
            names += [f"{key}[{i + 1}]" for i in range(labels)]
        cols.append(self.payload[:, None]); names.append("m_payload")
        cols.append(self.clipped[:, None].astype(float)); names.append("n_clipped")
        for k, v in self.signals.items():
            cols.append(v[:, None]); names.append(k)
        data = np.hstack(cols)
        header = ",".join(f'"{n}"' for n in names)
        np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.12g")


def _jsonable(o):
    """Plain JSON types: numpy scalars and arrays converted, NaN as null, infinities as "inf" /
    "-inf" (strict JSON has neither; a gain margin can be infinite)."""
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (np.floating, float)):
        v = float(o)
        return v if math.isfinite(v) else (None if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(o, np.integer):
        return int(o)
    return o


def _preposition(X0, X1, h):
    """Quintic move X0 -> X1 over PREPOSITION_MOVE_S, then a hold of PREPOSITION_SETTLE_S."""
    n_move = int(round(PREPOSITION_MOVE_S / h))
    n = n_move + int(round(PREPOSITION_SETTLE_S / h))
    s = np.minimum(np.arange(n) / n_move, 1.0)
    r, r1, r2 = trj._quintic(s)
    d = (X1 - X0)[None, :]
    Xd = X0 + d * r[:, None]
    V = d * (r1 / PREPOSITION_MOVE_S)[:, None]
    A = d * (r2 / PREPOSITION_MOVE_S ** 2)[:, None]
    return Xd, V, A


def parse_param_values(params):
    """Accept a dict or 'NAME=VALUE' strings; values stay strings for the plant to check."""
    if params is None:
        return {}
    if isinstance(params, dict):
        return dict(params)
    out = {}
    for item in params:
        if "=" not in item:
            raise ConfigError(f"--param needs NAME=VALUE, got '{item}'")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def run(trajectory="spiral", controller="pid", plant="simplified", payload_kg=0.0, t_move=None,
        t_end=None, params=None, gains=None, delay=0, guards=None, progress=False,
        payload_schedule_kg=None, out=None, save_csv=True, raise_on_failure=False, realtime=False):
    """Run one closed-loop experiment and return a :class:`RunResult`.

    Parameters
    ----------
    trajectory : str or Trajectory
        ``spiral``, ``pick_and_place``, ``vertical``, a CSV path (t, x, y, z), or a Trajectory.
    controller : str or Controller
        A name of :data:`r4cosim.controllers.CONTROLLERS` or a configured controller object.
    plant : str
        ``simplified``, ``highfidelity`` or a path to any FMU meeting the plant contract.
    payload_kg : float
        Constant payload on the plate (kg), through the FMU's ``m_payload`` input.
    payload_schedule_kg : float, optional
        Pick-and-place only: attach this payload at each pick point, release at each place.
    t_move, t_end : float, optional
        Pick-and-place move time (s); run length (s).
    params : dict or list of 'NAME=VALUE'
        Plant parameters by name (unknown names are refused with the list of valid ones).
    gains : dict
        Controller gains by the paper's names (when ``controller`` is a name).
    delay : int
        Extra samples of delay between the controller and the plant (0 = zero-order hold only).
    guards : dict
        Emergency-stop bounds, see DEFAULT_GUARDS; 0 disables one.
    out : str, optional
        Folder to save ``run.npz``, ``run.csv`` and ``run.json`` into (also after a failure).
    raise_on_failure : bool
        Raise RunError (with ``.result``) instead of returning an incomplete result.
    realtime : bool
        Pace the steps to the wall clock (step k starts at k h after the first), for
        hardware-in-the-loop or digital-twin use; the metrics then hold per-step latency
        statistics. Default: as fast as possible.
    """
    h = H_S
    # -- check everything that can be checked before loading anything
    if not isinstance(delay, int) or delay < 0 or delay > 100:
        raise ConfigError(f"--delay must be a whole number of samples from 0 to 100, got {delay}")
    payload_kg = _finite_nonneg("--payload", payload_kg)
    if payload_schedule_kg is not None:
        payload_schedule_kg = _finite_nonneg("payload schedule", payload_schedule_kg)
    if t_move is not None and not (math.isfinite(t_move) and 0.01 <= t_move <= 10):
        raise ConfigError(f"--t-move must be between 0.01 and 10 s, got {t_move}")
    if t_end is not None and not (math.isfinite(t_end) and 0 < t_end <= 3600 * 24):
        raise ConfigError(f"--t-end must be a number of seconds above 0 and at most 86400 (24 h), got {t_end}")
    if t_end is not None:
        _check_memory(int(round(t_end / h)), out is not None)
    if out is not None:
        _check_writable(out)
    if isinstance(controller, Controller):
        ctrl = controller
    else:
        try:
            ctrl = make_controller(controller, **(gains or {}))
        except GainError as e:
            raise ConfigError(str(e)) from None
    if isinstance(trajectory, trj.Trajectory):
        traj = trajectory
    else:
        traj = trj.build(trajectory, h, t_move=t_move, t_end=t_end, payload_schedule_kg=payload_schedule_kg,
                         check_steps=lambda n: _check_memory(n, out is not None))
    if payload_schedule_kg is not None and traj.payload_kg is None:
        raise ConfigError("a payload schedule applies to pick_and_place only")
    _check_memory(traj.t.size, out is not None)
    trj.check_workspace(traj, ctrl.geometry)
    pvals = parse_param_values(params)
    gvals = parse_guards(guards)

    # -- plant
    path = resolve_plant(plant)
    p = Plant.open(path)
    try:
        return _run_on_plant(p, traj, ctrl, payload_kg, pvals, delay, gvals, progress, out, save_csv,
                             raise_on_failure, plant, realtime)
    finally:
        p.close()


def parse_guards(guards):
    """DEFAULT_GUARDS updated by a dict (or 'NAME=VALUE' strings) and checked: a bound is a
    number >= 0 (0 disables the guard; inf too), the z bounds any numbers with z_min < z_max
    (-inf / inf disable them); NaN and unknown names are refused."""
    gvals = dict(DEFAULT_GUARDS)
    items = guards.items() if isinstance(guards, dict) else [_split_item("--guard", g) for g in guards or ()]
    for k, v in items:
        if k not in gvals:
            raise ConfigError(f"unknown guard '{k}'; guards: {', '.join(gvals)}")
        try:
            val = float(v)
        except (TypeError, ValueError):
            raise ConfigError(f"guard {k} needs a number, got '{v}'") from None
        if math.isnan(val) or (not k.startswith("z_") and val < 0):
            raise ConfigError(f"guard {k} must be a number >= 0 (0 disables it), got {v}")
        gvals[k] = val
    if not gvals["z_min_m"] < gvals["z_max_m"]:
        raise ConfigError(f"guard z_min_m ({gvals['z_min_m']}) must be below z_max_m ({gvals['z_max_m']})")
    return gvals


def _split_item(what, item):
    if not isinstance(item, str) or "=" not in item:
        raise ConfigError(f"{what} needs NAME=VALUE, got '{item}'")
    k, v = item.split("=", 1)
    return k.strip(), v.strip()


def _finite_nonneg(what, v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} needs a number in kg, got '{v}'") from None
    if not math.isfinite(v) or v < 0 or v > MAX_PAYLOAD_KG:
        raise ConfigError(f"{what} must be a finite mass from 0 to {MAX_PAYLOAD_KG:g} kg, got {v}")
    return v


#: the largest payload accepted (kg): 16x the plate's own 0.625 kg, far above the paper's 0.5 kg
MAX_PAYLOAD_KG = 10.0
#: memory a run takes per 0.1 ms step (trajectory, reference, recording, result; more when the
#: files are written), peak RSS measured over 500 s runs: 410-490 bytes for the built-in
#: trajectories, 575 for a CSV one (its smoothing); 680-760 with --out
BYTES_PER_STEP = 600
BYTES_PER_STEP_SAVED = 800


def _available_memory():
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _check_memory(n_steps, saving):
    """Refuse, before anything is allocated, a run whose recording cannot fit in memory."""
    avail = _available_memory()
    need = n_steps * (BYTES_PER_STEP_SAVED if saving else BYTES_PER_STEP)
    if avail is not None and need > avail:
        raise ConfigError(f"a run of {n_steps * H_S:.6g} s records {n_steps} steps (about {need / 1e9:.1f} GB), "
                          f"more than the {avail / 1e9:.1f} GB of available memory: shorten --t-end or run it "
                          "in segments")


def _check_writable(out):
    try:
        os.makedirs(out, exist_ok=True)
        probe = os.path.join(out, ".r4_write_test")
        with open(probe, "w"):
            pass
        os.remove(probe)
    except OSError as e:
        raise ConfigError(f"output folder '{out}' cannot be written ({e.strerror}): choose another --out") from None


def latency_stats(lat, h):
    """Median, 99th, 99.9th percentile, worst (us) and the steps over the budget h.

    A step's latency is its completion time minus its due time on the wall clock."""
    v = lat[np.isfinite(lat)]
    if v.size == 0:
        return {}
    us = 1e6 * v
    return {"steps": int(v.size), "median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "p999_us": float(np.percentile(us, 99.9)), "worst_us": float(us.max()),
            "over_budget_steps": int(np.count_nonzero(v > h)), "budget_us": h * 1e6}


def _run_on_plant(p, traj, ctrl, payload_kg, pvals, delay, gvals, progress, out, save_csv,
                  raise_on_failure, plant_arg, realtime=False):
    h = H_S
    has_xstart = p.has("x_start")
    if has_xstart:
        for i in range(3):
            pvals.setdefault(f"x_start[{i + 1}]", float(traj.Xd[0, i]))
    p.set_parameters(pvals)
    if (payload_kg > 0 or traj.payload_kg is not None) and not p.has("m_payload"):
        raise ConfigError(f"plant '{os.path.basename(p.path)}' has no m_payload input: it cannot carry a payload")
    p.initialize(0.0)

    # -- output layout: q first, then what the FMU has
    out_names = [f"q[{i}]" for i in range(1, 5)]
    idx = {}
    for g, n in (("x", 3), ("w", 4), ("tau_applied", 4)):
        if p.has(g):
            idx[g] = len(out_names)
            out_names += [f"{g}[{i}]" for i in range(1, n + 1)]
    vr_out = np.array([p.vr[n] for n in out_names], dtype=np.uint32)
    y = np.array(p.get_reals(out_names), dtype=np.float64)
    if not np.all(np.isfinite(y)):
        bad = ", ".join(f"{n} = {v}" for n, v in zip(out_names, y.tolist()) if not math.isfinite(v))
        raise RunError(f"plant returned non-finite outputs after initialization: {bad}")
    X0 = y[idx["x"]:idx["x"] + 3].copy() if "x" in idx else forward_kinematics(y[:4], traj.Xd[0], ctrl.geometry)
    in_names = [f"tau[{i}]" for i in range(1, 5)] + (["m_payload"] if p.has("m_payload") else [])
    vr_in = np.array([p.vr[n] for n in in_names], dtype=np.uint32)
    n_int = 1 if "n_clipped" in p.vr else 0
    vr_int = np.array([p.vr.get("n_clipped", 0)], dtype=np.uint32)

    # -- reference: optional pre-positioning, then the trajectory (with one spare row)
    start = traj.Xd[0]
    n_pre = 0
    if np.linalg.norm(X0 - start) > 1e-6:
        Xp, Vp, Ap = _preposition(X0, start, h)
        n_pre = Xp.shape[0]
        Xd = np.vstack([Xp, traj.Xd]); Vd = np.vstack([Vp, traj.Xd_dot]); Ad = np.vstack([Ap, traj.Xd_ddot])
    else:
        Xd, Vd, Ad = traj.Xd, traj.Xd_dot, traj.Xd_ddot
    ctrl.reset(h, ctrl.geometry, X0)
    try:
        ref = ctrl.reference_rows(Xd, Vd, Ad)
    except WorkspaceError as e:
        raise RunError(str(e)) from None
    ref = np.vstack([ref, ref[-1:]])            # the step may read sample k+1
    n = ref.shape[0] - 2                          # steps: from t_0 to t_n over the trajectory grid
    pl = np.full(n + 1, payload_kg)
    if traj.payload_kg is not None:
        pl[n_pre:n_pre + traj.payload_kg.size] = payload_kg + traj.payload_kg
        pl[:n_pre] = payload_kg + traj.payload_kg[0]

    n_sig = len(ctrl.signal_names)
    rec = dict(X=np.full((n, 3), np.nan), q=np.full((n, 4), np.nan), tau=np.full((n, 4), np.nan),
               ta=np.full((n, 4), np.nan), w=np.full((n, 4), np.nan), pl=np.zeros(n),
               sig=np.full((n, n_sig), np.nan), clip=np.zeros(n, dtype=np.int32))
    u = np.zeros(vr_in.size)
    yi = np.zeros(1, dtype=np.int32)
    tau = np.zeros(4)
    sig = np.zeros(max(n_sig, 1))
    tau_hist = np.zeros((delay + 1, 4))
    X_meas = X0.copy()
    trip = np.array([-1.0, 0.0, -1.0, -1.0])
    guards = np.array([gvals[g] for g in GUARD_NAMES], dtype=np.float64)
    fn_ctrl = ctrl.c_function(y, ref, tau, sig)
    set_real, get_real, do_step, get_int = p.entry_points()
    comp = p.component
    params = ctrl.params if ctrl.params is not None else np.zeros(1)
    state = ctrl.state if ctrl.state is not None else np.zeros(1)

    clock = monotonic_clock()
    ts = np.zeros(2, dtype=np.int64)
    pace = np.array([-1.0])
    lat = np.full(n if realtime else 1, np.nan)

    def chunk(k0, k1):
        return step_chunk(k0, k1, h, comp, set_real, get_real, do_step, get_int,
                          vr_in, u, vr_out, y, vr_int, yi, n_int,
                          fn_ctrl, ref, params, state, tau, sig,
                          pl, delay, tau_hist,
                          idx.get("x", -1), idx.get("w", -1), idx.get("tau_applied", -1),
                          ctrl.geometry, X_meas, guards, trip,
                          rec["X"], rec["q"], rec["tau"], rec["ta"], rec["w"], rec["pl"], rec["sig"], rec["clip"],
                          clock, pace, ts, lat)

    status, k = 0, 0
    wall = 0.0
    tty = sys.stderr.isatty()
    latency = None
    interrupted = False
    try:
        if n > 0:
            status, k = chunk(0, 1)                  # compiles (or loads the cache) outside the timing
        t_start = time.perf_counter()
        last_print = [t_start]

        def show(k):
            if progress and time.perf_counter() - last_print[0] > (0.5 if tty else 5.0):
                last_print[0] = time.perf_counter()
                print(f"{chr(13) if tty else ''}  {traj.name}: {k * h:7.2f} / {n * h:.2f} s simulated",
                      end="" if tty else "\n", file=sys.stderr, flush=True)
        if realtime:
            # the loop paces itself; between chunks (2 s) Python shows progress and sees Ctrl-C
            pace[0] = time.monotonic_ns() - k * h * 1e9
            latency = lat
        while status == 0 and k < n:
            status, k = chunk(k, min(k + CHUNK, n))
            show(k)
        wall = time.perf_counter() - t_start
    except KeyboardInterrupt:
        interrupted = True
        wall = time.perf_counter() - t_start
    if progress and tty:
        print("\r" + " " * 60 + "\r", end="", file=sys.stderr, flush=True)

    # -- what stopped it
    why = "completed"
    if interrupted:
        why = f"interrupted (Ctrl-C) at t = {k * h:.4f} s"
    elif status >= 100:
        code = status - 100
        why = f"controller stopped at t = {k * h:.4f} s: {STATUS_MESSAGES.get(code, f'status {code}')}"
        if code == 9 and getattr(ctrl, "error", None) is not None:
            why += f" ({type(ctrl.error).__name__}: {ctrl.error})"
            if isinstance(ctrl.error, KeyboardInterrupt):
                why = f"interrupted (Ctrl-C) at t = {k * h:.4f} s"
    elif status == 8:
        gname = GUARD_NAMES[int(trip[0])]
        t_trip = (trip[3] - n_pre) * h
        why = (f"emergency stop at t = {t_trip:.4f} s: guard {gname} tripped (value {trip[1]:.6g}, "
               f"bound {gvals[gname]:.6g}); zero torque for {(k - int(trip[3])) * h * 1e3:.1f} ms, run ended")
    elif status != 0:
        why = f"{STATUS[status].format(**p.call_names)} at t = {k * h:.4f} s{p.last_message(': ')}"
    completed = status == 0 and not interrupted and k == n

    t = np.arange(k) * h - n_pre * h        # trajectory time: 0 where the experiment starts
    result = RunResult(
        t=t, Xd=Xd[:k].copy(), X=rec["X"][:k], q=rec["q"][:k], tau_cmd=rec["tau"][:k],
        tau_applied=rec["ta"][:k], w=rec["w"][:k], payload=rec["pl"][:k], clipped=rec["clip"][:k],
        signals={name: rec["sig"][:k, j] for j, name in enumerate(ctrl.signal_names)},
        status=why, completed=completed, wall_time_s=wall,
        metadata={
            "emergency_stop": None if status != 8 else {"guard": GUARD_NAMES[int(trip[0])], "value": float(trip[1]),
                                                        "bound": gvals[GUARD_NAMES[int(trip[0])]],
                                                        "t_s": float((trip[3] - n_pre) * h)},
            "plant": {**p.identity(), "argument": plant_arg, "parameters_set": pvals},
            "controller": ctrl.config(),
            "trajectory": traj.describe(),
            "payload_kg": payload_kg,
            "delay_samples": delay,
            "timing": ("torque computed from q(t_k) held over [t_k, t_k+1]" if delay == 0 else
                       f"torque computed from q(t_k) applied over [t_k+{delay}, t_k+{delay + 1}]"),
            "step_s": h,
            "paced_realtime": bool(realtime),
            "preposition_s": n_pre * h,
            "x_source": "fmu output x" if "x" in idx else "forward kinematics of q (the FMU has no x output)",
            "guards": gvals,
            "fmu_messages": [m for _, _, m in p.log[-20:]],
        })
    crest = (10.4, 10.6) if traj.name in ("spiral", "vertical") else None
    result.metrics = compute_metrics(t, result.Xd, result.X, result.tau_cmd, result.tau_applied, result.w,
                                     result.clipped, traj.window, crest, q=result.q, geo=ctrl.geometry)
    if latency is not None:
        result.metrics["realtime_latency"] = latency_stats(latency[:k], h)
    if hasattr(ctrl, "finalize_metrics"):
        result.metrics.update(ctrl.finalize_metrics(result))
    if out is not None:
        result.save(out, csv=save_csv)
    if not completed and raise_on_failure:
        raise RunError(why, result)
    return result
