"""Batch benchmark: many loops in one array step against one loop at a time, and a sweep.

Prints figures, asserts nothing. Config-steps per second are loops x steps per second of
wall time, controller and plant together (Example-1 with noise 0.05), on one core. The
baselines, measured in the same run: the single-loop core (``make_controller`` on
``PlantConfig.build()``, stepped by ``simulation.run``) and a numpy floor: scheme-2 and the
Example-1 plant written out by hand on arrays of the batch's size, no objects, in-place
updates, one configuration for all loops, noise from a seeded stream per run as the batch
plants draw it (in blocks, in place). Goals (the batch issue): scheme-2 and scheme-1
batched at >= 15x their single loop, the batch within 1.5x of the floor, the live one-loop
step <= 10 us, a sweep of 4 096 runs x 100 000 steps within 60 s with --workers 2.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS stays on this machine

from esc_ros.core import EscConfig, make_controller  # noqa: E402
from esc_ros.core.batch import BatchEsc  # noqa: E402
from esc_ros.offline.loop import run, run_batch, step_times  # noqa: E402
from esc_ros.params import node_params, shipped_params_file  # noqa: E402
from plant_sim.batch import BatchPlant  # noqa: E402
from plant_sim.config import PlantConfig  # noqa: E402
from plant_sim.plants import example_transition  # noqa: E402

LOOPS = 4096
NOISE = {"noise_std": 0.05}


def _configs(scheme: str, loops: int) -> tuple[list[EscConfig], list[PlantConfig]]:
    path = shipped_params_file(1, scheme)
    config = EscConfig.from_params(node_params(path, "controller"))
    plant = node_params(path, "plant")
    return [config] * loops, [PlantConfig.from_params({**plant, **NOISE, "seed": s})
                              for s in range(loops)]


def single_steps_per_s(scheme: str, steps: int) -> float:
    (config,), (plant,) = _configs(scheme, 1)
    controller, model = make_controller(config), plant.build()  # outside: filterpy's import
    started = time.perf_counter()
    run(controller, model, step_times(0.1, (steps - 1) * 0.1))
    return steps / (time.perf_counter() - started)


def batch_steps_per_s(scheme: str, loops: int, steps: int) -> float:
    configs, plants = _configs(scheme, loops)
    controller, plant = BatchEsc(configs), BatchPlant(plants)
    started = time.perf_counter()
    run_batch(controller, plant, step_times(0.1, (steps - 1) * 0.1))
    return loops * steps / (time.perf_counter() - started)


def numpy_floor_steps_per_s(loops: int, steps: int) -> float:
    """Scheme-2 (eq. 13) and the Example-1 plant by hand on arrays of ``loops``."""
    w, wh, wl, k, lam, gamma, dt = 0.1, 0.03, 0.01, 0.03, 0.001, 8.0, 0.1
    c0, c1, c2, c3, c4 = 10.0, 0.0, 5.0 / 6.0, 8.0 / 15.0, -1.0
    (p11, p12, p21, p22), (g1, g2) = example_transition(dt)
    generators = [np.random.default_rng(seed) for seed in range(loops)]  # a stream per run
    block = np.empty((loops, 1024))
    x1, x2, eta, xi = (np.zeros(loops) for _ in range(4))
    theta_hat, a = np.full(loops, -1.0), np.ones(loops)
    gh, gl = -math.expm1(-wh * dt), -math.expm1(-wl * dt)
    il = gl / wl
    started = time.perf_counter()
    for n in range(steps):
        if n % 1024 == 0:
            for row, generator in zip(block, generators, strict=True):
                generator.standard_normal(out=row)
            block *= 0.05
        v = x1 + 3.0 * x2
        y = (((c4 * v + c3) * v + c2) * v + c1) * v + c0 + block[:, n % 1024]
        sine = math.sin(w * n * dt)
        eta += gh * (y - eta)
        u = (y - eta) * sine
        theta_hat += k * (xi * il + u * (dt - il))
        xi += gl * (u - xi)
        a *= np.exp(-lam * np.exp(-gamma * np.abs(xi)) * dt)
        theta = theta_hat + a * sine
        x1, x2 = p11 * x1 + p12 * x2 + g1 * theta, p21 * x1 + p22 * x2 + g2 * theta
    elapsed = time.perf_counter() - started
    assert np.all(np.isfinite(theta_hat))
    return loops * steps / elapsed


def live_step_us(steps: int = 100_000) -> float:
    (config,), _ = _configs("scheme2", 1)
    controller = make_controller(config)
    started = time.perf_counter()
    for k in range(steps):
        controller.step(k * 0.1, 10.0 - 0.1 * math.sin(0.01 * k))
    return (time.perf_counter() - started) / steps * 1e6


def sweep_wall_s(runs: int = 4096, steps: int = 100_000, workers: int = 2) -> float:
    with tempfile.TemporaryDirectory() as folder:
        spec = Path(folder) / "sweep.yaml"
        base = shipped_params_file(1, "scheme2")
        spec.write_text(f"base: {base}\nduration: {(steps - 1) * 0.1}\ndt: 0.1\n"
                        f"set:\n  plant.noise_std: 0.05\nseeds: {runs}\n")
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "esc_ros.cli", "sweep", str(spec), "-o",
                        str(Path(folder) / "rows.csv"), "--workers", str(workers)],
                       check=True, capture_output=True)
        return time.perf_counter() - started


def collect() -> list[tuple[str, str, str, str]]:
    rows = []
    for scheme, steps, batch_steps in (("scheme2", 20_000, 2_000), ("scheme1", 5_000, 300)):
        single = single_steps_per_s(scheme, steps)
        rows.append((f"single-loop core + plant, {scheme} (baseline)",
                     f"{single:,.0f} config-steps/s", "1.00x", ""))
        batch = batch_steps_per_s(scheme, LOOPS, batch_steps)
        rows.append((f"batch of {LOOPS} loops, {scheme}", f"{batch:,.0f} config-steps/s",
                     f"{batch / single:.1f}x", ">= 15x"))
        if scheme == "scheme2":
            floor = numpy_floor_steps_per_s(LOOPS, batch_steps)
            rows.append((f"numpy floor: scheme-2 + plant by hand on {LOOPS} loops",
                         f"{floor:,.0f} config-steps/s", f"batch at {floor / batch:.2f}x of "
                         "its time", "batch within 1.5x"))
    rows.append(("live step (one loop, scheme-2)", f"{live_step_us():.2f} us/step", "",
                 "<= 10 us"))
    wall = sweep_wall_s()
    rows.append(("esc_ros sweep: 4 096 runs x 100 000 steps, --workers 2", f"{wall:.1f} s wall",
                 f"{4096 * 100_000 / wall:,.0f} config-steps/s", "<= 60 s"))
    return rows


def main() -> None:
    for row in collect():
        print(" | ".join(row))


if __name__ == "__main__":
    main()
