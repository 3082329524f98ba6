"""The results folder of a sweep (r4cosim.sweep.writer): the journal, the tables, the lock,
and a start that fails. No Dask cluster here: a folder is written with rows by hand, or the
cluster start is made to fail."""

import errno
import json
import os
import subprocess
import sys
import time

import pytest

from r4cosim.host.errors import ConfigError, R4Error
from r4cosim.host.recording import TMP_SUFFIX
from r4cosim.sweep import cluster, writer
from r4cosim.sweep.points import make_points, point_key
from r4cosim.sweep.writer import ResultsFolder, read_journal

SETUP = {"controller": "ff", "trajectory": "pick_and_place", "names": ["Kffc"]}


def _row(i, kffc, completed=True):
    return {"index": i, "params": {"Kffc": kffc}, "metrics": {"rmse_mm": 1.0 + i} if completed else {},
            "status": "completed" if completed else "failed", "completed": completed,
            "failure": None if completed else "error", "error": None if completed else "ValueError: x",
            "wall_time_s": 0.1, "worker": "w"}


def _folder(path, rows=(), setup=SETUP, resume=True):
    f = ResultsFolder(str(path), ["Kffc"], setup, {"controller": "ff"})
    f.open(resume=resume)
    for r in rows:
        f.add(r)
    return f


def _snapshot(path):
    return {n: open(os.path.join(path, n), "rb").read() for n in sorted(os.listdir(path))}


def test_rows_are_appended_and_tables_rebuilt(tmp_path):
    out = tmp_path / "s"
    f = _folder(out, [_row(0, 0.5), _row(1, 0.6, completed=False)])
    f.close({})
    f = _folder(out, [_row(2, 0.7)])
    f.close({})
    rows, bad = read_journal(out / "runs.jsonl")
    assert [r["params"]["Kffc"] for r in rows] == [0.5, 0.6, 0.7] and bad == 0
    assert all(r["setup"] == SETUP for r in rows)           # every row says what sweep it belongs to
    doc = json.loads((out / "runs.json").read_text())
    assert [r["index"] for r in doc["runs"]] == [0, 1, 2] and "setup" not in doc["runs"][0]
    lines = (out / "runs.csv").read_text().splitlines()
    assert len(lines) == 4 and lines[0].startswith("index,Kffc,completed,failure,status")
    assert sorted(os.listdir(out)) == ["runs.csv", "runs.json", "runs.jsonl"]      # no temp files, no lock


def test_a_folder_with_runs_needs_resume(tmp_path):
    out = tmp_path / "s"
    _folder(out, [_row(0, 0.5)]).close({})
    before = _snapshot(out)
    with pytest.raises(ConfigError, match="--resume") as e:
        _folder(out, resume=False)
    assert "new --out" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="controller 'ff' there, 'adaptive' here"):
        _folder(out, setup={**SETUP, "controller": "adaptive"})
    with pytest.raises(ConfigError, match="--retry-failed goes with --resume"):
        ResultsFolder(str(out), ["Kffc"], SETUP, {}).open(resume=False, retry_failed=True)
    assert _snapshot(out) == before
    os.remove(out / "runs.jsonl")
    with pytest.raises(ConfigError, match="without their journal"):     # tables we could not rebuild
        _folder(out)


def test_resume_skips_points_failed_ones_unless_retried(tmp_path):
    out = tmp_path / "s"
    _folder(out, [_row(0, 0.5), _row(1, 0.6, completed=False)]).close({})
    f = ResultsFolder(str(out), ["Kffc"], SETUP, {})
    done = f.open(resume=True)
    assert done({"Kffc": 0.5}) and done({"Kffc": 0.6}) and not done({"Kffc": 0.7})
    taken = set()
    assert [f.index_for({"Kffc": k}, taken) for k in (0.6, 0.7, 0.5, 0.8)] == [1, 2, 0, 3]
    f.abandon()
    f = ResultsFolder(str(out), ["Kffc"], SETUP, {})
    done = f.open(resume=True, retry_failed=True)
    assert done({"Kffc": 0.5}) and not done({"Kffc": 0.6})
    f.add(_row(1, 0.6))                     # the retried point: a second row in the journal ...
    f.close({})
    assert len(read_journal(out / "runs.jsonl")[0]) == 3
    doc = json.loads((out / "runs.json").read_text())
    assert [r["completed"] for r in doc["runs"]] == [True, True]       # ... and the last one in the tables


def test_points_are_matched_by_value():
    (a, _, _, _), (b, _, _, _) = make_points(vary=["Kffc=0.5:0.8:4"]), make_points(vary=["Kffc=0.5,0.6,0.7,0.8"])
    assert [point_key(p) for p in a] == [point_key(p) for p in b]
    assert point_key({"Kffc": 0.6000000000000001, "payload": 0.0}) == point_key({"payload": 0, "Kffc": 0.6})
    with pytest.raises(ConfigError, match="twice"):
        make_points(vary=["Kffc=0.5,0.6,0.5"])
    with pytest.raises(ConfigError, match="comes twice"):
        make_points(random=["payload=normal(0.1,0)"], samples=3)


def test_two_sweeps_cannot_write_one_folder(tmp_path):
    out = tmp_path / "s"
    a = _folder(out, [_row(0, 0.5)])
    with pytest.raises(ConfigError, match=f"being written by another run .*pid {os.getpid()}: r4 sweep"):
        _folder(out)
    a.close({})
    _folder(out).close({})
    # a lock file left by a sweep that was killed holds no lock: it is taken over
    (out / writer.LOCK_NAME).write_text("pid 999999: r4 sweep on elsewhere\n")
    (out / ".runs.csv.x1y2.r4tmp").write_text("half a table")                 # and its temporary file
    f = _folder(out)
    assert (out / ".runs.csv.x1y2.r4tmp").exists()          # a start that fails would leave it
    f.add(_row(1, 0.6))
    f.close({})
    assert sorted(os.listdir(out)) == ["runs.csv", "runs.json", "runs.jsonl"]


def test_a_lock_held_by_another_process(tmp_path):
    out = tmp_path / "s"
    os.makedirs(out)
    # a run's lock (the same file and lock as a sweep's: runs and sweeps exclude each other)
    code = ("import sys, time; from r4cosim.host.recording import lock_folder; "
            "lock_folder(sys.argv[1], 'r4 run'); print('locked', flush=True); time.sleep(30)")
    p = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        with pytest.raises(ConfigError, match=f"pid {p.pid}"):
            _folder(out)
    finally:
        p.kill()
        p.wait()
    _folder(out).close({})              # the kernel released the lock with the process


def test_a_torn_last_line_is_skipped_and_the_next_row_starts_on_its_own(tmp_path):
    out = tmp_path / "s"
    _folder(out, [_row(0, 0.5), _row(1, 0.6)]).close({})
    with open(out / "runs.jsonl", "ab") as fh:
        fh.write(b'{"index": 2, "params": {"Kff')          # a power loss in the middle of a line
    f = _folder(out)
    assert f.skipped_lines == 1 and len(f.table) == 2
    f.add(_row(2, 0.7))
    f.close({})
    rows, bad = read_journal(out / "runs.jsonl")
    assert [r["index"] for r in rows] == [0, 1, 2] and bad == 1


def test_a_full_disk_stops_with_the_count_kept_and_no_temp_file(tmp_path, monkeypatch):
    out = tmp_path / "s"
    f = _folder(out, [_row(0, 0.5)])

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(writer.os, "replace", full)
    with pytest.raises(R4Error, match="No space left on device.*1 run.s. kept.*--resume"):
        f.write_tables()
    monkeypatch.setattr(writer.os, "write", lambda fd, b: len(b) // 2)       # a short write
    with pytest.raises(R4Error, match="runs.jsonl"):
        f.add(_row(1, 0.6))
    monkeypatch.undo()
    f.close({})
    assert not [n for n in os.listdir(out) if n.endswith(TMP_SUFFIX)]


def test_a_sweep_that_cannot_start_leaves_no_folder(plant_fmu, tmp_path):
    out = tmp_path / "new"
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match="tcp://127.0.0.1:1.*nothing listens"):
        from r4cosim.sweep import sweep
        sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.6:2"], plant=plant_fmu, scheduler="tcp://127.0.0.1:1",
              out=str(out), progress=False)
    assert time.perf_counter() - t0 < 10            # refused at once, not after the connect timeout
    assert not out.exists()


@pytest.mark.parametrize("stop", [KeyboardInterrupt(), ConfigError("the cluster did not start")])
def test_ctrl_c_during_cluster_start_leaves_the_folder_as_it_was(plant_fmu, tmp_path, monkeypatch, stop):
    from r4cosim.sweep import sweep

    def start(self, n_runs, say=None):
        raise stop
    monkeypatch.setattr(cluster.SharedCluster, "get", start)
    out = tmp_path / "new"
    with pytest.raises(type(stop)):
        sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.6:2"], plant=plant_fmu, out=str(out), progress=False)
    assert not out.exists()


def test_workers_are_capped_by_cores_and_runs(plant_fmu, tmp_path, monkeypatch):
    n, note = cluster.cap_workers(1000, 6, cores=2)
    assert n == 2 and "lowered to 2" in note and "2 core" in note
    n, note = cluster.cap_workers(8, 3, cores=16)
    assert n == 3 and "3 run(s)" in note
    assert cluster.cap_workers(None, 10, cores=2) == (2, None) and cluster.cap_workers(1, 10, cores=2) == (1, None)
    # the sweep asks for no more local workers than that, and says so
    asked = []

    def start(n):
        asked.append(n)
        raise KeyboardInterrupt
    monkeypatch.setattr(cluster, "start_local_cluster", start)
    monkeypatch.setattr(cluster, "usable_cores", lambda: 2)
    from r4cosim.sweep import sweep
    with pytest.raises(KeyboardInterrupt):
        sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.6:3"], plant=plant_fmu, workers=1000, out=None,
              progress=False)
    assert asked == [2]
    with pytest.raises(ConfigError, match="--workers sets the size of the local cluster"):
        sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.6:3"], plant=plant_fmu, workers=2,
              scheduler="tcp://127.0.0.1:1", out=None)


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP"])
def test_stop_signals_end_a_sweep_as_ctrl_c(sig):
    """SIGTERM and SIGHUP raise KeyboardInterrupt inside a sweep (which then keeps its rows, as
    Ctrl-C does), the handlers are put back after it, and an ignored signal (nohup) stays ignored."""
    import signal as sg
    from r4cosim.sweep.driver import _stop_signals_as_interrupt
    s = getattr(sg, sig)
    before = sg.getsignal(s)
    sg.signal(s, sg.SIG_DFL)
    try:
        with pytest.raises(KeyboardInterrupt, match=sig), _stop_signals_as_interrupt():
            os.kill(os.getpid(), s)
            time.sleep(1)
        assert sg.getsignal(s) == sg.SIG_DFL
        sg.signal(s, sg.SIG_IGN)
        with _stop_signals_as_interrupt():
            os.kill(os.getpid(), s)
            time.sleep(0.05)
        assert sg.getsignal(s) == sg.SIG_IGN
    finally:
        sg.signal(s, before)
