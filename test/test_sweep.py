"""``esc_ros sweep``: a spec's runs in batches, one CSV row each, equal to the run alone.

The reference for a row is ``esc_ros simulate`` of the base file with that row's values
(what ``--run ROW`` records, read back and checked with ``esc_ros verify``).
"""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from esc_ros import topics
from esc_ros.analysis.verify import VerifyOptions, build_report
from esc_ros.recording.reader import read_run
from esc_ros.sweep.spec import load_spec

REALTIME = Path(__file__).parent / "data" / "realtime_reseek.yaml"
COLUMNS = ["run", "controller.gamma", "controller.k", "plant.noise_std", "plant.seed",
           "theta_hat_final", "error_final", "t_5", "t_1", "t_0.1", "t_1_theta", "t_loss_y",
           "swing_theta", "swing_y", "loss_y", "first_settled", "reseeks", "diverged", "parked"]


def _spec(tmp_path: Path, body: str = "", duration: float = 30.0) -> Path:
    path = tmp_path / "spec.yaml"
    path.write_text(f"base: {REALTIME}\nduration: {duration}\ndt: 0.02\n" + (body or
                    "set:\n  plant.noise_std: 0.004\ngrid:\n  controller.gamma: [4.0, 8.0]\n"
                    "  controller.k: [1.0, 2.0]\nseeds: 3\n"))
    return path


def _sweep(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "esc_ros.cli", "sweep", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def test_a_grid_over_seeds_writes_one_row_per_run_equal_to_the_run_alone(tmp_path):
    spec = _spec(tmp_path)
    out = tmp_path / "rows.csv"
    result = _sweep(spec, "-o", out)
    assert result.returncode == 0, result.stderr
    assert "sweep: [####################] 12/12 runs (100 %)" in result.stderr  # progress
    with open(out, newline="") as stream:
        assert next(csv.reader(stream)) == COLUMNS
    rows = _rows(out)
    assert [int(r["run"]) for r in rows] == list(range(12))
    # points in grid order, seeds innermost
    assert [(r["controller.gamma"], r["controller.k"], r["plant.seed"]) for r in rows[:4]] == \
        [("4.0", "1.0", "0"), ("4.0", "1.0", "1"), ("4.0", "1.0", "2"), ("4.0", "2.0", "0")]
    assert any(int(r["reseeks"]) >= 1 for r in rows)  # the optimum moved at 15 s
    for index in (0, 7, 11):  # sampled rows against esc_ros simulate of the same values
        recording = tmp_path / f"row{index}.mcap"
        alone = _sweep(spec, "--run", index, "--out", recording)
        assert alone.returncode == 0, alone.stderr
        run = read_run(recording)
        row = rows[index]
        assert float(row["theta_hat_final"]) == pytest.approx(
            run["/controller/theta_hat"].values[-1], abs=1e-9, rel=0)
        report = build_report(run, VerifyOptions())
        for column, band in (("t_5", "5%"), ("t_1", "1%"), ("t_0.1", "0.1%")):
            expected = report["settle_time"][band]
            assert (None if row[column] == "" else float(row[column])) == \
                (None if expected is None else pytest.approx(expected, abs=1e-9)), column
        # theta as sent, against theta* by hand (2.0, 2.8 from 11 s): the last step outside
        theta = run[topics.THETA]
        t = theta.t_ns / 1e9
        outside = np.nonzero(np.abs(theta.values - np.where(t >= 11.0, 2.8, 2.0))
                             > 0.01 * np.where(t >= 11.0, 2.8, 2.0))[0]
        by_hand = t[0] if not len(outside) else None if outside[-1] == len(t) - 1 else \
            t[outside[-1] + 1]
        assert (None if row["t_1_theta"] == "" else float(row["t_1_theta"])) == \
            (None if by_hand is None else pytest.approx(by_hand, abs=1e-9))
        # what theta gives away of y, by hand: J = 1 + 4 u - u^2 of u = theta - shift, J* = 5
        # (the theta sent at a sample is held over the step to the next: the step's time)
        loss = (5.0 - (1.0 + 4.0 * (u := theta.values - np.where(t >= 11.0, 0.8, 0.0)) - u * u))
        outside = np.nonzero(~(loss <= 0.001 * 5.0))[0]
        by_hand = t[0] if not len(outside) else None if outside[-1] == len(t) - 1 else \
            t[outside[-1] + 1]
        assert (None if row["t_loss_y"] == "" else float(row["t_loss_y"])) == \
            (None if by_hand is None else pytest.approx(by_hand, abs=1e-9))
        params = recording.with_suffix(".params.yaml")
        assert f"seed: {row['plant.seed']}" in params.read_text()
    summary = _rows(out.with_name("rows.summary.csv"))
    assert len(summary) == 4 and summary[0]["runs"] == "3"
    errors = sorted(float(r["error_final"]) for r in rows[:3])
    assert float(summary[0]["error_final_median"]) == errors[1]  # by hand: the middle one
    # a time never reached counts as later than any: inf, not NaN and not left out
    never = [r for r in rows[:3] if r["t_5"] == ""]
    assert len(never) == 3 and summary[0]["t_5_median"] == "inf"
    times = sorted(float(r["t_1"]) for r in rows[9:12])
    assert float(summary[3]["t_1_median"]) == times[1]
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_sweep_of_two_axes_on_a_quadratic_map_is_the_runs_alone(tmp_path):
    base = Path(__file__).parents[1] / "esc_ros" / "config" / "quadratic2_scheme2.yaml"
    spec = tmp_path / "two.yaml"
    spec.write_text(f"base: {base}\nduration: 400\ngrid:\n  controller.gamma: [50.0, 200.0]\n"
                    "seeds: 2\n")
    out = tmp_path / "two.csv"
    result = _sweep(spec, "-o", out)
    assert result.returncode == 0, result.stderr
    rows = _rows(out)
    assert len(rows) == 4
    recording = tmp_path / "row3.mcap"
    assert _sweep(spec, "--run", 3, "--out", recording).returncode == 0
    final = read_run(recording)["/controller/theta_hat"].values[-1]
    assert json.loads(rows[3]["theta_hat_final"]) == pytest.approx(final.tolist(), abs=1e-9)
    report = build_report(read_run(recording), VerifyOptions())
    assert float(rows[3]["error_final"]) == pytest.approx(report["final"]["error"], abs=1e-9)


def test_two_workers_give_the_rows_of_one(tmp_path):
    spec = _spec(tmp_path)
    one, two = tmp_path / "one.csv", tmp_path / "two.csv"
    assert _sweep(spec, "-o", one).returncode == 0
    result = _sweep(spec, "-o", two, "--workers", "2", "--chunk", "5")
    assert result.returncode == 0, result.stderr
    assert _rows(one) == _rows(two)


def test_a_killed_sweep_resumes_to_every_row_once_with_the_same_numbers(tmp_path):
    spec = _spec(tmp_path, "grid:\n  controller.gamma: [2.0, 4.0, 8.0, 16.0]\n"
                           "  controller.k: [1.0, 2.0, 3.0]\nseeds: 4\n", duration=75.0)
    whole, cut = tmp_path / "whole.csv", tmp_path / "cut.csv"
    assert _sweep(spec, "-o", whole, "--chunk", "4").returncode == 0
    sweep = subprocess.Popen([sys.executable, "-m", "esc_ros.cli", "sweep", str(spec), "-o",
                              str(cut), "--chunk", "4"], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (cut.exists() and 8 <= len(_rows(cut))):
        time.sleep(0.05)
    sweep.send_signal(signal.SIGKILL)
    sweep.wait()
    kept = len(_rows(cut))
    assert 0 < kept < 48, kept  # killed half-way, only whole rows in the file
    refused = _sweep(spec, "-o", cut)
    assert refused.returncode == 2 and "--resume" in refused.stderr
    resumed = _sweep(spec, "-o", cut, "--chunk", "4", "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert f"] {kept + 4}/48 runs" in resumed.stderr  # counted on from the rows kept
    assert _rows(cut) == _rows(whole)


def test_a_dask_cluster_gives_the_rows_of_local_workers(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = _spec(tmp_path)
    local, remote = tmp_path / "local.csv", tmp_path / "dask.csv"
    assert _sweep(spec, "-o", local, "--workers", "2").returncode == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        result = _sweep(spec, "-o", remote, "--dask", cluster.scheduler_address,
                        "--chunk", "4")
    assert result.returncode == 0, result.stderr
    assert _rows(local) == _rows(remote)


def test_random_draws_are_in_their_ranges_and_the_same_each_time(tmp_path):
    spec = _spec(tmp_path, "random:\n  n: 50\n  seed: 4\n  ranges:\n"
                           "    controller.k: [0.5, 4.0, log]\n    controller.gamma: [1, 9]\n")
    loaded, runs = load_spec(spec)
    again, runs_again = load_spec(spec)
    ks = [run.values["controller.k"] for run in runs]
    assert ks == [run.values["controller.k"] for run in runs_again]
    assert all(0.5 <= k <= 4.0 for k in ks) and len(set(ks)) == 50
    assert sum(k < 1.41 for k in ks) > 10  # log: the lower half of the decades gets its share
    assert all(1.0 <= run.values["controller.gamma"] <= 9.0 for run in runs)


BAD_SPECS = [
    ("grid:\n  controller.gama: [1.0]\n", "unknown controller parameter 'gama' (did you "
                                          "mean 'gamma'?)"),
    ("grid:\n  controller.gamma: []\n", "grid controller.gamma: give a non-empty list"),
    ("random:\n  n: 3\n  ranges:\n    controller.k: [2.0, 1.0]\n", "low = 2 > high = 1"),
    ("grid:\n  controller.gamma: [-1.0]\n", "parameter 'gamma' = -1.0 is out of range"),
    ("grid:\n  controller.gamma: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]\n  controller.k: [1, 2, 3, 4, "
     "5, 6, 7, 8, 9, 10]\nseeds: 1001\n", "100100 runs (100 points x 1001 seeds) is more than "
                                          "100000: give --yes"),
    ("grids:\n  controller.gamma: [1.0]\n", "unknown entry 'grids' (did you mean 'grid'?)"),
    ("set:\n  plant.seed: 3\n", "plant.seed is set by 'seeds'"),
    ("set:\n  controller.settle_amplitude: 0.02\n  controller.probe_interval: 100.0\n"
     "  controller.probe_amplitude: 0.05\n  controller.probe_tracking: true\n",
     "parameter 'controller.probe_tracking' = true: a sweep runs on the batch core"),
]


@pytest.mark.parametrize(("body", "message"), BAD_SPECS,
                         ids=["unknown", "empty", "low>high", "range", "too many", "key", "seed",
                              "tracking"])
def test_a_bad_spec_is_one_line_naming_it_and_exit_2(tmp_path, body, message):
    result = _sweep(_spec(tmp_path, body), "-o", tmp_path / "x.csv")
    assert result.returncode == 2
    assert result.stdout == "" and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert message in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.parametrize("option", ["--workers", "--chunk"])
def test_a_worker_or_chunk_count_below_one_is_refused(tmp_path, option):
    result = _sweep(_spec(tmp_path), "-o", tmp_path / "x.csv", option, "0")
    assert result.returncode == 2
    assert f"{option} 0 is out of range: must be >= 1" in result.stderr


def test_the_meta_file_ties_the_rows_to_their_spec(tmp_path):
    spec = _spec(tmp_path)
    out = tmp_path / "rows.csv"
    assert _sweep(spec, "-o", out).returncode == 0
    meta = json.loads(out.with_name("rows.csv.sweep.json").read_text())
    assert meta["runs"] == 12
    spec.write_text(spec.read_text().replace("seeds: 3", "seeds: 2"))
    result = _sweep(spec, "-o", out, "--resume")
    assert result.returncode == 2 and "made by another spec" in result.stderr



def test_the_readme_s_shipped_spec_is_found_from_any_folder(tmp_path, monkeypatch):
    """After a pip install there is no esc_ros/config folder where the user stands: the
    shipped spec, as the README spells it, and its shipped base come from the package."""
    monkeypatch.chdir(tmp_path)
    spec, runs = load_spec("esc_ros/config/sweeps/example1_scheme2.yaml")
    assert len(runs) == 3 * 3 * 32  # its grid of 3 x 3 over 32 seeds
    shipped = Path(__file__).resolve().parents[1] / "esc_ros" / "config"
    assert spec.base.read_bytes() == (shipped / "example1_scheme2.yaml").read_bytes()
