"""The test run itself: what ``make test`` relies on to keep its timing tests honest."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).parent

WALLCLOCK_TESTS = '''
import os

import pytest


@pytest.mark.wallclock
@pytest.mark.parametrize("i", range(8))
def test_on_the_wall_clock(i):
    with open(os.environ["WORKERS_FILE"], "a") as out:
        out.write(os.environ.get("PYTEST_XDIST_WORKER", "none") + "\\n")
'''


def test_the_wall_clock_tests_run_on_one_worker_as_make_test_runs_them(tmp_path):
    """conftest puts the ``wallclock`` tests in one xdist group, so that two of them never
    share the two cores (each would make the other's timing the flake). That holds only
    while ``--dist loadgroup`` groups on the pinned pytest and pytest-xdist."""
    (tmp_path / "test_wallclock_only.py").write_text(WALLCLOCK_TESTS)
    workers = tmp_path / "workers.txt"
    env = {**os.environ, "WORKERS_FILE": str(workers),
           "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "conftest", "-n", "2", "--dist",
         "loadgroup", "-c", os.devnull, "--rootdir", str(tmp_path), str(tmp_path)],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    seen = workers.read_text().split()
    assert len(seen) == 8 and len(set(seen)) == 1, seen
