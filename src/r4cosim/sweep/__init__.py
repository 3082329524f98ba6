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

The package, one concept per module:

- :mod:`~r4cosim.sweep.points`: parsing of ``--vary`` / ``--random``, the points, what a name is;
- :mod:`~r4cosim.sweep.cluster`: the Dask cluster and client (local, or by scheduler address;
  connecting bounded in time; workers capped by cores and runs);
- :mod:`~r4cosim.sweep.worker`: what runs on a worker (its setup, one run);
- :mod:`~r4cosim.sweep.dispatch`: runs handed to the workers, with a time limit per run, and a
  crashed or hung run recorded as a failed row while the sweep goes on;
- :mod:`~r4cosim.sweep.writer`: the results folder and its guarantees (appended journal, whole
  tables, a failed start leaves the folder alone, ``--resume``, a lock);
- :mod:`~r4cosim.sweep.driver`: :func:`sweep` itself;
- :mod:`~r4cosim.sweep.figures`, :mod:`~r4cosim.sweep.studies`: the figures and the standard
  studies (Kffc, move time, Monte Carlo);
- :mod:`~r4cosim.sweep.command`: ``r4 sweep``.

Dask is imported only when a sweep runs: without ``dask[distributed]`` the rest of ``r4`` works,
and ``r4 sweep`` says how to install it.
"""

from r4cosim.sweep.points import (RUN_OPTIONS, parse_vary, parse_random, grid_points, random_points,
                                  classify_names, make_points, point_key)
from r4cosim.sweep.worker import run_point
from r4cosim.sweep.cluster import (start_local_cluster, prepare_workers, cap_workers, SharedCluster,
                                   LOCAL_CLUSTER_CONFIG, DEFAULT_CONNECT_TIMEOUT_S)
from r4cosim.sweep.writer import ResultsFolder, RunTable, read_journal, CSV_REWRITE_INTERVAL_S
from r4cosim.sweep.driver import sweep, default_run_timeout, DEFAULT_OUT
from r4cosim.sweep.figures import plot_rmse, plot_rmse_histogram, standard_figures
from r4cosim.sweep.studies import kffc_curve, move_time_curve, monte_carlo, KFFC_CASES, MC_DEFAULT
from r4cosim.sweep.command import register, format_result, FIGURES

__all__ = ["sweep", "parse_vary", "parse_random", "grid_points", "random_points", "classify_names",
           "make_points", "point_key", "run_point", "plot_rmse", "plot_rmse_histogram", "kffc_curve",
           "move_time_curve", "monte_carlo", "standard_figures", "prepare_workers", "start_local_cluster",
           "cap_workers", "SharedCluster", "ResultsFolder", "RunTable", "read_journal", "default_run_timeout",
           "RUN_OPTIONS", "DEFAULT_OUT", "DEFAULT_CONNECT_TIMEOUT_S", "CSV_REWRITE_INTERVAL_S",
           "LOCAL_CLUSTER_CONFIG", "KFFC_CASES", "MC_DEFAULT", "FIGURES", "register", "format_result"]
