"""Handing the runs of a sweep to the workers, with a time limit per run.

Each run is pinned to a worker, at most :data:`DEPTH` at a time per worker (one running, one
waiting, so a worker never idles between runs). A worker runs one task at a time in submission
order, so the client knows which run each worker is running and since when: the oldest of its
unfinished runs, from the moment the one before it finished. That is what a time limit needs,
since a worker stuck in compiled code (a plant's doStep that never returns holds the GIL)
cannot answer any question, and what naming a crash needs.

- A run still running after ``run_timeout_s`` is recorded as a failed row (``failure``
  ``"timeout"``); its worker is stopped (killed by pid on this machine, else restarted by its
  nanny), and the runs that were waiting on it go to the other workers.
- A worker that dies during a run (a plant FMU that segfaults, aborts or exits takes its
  process down: Dask's ``KilledWorker``, or the worker leaving the cluster) makes that run a
  failed row (``failure`` ``"crash"``) with the fatal error from the worker's crash report when
  there is one; the runs waiting on it go elsewhere; the nanny starts a new worker, which joins.
- The sweep goes on while a worker is left; when none is left for ``worker_wait_s``, it stops
  with an error (every row recorded until then is kept).
"""

import collections
import contextlib
import time

from r4cosim.host.errors import R4Error
from r4cosim.sweep.worker import run_point, one_line

__all__ = ["Dispatcher", "DEPTH"]

#: runs given to a worker at a time (the one running and the next)
DEPTH = 2
#: how often (s) the workers' state and the time limits are looked at while waiting for results
TICK_S = 0.25


class _Task:
    __slots__ = ("index", "point", "future", "worker", "t_head")

    def __init__(self, index, point, future, worker, t_head):
        self.index, self.point, self.future, self.worker, self.t_head = index, point, future, worker, t_head


def failed_row(index, point, failure, error, wall_time_s=0.0, worker=None):
    """A row for a run that produced no result of its own."""
    return {"index": int(index), "params": dict(point), "metrics": {}, "status": "failed", "completed": False,
            "failure": failure, "error": error, "wall_time_s": float(wall_time_s), "worker": worker}


class Dispatcher:
    """Runs points on a :class:`r4cosim.sweep.cluster.Cluster`.

    Parameters
    ----------
    cluster : Cluster
    spec : dict
        What is common to every run (see :func:`r4cosim.sweep.worker.run_point`).
    run_timeout_s : float
        Wall-time limit of one run.
    on_workers : list of str, optional
        Addresses of the only workers to use.
    worker_wait_s : float
        How long to wait for a worker when none is left (s).
    """

    def __init__(self, cluster, spec, run_timeout_s, on_workers=None, worker_wait_s=30.0):
        self.cluster, self.spec, self.run_timeout_s = cluster, spec, float(run_timeout_s)
        self.only = None if on_workers is None else set(on_workers)
        self.worker_wait_s = worker_wait_s
        self.queue = collections.deque()
        self.slots = {}                 # worker address -> deque of _Task, oldest (running) first
        self.by_key = {}
        self.unusable = set()           # workers that could not be stopped after a timeout
        self.dying = set()              # workers killed or dead, until the scheduler drops them
        self.notes = []
        self._stamp = f"{time.time_ns()}"
        self._n_submitted = 0
        self._last_refresh = -1e9
        self._no_worker_since = None

    # -- the loop
    def run(self, todo, record):
        """Run ``todo`` (a list of ``(index, point)``), calling ``record(row)`` for each finished
        run, in the order they finish."""
        from distributed import wait
        self.queue.extend(todo)
        while self.queue or self.by_key:
            now = time.monotonic()
            if now - self._last_refresh >= TICK_S:
                self._refresh(record, now)
            self._fill()
            futures = [t.future for t in self.by_key.values()]
            if not futures:
                time.sleep(TICK_S)
                continue
            try:
                done, _ = wait(futures, timeout=TICK_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = ()
            for f in done:
                self._finished(f, record)
            self._check_timeouts(record)

    def cancel(self):
        """Cancel every run not finished (the sweep was interrupted)."""
        futures = [t.future for t in self.by_key.values()]
        self.by_key.clear()
        self.slots.clear()
        self.queue.clear()
        if futures:
            with contextlib.suppress(Exception):
                self.cluster.client.cancel(futures)

    # -- giving out runs
    def _fill(self):
        for addr in sorted(self.slots):
            slot = self.slots[addr]
            while self.queue and len(slot) < DEPTH:
                index, point = self.queue.popleft()
                self._n_submitted += 1
                f = self.cluster.client.submit(run_point, index, point, self.spec, pure=False,
                                               key=f"r4-sweep-{self._stamp}-{self._n_submitted}",
                                               workers=[addr], allow_other_workers=False)
                t = _Task(index, point, f, addr, time.monotonic() if not slot else None)
                slot.append(t)
                self.by_key[f.key] = t

    def _requeue_waiting(self, addr):
        """The runs waiting behind the running one of ``addr`` go back to the queue, in order."""
        slot = self.slots.pop(addr, collections.deque())
        waiting = [t for t in slot if t.future.key in self.by_key]
        for t in reversed(waiting):
            self.by_key.pop(t.future.key, None)
            self.queue.appendleft((t.index, t.point))
        if waiting:
            with contextlib.suppress(Exception):
                self.cluster.client.cancel([t.future for t in waiting])

    def _advance(self, addr, task):
        slot = self.slots.get(addr)
        if slot is None:
            return
        with contextlib.suppress(ValueError):
            slot.remove(task)
        if slot and slot[0].t_head is None:
            slot[0].t_head = time.monotonic()

    # -- results
    def _finished(self, f, record):
        task = self.by_key.pop(f.key, None)
        if task is None:            # a run already dealt with (its worker died or timed out)
            return
        slot = self.slots.get(task.worker)
        running = bool(slot) and slot[0] is task
        if f.status == "finished":
            self._advance(task.worker, task)
            record(f.result())
            return
        exc = None
        with contextlib.suppress(Exception):
            exc = f.exception(timeout=1)
        if type(exc).__name__ == "KilledWorker" or (exc is None and f.status == "cancelled"):
            if running:
                self._crashed(task, record)
            else:
                self._advance(task.worker, task)
                self.queue.appendleft((task.index, task.point))
            return
        self._advance(task.worker, task)
        record(failed_row(task.index, task.point, "error", one_line(exc) if exc is not None else f"task {f.status}",
                          self._elapsed(task), task.worker))

    def _elapsed(self, task):
        return 0.0 if task.t_head is None else time.monotonic() - task.t_head

    def _crashed(self, task, record):
        """The worker of ``task`` died while running it."""
        self.by_key.pop(task.future.key, None)
        self._requeue_waiting(task.worker)
        self.dying.add(task.worker)
        report = self.cluster.crash_report(task.worker)
        if report:
            why = f"the worker process crashed during the run ({report})"
        elif self.cluster.local:
            why = ("the worker process died during the run without a crash report (the plant called exit(), "
                   "or the system killed the process, e.g. out of memory)")
        else:
            why = "the worker died or left the cluster during the run (Dask KilledWorker)"
        record(failed_row(task.index, task.point, "crash", why, self._elapsed(task), task.worker))

    def _check_timeouts(self, record):
        now = time.monotonic()
        for addr in list(self.slots):
            slot = self.slots[addr]
            if not slot or slot[0].t_head is None or now - slot[0].t_head <= self.run_timeout_s:
                continue
            task = slot[0]
            self.by_key.pop(task.future.key, None)
            self._requeue_waiting(addr)
            with contextlib.suppress(Exception):
                self.cluster.client.cancel([task.future])
            stopped = self.cluster.kill(addr)
            self.dying.add(addr)
            if not stopped:
                self.unusable.add(addr)
                self.notes.append(f"worker {addr} could not be stopped after a run timed out: left out of the sweep")
            record(failed_row(task.index, task.point, "timeout",
                              f"timed out: no result after {self.run_timeout_s:g} s (the run's wall-time limit, "
                              f"--run-timeout); its worker was " + ("stopped" if stopped else "left out"),
                              now - task.t_head, addr))

    # -- the workers
    def _refresh(self, record, now):
        self._last_refresh = now
        listed = self.cluster.workers()
        self.dying &= listed            # a worker that is gone and comes back at its address is a new one
        current = {a for a in listed if self.only is None or a in self.only} - self.unusable - self.dying
        for addr in list(self.slots):
            if addr not in current:
                slot = self.slots[addr]
                running = next((t for t in slot if t.future.key in self.by_key), None)
                if running is not None and running is slot[0]:
                    self._crashed(running, record)
                else:
                    self._requeue_waiting(addr)
        for addr in current:
            self.slots.setdefault(addr, collections.deque())
        if self.slots:
            self._no_worker_since = None
        elif self._no_worker_since is None:
            self._no_worker_since = now
        elif now - self._no_worker_since > self.worker_wait_s:
            raise R4Error(f"no worker left on {self.cluster.label()} for {self.worker_wait_s:g} s "
                          f"(they crashed, hung or left): the rows recorded so far are kept")
