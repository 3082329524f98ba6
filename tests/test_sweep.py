"""r4 sweep: grids and Monte Carlo on Dask (one 2-worker LocalCluster for the module)."""

import csv
import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("distributed")

from r4cosim import sweep as S  # noqa: E402
from r4cosim.host.errors import ConfigError  # noqa: E402


def _csv_rows(path):
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------ parsing, no cluster
def test_parse_vary_range_and_list():
    assert S.parse_vary("Kffc=0.425:1.025:7") == ("Kffc", [0.425, 0.525, 0.625, 0.725, 0.825, 0.925, 1.025])
    assert S.parse_vary("payload=0,0.2") == ("payload", [0.0, 0.2])
    assert S.parse_vary("t_move=0.1:0.2:1") == ("t_move", [0.1])


@pytest.mark.parametrize("spec", ["Kffc", "Kffc=", "Kffc=0.4:0.5", "Kffc=0.4:0.5:x", "Kffc=a:0.5:3",
                                  "Kffc=0.4:0.5:0", "Kffc=0.4:nan:3", "=0.4:0.5:3", "Kffc=0.4:0.5:3:4"])
def test_bad_range_is_config_error(spec):
    with pytest.raises(ConfigError):
        S.parse_vary(spec)


@pytest.mark.parametrize("spec", ["l_arm=lognormal(0.2,0.1)", "l_arm=normal(0.2)", "l_arm=normal(0.2,-1)",
                                  "payload=uniform(0.2,0)", "l_arm"])
def test_bad_distribution_is_config_error(spec):
    with pytest.raises(ConfigError):
        S.parse_random(spec)


def test_random_points_are_seeded():
    rnd = ["l_arm=normal(0.2,0.0002)", "payload=uniform(0,0.2)"]
    a, b = S.random_points(rnd, 5, seed=3), S.random_points(rnd, 5, seed=3)
    assert a == b and len(a) == 5
    assert a != S.random_points(rnd, 5, seed=4)
    assert all(0 <= p["payload"] <= 0.2 for p in a)


def test_grid_is_the_cross_product():
    pts = S.grid_points(["Kffc=0.5:0.7:3", "payload=0,0.2"])
    assert len(pts) == 6 and pts[0] == {"Kffc": 0.5, "payload": 0.0} and pts[-1] == {"Kffc": 0.7, "payload": 0.2}


def test_names_are_classified(plant_fmu):
    kinds = S.classify_names(["Kffc", "payload", "t_move", "l_arm", "M_plate"], "ff", plant_fmu)
    assert kinds == {"Kffc": "gain", "payload": "option", "t_move": "option", "l_arm": "param",
                     "M_plate": "param"}


def test_unknown_name_lists_valid_ones(plant_fmu, tmp_path):
    with pytest.raises(ConfigError) as e:
        S.sweep("pick_and_place", "ff", vary=["Kfc=0.4:0.6:3"], plant=plant_fmu, out=str(tmp_path))
    msg = str(e.value)
    assert "Kfc" in msg and "\n" not in msg
    for valid in ("Kffc", "Kp", "payload", "t_move", "l_arm", "M_plate"):
        assert valid in msg


def test_other_refusals(plant_fmu, tmp_path):
    with pytest.raises(ConfigError, match="numbers"):       # a two-number gain
        S.sweep("pick_and_place", "adaptive", vary=["gamma=0.1:0.2:2"], plant=plant_fmu, out=str(tmp_path))
    with pytest.raises(ConfigError, match="nothing to sweep"):
        S.sweep("pick_and_place", "ff", plant=plant_fmu, out=str(tmp_path))
    with pytest.raises(ConfigError, match="controller"):
        S.sweep("pick_and_place", "nope", vary=["Kp=1:2:2"], plant=plant_fmu, out=str(tmp_path))
    with pytest.raises(ConfigError):
        S.sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.6:2"], random=["Kffc=normal(0.6,0.1)"],
                plant=plant_fmu, out=str(tmp_path))


# ------------------------------------------------------------------ on the cluster
def test_kffc_minima_sit_at_mtot(client, plant_fmu, tmp_path):
    res = S.kffc_curve(out=str(tmp_path), plant=plant_fmu, client=client, progress=False)
    step = 0.1
    (c0, c1) = res["cases"].values()
    assert c0["Mtot_kg"] == pytest.approx(0.625) and c1["Mtot_kg"] == pytest.approx(0.825)
    assert abs(c0["kffc_min"] - 0.625) <= step + 1e-9
    assert abs(c1["kffc_min"] - 0.825) <= step + 1e-9
    assert res["n_runs"] == 14 and res["n_failed"] == 0
    assert os.path.getsize(res["figure"]) > 10_000


def test_failing_point_is_recorded_and_others_complete(client, plant_fmu, tmp_path):
    res = S.sweep("pick_and_place", "ff", vary={"L_forearm": [-1.0, 0.53]}, plant=plant_fmu, client=client,
                  out=str(tmp_path), progress=False)
    bad, good = res["runs"]
    assert not bad["completed"] and ("L_forearm" in bad["error"] or "initialize" in bad["error"])
    assert bad["metrics"] == {}
    assert good["completed"] and good["metrics"]["rmse_mm"] > 0
    assert res["n_failed"] == 1 and res["best"]["params"] == {"L_forearm": 0.53}
    rows = _csv_rows(res["files"]["csv"])
    assert [r["completed"] for r in rows] == ["False", "True"] and rows[0]["error"]


def test_diverging_gain_is_recorded(client, plant_fmu, tmp_path):
    res = S.sweep("pick_and_place", "ff", vary={"Kp": [8000.0, 1e9]}, plant=plant_fmu, client=client,
                  out=str(tmp_path), progress=False, figures=False)
    ok, bad = res["runs"]
    assert ok["completed"] and not bad["completed"]
    assert "emergency stop" in bad["error"] and bad["partial_metrics"]


def test_results_are_written_as_they_come(client, plant_fmu, tmp_path, monkeypatch):
    from r4cosim.sweep import writer
    monkeypatch.setattr(writer, "CSV_REWRITE_INTERVAL_S", 0.0)
    seen = []
    orig = writer.ResultsFolder.add

    def add(self, rec, final=False):
        orig(self, rec, final)
        with open(self.paths["jsonl"], encoding="utf-8") as f:
            n_jsonl = sum(1 for _ in f)
        seen.append((len(self.table), n_jsonl, len(_csv_rows(self.paths["csv"]))))

    monkeypatch.setattr(writer.ResultsFolder, "add", add)
    res = S.sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.8:4"], plant=plant_fmu, client=client,
                  out=str(tmp_path), progress=False, figures=False)
    assert seen == [(k, k, k) for k in range(1, 5)]
    with open(res["files"]["json"], encoding="utf-8") as f:
        doc = json.load(f)
    assert [r["params"]["Kffc"] for r in doc["runs"]] == [0.5, 0.6, 0.7, 0.8]


def test_grid_of_options_and_params(client, plant_fmu, tmp_path):
    res = S.sweep("pick_and_place", "ff", vary=["payload=0,0.2", "M_plate=0.495,0.695"], t_move=0.1,
                  gains={"Kffc": 0.825}, plant=plant_fmu, client=client, out=str(tmp_path), progress=False)
    assert res["kinds"] == {"payload": "option", "M_plate": "param"}
    r = {(x["params"]["payload"], x["params"]["M_plate"]): x["metrics"]["rmse_mm"] for x in res["runs"]}
    # Kffc 0.825 matches Mtot with 200 g on the nominal plate, and with no load on the 200 g heavier plate
    assert r[(0.2, 0.495)] < 0.5 and r[(0.0, 0.695)] < 0.5 and r[(0.0, 0.495)] > 3
    assert any(f.endswith("rmse_vs_payload.png") for f in res["figures"])


def test_monte_carlo_histogram(client, plant_fmu, tmp_path):
    res = S.monte_carlo(out=str(tmp_path), samples=6, seed=1, plant=plant_fmu, client=client, progress=False)
    assert res["n_runs"] == 6 and res["n_completed"] == 6
    assert len({r["params"]["l_arm"] for r in res["runs"]}) == 6
    assert res["rmse_mm_stats"]["n"] == 6 and os.path.exists(res["figure"])


def _snapshot(path):
    return {n: open(os.path.join(path, n), "rb").read() for n in sorted(os.listdir(path))}


def test_resume_runs_only_new_points_and_a_failed_start_changes_nothing(client, plant_fmu, tmp_path, monkeypatch):
    out = str(tmp_path / "s")
    kw = dict(plant=plant_fmu, out=out, progress=False, figures=False)
    first = S.sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.7:3"], client=client, **kw)
    assert first["n_new"] == 3
    before = _snapshot(out)
    # a second sweep into the folder: refused without --resume; with it, a start that fails
    # (unreachable scheduler, Ctrl-C while the cluster starts) leaves every byte as it was
    with pytest.raises(ConfigError, match="--resume"):
        S.sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.9:5"], client=client, **kw)
    with pytest.raises(ConfigError, match="tcp://127.0.0.1:1"):
        S.sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.9:5"], scheduler="tcp://127.0.0.1:1", resume=True, **kw)
    with pytest.raises(ConfigError, match="controller 'ff' there, 'pid' here"):
        S.sweep("pick_and_place", "pid", vary=["Kp=1000,2000"], client=client, resume=True, **kw)

    def interrupted(self, n_runs, say=None):
        raise KeyboardInterrupt
    with monkeypatch.context() as m:
        m.setattr(S.SharedCluster, "get", interrupted)
        with pytest.raises(KeyboardInterrupt):
            S.sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.9:5"], resume=True, **kw)
    assert _snapshot(out) == before
    # --resume: the 2 new points run, the 3 old rows stay as they were
    res = S.sweep("pick_and_place", "ff", vary=["Kffc=0.5,0.6,0.7,0.8,0.9"], client=client, resume=True, **kw)
    assert res["n_new"] == 2 and res["n_skipped"] == 3 and res["n_runs"] == 5
    assert [(r["index"], r["params"]["Kffc"]) for r in res["runs"]] == [(0, 0.5), (1, 0.6), (2, 0.7), (3, 0.8),
                                                                       (4, 0.9)]
    old = [json.loads(x) for x in before["runs.jsonl"].decode().splitlines()]
    with open(os.path.join(out, "runs.jsonl"), encoding="utf-8") as f:
        now = [json.loads(x) for x in f]
    assert now[:3] == old and [r["params"]["Kffc"] for r in now[3:]] == [0.8, 0.9]
    assert len(_csv_rows(os.path.join(out, "runs.csv"))) == 5


def test_failed_points_are_kept_on_resume_unless_retried(client, plant_fmu, tmp_path):
    kw = dict(vary={"L_forearm": [-1.0, 0.53]}, plant=plant_fmu, client=client, out=str(tmp_path), progress=False,
              figures=False)
    S.sweep("pick_and_place", "ff", **kw)
    assert S.sweep("pick_and_place", "ff", resume=True, **kw)["n_new"] == 0
    res = S.sweep("pick_and_place", "ff", resume=True, retry_failed=True, **kw)
    assert res["n_new"] == 1 and res["n_runs"] == 2 and res["runs"][0]["failure"] == "error"
    rows, _ = S.read_journal(res["files"]["jsonl"])
    assert [r["params"]["L_forearm"] for r in rows] == [-1.0, 0.53, -1.0]


# ------------------------------------------------------------------ command line
def _r4(*args, **kw):
    return subprocess.run([sys.executable, "-m", "r4cosim.cli", *args], capture_output=True, text=True,
                          timeout=120, **kw)


def test_cli_json_is_one_object(plant_fmu, tmp_path, capsys):
    p = _r4("sweep", "pick_and_place", "--controller", "ff", "--vary", "Kffc=0.525:0.725:3", "--workers", "2",
            "--plant", plant_fmu, "--out", str(tmp_path / "o"), "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert [r["params"] for r in doc["runs"]] == [{"Kffc": 0.525}, {"Kffc": 0.625}, {"Kffc": 0.725}]
    assert all(r["completed"] and r["status"] == "completed" and r["metrics"]["rmse_mm"] > 0 for r in doc["runs"])
    assert min(doc["runs"], key=lambda r: r["metrics"]["rmse_mm"])["params"]["Kffc"] == 0.625
    for name in ("runs.csv", "runs.json", "runs.jsonl", "rmse_vs_Kffc.png"):
        assert os.path.exists(tmp_path / "o" / name)
    # a second sweep into the folder that cannot start: one line naming the scheduler, folder untouched
    from r4cosim.cli import main
    before = _snapshot(tmp_path / "o")
    rc = main(["sweep", "pick_and_place", "--controller", "ff", "--vary", "Kffc=0.525:0.825:4", "--resume",
               "--scheduler", "tcp://127.0.0.1:1", "--plant", plant_fmu, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if ln.startswith("r4: error:")]
    assert rc == 1 and len(errors) == 1 and "tcp://127.0.0.1:1" in errors[0] and "Traceback" not in err, err
    assert _snapshot(tmp_path / "o") == before


def test_cli_errors_are_one_line(plant_fmu, tmp_path):
    for args in (["--vary", "Kfc=0.4:0.6:3"], ["--vary", "Kffc=0.4:0.6"]):
        p = _r4("sweep", "pick_and_place", "--controller", "ff", *args, "--plant", plant_fmu,
                "--out", str(tmp_path))
        assert p.returncode != 0
        assert p.stderr.startswith("r4: error:") and p.stderr.count("\n") == 1, p.stderr
        assert "Traceback" not in p.stderr


def test_move_time_curve_ff_and_adaptive(client, plant_fmu, tmp_path):
    res = S.move_time_curve(out=str(tmp_path), plant=plant_fmu, n=3, client=client, progress=False)
    for name in ("ff", "adaptive"):
        r = res[name]
        assert r["controller"] == name and r["n_completed"] == 3
        assert [x["params"]["t_move"] for x in r["runs"]] == [0.08, 0.115, 0.15]
    # the default time limit of a run follows the longest run's simulated length (pre-positioning included)
    from r4cosim.host import trajectories
    longest = trajectories.pick_and_place(t_move=0.15).t[-1] + 1.0
    assert res["ff"]["run_timeout_s"] == pytest.approx(60.0 + 10.0 * longest)
    ff = [x["metrics"]["rmse_mm"] for x in res["ff"]["runs"]]
    assert ff[0] > ff[-1]           # slower moves, smaller error
    assert os.path.exists(res["figure"])


@pytest.mark.slow
def test_interrupted_sweep_keeps_what_finished(plant_fmu, tmp_path):
    import signal
    import time
    out = tmp_path / "o"
    p = subprocess.Popen([sys.executable, "-m", "r4cosim.cli", "sweep", "pick_and_place", "--controller", "ff",
                          "--vary", "Kffc=0.4:1.0:400", "--workers", "2", "--plant", plant_fmu, "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    jsonl = out / "runs.jsonl"
    t0 = time.time()
    while time.time() - t0 < 60 and (not jsonl.exists() or sum(1 for _ in open(jsonl)) < 10):
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    n = sum(1 for _ in open(jsonl))
    assert 10 <= n < 400
    assert len(_csv_rows(out / "runs.csv")) == n
    with open(out / "runs.json", encoding="utf-8") as f:
        doc = json.load(f)
    assert doc["interrupted"] is True and len(doc["runs"]) == n


# ------------------------------------------------------------------ plants that crash or hang
# last in the module: these kill workers of the shared cluster (their nannies start new ones)
def test_crashing_and_hanging_runs_are_failed_rows_and_the_sweep_goes_on(client, plant_fmu, tmp_path):
    """A plant built from tests/fuzz/sweep_fault_shim.c: it segfaults, hangs (holding the GIL),
    aborts or exits at chosen payloads; each is a failed row naming what happened, and the
    other points complete."""
    from fuzz.tools import fault_fmu
    bad = fault_fmu(plant_fmu, tmp_path / "bad.fmu", None, source="sweep_fault_shim.c")
    res = S.sweep("pick_and_place", "ff", vary={"payload": [0.0, 0.777, 0.555, 0.333, 0.111, 0.1]}, plant=bad,
                  client=client, run_timeout=6, out=str(tmp_path / "o"), progress=False, figures=False)
    by = {r["params"]["payload"]: r for r in res["runs"]}
    assert by[0.0]["completed"] and by[0.1]["completed"]
    # the worker's process died (a plant in process), or the run's isolated child did (a host that
    # isolates an FMU given by path): the row names the signal either way
    for payload, what in ((0.777, ("Segmentation fault", "SIGSEGV")), (0.333, ("Aborted", "SIGABRT")),
                          (0.111, ("exit()", "exit status 0"))):
        assert by[payload]["failure"] == "crash" and any(w in by[payload]["error"] for w in what), by[payload]
    assert by[0.555]["failure"] == "timeout" and "6 s" in by[0.555]["error"], by[0.555]
    assert 6 <= by[0.555]["wall_time_s"] < 20
    rows, _ = S.read_journal(res["files"]["jsonl"])
    assert len(rows) == 6 and res["n_failed"] == 4
