"""What runs on a Dask worker: its setup, and one run of a sweep (:func:`run_point`).

The worker's setup is a :class:`distributed.WorkerPlugin`, so a worker that joins later (one
restarted by its nanny after a crash, or a timeout) gets it too: its stdout goes to stderr (a
worker of our own cluster shares our stdout, which ``--json`` keeps for its JSON), Dask's logs
are quieted, and, when the client gives a folder for it, Python's ``faulthandler`` writes there
what killed the process (a plant FMU that segfaults takes its process down; the report lets the
client name the signal in the failed row).
"""

import contextlib
import faulthandler
import logging
import os
import re
import sys
import time

from r4cosim.host.errors import ConfigError, R4Error

__all__ = ["run_point", "setup_plugin", "crash_report_path", "read_crash_report", "one_line"]

_WORKER_PLANTS = {}
_CRASH_FILE = None


def one_line(e):
    msg = str(e).strip()
    return f"{type(e).__name__}: {msg.splitlines()[0] if msg else ''}".rstrip(": ")


def local_plant(path, local_directory=None):
    """The FMU on this worker: the client's path when it exists here, else the uploaded copy."""
    got = _WORKER_PLANTS.get(path)
    if got is not None:
        return got
    local = path
    if not os.path.exists(path):
        cand = None
        if local_directory is None:
            with contextlib.suppress(ImportError, ValueError):
                from distributed import get_worker
                local_directory = get_worker().local_directory
        if local_directory is not None:
            cand = os.path.join(local_directory, os.path.basename(path))
        if cand is None or not os.path.exists(cand):
            raise ConfigError(f"plant FMU '{path}' is not on this worker (and no uploaded copy)")
        local = cand
    _WORKER_PLANTS[path] = local
    return local


def sees_file(path):
    return os.path.isfile(path)


def crash_report_path(crash_dir, address):
    return os.path.join(crash_dir, re.sub(r"[^A-Za-z0-9_.-]+", "_", address) + ".txt")


def read_crash_report(crash_dir, address):
    """The fatal error faulthandler wrote for the worker at ``address`` ("Segmentation fault",
    "Aborted", ...), or None."""
    if crash_dir is None:
        return None
    with contextlib.suppress(OSError):
        with open(crash_report_path(crash_dir, address), encoding="utf-8", errors="replace") as f:
            found = re.findall(r"Fatal Python error: (.+)", f.read())
        return found[-1].strip() if found else None
    return None


def setup_plugin(quiet_stdout=False, crash_dir=None):
    """The worker setup (see the module's docstring), a :class:`distributed.WorkerPlugin`.

    Parameters
    ----------
    quiet_stdout : bool
        Send the worker's stdout to stderr (workers that are processes of this machine).
    crash_dir : str, optional
        Folder on the client's file system for the workers' crash reports and pids.
    """
    from distributed import WorkerPlugin     # here: importing r4cosim.sweep must not import Dask

    class SweepWorkerSetup(WorkerPlugin):
        name = "r4cosim-sweep-setup"

        def setup(self, worker):
            _setup_worker(worker, quiet_stdout, crash_dir)

        def teardown(self, worker):
            global _CRASH_FILE
            if _CRASH_FILE is not None:     # the client's crash folder goes with the sweep
                faulthandler.disable()
                _CRASH_FILE.close()
                _CRASH_FILE = None

    return SweepWorkerSetup()


def _setup_worker(worker, quiet_stdout, crash_dir):
    global _CRASH_FILE
    if quiet_stdout:
        sys.stdout = sys.stderr
        with contextlib.suppress(OSError, ValueError):
            os.dup2(2, 1)
    logging.getLogger("distributed").setLevel(logging.ERROR)
    if crash_dir is not None and os.path.isdir(crash_dir):
        path = crash_report_path(crash_dir, worker.address)
        with open(path + ".pid", "w", encoding="utf-8") as f:
            f.write(f"{os.getpid()}\n")
        # kept open for the life of the process: faulthandler writes to it from a signal handler
        _CRASH_FILE = open(path, "a", encoding="utf-8")
        faulthandler.enable(file=_CRASH_FILE, all_threads=False)


def warm_worker(plant, controller, dask_worker=None):
    """Load the FMU and the compiled loop with one short run (by ``Client.run``, for benchmarks
    that time runs, not start-up)."""
    from r4cosim.host.run import run
    path = local_plant(plant, getattr(dask_worker, "local_directory", None))
    t0 = time.perf_counter()
    with contextlib.suppress(R4Error, ValueError):
        run("pick_and_place", controller=controller, plant=path, t_end=0.002)
    return {"pid": os.getpid(), "warm_s": time.perf_counter() - t0}


def run_point(index, values, spec):
    """One run of a sweep (executed on a worker); never raises for a failed run.

    Parameters
    ----------
    index : int
        Number of the point in its results folder.
    values : dict
        ``{name: value}`` of the point, names as given.
    spec : dict
        What is common to every point: ``trajectory``, ``controller``, ``plant`` (FMU path),
        ``kinds`` (from :func:`r4cosim.sweep.points.classify_names`), ``gains``, ``params``,
        ``payload``, ``t_move``, ``t_end``, ``delay``.

    Returns
    -------
    dict
        ``index``, ``params`` (the point), ``metrics`` (empty unless the run completed;
        ``partial_metrics`` holds those of a run that stopped early), ``status``, ``completed``,
        ``failure`` (None; ``"stopped"`` for a run that ended early by itself, e.g. an
        emergency stop; ``"error"`` for a run that raised, e.g. a refused value), ``error``
        (None, or one line), ``wall_time_s``, ``worker``.
    """
    from r4cosim.host.run import run, _jsonable
    gains, params = dict(spec.get("gains") or {}), dict(spec.get("params") or {})
    opts = {"payload": spec.get("payload", 0.0), "t_move": spec.get("t_move")}
    for name, v in values.items():
        kind = spec["kinds"][name]
        if kind == "gain":
            gains[name] = v
        elif kind == "option":
            opts[name] = v
        else:
            params[name] = v
    rec = {"index": int(index), "params": dict(values)}
    t0 = time.perf_counter()
    try:
        res = run(spec["trajectory"], controller=spec["controller"], plant=local_plant(spec["plant"]),
                  payload_kg=opts["payload"], t_move=opts["t_move"], t_end=spec.get("t_end"), params=params,
                  gains=gains, delay=spec.get("delay", 0), progress=False)
        metrics = _jsonable(res.metrics)
        if res.completed:
            rec.update(metrics=metrics, status=res.status, completed=True, failure=None, error=None)
        else:
            rec.update(metrics={}, partial_metrics=metrics, status=res.status, completed=False, failure="stopped",
                       error=res.status)
    except Exception as e:  # noqa: BLE001 - a failed point is a result, not the end of the sweep
        rec.update(metrics={}, status="failed", completed=False, failure="error", error=one_line(e))
    rec["wall_time_s"] = time.perf_counter() - t0
    rec["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    return rec
