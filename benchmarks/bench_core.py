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

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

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


def main() -> None:
    baseline = scalar_scheme2_us_per_step()
    print(f"{'what':44s} {'us/step':>9s} {'x scalar loop':>14s}")
    print(f"{'scalar-Python scheme-2 loop (baseline)':44s} {baseline:9.2f} {1.0:14.2f}")
    for scheme in ("scheme2", "classical", "tan", "scheme1"):
        us = controller_us_per_step(scheme)
        print(f"{'controller.step ' + scheme:44s} {us:9.2f} {us / baseline:14.2f}"
              + (f"   ({us * 1e5 / 1e6:.2f} s per 100 000 steps)" if scheme == "scheme1" else ""))
    for scheme in ("scheme2", "scheme1"):
        wall = simulate_wall_time(scheme)
        print(f"esc_ros simulate Example-1 {scheme}, 10 000 s (100 001 steps, recorded): "
              f"{wall:.1f} s wall")


if __name__ == "__main__":
    main()
