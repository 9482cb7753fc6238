"""Our discretized core against the paper's ODEs integrated by scipy, written here from the
paper (Sections 2-4), not from the core: where our numbers differ from the paper's figures,
this is what says they are right.

    plant (Section 4):  x1' = -x1 + x2,  x2' = x2 + u,  u = -x1 - 4 x2 + theta,
                        y = J(x1 + 3 x2),  theta = theta_hat + a sin(w t)
    scheme-2 (Fig. 2, eq. 13):  eta' = w_h (y - eta),  xi' = w_l ((y - eta) sin(w t) - xi),
                                theta_hat' = k xi,  a' = -lambda_2 a exp(-gamma_2 |xi|)
    classical (Section 2):  the same filters, xi' = w_l (a (y - eta) sin(w t) - xi),  a = a0
    Tan et al. (the paper's Remark):  theta_hat' = w delta y sin(w t),  a' = -w delta eps a
with k = w delta K', w_h = w delta w'_H, w_l = w delta w'_L, lambda = w delta eps lambda'.
The core holds theta over each 0.1 s sample (zero-order hold); the ODE does not, so the two
agree to the hold's effect, far inside the paper's claims.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import PAPER, example1_run, paper_run, shipped_config
from scipy.integrate import solve_ivp

from esc_ros.core import EscConfig, make_controller

W, EPS = 0.1, 0.1
COEFFICIENTS = {1: (10.0, 0.0, 5 / 6, 8 / 15, -1.0), 2: (-4.0, -3.0, 20.0, -1.0, -1.0)}
# Section 4's values: (delta, a0, theta_hat0, K', w'_H, w'_L, lambda', gamma, duration)
SCHEME2 = {1: (0.02, 1.0, -1.0, 15.0, 15.0, 5.0, 5.0, 8.0, 10000.0),
           2: (0.0075, 1.0, 4.0, 6.0, 6.0, 2.0, 2.0, 1.0, 15000.0)}


def _objective(example: int):
    c = COEFFICIENTS[example]
    return lambda z: c[0] + c[1] * z + c[2] * z * z + c[3] * z ** 3 + c[4] * z ** 4


def _scheme2_ode(example: int):
    delta, a0, theta_hat0, k_prime, w_h_prime, w_l_prime, lambda_prime, gamma, duration = \
        SCHEME2[example]
    k, w_h, w_l = W * delta * k_prime, W * delta * w_h_prime, W * delta * w_l_prime
    decay = W * delta * EPS * lambda_prime
    j = _objective(example)

    def rates(t, s):
        x1, x2, eta, xi, theta_hat, a = s
        dither = math.sin(W * t)
        y = j(x1 + 3.0 * x2)
        return [-x1 + x2, -x1 - 3.0 * x2 + theta_hat + a * dither, w_h * (y - eta),
                w_l * ((y - eta) * dither - xi), k * xi, -decay * a * math.exp(-gamma * abs(xi))]

    return solve_ivp(rates, (0.0, duration), [0.0, 0.0, 0.0, 0.0, theta_hat0, a0],
                     method="RK45", rtol=1e-9, atol=1e-11, max_step=0.5,
                     t_eval=np.arange(0.0, duration + 1e-9, 1.0))


def _settle(t: np.ndarray, theta_hat: np.ndarray, star: float, band: float) -> float:
    outside = np.nonzero(np.abs(theta_hat - star) > band * abs(star))[0]
    return float(t[outside[-1] + 1])


@pytest.mark.parametrize("example", [1, 2])
def test_scheme2_matches_the_papers_odes(example):
    ode = _scheme2_ode(example)
    assert ode.success
    ode_theta_hat, ode_amplitude = ode.y[4], ode.y[5]
    ours = paper_run(example, "scheme2")
    star = PAPER[example]["theta_star"]
    assert ours.theta_hat[-1] == pytest.approx(ode_theta_hat[-1], abs=1e-4)
    assert ours.amplitude[-1] == pytest.approx(ode_amplitude[-1], rel=0.01)
    # the 1 % settle time (where we differ from the paper's figure) is the ODE's to 0.5 %
    assert ours.settle_time(star, 0.01) == pytest.approx(
        _settle(ode.t, ode_theta_hat, star, 0.01), rel=0.005)


def test_tan_matches_its_ode():
    delta, duration = 0.02, 10000.0
    j = _objective(1)

    def rates(t, s):
        x1, x2, theta_hat, a = s
        y = j(x1 + 3.0 * x2)
        dither = math.sin(W * t)
        return [-x1 + x2, -x1 - 3.0 * x2 + theta_hat + a * dither, W * delta * y * dither,
                -W * delta * EPS * a]

    ode = solve_ivp(rates, (0.0, duration), [0.0, 0.0, -1.0, 1.0], method="RK45", rtol=1e-9,
                    atol=1e-11, max_step=0.5, t_eval=np.arange(0.0, duration + 1e-9, 1.0))
    ours = paper_run(1, "tan")
    # a(T) = exp(-w delta eps T) exactly; theta_hat keeps swinging by about delta J(theta*)
    assert ours.amplitude[-1] == pytest.approx(math.exp(-W * delta * EPS * duration), rel=1e-6)
    assert ode.y[3][-1] == pytest.approx(ours.amplitude[-1], rel=1e-6)
    window = ode.t >= duration - 2000.0
    assert ours.theta_hat[-1] == pytest.approx(ode.y[2][-1], abs=5e-3)
    assert np.ptp(ours.theta_hat[ours.last(2000.0)]) == pytest.approx(
        np.ptp(ode.y[2][window]), rel=0.02)


def test_classical_esc_below_unit_amplitude_matches_its_ode():
    """Classical ESC demodulates with the amplitude, c(a) = a (Section 2, step (c)); the
    paper's a0 = 1 cannot show that, so a0 = 0.5 here, the rest as Example-1's."""
    delta, a0, duration = 0.02, 0.5, 3000.0
    k, w_h, w_l = W * delta * 15.0, W * delta * 15.0, W * delta * 5.0
    j = _objective(1)

    def rates(t, s):
        x1, x2, eta, xi, theta_hat = s
        dither = math.sin(W * t)
        y = j(x1 + 3.0 * x2)
        return [-x1 + x2, -x1 - 3.0 * x2 + theta_hat + a0 * dither, w_h * (y - eta),
                w_l * (a0 * (y - eta) * dither - xi), k * xi]

    ode = solve_ivp(rates, (0.0, duration), [0.0, 0.0, 0.0, 0.0, -1.0], method="RK45",
                    rtol=1e-9, atol=1e-11, max_step=0.5,
                    t_eval=np.arange(0.0, duration + 1e-9, 1.0))
    ours = example1_run(make_controller(shipped_config("classical", a0=a0)), duration)
    whole_seconds = np.isclose(ours["t"], np.round(ours["t"]))
    path = ours["theta_hat"][whole_seconds]
    assert path == pytest.approx(ode.y[4][np.round(ours["t"][whole_seconds]).astype(int)],
                                 abs=2e-3)
    assert path[-1] == pytest.approx(ode.y[4][-1], abs=1e-4)
    assert np.all(ours["amplitude"] == a0)


def _kalman_bucy_halfway_time(a: float, slope_before: float, slope_after: float,
                              change_at: float, q: float = 0.01, r: float = 0.01,
                              p0: float = 1.0) -> float:
    """The continuous Kalman-Bucy filter of eq. (5), written here from the model:
        psi' = F psi + w,  y = H psi + v,  F = [[0, 1, 0], [-1, 0, 0], [0, 0, 0]] (w = 1),
        H = [a, 0, 1],  E[w w'] = q I,  E[v v'] = r  (densities),
        x' = F x + P H' (y - H x) / r,  P' = F P + P F' + q I - P H' H P / r,
    fed y = 5 + J' a sin t (theta_hat = 0, the dither alone), J' stepping at ``change_at``;
    returns the time after the step until |J'_hat| = hypot(x1, x2) first falls below the
    midpoint of the two slopes."""
    f = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    h = np.array([[a, 0.0, 1.0]])
    midpoint = 0.5 * (slope_before + slope_after)

    def rates(t, state):
        x, p = state[:3].reshape(3, 1), state[3:].reshape(3, 3)
        slope = slope_before if t < change_at else slope_after
        y = 5.0 + slope * a * math.sin(t)
        gain = p @ h.T / r
        dx = f @ x + gain * (y - (h @ x).item())
        dp = f @ p + p @ f.T + q * np.eye(3) - p @ h.T @ h @ p / r
        return np.concatenate([dx.ravel(), dp.ravel()])

    def crossed(t, state):
        return math.hypot(state[0], state[1]) - midpoint if t > change_at else 1.0

    crossed.terminal, crossed.direction = True, -1
    solution = solve_ivp(rates, (0.0, change_at + 60.0),
                         np.concatenate([np.zeros(3), (p0 * np.eye(3)).ravel()]),
                         max_step=0.01, rtol=1e-8, atol=1e-10, events=crossed)
    assert solution.t_events[0].size, "the Kalman-Bucy estimate never followed the step"
    return float(solution.t_events[0][0]) - change_at


def test_scheme1_estimator_follows_a_slope_change_as_the_kalman_bucy_filter_does():
    """The sampled filter's tracking speed against the continuous filter it converges to
    (kalman.py: Qd and r / dt). A wrong measurement noise (r or r dt instead of r / dt) or
    process noise changes the halfway time by seconds; the sampling adds at most a step."""
    reference = _kalman_bucy_halfway_time(0.2, 0.7, 0.3, 200.0)
    for dt in (0.2, 0.1, 0.02):
        controller = make_controller(EscConfig(scheme="scheme1", omega=1.0, k=1e-9,
                                               omega_h=0.5, omega_l=0.5, decay_rate=1e-9,
                                               a0=0.2))
        halfway = None
        for k in range(int(260 / dt)):
            t = dt * k
            controller.step(t, 5.0 + (0.7 if t < 200.0 else 0.3) * controller.state.theta)
            if t >= 200.0 and controller.state.gradient_estimate < 0.5:
                halfway = t - 200.0
                break
        assert halfway == pytest.approx(reference, abs=dt + 0.05), (dt, halfway, reference)
