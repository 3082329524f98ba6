"""Results safety, second round: the findings of an independent review of issue 11 (a plant
that forks a helper, signals during the save, SIGKILL during the save, a disk-full save read
back, a signal while the recording is being created, get failures, an in-process exit(0), the
pre-positioning's time base, a missing library, a folder being written, API types, a plant that
hangs in fmi2Terminate, SIGHUP). The misbehaving plants are built from tests/fuzz/fault_shim.c.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fuzz.tools import fault_fmu
from r4cosim.host import trajectories as trj
from r4cosim.host.errors import ConfigError, PlantError
from r4cosim.host.recording import CTL_DONE, LIVE_DIR
from r4cosim.host.run import RunResult, run

AFTER = 100


@pytest.fixture(scope="module")
def bad(tmp_path_factory, plant_fmu):
    d = tmp_path_factory.mktemp("bad_plants_review")
    made = {}

    def get(mode):
        if mode not in made:
            made[mode] = fault_fmu(plant_fmu, d / f"{mode}.fmu", mode, after=AFTER)
        return made[mode]
    return get


def _r4(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "r4cosim.cli", "run", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _lines(err):
    return [ln for ln in err.splitlines() if ln.strip()]


# ------------------------------------------------------------------ 1. a plant that forks a helper

def test_a_plant_that_forks_a_helper_does_not_keep_r4_waiting(bad, plant_fmu, tmp_path):
    """The helper (alive 40 s) inherits the result pipe; r4 stops reading once its child has
    ended, and kills the child's process group (the helper with it)."""
    run(trj.spiral(t_end=0.01), "pid", plant=plant_fmu, isolate=False)        # compiled, warm
    t0 = time.monotonic()
    r = run(trj.spiral(t_end=0.05), "pid", plant=bad("fork_helper"), out=str(tmp_path))
    assert time.monotonic() - t0 < 5
    assert r.completed
    time.sleep(0.1)
    assert _forks_of_this_process() == [os.getpid()]


def _forks_of_this_process():
    """Processes running this very command line (this one, and forks that never exec'd), but
    for this process's own children."""
    me = Path("/proc/self/cmdline").read_bytes()
    found = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and (d / "cmdline").read_bytes() == me:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                if ppid != os.getpid():
                    found.append(int(d.name))
        except OSError:
            pass
    return found


def test_signals_are_honoured_while_a_forked_helper_holds_the_pipe(bad, tmp_path):
    p = _r4("spiral", "--t-end", 3, "--realtime", "--plant", bad("fork_helper"), "--out", tmp_path, "--quiet")
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60:
        try:
            if np.load(tmp_path / LIVE_DIR / "ctl.npy", mmap_mode="r")[CTL_DONE] >= 1000:
                break
        except (OSError, ValueError, EOFError):
            pass
        time.sleep(0.005)
    p.send_signal(signal.SIGTERM)
    t_sig = time.monotonic()
    out, err = p.communicate(timeout=60)
    assert time.monotonic() - t_sig < 5, err
    assert p.returncode == 143 and "interrupted (SIGTERM)" in err, err


# ------------------------------------------------------------------ 16. SIGHUP

def _wait_rows(d, rows, p, limit_s=60):
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s and p.poll() is None:
        try:
            if np.load(d / LIVE_DIR / "ctl.npy", mmap_mode="r")[CTL_DONE] >= rows:
                return True
        except (OSError, ValueError, EOFError):
            pass
        time.sleep(0.005)
    return False


def test_sighup_stops_a_run_as_sigterm_does(plant_fmu, tmp_path):
    p = _r4("spiral", "--realtime", "--plant", plant_fmu, "--out", tmp_path, "--quiet")
    assert _wait_rows(tmp_path, 1000, p)
    p.send_signal(signal.SIGHUP)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 129 and _lines(err) == [ln for ln in _lines(err) if "interrupted (SIGHUP) at t = " in ln], err
    assert len(_lines(err)) == 1 and "speed" in out
    s = json.loads((tmp_path / "run.json").read_text())["summary"]
    assert s["ending"]["signal"] == "SIGHUP" and not (tmp_path / LIVE_DIR).exists()


# ------------------------------------------------------------------ 3. SIGKILL during the save

def test_sigkill_during_the_save_leaves_no_file_of_the_previous_run(tmp_path):
    run(trj.spiral(t_end=0.02), "pid", out=str(tmp_path))              # a previous result
    code = ("import os, signal, sys, numpy as np; from r4cosim.host.run import run; "
            "np.savez_compressed = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL); "
            "run('spiral', 'pid', t_end=0.05, out=sys.argv[1])")
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == -signal.SIGKILL, p.stderr
    assert sorted(n for n in os.listdir(tmp_path) if not n.endswith((".r4tmp", ".r4.lock"))) == [LIVE_DIR]
    r = RunResult.load(str(tmp_path))
    assert r.steps == 500 and r.ending["cause"] == "unsaved"


# ------------------------------------------------------------------ 6. a signal during the save

def _signals_in_csv(monkeypatch, n):
    import r4cosim.host.run as R
    write_csv = R.RunResult._write_csv

    def interrupted(self, f):
        for _ in range(n):
            os.kill(os.getpid(), signal.SIGINT)       # Ctrl-C in the middle of the save
        write_csv(self, f)
    monkeypatch.setattr(R.RunResult, "_write_csv", interrupted)


def _files(d):
    return sorted(n for n in os.listdir(d) if not n.startswith(".r4"))


def test_a_signal_during_the_save_of_a_completed_run_says_so(tmp_path, monkeypatch, capfd):
    from r4cosim import cli
    _signals_in_csv(monkeypatch, 1)
    rc = cli.main(["run", "spiral", "--t-end", "0.05", "--out", str(tmp_path), "--quiet"])
    err = _lines(capfd.readouterr().err)
    assert rc == 130 and err == [f"r4: run completed; SIGINT during the save, files whole in {tmp_path}"], err
    assert _files(tmp_path) == ["run.csv", "run.json", "run.npz"]
    assert json.loads((tmp_path / "run.json").read_text())["summary"]["completed"] is True


def test_a_second_signal_during_the_save_gives_up_the_csv(tmp_path, monkeypatch, capfd):
    from r4cosim import cli
    import r4cosim.host.run as R
    monkeypatch.setattr(R, "SAVE_ANNOUNCE_ROWS", 100)          # a "long" save: announced
    _signals_in_csv(monkeypatch, 2)
    rc = cli.main(["run", "spiral", "--t-end", "0.05", "--out", str(tmp_path), "--quiet"])
    err = _lines(capfd.readouterr().err)
    assert rc == 130 and len(err) == 2, err
    assert err[0] == (f"r4: stopping (SIGINT): saving 500 rows to {tmp_path} ...; a second signal gives up "
                      "run.csv"), err
    assert "run completed; SIGINT during the save: run.npz and run.json whole" in err[1], err
    assert "run.csv not written" in err[1]
    assert _files(tmp_path) == ["run.json", "run.npz"]
    meta = json.loads((tmp_path / "run.json").read_text())["metadata"]
    assert "not written" in meta["csv_not_written"] and meta["saved_files"] == ["run.npz", "run.json"]
    r = RunResult.load(str(tmp_path))
    assert r.completed and r.steps == 500
