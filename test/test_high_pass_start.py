"""Where the high-pass filter starts, on a real plant whose y is far from 0.

* ``eta0_first_y``: eta(t0) = y(t0), so y - eta starts at 0 instead of at y (the paper's
  eta0 = 0 stays the default).
* A new search started by a drop in y (supervisor, beyond the paper) heads for the new optimum
  from its first sample: the high-pass restarts at the level the drop revealed, not at the
  settled level the drop made stale (which fed y - eta ~ -drop into the demodulator and ran
  theta_hat toward -theta first: 26 % of the move the wrong way on this plant before)."""

from __future__ import annotations

from pathlib import Path

import pytest

from esc_ros.core import EscConfig, make_controller
from esc_ros.params import node_params

PARAMS = Path(__file__).parent / "data" / "realtime_reseek.yaml"
DT, MOVED_AT = 0.02, 15.0


def _map(centre: float):
    """J = 10 - (theta - centre)^2: held at the old optimum 2, a move by 2 drops y by 40 %."""
    return lambda theta: 10.0 - (theta - centre) ** 2


def _new_search(move: float, goal: str = "maximize"):
    """Settle at the optimum 2, move it by ``move`` at 15 s; returns (controller, y of the
    sample that started the new search, theta_hat over the 6 s after it)."""
    sign = 1.0 if goal == "maximize" else -1.0
    config = EscConfig.from_params({**node_params(PARAMS, "controller"), "theta_hat0": 1.5,
                                    "goal": goal})
    controller = make_controller(config)
    before, after = _map(2.0), _map(2.0 + move)
    k, started, path, y = 0, None, [], 0.0
    while k < 4000:
        k += 1
        t = k * DT
        y = sign * (after if t >= MOVED_AT else before)(controller.state.theta)
        controller.step(t, y)
        if started is None and t > MOVED_AT and controller.phase == "seeking":
            started = (controller.state.eta, controller.state.xi, y)
        if started is not None:
            path.append(controller.state.theta_hat)
            if len(path) == round(6.0 / DT):
                return started, path
    raise AssertionError("no new search within 80 s")


@pytest.mark.parametrize("move", [2.0, -2.0], ids=["optimum up", "optimum down"])
def test_a_new_search_after_a_40_percent_drop_moves_toward_the_new_optimum_at_once(move):
    (eta, xi, y), path = _new_search(move)
    assert y == pytest.approx(0.6 * 10.0, rel=0.05)  # the drop that started it: ~40 %
    assert (eta, xi) == (y, 0.0)  # restarted at the sample that showed the drop
    start = path[0]
    wrong_way = max(0.0, max(-(value - start) * (move / abs(move)) for value in path))
    assert wrong_way <= 0.01 * abs(move), wrong_way  # was 0.52 = 26 % of the move
    assert abs(path[-1] - (2.0 + move)) < abs(path[-1] - 2.0)  # on its way there


def test_minimizing_restarts_the_high_pass_at_the_goal_signed_level():
    (eta, _xi, y), path = _new_search(2.0, goal="minimize")
    assert eta == -y  # y is the minimized output: the filters run on -y
    assert min(path) >= path[0] - 0.02


def _first_period(first_y: bool, offset: float = 170.0):
    """theta_hat over the first dither period on J = offset - (theta - 2)^2, and the eta
    after the first sample."""
    config = EscConfig.from_params({**node_params(PARAMS, "controller"),
                                    "settle_amplitude": 0.0, "eta0_first_y": first_y})
    controller = make_controller(config)
    path, eta_first = [], None
    for k in range(1, round(2 * 3.14159 / 6.0 / DT) + 1):
        controller.step(k * DT, offset - (controller.state.theta - 2.0) ** 2)
        eta_first = controller.state.eta if eta_first is None else eta_first
        path.append(controller.state.theta_hat)
    return eta_first, path


def test_eta0_first_y_starts_the_high_pass_at_the_first_sample():
    eta, path = _first_period(first_y=True)
    assert eta == 170.0 - (0.5 - 2.0) ** 2  # y(t0) at theta(t0) = theta_hat0 = 0.5
    paper_eta, paper_path = _first_period(first_y=False)
    assert paper_eta == 0.0  # the paper's eta0
    # without the transient of size y the first period moves theta_hat as on a map near 0:
    # toward the optimum 2, and far less than the 170-sized transient throws it
    transient = max(abs(value - 0.5) for value in paper_path)
    eta_near, path_near = _first_period(first_y=True, offset=0.0)
    assert path == pytest.approx(path_near, abs=1e-9)  # the offset no longer matters
    assert max(abs(value - 0.5) for value in path) < 0.05 * transient
