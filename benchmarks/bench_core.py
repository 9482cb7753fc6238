"""Core benchmark: us/step of each scheme, and offline simulate against a scalar-Python loop.

Prints figures, asserts nothing. The baseline is scheme-2 written out by hand as a plain
scalar loop (the fastest pure-Python form of the same equations), measured in the same run,
so the ratio says what the package's structure costs. Goals: scheme-2 within 3x of the loop,
scheme-1 under 4 s per 100 000 steps.
"""

from __future__ import annotations

import math
import os
import tempfile
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS stays on this machine

from esc_ros.cli import main as esc_ros_main  # noqa: E402
from esc_ros.core import EscConfig, make_controller  # noqa: E402
from esc_ros.params import node_params, shipped_params_file  # noqa: E402
from plant_sim import example_objective  # noqa: E402

STEPS = 100_000
DT = 0.1


def controller_us_per_step(scheme: str) -> float:
    config = EscConfig.from_params(node_params(shipped_params_file(1, scheme), "controller"))
    controller = make_controller(config)
    j = example_objective(1)
    ys = [j(-1.0 + 0.5 * math.sin(0.01 * k)) for k in range(STEPS)]
    started = time.perf_counter()
    for k in range(STEPS):
        controller.step(k * DT, ys[k])
    return (time.perf_counter() - started) / STEPS * 1e6


def scalar_scheme2_us_per_step() -> float:
    """Scheme-2 of eq. (13) hand-unrolled: the same exact discretization, no objects."""
    w, wh, wl, k, lam, gamma = 0.1, 0.03, 0.01, 0.03, 0.001, 8.0
    j = example_objective(1)
    ys = [j(-1.0 + 0.5 * math.sin(0.01 * n)) for n in range(STEPS)]
    eta = xi = 0.0
    theta_hat, a = -1.0, 1.0
    gh, gl = -math.expm1(-wh * DT), -math.expm1(-wl * DT)
    il = gl / wl
    started = time.perf_counter()
    for n in range(1, STEPS):
        y = ys[n]
        tau = n * DT
        eta += gh * (y - eta)
        u = (y - eta) * math.sin(w * tau)
        theta_hat += k * (xi * il + u * (DT - il))
        xi += gl * (u - xi)
        a *= math.exp(-lam * math.exp(-gamma * abs(xi)) * DT)
        theta = theta_hat + a * math.sin(w * tau)
    elapsed = time.perf_counter() - started
    assert math.isfinite(theta)
    return elapsed / STEPS * 1e6


def simulate_wall_time(scheme: str) -> float:
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        esc_ros_main(["simulate", "--example", "1", "--scheme", scheme, "--out",
                      os.path.join(folder, "run.mcap")])
        return time.perf_counter() - started


def collect() -> list[tuple[str, str, str, str]]:
    """Rows (what, figure, ratio to the baseline of this run, goal)."""
    baseline = scalar_scheme2_us_per_step()
    rows = [("scalar-Python scheme-2 loop (baseline)", f"{baseline:.2f} us/step", "1.00x", "")]
    for scheme in ("scheme2", "classical", "tan", "scheme1"):
        us = controller_us_per_step(scheme)
        figure = f"{us:.2f} us/step"
        goal = "within 3x" if scheme == "scheme2" else ""
        if scheme == "scheme1":
            figure += f" ({us * 1e5 / 1e6:.2f} s per 100 000 steps)"
            goal = "< 4 s per 100 000 steps"
        rows.append((f"core step(), {scheme}", figure, f"{us / baseline:.2f}x", goal))
    for scheme in ("scheme2", "scheme1"):
        wall = simulate_wall_time(scheme)
        rows.append((f"esc_ros simulate, 10 000 s Example-1 {scheme}, recorded",
                     f"{wall:.1f} s wall", f"{wall * 1e6 / 100_001 / baseline:.1f}x", ""))
    return rows


def main() -> None:
    for row in collect():
        print(" | ".join(row))
