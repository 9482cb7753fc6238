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

import numpy as np

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS stays on this machine

from esc_ros.cli import main as esc_ros_main  # noqa: E402
from esc_ros.core import EscConfig, make_controller  # noqa: E402
from esc_ros.core.axes import propose_frequencies  # noqa: E402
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


def axes_us_per_step(scheme: str, n: int, steps: int = 20_000) -> float:
    """step() with n axes (frequencies from propose_frequencies) on a quadratic map's y."""
    omegas = propose_frequencies(n, 1.0)
    params = {"scheme": scheme, "omega": omegas if n > 1 else omegas[0], "k": 1.0,
              "a0": 0.1, "decay_rate": 0.002, "gamma": 10.0}
    if scheme != "tan":
        params.update(omega_h=0.2, omega_l=0.5 * (omegas[1] - omegas[0]) if n > 1 else 0.1)
    if scheme == "classical":
        params.pop("gamma")
    controller = make_controller(EscConfig.from_params(params))
    ys = [1.0 - 0.5 * math.sin(0.01 * k) ** 2 for k in range(steps)]
    started = time.perf_counter()
    for k in range(steps):
        controller.step(k * DT, ys[k])
    return (time.perf_counter() - started) / steps * 1e6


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


def numpy_floor_us_per_step(n: int, steps: int = 20_000) -> float:
    """Scheme-2 with n axes hand-unrolled on numpy arrays, no objects: the fewest numpy calls
    the equations need (about a dozen a step), so what any numpy form of the vector path
    costs at least. axes_us_per_step's settings and y."""
    omega = np.array(propose_frequencies(n, 1.0))
    k, wh, wl, lam, gamma = 1.0, 0.2, 0.5 * (omega[1] - omega[0]), 0.002, 10.0
    ys = [1.0 - 0.5 * math.sin(0.01 * i) ** 2 for i in range(steps)]
    eta = 0.0
    xi, theta_hat, a = np.zeros(n), np.zeros(n), np.full(n, 0.1)
    gh, gl = -math.expm1(-wh * DT), -math.expm1(-wl * DT)
    il = gl / wl
    started = time.perf_counter()
    for i in range(1, steps):
        y = ys[i]
        sine = np.sin(omega * (i * DT))
        eta += gh * (y - eta)
        u = (y - eta) * sine
        theta_hat += k * il * xi + k * (DT - il) * u
        xi += gl * (u - xi)
        a *= math.exp(-lam * math.exp(-gamma * math.sqrt(xi @ xi)) * DT)
        theta = theta_hat + a * sine
    elapsed = time.perf_counter() - started
    assert np.all(np.isfinite(theta))
    return elapsed / steps * 1e6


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
    one_axis = {}
    for scheme in ("scheme2", "classical", "tan", "scheme1"):
        one = one_axis[scheme] = axes_us_per_step(scheme, 1)
        for n in (1, 2, 4, 8):
            us = one if n == 1 else axes_us_per_step(scheme, n)
            rows.append((f"core step(), {scheme}, {n} axes", f"{us:.2f} us/step",
                         f"{us / one:.2f}x of 1 axis", ""))
    floor = numpy_floor_us_per_step(8)
    rows.append(("numpy floor: scheme-2 hand-unrolled on arrays, 8 axes, no objects",
                 f"{floor:.2f} us/step", f"{floor / one_axis['scheme2']:.2f}x of scheme2's 1 axis",
                 ""))
    for scheme in ("scheme2", "scheme1"):
        wall = simulate_wall_time(scheme)
        rows.append((f"esc_ros simulate, 10 000 s Example-1 {scheme}, recorded",
                     f"{wall:.1f} s wall", f"{wall * 1e6 / 100_001 / baseline:.1f}x", ""))
    return rows


def main() -> None:
    for row in collect():
        print(" | ".join(row))
