"""One closed-loop co-simulation run: plant + controller + trajectory -> recorded result.

:func:`run` is the Python call behind ``r4 run``. It checks everything it can before loading
anything (options, trajectory, the FMU's archive and contract, the reference), prepares the
recording (:mod:`r4cosim.host.recording`: files of ``out`` while the run runs, so that every
completed row survives whatever stops the process), steps the loop of
:mod:`r4cosim.host.loop` in chunks of about 10 ms of wall time (progress, stop requests) and
computes the metrics.

**Every ending is a result.** A run that stops midway (emergency stop, FMU error, controller
error, non-finite values, SIGINT, SIGTERM, a time limit, and for an isolated plant a crash, an
``exit`` or a doStep that never returns) keeps every sample recorded up to the stop;
``RunResult.status`` says why in one line naming the simulated time, ``RunResult.ending`` says
it as data (``cause``, ``t_s``, ``rows``, ``signal``). Only problems found before the first step
raise (``ConfigError``, ``PlantError``, ``ContractError``); a signal raises
:class:`~r4cosim.host.errors.RunInterrupted` once the result is saved, a full disk
:class:`~r4cosim.host.errors.SaveError`.

**Isolation.** With ``isolate=True`` (the default for an FMU given by path; the built-in plants
run in process) the plant side of the run (loading the binary, initializing, stepping) happens in
a forked child process (:mod:`r4cosim.host.isolation`) that records into the same shared
arrays; an FMU call stuck for ``step_timeout_s`` is killed. A sweep runs a point isolated with
``run(..., isolate=True, step_timeout_s=..., time_limit_s=...)``, from any thread.
"""

import atexit
import contextlib
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from r4cosim.controllers import make_controller, Controller, GainError
from r4cosim.controllers.base import STATUS_MESSAGES, STEP_PROTOTYPE, REF_WIDTH
from r4cosim.controllers.kinematics import (WorkspaceError, forward_kinematics, inverse_kinematics, jacobian,
                                            jacobian_dot_times)
from r4cosim.host import trajectories as trj
from r4cosim.host.config import name_values
from r4cosim.host.errors import ConfigError, PlantError, RunError, RunInterrupted, SaveError
from r4cosim.host.isolation import (PHASES, PH_CLOSE, PH_DONE, PH_INIT, PH_LOAD, PH_PARAMS, PH_PYTHON, PH_STEP,
                                    run_isolated, set_phase)
from r4cosim.host.loop import STATUS, GUARD_NAMES, bind, compiled, monotonic_clock
from r4cosim.host.metrics import compute_metrics
from r4cosim.host.plant import (Plant, call_names, identity, is_builtin_plant, prepare, resolve_plant,
                                stand_in_entry_points, status_text)
from r4cosim.host.recording import (CTL_DEADLINE, CTL_DONE, CTL_N, CTL_NPRE, CTL_RAW_STATUS, CTL_STOP,
                                    LIVE_DIR, OutputFolder, Recording, folder_writer, read_live)
from r4cosim.host.stopping import ExitGuard, NoGuard, SaveAbandoned, StopRequests

__all__ = ["run", "warm_up", "RunResult", "DEFAULT_GUARDS", "PREPOSITION_MOVE_S", "PREPOSITION_SETTLE_S", "ENDINGS",
           "REALTIME_FACTOR_COVERS", "jsonable", "check_writable"]

H_S = 1e-4
#: duration of the quintic that brings the plate to the trajectory's start when the FMU has no
#: x_start, and of the settling after it (s); metrics exclude both.
PREPOSITION_MOVE_S = 0.5
PREPOSITION_SETTLE_S = 0.5
#: emergency-stop bounds (see GUARD_NAMES); 0 disables a guard.
DEFAULT_GUARDS = {"torque_limit_Nm": 127.0, "workspace_radius_m": 0.4, "z_min_m": -0.8,
                  "z_max_m": -0.3, "tracking_error_m": 0.1, "min_singular_value": 1.0}
#: wall time of one call into the compiled loop: signals and progress are seen between calls
CHUNK_S = 0.01
#: what the summary's realtime_factor (simulated time / wall_time_s) measures; run_wall_time_s
#: beside it is the whole run() call
REALTIME_FACTOR_COVERS = "the stepping loop: controller, FMU steps and recording (not loading, reference, metrics)"
#: how a run can end (``RunResult.ending["cause"]``)
ENDINGS = ("completed", "emergency_stop", "fmu_error", "controller_error", "plant_crashed", "plant_exited",
           "plant_hung", "time_limit", "interrupted", "host_error",
           # RunResult.load only: the rows of a live recording whose run did not save (killed), or
           # that another process is still writing
           "unsaved")


#: RunResult's arrays of one row per step, as they are saved, loaded and recorded
ROW_ARRAYS = ("t", "Xd", "X", "q", "tau_cmd", "tau_applied", "w", "payload", "clipped")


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
    wall_time_s: float = 0.0         # the stepping loop's wall time (what realtime_factor covers)
    ending: dict = field(default_factory=dict)
    run_wall_time_s: float = 0.0     # the whole run() call up to this result (checks, plant, loop, metrics)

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
            "realtime_factor_covers": REALTIME_FACTOR_COVERS,
            "run_wall_time_s": self.run_wall_time_s,
            "completed": self.completed,
            "status": self.status,
            "ending": self.ending,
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

    def save(self, out_dir, stem="run", csv=True, folder=None, csv_guard=None):
        """Write ``stem.npz`` (+ ``stem.csv`` readable by fmpy.util.read_csv) and ``stem.json``.

        Each file is written under a temporary name and renamed into place; ``stem.json`` is
        removed first and written last, so that a folder with a ``stem.json`` holds whole files
        of this one result. The folder is locked while it is written (``folder``: a lock this
        process already holds). Raises SaveError naming the file and the cause (a full disk).
        ``csv_guard``: what may give up the CSV's writing (``StopRequests.csv_guard()``, at a
        second signal): then run.json says so (``csv_not_written``)."""
        own = folder is None
        if own:
            folder = OutputFolder.acquire(out_dir, f"saving a run result ({stem})")
        try:
            return self._save(folder, stem, csv, csv_guard or NoGuard())
        finally:
            if own:
                folder.release()

    def _save(self, folder, stem, csv, csv_guard):
        arrays = {n: getattr(self, n) for n in ROW_ARRAYS}
        arrays.update(error=self.error, **{f"sig_{k}": v for k, v in self.signals.items()})
        doc = self._doc()
        meta = json.dumps(doc)
        paths = {}
        name = stem + ".npz"
        try:
            # a previous result goes before the first new file is written: whatever stops this
            # save (SIGKILL included), no file of it stays beside a file of this one
            for kind in ("json", "npz", "csv"):
                folder.remove(f"{stem}.{kind}")
            paths["npz"] = folder.replace(name, lambda f: np.savez_compressed(f, metadata=np.array(meta), **arrays))
            name = stem + ".csv"
            if csv:
                try:
                    csv_guard.enter()
                    paths["csv"] = folder.replace(name, self._write_csv)
                except SaveAbandoned as e:          # a second signal: the CSV is given up, said in run.json
                    for m in (doc["metadata"], self.metadata):
                        m["csv_not_written"] = str(e)
                        m["saved_files"] = [f"{stem}.npz", f"{stem}.json"]
                finally:
                    csv_guard.leave()
            name = stem + ".json"
            paths["json"] = _write_json(folder, name, doc)
        except OSError as e:
            for kind in ("npz", "csv"):    # a previous result's file must never stay beside this one
                if kind not in paths:
                    folder.remove(f"{stem}.{kind}")
            err = SaveError(f"cannot save the results into '{folder.path}': {e.strerror or e} while writing "
                            f"{name}", self)
            err.written = paths
            raise err from None
        return paths

    def _write_csv(self, f):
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
        np.savetxt(f, data, delimiter=",", header=header, comments="", fmt="%.12g")

    @classmethod
    def load(cls, out_dir, stem="run"):
        """The result saved in ``out_dir``; after a failed save (a full disk), the summary its
        ``run.json`` kept with the arrays of ``run.npz`` (when whole) or of the live recording;
        when its run's process ended before it could save (SIGKILL), the rows of its live
        recording (``completed`` False, cause ``unsaved``); while another process writes the
        folder, the rows recorded so far (cause ``unsaved``, the status names that process)."""
        if not isinstance(out_dir, (str, os.PathLike)):
            raise ConfigError(f"RunResult.load needs a folder path, got {type(out_dir).__name__}")
        out_dir = os.fspath(out_dir)
        live = os.path.join(out_dir, LIVE_DIR)
        npz, js = os.path.join(out_dir, stem + ".npz"), os.path.join(out_dir, stem + ".json")
        writer = folder_writer(out_dir)
        has_live = stem == "run" and os.path.isdir(live) and not os.path.islink(live)
        doc = None
        if os.path.isfile(js) and writer is None:
            with open(js, encoding="utf-8") as f:
                doc = json.load(f)
        failed_save = doc is not None and doc.get("metadata", {}).get("save_error")
        # a live recording is always the newest: a successful save removes it
        if doc is not None and os.path.isfile(npz) and (not has_live or (
                failed_save and f"{stem}.npz" in doc["metadata"].get("saved_files", []))):
            with np.load(npz) as z:
                a = {k: z[k] for k in z.files if k != "metadata"}
            return cls._from_doc(doc, a, {k[4:]: v for k, v in a.items() if k.startswith("sig_")})
        if not has_live:
            if writer is not None:
                raise ConfigError(f"'{out_dir}' is being written by {writer}, which has recorded nothing there yet: "
                                  "load it once that run has ended")
            raise ConfigError(f"no run result in '{out_dir}' (no {stem}.json and {stem}.npz, no live recording)")
        layout, a, ctl = read_live(live)
        k, n_pre = int(ctl[CTL_DONE]), int(ctl[CTL_NPRE])
        sig = a.get("sig", np.zeros((k, 0)))
        signals = {nm: sig[:, j] for j, nm in enumerate(layout.get("signal_names", []))}
        a["t"] = np.arange(k) * H_S - n_pre * H_S
        if failed_save:                      # the save failed after the run: its summary is in run.json
            n = int(doc["summary"].get("steps", k))
            return cls._from_doc(doc, {name: v[:n] for name, v in a.items()}, {nm: v[:n] for nm, v in signals.items()})
        at = _at(k, n_pre)
        if writer is not None:
            why = f"being written by {writer} (partial: {k} rows so far, up to {at})"
        else:
            why = f"the run's process ended before it saved (killed?) at {at}; {k} rows recorded"
        return cls(**{n: a[n] for n in ROW_ARRAYS}, signals=signals, status=why, completed=False,
                   metadata=layout.get("metadata", {}),
                   ending={"cause": "unsaved", "t_s": (k - n_pre) * H_S, "rows": k, "signal": None})

    @classmethod
    def _from_doc(cls, doc, a, signals):
        s = doc["summary"]
        return cls(**{n: a[n] for n in ROW_ARRAYS}, signals=signals, status=s["status"],
                   completed=bool(s["completed"]), metadata=doc["metadata"], metrics=s.get("metrics") or {},
                   wall_time_s=s.get("wall_time_s") or 0.0, ending=s.get("ending") or {},
                   run_wall_time_s=s.get("run_wall_time_s") or 0.0)

    def _doc(self):
        """What run.json holds (and run.npz's ``metadata``): plain JSON types."""
        return jsonable({"metadata": self.metadata, "summary": self.summary()})


def _write_json(folder, name, doc):
    return folder.replace(name, lambda f: f.write(json.dumps(doc, indent=2)), binary=False)


def _at(k, n_pre, h=H_S):
    """'t = 0.0100 s' for the step after ``k`` rows, in trajectory time (0 where the experiment
    starts, as the recorded t axis), saying when it falls in the pre-positioning."""
    t = f"t = {(k - n_pre) * h:.4f} s"
    return t + " (during the pre-positioning, before the trajectory's t = 0)" if k < n_pre else t


def jsonable(o):
    """Plain JSON types: numpy scalars and arrays converted, NaN as null, infinities as "inf" /
    "-inf" (strict JSON has neither; a gain margin can be infinite)."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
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


#: steps of the pre-positioning (a recording always has room for them)
N_PREPOSITION = int(round(PREPOSITION_MOVE_S / H_S)) + int(round(PREPOSITION_SETTLE_S / H_S))


def parse_param_values(params):
    """Accept a dict or 'NAME=VALUE' strings; values stay strings for the plant to check."""
    return dict(name_values(params, "--param", "plant parameters must be a dict"))


def _seconds(what, v, lo, hi, note=""):
    """``v`` as float seconds in (lo, hi], or ConfigError (also for a string or a bool)."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or \
            not (math.isfinite(v) and lo < v <= hi):
        bound = "" if math.isinf(lo) else f" above {lo:g}" + ("" if math.isinf(hi) else f" and at most {hi:g}{note}")
        raise ConfigError(f"{what} must be a number of seconds{bound}, got {v!r}")
    return float(v)


def run(trajectory="spiral", controller="pid", plant="simplified", payload_kg=0.0, t_move=None,
        t_end=None, params=None, gains=None, delay=0, guards=None, progress=False,
        payload_schedule_kg=None, out=None, save_csv=True, raise_on_failure=False, realtime=False,
        isolate=None, step_timeout_s=10.0, time_limit_s=None):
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
        Folder to save ``run.npz``, ``run.csv`` and ``run.json`` into (also after a failure). It
        holds the live recording while the run runs, and is locked against other runs.
    raise_on_failure : bool
        Raise RunError (with ``.result``) instead of returning an incomplete result.
    realtime : bool
        Pace the steps to the wall clock (step k starts at k h after the first), for
        hardware-in-the-loop or digital-twin use; the metrics then hold per-step latency
        statistics. Default: as fast as possible.
    isolate : bool, optional
        Run the plant in a child process (see the module docstring). Default: True for an FMU
        given by path, False for a built-in plant. A Controller object then steps in the child:
        its attributes after the run are those it had before (the recorded signals are here).
    step_timeout_s : float
        Isolated runs: an FMU call that has not returned after this (s of wall time) is killed.
    time_limit_s : float, optional
        Stop the run after this much wall time (s); it ends as a result, cause ``time_limit``.
    """
    h = H_S
    t_call = time.perf_counter()
    # -- check everything that can be checked before loading anything
    if isinstance(delay, bool) or not isinstance(delay, (int, np.integer)) or delay < 0 or delay > 100:
        raise ConfigError(f"--delay must be a whole number of samples from 0 to 100, got {delay}")
    delay = int(delay)
    payload_kg = _finite_nonneg("--payload", payload_kg)
    if payload_schedule_kg is not None:
        payload_schedule_kg = _finite_nonneg("payload schedule", payload_schedule_kg)
    if t_move is not None:
        _seconds("--t-move", t_move, -math.inf, math.inf)
        if not 0.01 <= t_move <= 10:
            raise ConfigError(f"--t-move must be between 0.01 and 10 s, got {t_move}")
    if t_end is not None:
        _seconds("--t-end", t_end, 0, 3600 * 24, " (24 h)")
        _check_memory(int(round(t_end / h)), out is not None)
    step_timeout_s = _seconds("--step-timeout", step_timeout_s, 0, 3600 * 24, " (24 h)")
    if time_limit_s is not None:
        time_limit_s = _seconds("time_limit_s", time_limit_s, 0, math.inf)
    if isolate is not None and not isinstance(isolate, bool):
        raise ConfigError(f"isolate must be True, False or None, got {isolate!r}")
    for name, v in (("realtime", realtime), ("save_csv", save_csv), ("progress", progress),
                    ("raise_on_failure", raise_on_failure)):
        if not isinstance(v, (bool, np.bool_)):         # "no" would be true
            raise ConfigError(f"{name} must be True or False, got {v!r}")
    if out is not None:
        if not isinstance(out, (str, os.PathLike)):
            raise ConfigError(f"out must be a folder path, got {type(out).__name__}")
        out = os.fspath(out)
        check_writable(out)
    path = resolve_plant(plant)                 # a missing or special file is refused at once
    if isinstance(controller, Controller):
        ctrl = controller
    elif isinstance(controller, str):
        if gains is not None and not isinstance(gains, dict):
            raise ConfigError(f"gains must be a dict of NAME: VALUE, got {type(gains).__name__}")
        try:
            ctrl = make_controller(controller, **(gains or {}))
        except GainError as e:
            raise ConfigError(str(e)) from None
    else:
        raise ConfigError(f"controller must be a controller name or a Controller object, got "
                          f"{type(controller).__name__}")
    if isinstance(trajectory, trj.Trajectory):
        traj = trajectory
    elif isinstance(trajectory, (str, os.PathLike)):
        traj = trj.build(os.fspath(trajectory), h, t_move=t_move, t_end=t_end,
                         payload_schedule_kg=payload_schedule_kg,
                         check_steps=lambda n: _check_memory(n, out is not None))
    else:
        raise ConfigError(f"trajectory must be a name, a CSV path or a Trajectory, got {type(trajectory).__name__}")
    if payload_schedule_kg is not None and traj.payload_kg is None:
        raise ConfigError("a payload schedule applies to pick_and_place only")
    _check_memory(traj.t.size, out is not None)
    trj.check_workspace(traj, ctrl.geometry)
    pvals = parse_param_values(params)
    gvals = parse_guards(guards)

    # -- the plant's files (read, never run here), the reference
    md, _, _ = prepare(path)
    builtin = is_builtin_plant(plant, path)
    if isolate is None:
        isolate = not builtin
    spec = _prepare_spec(path, md, plant, traj, ctrl, payload_kg, pvals, delay, gvals, realtime)

    # -- the run: its folder, its recording, then the plant side here or in a child process
    folder = OutputFolder.acquire(out, f"r4 run {traj.name} --controller {ctrl.name}") if out is not None else None
    try:
        with contextlib.ExitStack() as stack:
            try:
                rec = None
                rec = _new_recording(spec, folder, shared=isolate)
                stop = stack.enter_context(StopRequests(rec.ctl, time_limit_s))
            except BaseException:           # a signal while the recording is made: none of it stays
                if rec is not None:
                    rec.close(remove=True)
                elif folder is not None:
                    shutil.rmtree(folder.file(LIVE_DIR), ignore_errors=True)
                raise
            show = _Progress(traj.name, rec.ctl, progress)
            t0 = time.perf_counter()
            try:
                if isolate:
                    end, child = _run_isolated(spec, rec, stop, step_timeout_s, show)
                else:
                    where = (f"kept in {folder.file(LIVE_DIR)} (RunResult.load('{folder.path}') reads them)"
                             if folder is not None else "lost (no --out)")
                    with ExitGuard(rec.ctl, where):           # a plant's exit(0) must not read as success
                        end, child = _session(spec, rec, between=lambda k: (show(k), stop.check_time()),
                                              warm=builtin), None
            except BaseException:
                rec.close(remove=True)       # stopped before the first step: nothing was recorded
                raise
            show.clear()
            result = _finalize(spec, rec, end, child, stop, time.perf_counter() - t0, step_timeout_s,
                               time_limit_s)
            result.run_wall_time_s = time.perf_counter() - t_call
            if folder is not None:
                _announce_save(result, folder, stop, save_csv, progress)
                _save_run(result, folder, rec, save_csv, stop.csv_guard())
            else:
                rec.close()
    finally:
        if folder is not None:
            folder.release()
    if stop.signal is not None:
        raise RunInterrupted(result.status, result, stop.signal)
    if not result.completed and raise_on_failure:
        raise RunError(result.status, result)
    return result


def warm_up(controller="ff", plant="simplified"):
    """Load in this process what runs compile or read once: numba's cached code of the loop, of
    ``controller``'s step and of the reference, workspace and metrics kernels, the plant FMU
    unzipped and a warm instance of it; by one short pick-and-place run (0.25 s, into its metric
    window). For processes that then run or fork many runs (sweep workers, ``r4 reproduce``).
    Never raises for a run that fails (the runs that follow will say why)."""
    from r4cosim.host.errors import R4Error
    try:
        run("pick_and_place", controller=controller, plant=plant, t_end=0.25)
    except (R4Error, ValueError):
        pass


#: a save of this many rows takes seconds (about 10 us a row for the CSV on a quiet machine,
#: 30 on a loaded one): it is announced on stderr (with progress, or after a signal)
SAVE_ANNOUNCE_ROWS = 200_000


def _announce_save(result, folder, stop, save_csv, progress):
    """Tell ``stop`` the run is saving (a signal now prints what, and a second one gives up the
    CSV); say it at once when the save is long and someone waits (progress shown, or a signal)."""
    n = result.steps
    what = f"saving {n} rows to {folder.path} ..." + ("; a second signal gives up run.csv" if save_csv else "")
    long = n >= SAVE_ANNOUNCE_ROWS
    stop.saving(what, announce=long)
    if long and stop.signal is not None:
        stop.say(f"r4: stopping ({stop.signal}): {what}")
    elif long and progress:
        stop.say(f"r4: {what}")


def _save_run(result, folder, rec, save_csv, csv_guard=None):
    """The result files, then the live recording goes; after a failed save the live recording
    stays (RunResult.load reads it) and run.json says so when it still fits."""
    failed = None
    try:
        result.save(folder.path, csv=save_csv, folder=folder, csv_guard=csv_guard)
    except SaveError as e:
        failed = e
    _own_arrays(result)             # nothing of this process maps the live files any more
    if failed is None:
        rec.close(remove=True)
        return
    # the failed save's frames refer to arrays that map the live files: let them go
    failed.__traceback__ = failed.__context__ = None
    msg = (f"{failed}; the recording ({result.steps} rows) stays in {folder.file(LIVE_DIR)} "
           f"(RunResult.load('{folder.path}') reads it)")
    result.metadata["save_error"] = msg
    result.metadata["saved_files"] = sorted(os.path.basename(p) for p in getattr(failed, "written", {}).values())
    try:
        _write_json(folder, "run.json", result._doc())
    except OSError:
        pass
    rec.close()
    raise SaveError(msg, result)


def _own_arrays(result):
    """Copies of the arrays that view the live files, so that the files can go."""
    for name in ROW_ARRAYS:
        setattr(result, name, np.array(getattr(result, name)))
    result.signals = {k: np.array(v) for k, v in result.signals.items()}

def parse_guards(guards):
    """DEFAULT_GUARDS updated by a dict (or 'NAME=VALUE' strings) and checked: a bound is a
    number >= 0 (0 disables the guard; inf too), the z bounds any numbers with z_min < z_max
    (-inf / inf disable them); NaN and unknown names are refused."""
    gvals = dict(DEFAULT_GUARDS)
    for k, v in name_values(guards, "--guard", "guards must be a dict of NAME: BOUND"):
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


def check_writable(out):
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



# ---------------------------------------------------------------------- the run's parts
def _prepare_spec(path, md, plant_arg, traj, ctrl, payload_kg, pvals, delay, gvals, realtime):
    """What both sides of a run need, checked from the model description alone (the parent)."""
    names = {v.name for v in md.modelVariables}
    parameters = sorted(v.name for v in md.modelVariables if v.causality == "parameter")

    def has(group, n):
        return all(f"{group}[{i}]" in names for i in range(1, n + 1))
    pvals = dict(pvals)
    if has("x_start", 3):
        for i in range(3):
            pvals.setdefault(f"x_start[{i + 1}]", float(traj.Xd[0, i]))
    for name in pvals:
        if name not in parameters:
            raise ConfigError(f"unknown plant parameter '{name}'; valid: {', '.join(parameters)}")
    if (payload_kg > 0 or traj.payload_kg is not None) and "m_payload" not in names:
        raise ConfigError(f"plant '{os.path.basename(path)}' has no m_payload input: it cannot carry a payload")
    try:
        ref_traj = ctrl.reference_rows(traj.Xd, traj.Xd_dot, traj.Xd_ddot)
    except WorkspaceError as e:
        raise RunError(str(e)) from None
    fmi3 = str(md.fmiVersion).startswith("3.")
    metadata = {
        "emergency_stop": None,
        "plant": {**identity(md, path), "argument": plant_arg, "parameters_set": pvals},
        "controller": ctrl.config(),
        "trajectory": traj.describe(),
        "payload_kg": payload_kg,
        "delay_samples": delay,
        "timing": ("torque computed from q(t_k) held over [t_k, t_k+1]" if delay == 0 else
                   f"torque computed from q(t_k) applied over [t_k+{delay}, t_k+{delay + 1}]"),
        "step_s": H_S,
        "paced_realtime": bool(realtime),
        "preposition_s": 0.0,
        "x_source": "fmu output x" if has("x", 3) else "forward kinematics of the measured q (the FMU has no x output)",
        "guards": gvals,
        "fmu_messages": [],
    }
    return SimpleNamespace(path=path, name=os.path.basename(path), fmi3=fmi3, has_x=has("x", 3), traj=traj, ctrl=ctrl,
                           payload_kg=payload_kg, pvals=pvals, delay=delay, gvals=gvals, realtime=bool(realtime),
                           ref_traj=ref_traj, metadata=metadata)


def _new_recording(spec, folder, shared=True):
    cap = spec.traj.t.size + N_PREPOSITION
    f8, n_sig = np.float64, len(spec.ctrl.signal_names)
    arrays = {"Xd": ((cap, 3), f8), "X": ((cap, 3), f8), "q": ((cap, 4), f8), "tau_cmd": ((cap, 4), f8),
              "tau_applied": ((cap, 4), f8), "w": ((cap, 4), f8), "payload": ((cap,), f8),
              "clipped": ((cap,), np.int32), "sig": ((cap, n_sig), f8), "trip": ((4,), f8)}
    if spec.realtime:
        arrays["latency"] = ((cap,), f8)
    layout = None if folder is None else {"capacity": cap, "step_s": H_S, "signal_names": list(spec.ctrl.signal_names),
                                          "metadata": jsonable(spec.metadata)}     # for the live files
    rec = Recording(arrays, live_dir=None if folder is None else folder.file(LIVE_DIR), layout=layout, shared=shared)
    rec.arrays["trip"][:] = (-1.0, 0.0, -1.0, -1.0)
    return rec


class _Progress:
    """The progress line on stderr (a terminal: updated in place every 0.5 s; else every 5 s)."""

    def __init__(self, name, ctl, enabled):
        self.name, self.ctl, self.enabled = name, ctl, enabled
        self.tty = sys.stderr.isatty()
        self.last = time.perf_counter()
        self.shown = False

    def __call__(self, k=None):
        now = time.perf_counter()
        if not self.enabled or now - self.last <= (0.5 if self.tty else 5.0):
            return
        self.last, self.shown = now, True
        k = int(self.ctl[CTL_DONE]) if k is None else k
        print(f"{chr(13) if self.tty else ''}  {self.name}: {k * H_S:7.2f} / {int(self.ctl[CTL_N]) * H_S:.2f} s "
              "simulated", end="" if self.tty else "\n", file=sys.stderr, flush=True)

    def clear(self):
        self.ctl = self.ctl.copy()        # let go of the recording's mapping
        if self.shown and self.tty:
            print("\r" + " " * 60 + "\r", end="", file=sys.stderr, flush=True)


def _read_only(a):
    """``a`` itself when read-only, else a read-only view of it."""
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a


def _loop_args(comp, fns, vr_in, u, vr_out, y, vr_int, yi, n_int, fn_ctrl, ref, params, state, tau, sig, pl,
               delay, tau_hist, ix, iw, ita, geo, X_meas, guards, trip, A, clock, pace, ts, lat, ctl):
    """step_chunk's arguments after (k0, k1), in its order and with the types it is compiled for
    (the real run and the parent's warm-up build them here, so that both meet one signature)."""
    set_real, get_real, do_step, get_int = fns
    return (H_S, int(comp or 0), set_real, get_real, do_step, get_int,
            vr_in, u, vr_out, y, vr_int, yi, int(n_int),
            fn_ctrl, ref, params, state, tau, sig,
            pl, int(delay), tau_hist,
            int(ix), int(iw), int(ita), geo, X_meas, guards, trip,
            A["X"], A["q"], A["tau_cmd"], A["tau_applied"], A["w"], A["payload"], A["sig"], A["clipped"],
            clock, pace, ts, lat, ctl)


def _warm_loop(spec, rec):
    """Compile (or load from the cache) here what the plant side of the run compiles: the loop
    for this run's argument types (with stand-in FMU functions) and, for a plant without an x
    output, the forward kinematics, and the controller's compiled step (loaded on first use). A
    forked child inherits them; returns compiled()'s entry."""
    import ctypes
    if spec.ctrl.compiled_step is not None:
        spec.ctrl.compiled_step.address
    fns = stand_in_entry_points(spec.fmi3)
    fn_ctrl = STEP_PROTOTYPE(ctypes.cast(fns[0], ctypes.c_void_p).value)
    z, u32 = np.zeros, np.uint32
    A = rec.arrays
    lat = A["latency"] if "latency" in A else np.full(1, np.nan)
    geo = np.asarray(spec.ctrl.geometry, dtype=np.float64)
    X = np.array(spec.traj.Xd[0], dtype=np.float64)
    q = inverse_kinematics(X, geo)          # the child's ctrl.reset calls it
    if not spec.has_x or spec.ctrl.compiled_step is None:
        forward_kinematics(q, X, geo)
    if spec.ctrl.compiled_step is None:     # a Python controller calls the kinematics in the child
        jacobian(X, geo)
        jacobian_dot_times(X, np.zeros(3), geo)
    return compiled(*_loop_args(0, fns, z(1, u32), z(5), z(1, u32), z(15), z(1, u32), z(1, np.int32), 0, fn_ctrl,
                                _read_only(z((2, REF_WIDTH))), z(1), z(1), z(4), z(1), z(2), 0, z((1, 4)), -1, -1, -1, geo, z(3),
                                z(6), A["trip"], A, monotonic_clock(), np.full(1, -1.0), z(2, dtype=np.int64), lat,
                                rec.ctl))


def _session(spec, rec, send=None, between=None, entry=None, warm=False):
    """The plant side of a run (here, or in the isolated child): load, initialize, step.
    Returns the end record (a JSON-able dict; ``send`` gets it before the plant is freed).
    ``entry``: the compiled loop (see loop.bind). ``warm``: take the instance from, and give it
    back to, this process's warm plants (_WARM) when the run completes."""
    ctl = rec.ctl
    set_phase(ctl, PH_LOAD)
    p = _warm_plant(spec.path) if warm else None
    p = p or Plant.open(spec.path)
    end = None
    try:
        end = _step_plant(p, spec, rec, between, entry)
        if send is not None:
            send(end)
        return end
    finally:
        set_phase(ctl, PH_CLOSE)
        if warm and end is not None and end["status"] == 0 and end["host_error"] is None and \
                end["k"] == int(ctl[CTL_N]):
            _WARM.setdefault(spec.path, p)
            if _WARM[spec.path] is not p:
                p.close()
        else:
            p.close()
        set_phase(ctl, PH_DONE)


#: one instance per built-in plant FMU for this process's runs in process, by path: the next run
#: resets it (fmi2Reset) instead of loading and instantiating the FMU again (a sweep's runs of a
#: pick-and-place cycle cost 2 ms less each); only an instance whose run completed is kept
_WARM = {}


def _warm_plant(path):
    """The warm instance of the FMU at ``path``, reset, or None."""
    p = _WARM.pop(path, None)
    if p is None:
        return None
    try:
        p.reset()
        return p
    except PlantError:
        p.close()
        return None


@atexit.register
def _close_warm():
    while _WARM:
        _WARM.popitem()[1].close()


def output_layout(p):
    """The outputs the loop reads from Plant ``p`` every step: (names, {group: first index}),
    q first, then x, w and tau_applied when the FMU has them."""
    names, idx = [f"q[{i}]" for i in range(1, 5)], {}
    for g, n in (("x", 3), ("w", 4), ("tau_applied", 4)):
        if p.has(g):
            idx[g] = len(names)
            names += [f"{g}[{i}]" for i in range(1, n + 1)]
    return names, idx


def input_names(p):
    """The inputs the loop sets every step: tau[1..4], then m_payload when the FMU has it."""
    return [f"tau[{i}]" for i in range(1, 5)] + (["m_payload"] if p.has("m_payload") else [])


def _step_plant(p, spec, rec, between, entry=None):
    h = H_S
    ctl, A, ctrl, traj = rec.ctl, rec.arrays, spec.ctrl, spec.traj
    set_phase(ctl, PH_PARAMS)
    p.set_parameters(spec.pvals)
    set_phase(ctl, PH_INIT)
    p.initialize(0.0)
    set_phase(ctl, PH_PYTHON)

    out_names, idx = output_layout(p)
    vr_out = np.array([p.vr[n] for n in out_names], dtype=np.uint32)
    y = np.array(p.get_reals(out_names), dtype=np.float64)
    if not np.all(np.isfinite(y)):
        bad = ", ".join(f"{n} = {v}" for n, v in zip(out_names, y.tolist()) if not math.isfinite(v))
        raise RunError(f"plant returned non-finite outputs after initialization: {bad}")
    X0 = y[idx["x"]:idx["x"] + 3].copy() if "x" in idx else forward_kinematics(y[:4], traj.Xd[0], ctrl.geometry)
    vr_in = np.array([p.vr[n] for n in input_names(p)], dtype=np.uint32)
    n_int = 1 if "n_clipped" in p.vr else 0
    vr_int = np.array([p.vr.get("n_clipped", 0)], dtype=np.uint32)

    # -- reference: optional pre-positioning, then the trajectory (with one spare row)
    start = traj.Xd[0]
    n_pre = 0
    ref, Xd = spec.ref_traj, traj.Xd
    if np.linalg.norm(X0 - start) > 1e-6:
        Xp, Vp, Ap = _preposition(X0, start, h)
        n_pre = Xp.shape[0]
        try:
            ref = np.vstack([ctrl.reference_rows(Xp, Vp, Ap), ref])
        except WorkspaceError as e:
            raise RunError(str(e)) from None
        Xd = np.vstack([Xp, traj.Xd])
    ctrl.reset(h, ctrl.geometry, X0)
    ref = _read_only(ref)                         # the loop only reads it (one compiled signature)
    n = ref.shape[0] - 1                          # steps: from t_0 to t_n; step k reads rows k and k+1
    pl = np.full(n + 1, spec.payload_kg)
    if traj.payload_kg is not None:
        pl[n_pre:n_pre + traj.payload_kg.size] = spec.payload_kg + traj.payload_kg
        pl[:n_pre] = spec.payload_kg + traj.payload_kg[0]
    A["Xd"][:n] = Xd[:n]
    ctl[CTL_NPRE] = n_pre
    ctl[CTL_N] = n

    n_sig = len(ctrl.signal_names)
    u = np.zeros(vr_in.size)
    yi = np.zeros(1, dtype=np.int32)
    tau = np.zeros(4)
    sig = np.zeros(max(n_sig, 1))
    tau_hist = np.zeros((spec.delay + 1, 4))
    guards = np.array([spec.gvals[g] for g in GUARD_NAMES], dtype=np.float64)
    fn_ctrl = ctrl.c_function(y, ref, tau, sig)
    params = ctrl.params if ctrl.params is not None else np.zeros(1)
    state = ctrl.state if ctrl.state is not None else np.zeros(1)
    pace = np.array([-1.0])
    ts = np.zeros(2, dtype=np.int64)
    lat = A["latency"] if "latency" in A else np.full(1, np.nan)
    chunk = bind(*_loop_args(p.component, p.entry_points(), vr_in, u, vr_out, y, vr_int, yi, n_int, fn_ctrl, ref,
                             params, state, tau, sig, pl, spec.delay, tau_hist, idx.get("x", -1), idx.get("w", -1),
                             idx.get("tau_applied", -1), np.asarray(ctrl.geometry, dtype=np.float64), X0.copy(),
                             guards, A["trip"], A, monotonic_clock(), pace, ts, lat, ctl), entry=entry)

    # -- stepping: chunks of CHUNK_S of wall time; a stop request ends the chunk at once
    set_phase(ctl, PH_STEP)
    status, k, host_error = 0, 0, None
    t_start, cpu_start = time.perf_counter(), time.process_time()
    if spec.realtime:
        pace[0] = time.monotonic_ns()            # step k is due k h after now
    chunk_ns = int(CHUNK_S * 1e9)
    try:
        while status == 0 and k < n and ctl[CTL_STOP] == 0:
            ctl[CTL_DEADLINE] = time.monotonic_ns() + chunk_ns
            status, k = chunk(k, n)
            if between is not None:
                between(k)
    except Exception as e:  # noqa: BLE001 - whatever the host does wrong, the rows stay a result
        host_error = f"{type(e).__name__}: {e}"
        k = int(ctl[CTL_DONE])
    wall, cpu = time.perf_counter() - t_start, time.process_time() - cpu_start
    set_phase(ctl, PH_PYTHON)
    try:
        why = _loop_why(status, k, p, spec, A["trip"], n_pre, int(ctl[CTL_RAW_STATUS]))
    except Exception as e:  # noqa: BLE001
        why = f"loop status {status} at {_at(k, n_pre)} ({type(e).__name__} while describing it)"
    return {"status": int(status), "k": int(k), "why": why, "wall_s": wall, "cpu_s": cpu, "host_error": host_error,
            "fmu_messages": [m for _, _, m in p.log[-20:]]}


def _loop_why(status, k, p, spec, trip, n_pre, raw):
    """The stop's one line, for a status of the loop (None: it ran to its end or was asked to stop)."""
    h, ctrl, gvals = H_S, spec.ctrl, spec.gvals
    if status == 0:
        return None
    if status >= 100:
        code = status - 100
        why = f"controller stopped at {_at(k, n_pre)}: {STATUS_MESSAGES.get(code, f'status {code}')}"
        if code == 9 and getattr(ctrl, "error", None) is not None:
            why += f" ({type(ctrl.error).__name__}: {ctrl.error})"
        return why
    if status == 8:
        gname = GUARD_NAMES[int(trip[0])]
        return (f"emergency stop at {_at(int(trip[3]), n_pre)}: guard {gname} tripped (value {trip[1]:.6g}, "
                f"bound {gvals[gname]:.6g}); zero torque for {(k - int(trip[3])) * h * 1e3:.1f} ms, run ended")
    return f"{STATUS[status].format(raw=status_text(raw, p.fmi3), **p.call_names)} at {_at(k, n_pre)}" \
           f"{p.last_message(': ', cause_only=True)}"


def _run_isolated(spec, rec, stop, step_timeout_s, show):
    """The session in a child process; returns (end record or None, ChildEnd). Raises what the
    child raised before its first step, and PlantError for a plant that crashed, ended or hung
    before it (nothing recorded)."""
    entry = _warm_loop(spec, rec)
    # what the child imports, imported here: a fork from a thread while another thread holds
    # the import lock would leave the child waiting for it
    import fmpy.fmi2  # noqa: F401
    import fmpy.fmi3  # noqa: F401
    import fmpy.logging  # noqa: F401
    ctl = rec.ctl

    def watch():
        show()
        stop.check_time()
    def plant_side(send):
        rec.populate()
        return _session(spec, rec, send, entry=entry)
    child = run_isolated(plant_side, ctl, step_timeout_s, stop, watch)
    if child.value is not None:
        if child.killed == "hung":          # the run's end was sent; then the plant hung (fmi2Terminate)
            where = PHASES[child.phase].format(**call_names(spec.fmi3))
            child.value["plant_warning"] = (f"the plant FMU had not returned after {step_timeout_s:g} s while {where}, "
                                            "after its last step: killed it (the result is whole; --step-timeout "
                                            "bounds this wait)")
        return child.value, child
    if child.error is not None and int(ctl[CTL_DONE]) == 0:
        raise child.error
    if int(ctl[CTL_N]) == 0 and child.killed != "stopped":
        where = PHASES[child.phase].format(**call_names(spec.fmi3))
        if child.killed == "hung" and child.phase == PH_PYTHON:
            raise PlantError(f"the plant's process for '{spec.name}' has not finished preparing the run after "
                             f"{child.hung_s:.0f} s: killed it")
        if child.killed == "hung":
            raise PlantError(f"the plant FMU '{spec.name}' has not returned after {step_timeout_s:g} s while {where}: "
                             "killed it (a slower plant needs a larger --step-timeout)")
        if child.signal is not None:
            raise PlantError(f"the plant FMU '{spec.name}' crashed ({child.signal}) while {where}; nothing was "
                             "recorded")
        raise PlantError(f"the plant FMU '{spec.name}' ended its process (exit status {child.exit_code}) while "
                         f"{where}; nothing was recorded")
    return None, child


def _finalize(spec, rec, end, child, stop, wall, step_timeout_s, time_limit_s):
    """The RunResult of whatever happened: the recording's whole rows, the ending named."""
    h = H_S
    ctl, A = rec.ctl, rec.arrays
    k, n, n_pre = int(ctl[CTL_DONE]), int(ctl[CTL_N]), int(ctl[CTL_NPRE])
    at = _at(k, n_pre)
    names = call_names(spec.fmi3)
    signal_name = stop.signal
    if end is not None:
        status, why = end["status"], end["why"]
        k = min(k, end["k"]) if end["host_error"] is None else k
        if end["host_error"] is not None:
            cause, why = "host_error", f"the host stopped at {at}: {end['host_error']}"
        elif status == 0 and k == n:
            cause, why = "completed", "completed"
        elif status == 0:
            cause = stop.cause or "interrupted"
        elif status == 8:
            cause = "emergency_stop"
        elif status >= 100 or status in (1, 7):
            cause = "controller_error"
        else:
            cause = "fmu_error"
        wall = end["wall_s"]
    elif child.killed == "hung":
        cause = "plant_hung"
        call = names["do_step"] if child.phase == PH_STEP else PHASES[child.phase].format(**names)
        why = (f"the plant FMU's {call} has not returned after {step_timeout_s:g} s at {at}: killed it "
               "(--step-timeout)")
        if child.phase not in (PH_STEP, PH_CLOSE):
            why = f"the plant's process stopped responding ({child.hung_s:.0f} s) at {at}: killed it"
    elif child.killed == "stopped":
        cause = stop.cause or "interrupted"
    elif child.signal is not None:
        cause = "plant_crashed"
        why = f"the plant FMU crashed ({child.signal}) at {at}"
        if child.signal == "SIGKILL":
            why = f"the plant's process was killed (SIGKILL, out of memory?) at {at}"
        signal_name = signal_name or child.signal
    else:
        cause = "plant_exited"
        why = f"the plant FMU ended its process (exit status {child.exit_code}) at {at}"
    if cause == "interrupted":
        why = f"interrupted ({stop.signal or 'stop request'}) at {at}"
    elif cause == "time_limit":
        why = f"time limit of {time_limit_s:g} s of wall time reached at {at}"
    completed = cause == "completed"

    t = np.arange(k) * h - n_pre * h        # trajectory time: 0 where the experiment starts
    sig = A["sig"]
    meta = dict(spec.metadata)
    trip = A["trip"]
    if cause == "emergency_stop" and trip[0] >= 0:
        g = GUARD_NAMES[int(trip[0])]
        meta["emergency_stop"] = {"guard": g, "value": float(trip[1]), "bound": spec.gvals[g],
                                  "t_s": float((trip[3] - n_pre) * h)}
    meta["preposition_s"] = n_pre * h
    meta["fmu_messages"] = list(end["fmu_messages"]) if end is not None else []
    if end is not None and end.get("plant_warning"):
        meta["plant_warning"] = end["plant_warning"]
        print(f"r4: warning: {end['plant_warning']}", file=sys.stderr, flush=True)
    meta["isolated"] = child is not None
    meta["stepping_cpu_s"] = end["cpu_s"] if end is not None else None   # CPU time of the loop (a loaded machine)
    result = RunResult(
        t=t, **{n: A[n][:k] for n in ROW_ARRAYS[1:]},
        signals={name: sig[:k, j] for j, name in enumerate(spec.ctrl.signal_names)},
        status=why, completed=completed, wall_time_s=wall, metadata=meta,
        ending={"cause": cause, "t_s": (k - n_pre) * h, "rows": k,
                "signal": signal_name if cause in ("interrupted", "plant_crashed") else None})
    try:
        crest = (10.4, 10.6) if spec.traj.name in ("spiral", "vertical") else None
        result.metrics = compute_metrics(t, result.Xd, result.X, result.tau_cmd, result.tau_applied, result.w,
                                         result.clipped, spec.traj.window, crest,
                                         q=result.q, geo=spec.ctrl.geometry)
        if "latency" in A:
            result.metrics["realtime_latency"] = latency_stats(A["latency"][:k], h)
        if hasattr(spec.ctrl, "finalize_metrics"):
            result.metrics.update(spec.ctrl.finalize_metrics(result))
    except Exception as e:  # noqa: BLE001 - a metric that fails must not lose the recording
        result.metrics["error"] = f"metrics could not be computed: {type(e).__name__}: {e}"
    return result
