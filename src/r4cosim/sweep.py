"""Parameter sweeps and Monte Carlo runs on Dask: the Python API behind ``r4 sweep``.

A sweep is a list of points, each a dict of values by name; every point is one full closed-loop
co-simulation run (:func:`r4cosim.host.run.run`). A name may be

- a controller gain by the paper's name (``Kffc``, ``Kp``, ...; looked up first),
- a run option: ``payload`` (kg) or ``t_move`` (pick-and-place move time, s),
- a parameter of the plant FMU (``l_arm``, ``M_plate``, ... as in its modelDescription.xml).

The points are the cross product of the ``vary`` grids (``NAME=START:STOP:N``: N values from
START to STOP, ends included), times ``samples`` Monte Carlo draws of the ``random``
distributions (``NAME=normal(mu,sigma)`` or ``NAME=uniform(lo,hi)``, seeded), or an explicit
list of points.

The runs execute on Dask (``distributed``): a :class:`distributed.LocalCluster` with one
single-threaded worker process per core by default, or an existing cluster by scheduler
address. The plant FMU is resolved (and built, for a built-in name) once on the client; the
workers receive its path (a cluster that does not share the file system gets the file itself,
once per worker, through :class:`distributed.diagnostics.plugin.UploadFile`) and are warmed
with one short run each, which loads the FMU and the compiled loop (numba caches on disk).
A run that fails (an exception, or a run that stopped before its end) is recorded with its error
and the sweep goes on. Results are written as they come in (``runs.jsonl`` appended, ``runs.csv``
and ``runs.json`` rewritten), so an interrupted sweep keeps every run that finished.

Dask is imported only when a sweep runs: without ``dask[distributed]`` the rest of ``r4`` works,
and ``r4 sweep`` says how to install it.
"""

import contextlib
import csv
import itertools
import json
import logging
import math
import os
import re
import sys
import time
import warnings

import numpy as np

from r4cosim.host.errors import ConfigError, R4Error

__all__ = ["sweep", "parse_vary", "parse_random", "grid_points", "random_points", "classify_names",
           "run_point", "plot_rmse", "plot_rmse_histogram", "kffc_curve", "move_time_curve",
           "monte_carlo", "standard_figures", "prepare_workers", "start_local_cluster", "RUN_OPTIONS",
           "register"]

#: names of run options that can be varied, with their meaning
RUN_OPTIONS = {"payload": "constant payload on the plate (kg)",
               "t_move": "pick-and-place move time (s)"}
DEFAULT_OUT = "r4_sweep"
_MAX_POINTS = 1_000_000


# ---------------------------------------------------------------------------------- parsing
def _number(text, what):
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ConfigError(f"{what}: '{text}' is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"{what}: '{text}' is not a finite number")
    return v


def _tidy(v):
    """A float without linspace noise (0.7250000000000001 -> 0.725)."""
    return float(f"{float(v):.12g}")


def _split_name(spec, option):
    if not isinstance(spec, str) or "=" not in spec:
        raise ConfigError(f"{option} needs NAME=..., got '{spec}'")
    name, rest = spec.split("=", 1)
    name, rest = name.strip(), rest.strip()
    if not name:
        raise ConfigError(f"{option} '{spec}' has no name before '='")
    return name, rest


def parse_vary(spec):
    """Parse one ``--vary`` value.

    Parameters
    ----------
    spec : str
        ``NAME=START:STOP:N`` (N evenly spaced values, both ends included; N = 1 gives START)
        or ``NAME=V1,V2,...`` (the values as listed).

    Returns
    -------
    name : str
        The name as given.
    values : list of float

    Raises
    ------
    ConfigError
        On any other form, a non-finite number, or N not a whole number >= 1.
    """
    name, rest = _split_name(spec, "--vary")
    what = f"--vary {name}"
    if ":" in rest:
        parts = rest.split(":")
        if len(parts) != 3:
            raise ConfigError(f"{what}: a range is START:STOP:N (e.g. Kffc=0.425:1.025:7), got '{rest}'")
        start, stop = _number(parts[0], what), _number(parts[1], what)
        try:
            n = int(parts[2])
        except ValueError:
            raise ConfigError(f"{what}: N in START:STOP:N must be a whole number, got '{parts[2]}'") from None
        if n < 1 or n > 100_000:
            raise ConfigError(f"{what}: N in START:STOP:N must be from 1 to 100000, got {n}")
        values = [start] if n == 1 else [_tidy(v) for v in np.linspace(start, stop, n)]
    elif rest:
        values = [_tidy(_number(p, what)) for p in rest.split(",")]
    else:
        raise ConfigError(f"{what}: give START:STOP:N (e.g. Kffc=0.425:1.025:7) or a list V1,V2,...")
    return name, values


_DIST_RE = re.compile(r"^\s*(normal|gauss|gaussian|uniform)\s*\(\s*([^,()]+?)\s*,\s*([^,()]+?)\s*\)\s*$", re.I)


def parse_random(spec):
    """Parse one ``--random`` value.

    Parameters
    ----------
    spec : str
        ``NAME=normal(MU,SIGMA)`` or ``NAME=uniform(LO,HI)``.

    Returns
    -------
    name : str
    dist : tuple
        ``("normal", mu, sigma)`` or ``("uniform", lo, hi)``.

    Raises
    ------
    ConfigError
        On another form, SIGMA < 0 or LO > HI.
    """
    name, rest = _split_name(spec, "--random")
    what = f"--random {name}"
    m = _DIST_RE.match(rest)
    if m is None:
        raise ConfigError(f"{what}: give normal(MU,SIGMA) or uniform(LO,HI), got '{rest}'")
    kind = "uniform" if m.group(1).lower() == "uniform" else "normal"
    a, b = _number(m.group(2), what), _number(m.group(3), what)
    if kind == "normal" and b < 0:
        raise ConfigError(f"{what}: SIGMA of normal(MU,SIGMA) must be >= 0, got {b}")
    if kind == "uniform" and a > b:
        raise ConfigError(f"{what}: uniform(LO,HI) needs LO <= HI, got {a} > {b}")
    return name, (kind, a, b)


def _as_items(obj, parser, option):
    """dict, or list of 'NAME=...' strings / (name, value) pairs -> ordered dict."""
    if obj is None:
        return {}
    if isinstance(obj, dict):
        items = list(obj.items())
    elif isinstance(obj, str):
        items = [obj]
    else:
        items = list(obj)
    out = {}
    for it in items:
        if isinstance(it, str):
            name, val = parser(it)
        else:
            name, val = it
            if isinstance(val, str):
                name, val = parser(f"{name}={val}")
        if name in out:
            raise ConfigError(f"{option} {name} is given twice")
        out[name] = val
    return out


def _norm_vary(vary):
    out = _as_items(vary, parse_vary, "--vary")
    for name, vals in out.items():
        if isinstance(vals, (int, float)):
            vals = [vals]
        vals = [_tidy(_number(v, f"--vary {name}")) for v in vals]
        if not vals:
            raise ConfigError(f"--vary {name} has no values")
        out[name] = vals
    return out


def _norm_random(random):
    out = _as_items(random, parse_random, "--random")
    for name, d in out.items():
        if not (isinstance(d, tuple) and len(d) == 3 and d[0] in ("normal", "uniform")):
            raise ConfigError(f"--random {name}: give normal(MU,SIGMA) or uniform(LO,HI), got {d!r}")
    return out


def grid_points(vary):
    """Cross product of the grids: a list of dicts ``{name: value}`` (the last name varies fastest)."""
    vary = _norm_vary(vary)
    if not vary:
        return [{}]
    names = list(vary)
    n = math.prod(len(v) for v in vary.values())
    if n > _MAX_POINTS:
        raise ConfigError(f"the grid has {n} points: more than {_MAX_POINTS}; use fewer values")
    return [dict(zip(names, combo)) for combo in itertools.product(*vary.values())]


def random_points(random, samples, seed=0):
    """``samples`` seeded draws of the distributions: a list of dicts ``{name: value}``."""
    random = _norm_random(random)
    if not isinstance(samples, (int, np.integer)) or samples < 1 or samples > _MAX_POINTS:
        raise ConfigError(f"--samples must be a whole number from 1 to {_MAX_POINTS}, got {samples}")
    rng = np.random.default_rng(seed)
    cols = {}
    for name, (kind, a, b) in random.items():
        cols[name] = rng.normal(a, b, samples) if kind == "normal" else rng.uniform(a, b, samples)
    return [{name: float(cols[name][i]) for name in random} for i in range(int(samples))]


# ---------------------------------------------------------------------------------- names
def _plant_parameters(plant_path):
    from fmpy import read_model_description
    try:
        md = read_model_description(plant_path, validate=False)
    except Exception as e:  # fmpy raises plain Exceptions
        raise ConfigError(f"cannot read the parameters of plant '{plant_path}': {e}") from None
    return {v.name: v for v in md.modelVariables if v.causality == "parameter"}


def classify_names(names, controller, plant_path):
    """Kind of each swept name: ``"gain"``, ``"option"`` or ``"param"``.

    Controller gains are looked up first, then :data:`RUN_OPTIONS`, then the FMU's parameters.

    Parameters
    ----------
    names : iterable of str
    controller : str
        A name of :data:`r4cosim.controllers.CONTROLLERS`.
    plant_path : str
        Path of the plant FMU.

    Returns
    -------
    dict
        ``{name: kind}``.

    Raises
    ------
    ConfigError
        For a name found nowhere (the message lists the valid names), or a gain that takes
        several numbers (it cannot be swept as one value).
    """
    from r4cosim.controllers import CONTROLLERS
    cls = CONTROLLERS.get(controller)
    if cls is None:
        raise ConfigError(f"unknown controller '{controller}': choose one of {', '.join(CONTROLLERS)}")
    names = list(names)
    params = _plant_parameters(plant_path) if any(n not in cls.GAINS and n not in RUN_OPTIONS
                                                  for n in names) else {}
    kinds = {}
    for n in names:
        if n in cls.GAINS:
            if isinstance(cls.GAINS[n][0], (tuple, list)):
                raise ConfigError(f"gain {n} of controller '{controller}' takes {len(cls.GAINS[n][0])} numbers: "
                                  f"it cannot be swept as one value (set it with --gain)")
            kinds[n] = "gain"
        elif n in RUN_OPTIONS:
            kinds[n] = "option"
        elif n in params:
            if params[n].type not in ("Real", "Float64"):
                raise ConfigError(f"plant parameter {n} is {params[n].type}: only Real parameters can be swept")
            kinds[n] = "param"
        else:
            scalar_gains = [g for g, v in cls.GAINS.items() if not isinstance(v[0], (tuple, list))]
            raise ConfigError(
                f"unknown sweep name '{n}': valid names are the gains of controller '{controller}' "
                f"({', '.join(scalar_gains)}), the run options ({', '.join(RUN_OPTIONS)}) and the plant "
                f"parameters ({', '.join(sorted(params or _plant_parameters(plant_path)))})")
    return kinds


# ---------------------------------------------------------------------------------- worker side
_WORKER_PLANTS = {}


def _local_plant(path, local_directory=None):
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


def _sees_file(path):
    return os.path.isfile(path)


def _warm_worker(plant, controller, quiet_stdout, dask_worker=None):
    """Run once on each worker (by ``Client.run``): load the FMU and the compiled loop (a short run)."""
    if quiet_stdout:
        # a worker of our own local cluster shares our stdout: keep it for the JSON
        sys.stdout = sys.stderr
        with contextlib.suppress(OSError, ValueError):
            os.dup2(2, 1)
    logging.getLogger("distributed").setLevel(logging.ERROR)
    from r4cosim.host.run import run
    path = _local_plant(plant, getattr(dask_worker, "local_directory", None))
    t0 = time.perf_counter()
    with contextlib.suppress(R4Error, ValueError):
        run("pick_and_place", controller=controller, plant=path, t_end=0.002)
    return {"pid": os.getpid(), "warm_s": time.perf_counter() - t0}


def _one_line(e):
    msg = str(e).strip()
    return f"{type(e).__name__}: {msg.splitlines()[0] if msg else ''}".rstrip(": ")


def run_point(index, values, spec):
    """One run of a sweep (executed on a worker); never raises for a failed run.

    Parameters
    ----------
    index : int
        Position of the point in the sweep.
    values : dict
        ``{name: value}`` of the point, names as given.
    spec : dict
        What is common to every point: ``trajectory``, ``controller``, ``plant`` (FMU path),
        ``kinds`` (from :func:`classify_names`), ``gains``, ``params``, ``payload``, ``t_move``,
        ``t_end``, ``delay``.

    Returns
    -------
    dict
        ``index``, ``params`` (the point), ``metrics`` (empty unless the run completed;
        ``partial_metrics`` holds those of a run that stopped early), ``status``, ``completed``,
        ``error`` (None, or one line), ``wall_time_s``, ``worker``.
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
        res = run(spec["trajectory"], controller=spec["controller"], plant=_local_plant(spec["plant"]),
                  payload_kg=opts["payload"], t_move=opts["t_move"], t_end=spec.get("t_end"), params=params,
                  gains=gains, delay=spec.get("delay", 0), progress=False)
        metrics = _jsonable(res.metrics)
        if res.completed:
            rec.update(metrics=metrics, status=res.status, completed=True, error=None)
        else:
            rec.update(metrics={}, partial_metrics=metrics, status=res.status, completed=False, error=res.status)
    except Exception as e:  # noqa: BLE001 - a failed point is a result, not the end of the sweep
        rec.update(metrics={}, status="failed", completed=False, error=_one_line(e))
    rec["wall_time_s"] = time.perf_counter() - t0
    rec["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    return rec


# ---------------------------------------------------------------------------------- output
def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                if isinstance(x, (list, tuple, dict)):
                    out.update(_flatten({str(i + 1): x}, key + "."))
                else:
                    out[f"{key}[{i + 1}]"] = x
        else:
            out[key] = v
    return out


#: runs.csv and runs.json are rewritten at most this often (s) while runs come in, and at the end;
#: runs.jsonl gets every run as it arrives
CSV_REWRITE_INTERVAL_S = 0.5


class _Writer:
    """runs.jsonl appended per run; runs.csv and runs.json rewritten (atomically) as runs arrive."""

    def __init__(self, out, names, meta, min_interval=None):
        self.out, self.names, self.meta = out, list(names), meta
        self.rows = []
        self.min_interval = CSV_REWRITE_INTERVAL_S if min_interval is None else min_interval
        self._last = 0.0
        self.paths = {"jsonl": os.path.join(out, "runs.jsonl"), "csv": os.path.join(out, "runs.csv"),
                      "json": os.path.join(out, "runs.json")}
        try:
            os.makedirs(out, exist_ok=True)
            self._jsonl = open(self.paths["jsonl"], "w", encoding="utf-8")
        except OSError as e:
            raise ConfigError(f"output folder '{out}' cannot be written ({e.strerror}): choose another --out") from None

    def add(self, rec, total):
        self.rows.append(rec)
        self._jsonl.write(json.dumps(rec) + "\n")
        self._jsonl.flush()
        if len(self.rows) >= total or time.perf_counter() - self._last >= self.min_interval:
            self.rewrite()

    def sorted_rows(self):
        return sorted(self.rows, key=lambda r: r["index"])

    def rewrite(self, extra=None):
        self._last = time.perf_counter()
        rows = self.sorted_rows()
        flat = []
        metric_cols = []
        seen = set()
        for r in rows:
            fm = _flatten(r.get("metrics") or {})
            for k in fm:
                if k not in seen:
                    seen.add(k)
                    metric_cols.append(k)
            flat.append(fm)
        head = ["index", *self.names, "completed", "status", "error", "wall_time_s"]
        # rmse first among the metrics: it is what a sweep is read for
        metric_cols.sort(key=lambda k: (k != "rmse_mm",))
        tmp = self.paths["csv"] + ".tmp"
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(head + metric_cols)
            for r, fm in zip(rows, flat):
                w.writerow([r["index"], *[r["params"].get(n) for n in self.names], r["completed"], r["status"],
                            r.get("error") or "", f"{r.get('wall_time_s', 0.0):.4f}",
                            *["" if fm.get(k) is None else fm.get(k) for k in metric_cols]])
        os.replace(tmp, self.paths["csv"])
        doc = {**self.meta, **(extra or {}), "runs": rows}
        tmp = self.paths["json"] + ".tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
        os.replace(tmp, self.paths["json"])

    def close(self):
        with contextlib.suppress(Exception):
            self._jsonl.close()


class _Progress:
    def __init__(self, total, enabled):
        self.total, self.enabled = total, enabled
        self.tty = enabled and sys.stderr.isatty()
        self._last = 0.0

    def update(self, done, failed, final=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not (final or self.tty or now - self._last >= 2.0):
            return
        self._last = now
        text = f"  sweep: {done}/{self.total} done" + (f" ({failed} failed)" if failed else "")
        print(("\r" if self.tty else "") + text, end="" if (self.tty and not final) else "\n",
              file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------- the cluster
def _import_distributed():
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ConfigError("r4 sweep needs Dask: pip install 'dask[distributed]' (or r4cosim[sweep])") from None
    import distributed
    return distributed


def _quiet_dask():
    for name in ("distributed", "distributed.worker", "distributed.scheduler", "distributed.nanny",
                 "distributed.core", "distributed.comm", "distributed.batched", "tornado", "bokeh"):
        logging.getLogger(name).setLevel(logging.ERROR)


#: Dask settings of the local cluster: the statistical profiler samples the worker thread every
#: 10 ms and, as a run holds the GIL in compiled code, costs it throughput on a busy machine
LOCAL_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False,
                        "distributed.logging.distributed": "error"}


def start_local_cluster(n_workers):
    """A LocalCluster of ``n_workers`` single-threaded worker processes and its Client, quiet.

    Parameters
    ----------
    n_workers : int

    Returns
    -------
    (distributed.LocalCluster, distributed.Client)
    """
    import dask
    distributed = _import_distributed()
    _quiet_dask()
    with warnings.catch_warnings(), dask.config.set(LOCAL_CLUSTER_CONFIG):
        warnings.simplefilter("ignore")
        cluster = distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                           dashboard_address=None, worker_dashboard_address=None,
                                           silence_logs=logging.ERROR)
        try:
            client = distributed.Client(cluster)
        except BaseException:
            cluster.close()
            raise
    return cluster, client


@contextlib.contextmanager
def _client(workers=None, scheduler=None, client=None):
    """A distributed.Client: the one given, one connected to ``scheduler``, or a new LocalCluster.

    Yields ``(client, owned_local_cluster)``.
    """
    if client is not None:
        yield client, False
        return
    distributed = _import_distributed()
    _quiet_dask()
    if scheduler:
        try:
            c = distributed.Client(scheduler, timeout="15s")
        except (OSError, TimeoutError, ValueError) as e:
            raise ConfigError(f"cannot connect to the Dask scheduler at '{scheduler}': {_one_line(e)}") from None
        try:
            yield c, False
        finally:
            with contextlib.suppress(Exception):
                c.close()
        return
    n = workers or os.cpu_count() or 1
    cluster, c = start_local_cluster(n)
    try:
        yield c, True
    finally:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with contextlib.suppress(Exception):
                c.close()
            with contextlib.suppress(Exception):
                cluster.close()


def prepare_workers(client, plant_path, controller="ff", owned=False):
    """Make the FMU available on every worker and warm each one with a short run.

    Parameters
    ----------
    client : distributed.Client
    plant_path : str
        FMU path on the client (already built).
    controller : str
        Controller whose compiled step to load.
    owned : bool
        True for a cluster this process started (its workers' stdout is sent to stderr).

    Returns
    -------
    dict
        ``{worker address: {"pid", "warm_s"}}``.
    """
    if not owned and not all(client.run(_sees_file, plant_path).values()):
        # workers that do not share this file system get their own copy (once per worker)
        from distributed.diagnostics.plugin import UploadFile
        client.register_plugin(UploadFile(plant_path, load=False))
    return client.run(_warm_worker, plant_path, controller, owned)


def _n_workers(client):
    with contextlib.suppress(Exception):
        return len(client.scheduler_info(n_workers=-1)["workers"])
    with contextlib.suppress(Exception):
        return len(client.scheduler_info()["workers"])
    return None


# ---------------------------------------------------------------------------------- the sweep
def _check_base(trajectory, controller, gains, payload, t_move, t_end):
    from r4cosim.controllers import make_controller, GainError
    from r4cosim.host import trajectories as trj
    try:
        make_controller(controller, **(gains or {}))
    except GainError as e:
        raise ConfigError(str(e)) from None
    if not isinstance(trajectory, str):
        raise ConfigError("a sweep's trajectory is a name (spiral, pick_and_place, vertical) or a CSV path")
    trj.build(trajectory, 1e-4, t_move=t_move, t_end=t_end)     # unknown names, bad files: refused here
    if payload is not None and (not math.isfinite(float(payload)) or float(payload) < 0):
        raise ConfigError(f"--payload must be a finite mass >= 0 kg, got {payload}")


def sweep(trajectory="pick_and_place", controller="ff", vary=None, random=None, samples=None, seed=0,
          points=None, plant="simplified", payload=0.0, t_move=None, t_end=None, params=None, gains=None,
          delay=0, workers=None, scheduler=None, client=None, out=DEFAULT_OUT, progress=True, figures=True,
          on_workers=None):
    """Run a sweep of closed-loop co-simulations on Dask and return every run's params and metrics.

    Parameters
    ----------
    trajectory : str
        ``spiral``, ``pick_and_place``, ``vertical`` or a CSV path (t, x, y, z).
    controller : str
        A name of :data:`r4cosim.controllers.CONTROLLERS`.
    vary : dict or list of str, optional
        Grids: ``{"Kffc": [0.425, 0.525]}`` or ``["Kffc=0.425:1.025:7", ...]``; the sweep is their
        cross product. Names: controller gains, ``payload``, ``t_move`` or plant parameters.
    random : dict or list of str, optional
        Distributions: ``{"l_arm": ("normal", 0.2, 2e-4)}`` or ``["l_arm=normal(0.2,0.0002)",
        "payload=uniform(0,0.2)"]``; ``samples`` draws of them, crossed with the grid.
    samples : int, optional
        Number of Monte Carlo draws (default 20 when ``random`` is given).
    seed : int
        Seed of the draws.
    points : list of dict, optional
        Explicit points ``[{"Kffc": 0.625, "payload": 0.0}, ...]`` instead of ``vary``/``random``.
    plant : str
        ``simplified``, ``highfidelity`` or an FMU path; resolved (and built) once, here.
    payload, t_move, t_end, delay : optional
        Run options common to every point (see :func:`r4cosim.host.run.run`).
    params, gains : dict or list of 'NAME=VALUE', optional
        Plant parameters and controller gains common to every point.
    workers : int, optional
        Worker processes of the local cluster (default: one per core).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``) instead of a local cluster.
    client : distributed.Client, optional
        An existing client to use (neither started nor closed here).
    on_workers : list of str, optional
        Addresses of the workers to run on (default: every worker of the cluster).
    out : str or None
        Folder for ``runs.jsonl``, ``runs.csv``, ``runs.json`` and the figures (None: write nothing).
    progress : bool
        ``n/N done`` on stderr.
    figures : bool
        Write the standard figures (:func:`plot_rmse`, :func:`plot_rmse_histogram`).

    Returns
    -------
    dict
        ``runs`` (one dict per point in order: ``params`` with the names as given, ``metrics``,
        ``status``, ``completed``, ``error``, ...), ``names``, ``n_runs``, ``n_completed``,
        ``n_failed``, ``best`` (the completed run of least ``rmse_mm``), ``elapsed_s`` (all of
        it), ``runs_s`` (first submission to last result), ``runs_per_s``, ``workers``,
        ``plant``, ``kinds`` (gain / option / param of each name), ``files``, ``figures``; the
        same document is in ``runs.json``.

    Raises
    ------
    ConfigError
        Unknown names (with the valid ones), bad ranges or distributions, an unreachable
        scheduler, missing Dask. Failed runs do not raise: they are recorded.
    """
    from r4cosim.host.plant import resolve_plant
    from r4cosim.host.run import parse_param_values
    t_start = time.perf_counter()
    if workers is not None and (not isinstance(workers, (int, np.integer)) or not 1 <= workers <= 1024):
        raise ConfigError(f"--workers must be a whole number from 1 to 1024, got {workers}")
    # -- points
    if points is not None:
        if vary or random:
            raise ConfigError("give either points or vary/random, not both")
        points = [dict(p) for p in points]
        if not points:
            raise ConfigError("the list of points is empty")
        names = list(dict.fromkeys(n for p in points for n in p))
        points = [{n: _tidy(_number(v, f"point {n}")) for n, v in p.items()} for p in points]
        rnd = {}
    else:
        vgrid, rnd = _norm_vary(vary), _norm_random(random)
        both = set(vgrid) & set(rnd)
        if both:
            raise ConfigError(f"{', '.join(sorted(both))} is both varied and random: choose one")
        if not vgrid and not rnd:
            raise ConfigError("nothing to sweep: give --vary NAME=START:STOP:N or --random NAME=DIST")
        if samples is not None and not rnd:
            raise ConfigError("--samples applies to --random draws")
        grid = grid_points(vgrid)
        draws = random_points(rnd, 20 if samples is None else samples, seed) if rnd else [{}]
        if len(grid) * len(draws) > _MAX_POINTS:
            raise ConfigError(f"{len(grid) * len(draws)} runs: more than {_MAX_POINTS}")
        points = [{**g, **d} for g in grid for d in draws]
        names = list(vgrid) + list(rnd)
    # -- what is common, checked here before any worker starts
    gains = dict(gains or {})
    params = parse_param_values(params)
    _check_base(trajectory, controller, gains, payload, t_move, t_end)
    plant_path = resolve_plant(plant)
    kinds = classify_names(names, controller, plant_path)
    if params:
        valid = _plant_parameters(plant_path)
        bad = [k for k in params if k not in valid]
        if bad:
            raise ConfigError(f"unknown plant parameter '{bad[0]}'; valid: {', '.join(sorted(valid))}")
    spec = {"trajectory": trajectory, "controller": controller, "plant": plant_path, "kinds": kinds,
            "gains": gains, "params": params, "payload": float(payload or 0.0), "t_move": t_move,
            "t_end": t_end, "delay": int(delay)}
    meta = {"trajectory": trajectory, "controller": controller, "plant": plant_path, "names": names,
            "kinds": kinds, "random": {k: list(v) for k, v in rnd.items()}, "seed": seed if rnd else None,
            "samples": (20 if samples is None else samples) if rnd else None, "gains": gains,
            "params": params, "payload": spec["payload"], "t_move": t_move, "t_end": t_end, "delay": delay,
            "n_runs": len(points)}
    writer = _Writer(out, names, meta) if out is not None else None
    rows = []
    prog = _Progress(len(points), progress)
    n_workers = None
    interrupted = False
    try:
        with _client(workers, scheduler, client) as (c, owned):
            prepare_workers(c, plant_path, controller, owned)
            n_workers = _n_workers(c)
            t_runs = time.perf_counter()
            futures, where = [], {}
            stamp = f"{os.getpid()}-{time.time_ns()}"
            for i, p in enumerate(points):
                f = c.submit(run_point, i, p, spec, pure=False, key=f"r4-sweep-{stamp}-{i}",
                             workers=on_workers)
                futures.append(f)
                where[f.key] = (i, p)
            from distributed import as_completed
            failed = 0
            try:
                for fut, res in as_completed(futures, with_results=True, raise_errors=False):
                    i, p = where[fut.key]
                    if fut.status != "finished" or not isinstance(res, dict):
                        exc = res[1] if isinstance(res, tuple) and len(res) == 3 else res
                        res = {"index": i, "params": p, "metrics": {}, "status": "failed", "completed": False,
                               "error": _one_line(exc) if isinstance(exc, BaseException) else f"task {fut.status}",
                               "wall_time_s": 0.0, "worker": None}
                    rows.append(res)
                    failed += not res["completed"]
                    if writer is not None:
                        writer.add(res, len(points))
                    prog.update(len(rows), failed, final=len(rows) == len(points))
            except KeyboardInterrupt:
                interrupted = True
                with contextlib.suppress(Exception):
                    c.cancel(futures)
                raise
            t_runs = time.perf_counter() - t_runs
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        if writer is not None:
            if interrupted and progress:
                print(f"\n  sweep interrupted: {len(rows)}/{len(points)} runs kept in {out}", file=sys.stderr)
            with contextlib.suppress(Exception):
                writer.rewrite({"interrupted": interrupted})
            writer.close()
    rows.sort(key=lambda r: r["index"])
    done = [r for r in rows if r["completed"] and r["metrics"].get("rmse_mm") is not None]
    best = min(done, key=lambda r: r["metrics"]["rmse_mm"]) if done else None
    result = {**meta, "runs": rows, "n_completed": len(done), "n_failed": len(rows) - len(done),
              "best": None if best is None else {"index": best["index"], "params": best["params"],
                                                  "rmse_mm": best["metrics"]["rmse_mm"]},
              "workers": n_workers, "scheduler": scheduler, "runs_s": t_runs,
              "runs_per_s": len(rows) / t_runs if t_runs > 0 else None, "out": out,
              "files": dict(writer.paths) if writer else {}, "figures": []}
    if out is not None and figures and rows:
        result["figures"] = standard_figures(result, out)
    result["elapsed_s"] = time.perf_counter() - t_start
    if writer is not None:
        writer.rewrite({k: v for k, v in result.items() if k not in ("runs",) and k not in meta})
    return result



# ---------------------------------------------------------------------------------- figures
from r4cosim.figures import _plt, _save  # noqa: E402 - one figure setup for the product


def _ok(runs):
    return [r for r in runs if r.get("completed") and (r.get("metrics") or {}).get("rmse_mm") is not None]


def _fmt_value(v):
    return f"{v:.6g}"


def plot_rmse(result, path, x=None, group=None, title=None):
    """RMSE against one swept name, one curve per value of the others.

    Parameters
    ----------
    result : dict
        What :func:`sweep` returned (or a dict with ``runs`` and ``names``).
    path : str
        PNG file to write.
    x : str, optional
        Name on the x axis (default: the first name).
    group : list of str, optional
        Names whose values make the curves (default: every other name).
    title : str, optional

    Returns
    -------
    str
        ``path``. Failed runs are left out (their count is in the legend's title).
    """
    plt = _plt()
    names = list(result.get("names") or [])
    x = x or names[0]
    group = [n for n in names if n != x] if group is None else list(group)
    runs = result["runs"]
    ok = _ok(runs)
    curves = {}
    for r in ok:
        key = tuple(r["params"].get(n) for n in group)
        curves.setdefault(key, []).append((r["params"][x], r["metrics"]["rmse_mm"]))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for key in sorted(curves, key=lambda k: tuple(float("nan") if v is None else v for v in k))[:20]:
        pts = sorted(curves[key])
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        label = ", ".join(f"{n} = {_fmt_value(v)}" for n, v in zip(group, key)) or "RMSE"
        line, = ax.plot(xs, ys, "o-", label=label)
        j = int(np.argmin(ys))
        ax.plot([xs[j]], [ys[j]], "*", ms=14, color=line.get_color())
    ax.set_xlabel(x)
    ax.set_ylabel("RMSE (mm)")
    n_failed = len(runs) - len(ok)
    if curves:
        ax.legend(fontsize=8, title=f"{n_failed} failed run(s) not shown" if n_failed else None,
                  title_fontsize=8)
    ax.grid(True, alpha=0.3)
    ax.set_title(title or f"{result.get('controller', '')} on {result.get('trajectory', '')}: RMSE against {x}")
    return _save(fig, path)


def plot_rmse_histogram(result, path, title=None, bins=None):
    """Histogram of the RMSE of the completed runs (Monte Carlo).

    Parameters
    ----------
    result : dict
        What :func:`sweep` returned.
    path : str
        PNG file to write.
    title : str, optional
    bins : int, optional

    Returns
    -------
    str
        ``path``.
    """
    plt = _plt()
    vals = np.array([r["metrics"]["rmse_mm"] for r in _ok(result["runs"])], dtype=float)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    if vals.size:
        ax.hist(vals, bins=bins or max(5, min(40, int(np.sqrt(vals.size)) * 2)), color="tab:blue", alpha=0.8)
        for q, ls in ((50, "-"), (95, "--")):
            v = float(np.percentile(vals, q))
            ax.axvline(v, color="k", ls=ls, lw=1, label=f"{q}th percentile {v:.3f} mm")
        ax.legend(fontsize=8)
    n_failed = len(result["runs"]) - vals.size
    ax.set_xlabel("RMSE (mm)")
    ax.set_ylabel("runs")
    ax.set_title(title or f"{result.get('controller', '')} on {result.get('trajectory', '')}: RMSE of "
                          f"{vals.size} runs" + (f" ({n_failed} failed)" if n_failed else ""))
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def standard_figures(result, out):
    """The figures of a sweep: RMSE against each grid name (curves for the others), and a
    histogram of RMSE when there are random draws. Returns the list of PNG paths."""
    figs = []
    rnd = set((result.get("random") or {}).keys())
    grid_names = [n for n in result.get("names", []) if n not in rnd]
    if grid_names and not rnd:
        figs.append(plot_rmse(result, os.path.join(out, f"rmse_vs_{_safe(grid_names[0])}.png"), x=grid_names[0]))
    if rnd or len(result["runs"]) >= 20 and not grid_names:
        figs.append(plot_rmse_histogram(result, os.path.join(out, "rmse_histogram.png")))
    if rnd and grid_names:
        # one value per grid point would hide the spread: plot the mean over the draws
        figs.append(plot_rmse(_mean_over_draws(result, grid_names),
                              os.path.join(out, f"rmse_vs_{_safe(grid_names[0])}.png"), x=grid_names[0],
                              title=f"mean RMSE over {result.get('samples')} draws against {grid_names[0]}"))
    return figs


def _safe(name):
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _mean_over_draws(result, grid_names):
    acc = {}
    for r in _ok(result["runs"]):
        key = tuple(r["params"][n] for n in grid_names)
        acc.setdefault(key, []).append(r["metrics"]["rmse_mm"])
    runs = [{"params": dict(zip(grid_names, k)), "metrics": {"rmse_mm": float(np.mean(v))}, "completed": True}
            for k, v in acc.items()]
    return {**result, "names": grid_names, "runs": runs}


# ---------------------------------------------------------------------------------- paper figures
#: the two cases of Figs. 21-22: (label, payload kg, move time s)
KFFC_CASES = (("no load, t_move 0.08 s", 0.0, 0.08), ("200 g, t_move 0.1 s", 0.2, 0.1))


def _plant_mtot(plant_path, params=None):
    from r4cosim.host.run import parse_param_values
    pars = _plant_parameters(plant_path)
    start = {k: v.start for k, v in pars.items()}
    start.update(parse_param_values(params))
    try:
        return float(start["M_plate"]) + 2.0 * float(start["M_forearm"])
    except (KeyError, TypeError, ValueError):
        return None


def kffc_curve(out="r4_sweep_kffc", plant="simplified", start=0.425, stop=1.025, n=7, params=None,
               workers=None, scheduler=None, client=None, progress=True):
    """RMSE against Kffc of the dual-space feedforward on pick-and-place, without load and with 200 g.

    The curve behind Figs. 21-22: Kffc over ``start..stop`` (``n`` points), payload 0 with
    t_move 0.08 s and payload 0.2 kg with t_move 0.1 s, in one sweep, drawn in one plot
    (``kffc_curve.png``) with the plant's Mtot (and Mtot + 0.2) marked.

    Parameters
    ----------
    out : str
        Output folder (runs and figure).
    plant, params : optional
        Plant and its parameters (see :func:`sweep`).
    start, stop, n : float, float, int
        The Kffc grid.
    workers, scheduler, client, progress :
        As for :func:`sweep`.

    Returns
    -------
    dict
        The sweep's result plus ``cases``: ``{label: {"payload_kg", "t_move_s", "kffc_min",
        "rmse_min_mm", "Mtot_kg"}}`` and ``figure``.
    """
    kvals = parse_vary(f"Kffc={start}:{stop}:{n}")[1]
    pts = [{"Kffc": k, "payload": pl, "t_move": tm} for _, pl, tm in KFFC_CASES for k in kvals]
    res = sweep("pick_and_place", "ff", points=pts, plant=plant, params=params, workers=workers,
                scheduler=scheduler, client=client, out=out, progress=progress, figures=False)
    mtot = _plant_mtot(res["plant"], params)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    cases = {}
    for label, pl, tm in KFFC_CASES:
        rs = sorted((r["params"]["Kffc"], r["metrics"]["rmse_mm"]) for r in _ok(res["runs"])
                    if r["params"]["payload"] == pl and r["params"]["t_move"] == tm)
        if not rs:
            cases[label] = {"payload_kg": pl, "t_move_s": tm, "kffc_min": None, "rmse_min_mm": None,
                            "Mtot_kg": None if mtot is None else mtot + pl}
            continue
        xs, ys = [p[0] for p in rs], [p[1] for p in rs]
        j = int(np.argmin(ys))
        line, = ax.plot(xs, ys, "o-", label=f"{label}: minimum at Kffc = {xs[j]:.3f}")
        ax.plot([xs[j]], [ys[j]], "*", ms=14, color=line.get_color())
        if mtot is not None:
            ax.axvline(mtot + pl, color=line.get_color(), ls=":", lw=1)
        cases[label] = {"payload_kg": pl, "t_move_s": tm, "kffc_min": xs[j], "rmse_min_mm": ys[j],
                        "Mtot_kg": None if mtot is None else _tidy(mtot + pl)}
    ax.set_xlabel("Kffc (kg)")
    ax.set_ylabel("RMSE (mm)")
    ax.set_title("FF on pick-and-place: RMSE against Kffc (dotted: the plant's Mtot)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    res["figure"] = _save(fig, os.path.join(out, "kffc_curve.png"))
    res["figures"] = [res["figure"]]
    res["cases"] = cases
    return res


def move_time_curve(out="r4_sweep_move_time", plant="simplified", start=0.08, stop=0.15, n=8, payload=0.0,
                    kffc=0.625, params=None, workers=None, scheduler=None, client=None, progress=True):
    """RMSE against the pick-and-place move time for FF (Kffc 0.625) and the adaptive controller.

    Parameters
    ----------
    out : str
        Output folder: ``ff/`` and ``adaptive/`` hold the runs, ``move_time_curve.png`` the plot.
    start, stop, n : float, float, int
        The t_move grid (s).
    payload : float
        Payload for every run (kg).
    kffc : float
        Kffc of the FF controller.
    plant, params, workers, scheduler, client, progress :
        As for :func:`sweep`; both sweeps share one cluster.

    Returns
    -------
    dict
        ``{"ff": sweep result, "adaptive": sweep result, "figure": path}``.
    """
    tm = parse_vary(f"t_move={start}:{stop}:{n}")[1]
    res = {}
    with _client(workers, scheduler, client) as (c, _owned):
        for name, gains in (("ff", {"Kffc": kffc}), ("adaptive", {})):
            res[name] = sweep("pick_and_place", name, vary={"t_move": tm}, plant=plant, params=params,
                              payload=payload, gains=gains, client=c, out=os.path.join(out, name),
                              progress=progress, figures=False)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, label in (("ff", f"FF, Kffc = {kffc}"), ("adaptive", "adaptive")):
        rs = sorted((r["params"]["t_move"], r["metrics"]["rmse_mm"]) for r in _ok(res[name]["runs"]))
        ax.plot([p[0] for p in rs], [p[1] for p in rs], "o-", label=label)
    ax.set_xlabel("move time t_move (s)")
    ax.set_ylabel("RMSE (mm)")
    ax.set_title(f"pick-and-place, payload {payload} kg: RMSE against move time")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    res["figure"] = _save(fig, os.path.join(out, "move_time_curve.png"))
    res["figures"] = [res["figure"]]
    return res


#: default distributions of :func:`monte_carlo`: arm length 0.1 % off nominal, any payload to 200 g
MC_DEFAULT = {"l_arm": ("normal", 0.2, 0.0002), "payload": ("uniform", 0.0, 0.2)}


def monte_carlo(out="r4_sweep_monte_carlo", controller="adaptive", random=None, samples=50, seed=0,
                trajectory="pick_and_place", plant="simplified", t_move=0.1, gains=None, params=None,
                workers=None, scheduler=None, client=None, progress=True):
    """Monte Carlo of geometric errors and payloads, with a histogram of RMSE.

    Parameters
    ----------
    out : str
        Output folder (runs and ``rmse_histogram.png``).
    controller : str
        Controller (default ``adaptive``).
    random : dict or list of str, optional
        Distributions (default :data:`MC_DEFAULT`: ``l_arm=normal(0.2,0.0002)``,
        ``payload=uniform(0,0.2)``).
    samples, seed : int
        Number of draws and their seed.
    trajectory, plant, t_move, gains, params, workers, scheduler, client, progress :
        As for :func:`sweep`.

    Returns
    -------
    dict
        The sweep's result plus ``rmse_mm_stats`` (mean, std, median, p95, max over the
        completed runs) and ``figure``.
    """
    res = sweep(trajectory, controller, random=MC_DEFAULT if random is None else random, samples=samples,
                seed=seed, plant=plant, t_move=t_move, gains=gains, params=params, workers=workers,
                scheduler=scheduler, client=client, out=out, progress=progress, figures=False)
    res["figure"] = plot_rmse_histogram(res, os.path.join(out, "rmse_histogram.png"),
                                        title=f"{controller}: RMSE over {samples} draws of "
                                              + ", ".join(res["names"]))
    res["figures"] = [res["figure"]]
    v = np.array([r["metrics"]["rmse_mm"] for r in _ok(res["runs"])], dtype=float)
    res["rmse_mm_stats"] = None if not v.size else {
        "mean": float(v.mean()), "std": float(v.std()), "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)), "max": float(v.max()), "n": int(v.size)}
    return res


# ---------------------------------------------------------------------------------- command line
FIGURES = ("kffc", "move-time", "monte-carlo")


def register(subparsers):
    """Add ``r4 sweep`` to the ``r4`` command's subparsers."""
    s = subparsers.add_parser(
        "sweep", help="many runs on Dask: grids (--vary), Monte Carlo (--random), standard figures",
        description="Sweep gains, plant parameters, payload or move time; every point is one full run, "
                    "executed on a local Dask cluster (one worker per core) or an existing one.")
    s.add_argument("trajectory", nargs="?", help="spiral, pick_and_place, vertical, or a CSV file (t,x,y,z)")
    s.add_argument("--controller", help="controller name (ff, adaptive, pid, ...)")
    s.add_argument("--vary", action="append", default=[], metavar="NAME=START:STOP:N",
                   help="grid of a gain, plant parameter, payload or t_move (repeatable: cross product)")
    s.add_argument("--random", action="append", default=[], metavar="NAME=DIST",
                   help="normal(MU,SIGMA) or uniform(LO,HI) draws (repeatable), --samples of them")
    s.add_argument("--samples", type=int, default=None, metavar="N", help="Monte Carlo draws (default 20)")
    s.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    s.add_argument("--plant", default="simplified",
                   help="simplified (default), highfidelity, or the path of an FMU meeting the plant contract")
    s.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="plant parameter for every run (repeatable)")
    s.add_argument("--gain", action="append", default=[], metavar="NAME=VALUE",
                   help="controller gain for every run (repeatable)")
    s.add_argument("--config", metavar="FILE", help="JSON or TOML file of gains")
    s.add_argument("--payload", type=float, default=0.0, metavar="KG", help="payload for every run (kg)")
    s.add_argument("--t-move", type=float, default=None, metavar="S", help="pick_and_place move time (s)")
    s.add_argument("--t-end", type=float, default=None, metavar="S", help="run length (s)")
    s.add_argument("--delay", type=int, default=0, metavar="N", help="extra samples of torque delay")
    s.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the local cluster (default: one per core)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="existing Dask scheduler, e.g. tcp://host:8786")
    s.add_argument("--out", default=None, metavar="DIR", help=f"output folder (default {DEFAULT_OUT})")
    s.add_argument("--figure", choices=FIGURES,
                   help="a standard study instead of TRAJECTORY: kffc (Figs. 21-22), move-time, monte-carlo")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout (no progress)")
    s.add_argument("--quiet", action="store_true", help="no progress on stderr")
    s.set_defaults(handler=_cmd_sweep)
    return s


def _cmd_sweep(args):
    from r4cosim.host.config import load_gains
    from r4cosim.host.run import _jsonable
    progress = not (args.json or args.quiet)
    out = args.out or DEFAULT_OUT
    for opt in ("payload", "t_move", "t_end"):
        v = getattr(args, opt)
        if v is not None and not math.isfinite(v):
            raise ConfigError(f"--{opt.replace('_', '-')} must be a finite number, got {v}")
    common = dict(plant=args.plant, workers=args.workers, scheduler=args.scheduler, progress=progress)
    if args.figure:
        if args.vary:
            raise ConfigError(f"--figure {args.figure} sets its own grid: leave out --vary")
        if args.figure == "kffc":
            res = kffc_curve(out=out, params=args.param, **common)
        elif args.figure == "move-time":
            res = move_time_curve(out=out, params=args.param, payload=args.payload, **common)
        else:
            res = monte_carlo(out=out, controller=args.controller or "adaptive", random=args.random or None,
                              samples=args.samples or 50, seed=args.seed,
                              trajectory=args.trajectory or "pick_and_place",
                              t_move=args.t_move if args.t_move is not None else 0.1,
                              gains=load_gains(args.config, args.gain), params=args.param, **common)
    else:
        if not args.trajectory:
            raise ConfigError("r4 sweep needs a TRAJECTORY (spiral, pick_and_place, vertical or a CSV file)")
        if not args.controller:
            raise ConfigError("r4 sweep needs --controller NAME")
        res = sweep(args.trajectory, args.controller, vary=args.vary, random=args.random, samples=args.samples,
                    seed=args.seed, plant=args.plant, payload=args.payload, t_move=args.t_move, t_end=args.t_end,
                    params=args.param, gains=load_gains(args.config, args.gain), delay=args.delay,
                    workers=args.workers, scheduler=args.scheduler, out=out, progress=progress,
                    figures=not args.no_figures)
    if args.json:
        print(json.dumps(_jsonable(res)))
    else:
        print(format_result(res))
    parts = [res["ff"], res["adaptive"]] if "ff" in res and "adaptive" in res else [res]
    if all(r["n_completed"] == 0 for r in parts):
        first = next((r["runs"][0]["error"] for r in parts if r["runs"]), "no run finished")
        print(f"r4: error: no run of the sweep completed (first error: {first})", file=sys.stderr)
        return 3
    return 0


def format_result(res):
    """A few lines for the terminal: counts, best run, files."""
    if "ff" in res and "adaptive" in res:
        return "\n".join([format_result(res["ff"]), format_result(res["adaptive"]), f"figure {res['figure']}"])
    lines = [f"{res['n_runs']} runs of {res['controller']} on {res['trajectory']} ({len(res['runs'])} finished, "
             f"{res['n_failed']} failed) in {res['elapsed_s']:.1f} s on {res['workers']} worker(s)"
             + (f", {res['runs_per_s']:.1f} runs/s" if res.get("runs_per_s") else "")]
    if res.get("best"):
        b = res["best"]
        lines.append(f"best        RMSE {b['rmse_mm']:.4f} mm at "
                     + ", ".join(f"{k} = {_fmt_value(v)}" for k, v in b["params"].items()))
    for label, c in (res.get("cases") or {}).items():
        lines.append(f"{label:<24} minimum at Kffc = {c['kffc_min']} (plant Mtot {c['Mtot_kg']} kg), "
                     f"RMSE {c['rmse_min_mm']}")
    if res.get("rmse_mm_stats"):
        st = res["rmse_mm_stats"]
        lines.append(f"RMSE        mean {st['mean']:.4f} mm, median {st['median']:.4f}, p95 {st['p95']:.4f}, "
                     f"max {st['max']:.4f}")
    errs = [r for r in res["runs"] if not r["completed"]]
    for r in errs[:5]:
        lines.append(f"failed      #{r['index']} {r['params']}: {r['error']}")
    if len(errs) > 5:
        lines.append(f"            ... and {len(errs) - 5} more (see runs.csv)")
    if res.get("files"):
        lines.append(f"results     {res['files'].get('csv')}, {res['files'].get('json')}, {res['files'].get('jsonl')}")
    for f in res.get("figures") or []:
        lines.append(f"figure      {f}")
    return "\n".join(lines)
