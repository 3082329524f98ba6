"""Reaching a Dask scheduler given by address is bounded in time, and every way it can fail is
one error naming the address: nothing listening, an HTTP server, a server that never answers,
a scheduler without workers, a worker's address."""

import http.server
import socket
import socketserver
import threading
import time
import warnings

import pytest

pytest.importorskip("distributed")

from r4cosim.host.errors import ConfigError  # noqa: E402
from r4cosim.sweep import cluster, sweep  # noqa: E402

WAIT_S = 1.0


@pytest.fixture(scope="module")
def http_server():
    srv = socketserver.TCPServer(("127.0.0.1", 0), http.server.BaseHTTPRequestHandler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    yield f"tcp://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()
    srv.server_close()


@pytest.fixture(scope="module")
def in_process_cluster():
    """A scheduler with no worker, and (another scheduler's) one worker, in this process."""
    import distributed
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")         # "port 8787 is already in use": any port will do
        empty = distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None)
        one = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None)
    yield empty.scheduler_address, next(iter(one.scheduler.workers))
    one.close()
    empty.close()


def _refused(address, match):
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=match) as e:
        cluster.connect(address, WAIT_S)
    took = time.perf_counter() - t0
    msg = str(e.value)
    assert address in msg and "\n" not in msg
    return took, msg


def test_nothing_listening_is_refused_at_once():
    took, _ = _refused("tcp://127.0.0.1:1", "nothing listens there")
    assert took < WAIT_S


def test_an_http_server_is_not_a_scheduler(http_server):
    took, _ = _refused(http_server, "Dask scheduler")
    assert took < WAIT_S + 3


def test_a_silent_server_times_out():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(5)
    try:
        took, msg = _refused(f"tcp://127.0.0.1:{s.getsockname()[1]}", "no answer")
        assert WAIT_S - 0.1 < took < WAIT_S + 3 and "--connect-timeout" in msg
    finally:
        s.close()


def test_a_scheduler_without_workers(in_process_cluster):
    empty, _ = in_process_cluster
    took, msg = _refused(empty, "has no worker after 1 s")
    assert "dask worker" in msg and took < WAIT_S + 5


def test_a_worker_address_is_not_a_scheduler(in_process_cluster):
    _, worker = in_process_cluster
    _refused(worker, "not a Dask scheduler .it answers as Worker")


def test_the_sweep_says_so_and_leaves_no_folder(http_server, plant_fmu, tmp_path):
    out = tmp_path / "o"
    with pytest.raises(ConfigError, match="Dask scheduler"):
        sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.6:2"], plant=plant_fmu, scheduler=http_server,
              connect_timeout=WAIT_S, out=str(out), progress=False)
    assert not out.exists()
    with pytest.raises(ConfigError, match="--connect-timeout must be a number of seconds above 0"):
        sweep("pick_and_place", "ff", vary=["Kffc=0.5:0.6:2"], plant=plant_fmu, connect_timeout=0, out=None)
