"""Run a sweep's runs in batches on any ``concurrent.futures.Executor`` and keep the rows.

Runs that can share a batch (the same scheme, number of axes, decay_coupling, plant model, dt
and duration) are cut into chunks; each chunk is one ``run_chunk`` call, a pure function of
plain data, so a process pool and a Dask cluster (``distributed.Client.get_executor()``) run
it alike: the scheduling is theirs. After every finished chunk the CSV is rewritten whole
and atomically (a temporary file renamed over it), so a sweep killed at any moment leaves
complete rows only, and ``resume`` runs just the missing ones.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from collections.abc import Iterable
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from pathlib import Path

import numpy as np

from esc_ros.core import EscConfig
from esc_ros.core.batch import BatchEsc
from esc_ros.files import write_atomically
from esc_ros.offline.loop import run_batch, step_times
from esc_ros.sweep.outcome import METRICS, Outcome
from esc_ros.sweep.spec import Run, Spec
from plant_sim.batch import BatchPlant
from plant_sim.config import PlantConfig

CHUNK = 2048  # runs per batch at most: past this the per-run cost hardly falls
Entry = tuple[int, dict, dict]  # (run index, controller parameters, plant parameters)


def _each_once(build, params: list[dict]) -> list:
    """``build`` of every parameter set, each distinct set built (and validated) once: the
    runs of one point differ only in their noise seed, and a tune's verification repeats
    one controller for 32 seeds."""
    by_key: dict[str, object] = {}
    by_object: dict[int, object] = {}  # a dict shared by many runs (its seeds) is keyed once
    for values in params:
        if id(values) not in by_object:
            key = json.dumps(values, sort_keys=True)
            if key not in by_key:
                by_key[key] = build(values)
            by_object[id(values)] = by_key[key]
    return [by_object[id(values)] for values in params]


def run_chunk(entries: list[Entry]) -> list[dict]:
    """The rows of one batch of runs (plain data in, plain data out: any worker runs it)."""
    configs = _each_once(EscConfig.from_params, [controller for _, controller, _ in entries])
    plants = _each_once(PlantConfig.from_params, [plant for _, _, plant in entries])
    controller = BatchEsc(configs)
    plant = BatchPlant(plants, [config.sign for config in configs])
    times_ns = list(step_times(plants[0].dt, plants[0].duration))
    outcome = Outcome(controller, plant, np.array(times_ns) / 1e9)
    with np.errstate(all="ignore"):  # a diverging run is measured, not reported per step
        run_batch(controller, plant, iter(times_ns), outcome)
    return [{"run": index, **row} for (index, _, _), row in zip(entries, outcome.rows(),
                                                                strict=True)]


def _batch_key(controller: dict, plant: dict) -> tuple:
    return (controller.get("scheme"), len(np.atleast_1d(controller.get("omega", 0.0))),
            controller.get("decay_coupling"), plant.get("model"), plant.get("dt"),
            plant.get("duration"))


def chunks(spec: Spec, runs: Iterable[Run], size: int) -> list[list[Entry]]:
    groups: dict[tuple, list[Entry]] = {}
    for run in runs:
        controller, plant = spec.params(run)
        groups.setdefault(_batch_key(controller, plant), []).append((run.index, controller,
                                                                     plant))
    return [group[start:start + size] for group in groups.values()
            for start in range(0, len(group), size)]


class InlineExecutor(Executor):
    """``--workers 1``: each chunk in this process, when it is submitted."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as error:  # noqa: BLE001 (handed to the caller, as a pool does)
            future.set_exception(error)
        return future


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return repr(value)
    return json.dumps(value) if isinstance(value, (list, dict)) else str(value)


def write_rows(path: Path, columns: list[str], runs: dict[int, Run], rows: dict[int, dict]):
    header = ["run", *columns, *METRICS]

    def write(stream) -> None:
        writer = csv.writer(stream)
        writer.writerow(header)
        for index in sorted(rows):
            values = runs[index].values
            writer.writerow([index, *(_cell(values.get(c)) for c in columns),
                             *(_cell(rows[index][m]) for m in METRICS)])

    write_atomically(path, write)


def read_rows(path: Path) -> dict[int, dict[str, str]]:
    with open(path, newline="") as stream:
        return {int(row["run"]): row for row in csv.DictReader(stream)}


def meta_path(output: Path) -> Path:
    return output.with_name(output.name + ".sweep.json")


BAR = 20  # characters of the progress bar


class Progress:
    """``sweep: [##########..........] 2048/4096 runs (50 %), 171 runs/s, 1.7e+07
    loop-steps/s, about 12 s left``, at every finished batch."""

    def __init__(self, total: int, done: int, steps_per_run: int, stream=sys.stderr) -> None:
        self.total, self.done, self.steps = total, done, steps_per_run
        self._start, self._started_with, self._stream = time.monotonic(), done, stream

    def __call__(self, finished: int) -> None:
        self.done += finished
        elapsed = max(time.monotonic() - self._start, 1e-9)
        rate = (self.done - self._started_with) / elapsed
        left = (self.total - self.done) / rate if rate else math.inf
        filled = round(BAR * self.done / self.total)
        print(f"sweep: [{'#' * filled}{'.' * (BAR - filled)}] {self.done}/{self.total} runs "
              f"({100 * self.done / self.total:.0f} %), {rate:.0f} runs/s, "
              f"{rate * self.steps:.2g} loop-steps/s, about {left:.0f} s left",
              file=self._stream, flush=True)


def run_sweep(spec: Spec, runs: list[Run], output: Path, executor: Executor,
              resume: bool = False, overwrite: bool = False, chunk: int | None = None,
              workers: int = 1, progress_stream=sys.stderr) -> dict[int, dict]:
    """Every run's row in ``output`` (CSV); returns {run: row} of the runs done here and
    before (the rows read back as text when resumed)."""
    meta = meta_path(output)
    digest = spec.digest()
    rows: dict[int, dict] = {}
    if output.exists():
        if resume:
            known = json.loads(meta.read_text()) if meta.exists() else {}
            if known.get("digest") != digest:
                raise ValueError(f"{output}: made by another spec or base file (or not by a "
                                 "sweep); start it again without --resume")
            rows = {index: {m: row[m] for m in METRICS} for index, row in
                    read_rows(output).items()}
        elif not overwrite:
            raise ValueError(f"{output} exists: --resume to go on with it, --overwrite to "
                             "start again")
    output.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(meta, lambda stream: json.dump({"digest": digest, "runs": len(runs),
                                                     "spec": str(spec.path)}, stream))
    by_index = {run.index: run for run in runs}
    pending = [run for run in runs if run.index not in rows]
    size = chunk or max(1, min(CHUNK, math.ceil(len(pending) / max(workers, 1))))
    progress = Progress(len(runs), len(rows), round(spec.duration / spec.dt) + 1,
                        progress_stream)
    # a few batches in flight per worker, the next submitted as one finishes: each finished
    # batch is on disk before more are started (an inline executor runs one at a time)
    tasks = iter(chunks(spec, pending, size))
    running: set[Future] = set()
    while True:
        for task in tasks:
            running.add(executor.submit(run_chunk, task))
            if len(running) >= 2 * workers:
                break
        if not running:
            break
        done, running = wait(running, return_when=FIRST_COMPLETED)
        for future in done:
            finished = future.result()
            rows.update({row["run"]: row for row in finished})
            write_rows(output, spec.columns, by_index, rows)
            progress(len(finished))
    if not pending:
        write_rows(output, spec.columns, by_index, rows)
    return rows
