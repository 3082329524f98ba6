"""Sweeps hand short runs to their workers in batches (several runs to a Dask task): every
guarantee still holds run by run (a row per point, a crash or a timeout named for its own run,
the others of its batch run again or go on)."""

import os
import signal
import threading
import time

import pytest

pytest.importorskip("distributed")

from r4cosim import sweep as S  # noqa: E402
from r4cosim.sweep import dispatch  # noqa: E402


@pytest.fixture
def batch_sizes(monkeypatch):
    sizes = []
    orig = dispatch.Dispatcher._batch_size

    def record(self):
        n = orig(self)
        sizes.append(n)
        return n
    monkeypatch.setattr(dispatch.Dispatcher, "_batch_size", record)
    return sizes


def test_batched_rows_equal_single_runs(client, plant_fmu, tmp_path, batch_sizes):
    res = S.sweep("pick_and_place", "ff", vary={"Kffc": [0.4 + 0.02 * i for i in range(40)]}, plant=plant_fmu,
                  client=client, out=str(tmp_path / "o"), progress=False, figures=False)
    assert res["n_completed"] == 40 and max(batch_sizes) > 1
    one = S.run_point(7, {"Kffc": 0.4 + 0.02 * 7}, {"trajectory": "pick_and_place", "controller": "ff",
                                                      "plant": plant_fmu, "kinds": {"Kffc": "gain"}})
    assert one["metrics"]["rmse_mm"] == res["runs"][7]["metrics"]["rmse_mm"]
    rows, _ = S.read_journal(res["files"]["jsonl"])
    assert sorted(r["index"] for r in rows) == list(range(40))


def test_failures_inside_batches_are_their_own_rows(client, plant_fmu, tmp_path, batch_sizes):
    """The fault plant's segfault and abort payloads among many good points: batches form, and
    only those two points fail, each with its own cause."""
    from fuzz.tools import fault_fmu
    bad = fault_fmu(plant_fmu, tmp_path / "bad.fmu", None, source="sweep_fault_shim.c")
    payloads = [0.01 * i for i in range(30)] + [0.777, 0.341, 0.333, 0.2001]
    res = S.sweep("pick_and_place", "ff", vary={"payload": payloads}, plant=bad, client=client,
                  out=str(tmp_path / "o"), progress=False, figures=False)
    by = {r["params"]["payload"]: r for r in res["runs"]}
    assert max(batch_sizes) > 1 and len(by) == len(payloads)
    assert by[0.777]["failure"] == "crash" and "SIGSEGV" in by[0.777]["error"]
    assert by[0.333]["failure"] == "crash" and "SIGABRT" in by[0.333]["error"]
    assert res["n_failed"] == 2


@pytest.mark.slow
def test_a_worker_killed_inside_a_batch(client, plant_fmu, tmp_path, batch_sizes):
    """SIGKILL to a worker while it runs a batch: its running run is a crash row, the rest of its
    batch runs again elsewhere (or on its new process), and every point has its row."""
    n = 160
    out = tmp_path / "o"
    jsonl = out / "runs.jsonl"
    pids = list(client.run(os.getpid).values())
    killed = []

    def kill_when_rows(k):
        t0 = time.time()
        while time.time() - t0 < 60:
            if jsonl.exists() and sum(1 for _ in open(jsonl)) >= k:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
                return
            time.sleep(0.01)
    th = threading.Thread(target=kill_when_rows, args=(30,), daemon=True)
    th.start()
    res = S.sweep("pick_and_place", "ff", vary={"Kffc": [0.4 + 0.004 * i for i in range(n)]}, plant=plant_fmu,
                  client=client, out=str(out), progress=False, figures=False)
    th.join()
    assert killed and max(batch_sizes) > 1
    rows, _ = S.read_journal(res["files"]["jsonl"])
    assert sorted(r["index"] for r in rows) == list(range(n))         # one row per point, none twice
    failed = [r for r in rows if not r["completed"]]
    assert len(failed) <= 1 and all(r["failure"] == "crash" for r in failed), failed
