"""The README's fmpy script runs, and the host gives the same closed loop."""

import os
import re
import subprocess
import sys

import numpy as np
import pytest

from r4cosim.host.run import run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLE = os.path.join(ROOT, "examples", "fmpy_cosim.py")


def test_readme_shows_the_example_verbatim():
    readme = open(os.path.join(ROOT, "README.md"), encoding="utf-8").read()
    body = open(EXAMPLE, encoding="utf-8").read()
    assert body.strip() in readme


def test_user_fmpy_loop_matches_the_host():
    out = subprocess.run([sys.executable, EXAMPLE], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    rmse_user = float(re.search(r"RMSE over \[3, 4\] s: ([0-9.]+) mm", out.stdout).group(1))
    r = run("spiral", "pid", t_end=4.0)
    sel = r.t >= 3.0
    e = r.error[sel]
    rmse_host = 1e3 * np.sqrt(np.sum(np.mean(e ** 2, axis=0)))
    assert rmse_user == pytest.approx(rmse_host, rel=2e-3)
