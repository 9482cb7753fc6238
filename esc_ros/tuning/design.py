"""Every controller parameter from the plant model, each by a stated rule (the why is here).

The averaged ESC loop near the optimum (Krstic and Wang; the paper's Section 3): with the
dither a sin(w t) passing the plant's lag (gain |G|, phase phi_p = atan(w tau) + w D) and the
high-pass (gain |H|, phase lead phi_h = atan(w_h / w)), the demodulated, low-passed signal is

    xi ~ c(a) (a / 2) c_loop J'(theta_hat),   c_loop = |G| |H| cos(phi_p - phi_h),

(c(a) = 1 in the proposed schemes, a in classical ESC, eqs. (12)-(15)), so theta_hat' = k xi
converges at the rate r = k c(a) a c_loop |J''| / 2 near theta*. The rules, in order:

* ``omega``: the largest frequency at which the plant's phase lag is PHASE_BUDGET (time-scale
  separation: the plant looks static to the dither), and at most 2 pi / (SAMPLES_PER_PERIOD
  Ts) so a period has enough samples; lower where the noise asks for a slower loop than that
  (the a0 rule below at its largest a0, solved for the rate).
* ``omega_h`` = ``omega_l`` = omega / FILTER_RATIO: the high-pass takes out y's level, the
  low-pass the dither's 2 w ripple, both well below w.
* ``a0``: A0_SHARE of the range, or more if the noise needs it (theta_hat's noise within the
  1 % band / SNR, see below); no more than MAX_A0_SHARE of the range, LIMIT_SHARE of the way
  to the nearer limit, and keeps the dither's +-2 a0 where |J''| stays within
  CURVATURE_SPREAD x its value at theta* (away from a steep side).
* ``k``: for the rate r = w_l / RATE_RATIO: slower than the low-pass, so averaging holds.
* ``decay_rate`` = r / DECAY_RATIO: theta_hat moves r / lambda = DECAY_RATIO time constants
  while the amplitude decays, which leaves exp(-DECAY_RATIO) of the initial error.
* ``gamma``: exp(-gamma m) = exp(-BRAKE_EXPONENT) at the gradient measure m of an error of
  BRAKE_BAND x the 1 % band: the decay is braked while theta_hat is far (after a move of the
  optimum), and decays freely near theta*; capped so the noise of m alone brakes it little.
* ``settle_amplitude`` = a0 / SETTLE_RATIO: once settled the dither stops and theta is
  kept at theta_hat; settling soon keeps theta_hat from wandering as the amplitude (and with it the
  pull toward theta*) falls while the noise does not.
* ``reseek_drop``: the loss of y at twice the 1 % band (a smaller move of theta* is inside
  the band anyway). ``level_window`` = LEVEL_PERIODS dither periods and ``reseek_sigmas`` =
  RESEEK_SIGMAS: the drop is measured from the best settled level, the running maximum of a
  noisy level, which rises like sqrt(2 ln N) of its standard deviations over N windows
  (about 4.3 over 10^4): 10 leaves room for days settled.
* **the aim**: theta within 1 % of theta* (the band above), unless the map is flat near its
  top: keeping theta that close would need a loop more than FLAT_SLOWDOWN x slower than the
  plant's lag allows (the noise rule), while y does not show the difference (the band where
  the loss of y stays within LOSS_BAND of abs(y*), sqrt(2 LOSS_BAND abs(y*) / abs(J'')), is
  wider). Then the design aims for the output: every rule above takes that band instead,
  and the verification scores the time to it (``aim`` "output").
* ``theta_hat0`` = the model's optimum, ``theta_min``/``theta_max`` = the range it was fitted
  over, ``eta0_first_y`` (the high-pass starts at the plant's level, not at 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from esc_common.parameters import out_of_range
from esc_ros.core.parameters import SCHEMES
from esc_ros.sweep.outcome import LOSS_BAND
from esc_ros.tuning.identify import PlantModel

PHASE_BUDGET = math.radians(45.0)
SAMPLES_PER_PERIOD = 16
FILTER_RATIO = 5.0
RATE_RATIO = 2.0
A0_SHARE = 0.05
MAX_A0_SHARE = 0.25
LIMIT_SHARE = 0.8  # of the way from theta* to a limit: the dither stays inside
CURVATURE_SPREAD = 3.0
SNR = 4.0
DECAY_RATIO = 8.0
BRAKE_BAND = 5.0
BRAKE_EXPONENT = 3.0
NOISE_HOLD = 0.3  # gamma times the noise of the measure stays below this
SETTLE_RATIO = 4.0
RESEEK_SIGMAS = 10.0
LEVEL_PERIODS = 4.0
BAND = 0.01
FLAT_SLOWDOWN = 4.0
MOVE = 0.15  # of the range: the moves of the optimum the design is made for (and verified)


@dataclass(frozen=True)
class Rule:
    name: str
    value: object
    rule: str


@dataclass
class Design:
    """The controller's parameters with the rule behind each; ``notes`` say where a rule had
    to give way (noise too high for the range, a lag too slow for the sample rate...)."""

    scheme: str
    rules: list[Rule] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    rate: float = math.nan  # r, 1/s
    loop_gain: float = math.nan  # c_loop
    band: float = math.nan  # the band the rules hold theta_hat to (theta units)
    # "theta": within 1 % of theta*; "output": the loss of y within LOSS_BAND (a flat top)
    aim: str = "theta"

    def set(self, name: str, value, rule: str) -> None:
        self.rules = [r for r in self.rules if r.name != name] + [Rule(name, value, rule)]

    def params(self) -> dict:
        return {rule.name: rule.value for rule in self.rules}

    def get(self, name: str):
        return self.params()[name]


def phase_lag(omega: float, tau: float, dead_time: float, tau2: float = 0.0) -> float:
    """phi_p at omega (rad) of the model's lag: one or two first-order lags and a dead time."""
    return math.atan(omega * tau) + math.atan(omega * tau2) + omega * dead_time


def dither_frequency(tau: float, dead_time: float, sample_period: float,
                     tau2: float = 0.0) -> float:
    """The omega rule (module docstring): phi_p(omega) = PHASE_BUDGET by bisection (phi_p
    rises with omega), capped by the sample rate."""
    cap = 2.0 * math.pi / (SAMPLES_PER_PERIOD * sample_period)
    if phase_lag(cap, tau, dead_time, tau2) <= PHASE_BUDGET:
        return cap
    low, high = 0.0, cap
    for _ in range(200):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if phase_lag(middle, tau, dead_time, tau2) < \
            PHASE_BUDGET else (low, middle)
    return 0.5 * (low + high)


def loop_gain(omega: float, omega_h: float, tau: float, dead_time: float,
              high_pass: bool = True, tau2: float = 0.0) -> float:
    """c_loop = |G| |H| cos(phi_p - phi_h) (module docstring)."""
    plant = 1.0 / (math.hypot(1.0, omega * tau) * math.hypot(1.0, omega * tau2))
    lead = math.atan(omega_h / omega) if high_pass else 0.0
    filter_gain = omega / math.hypot(omega, omega_h) if high_pass else 1.0
    return plant * filter_gain * math.cos(phase_lag(omega, tau, dead_time, tau2) - lead)


def band(model: PlantModel) -> float:
    """The 1 % band in theta units the design holds: of |theta*| after a move of MOVE of the
    range toward 0 (the tightest band the controller must keep once the optimum moves), or
    of a tenth of the range when that is near 0 (where 1 % of theta* would ask for more than
    any noise allows)."""
    moved = min(abs(model.theta_best + side * MOVE * model.width) for side in (-1.0, 1.0))
    return BAND * max(min(abs(model.theta_best), moved), 0.1 * model.width)


def output_band(model: PlantModel) -> float:
    """The distance from theta* at which the loss of y reaches LOSS_BAND of abs(y*), on the
    local quadratic: 0.5 abs(J'') e^2 = LOSS_BAND abs(y*)."""
    return math.sqrt(2.0 * LOSS_BAND * abs(model.y_best) / max(model.curvature, 1e-300))


def _steep_limit(model: PlantModel, a_max: float) -> float:
    """The largest a <= a_max with |J''| over theta* +- 2a within CURVATURE_SPREAD x its
    value at theta*."""
    a = a_max
    for _ in range(60):
        low = max(model.theta_min, model.theta_best - 2.0 * a)
        high = min(model.theta_max, model.theta_best + 2.0 * a)
        points = [low + (high - low) * i / 40.0 for i in range(41)]
        if max(model.curvature_at(x) for x in points) <= CURVATURE_SPREAD * model.curvature:
            return a
        a *= 0.8
    return a


def design(model: PlantModel, scheme: str = "scheme2", omega_cap: float = math.inf) -> Design:
    """The rules (module docstring); ``omega_cap``: the highest dither the plant was seen to
    follow (the dither test, check.py), below the rules' own."""
    if scheme not in SCHEMES:
        raise ValueError(out_of_range("scheme", scheme, f"one of {', '.join(SCHEMES)}"))
    d = Design(scheme)
    d.set("scheme", scheme, "chosen (tune's scheme parameter)")
    d.set("goal", model.goal, "as the experiment")
    ts = model.sample_period
    filtered = scheme != "tan"
    ratio = FILTER_RATIO * RATE_RATIO  # r = w_l / RATE_RATIO = w / ratio (tan: the same)
    e1 = band(model)
    curvature = max(model.curvature, 1e-300)
    to_limit = min(model.theta_best - model.theta_min, model.theta_max - model.theta_best)
    a_most = _steep_limit(model, min(MAX_A0_SHARE * model.width,
                                     LIMIT_SHARE * to_limit if to_limit > 0 else math.inf))
    lag = (model.tau, model.dead_time)
    omega = dither_frequency(*lag, ts, model.tau2)
    lag_deg = math.degrees(phase_lag(omega, *lag, model.tau2))
    second = f" + atan(w tau2), tau2 = {model.tau2:.3g} s" if model.tau2 else ""
    omega_rule = (f"plant phase lag atan(w tau) + w D{second} = {lag_deg:.0f} deg at w (tau = "
                  f"{model.tau:.3g} s, D = {model.dead_time:.3g} s), w <= 2 pi / "
                  f"({SAMPLES_PER_PERIOD} Ts), Ts = {ts:.3g} s")
    c_loop = loop_gain(omega, omega / FILTER_RATIO, *lag, filtered, model.tau2)

    def allowed_rate(band_: float) -> float:
        """The a0 rule below solved for the rate, at the largest a0 allowed: a faster loop
        would let theta_hat's noise out of the band / SNR."""
        return (band_ * a_most * c_loop * curvature / (SNR * model.noise_std)) ** 2 / (
            ts * SETTLE_RATIO) if model.noise_std > 0 else math.inf

    noise_rate = allowed_rate(e1)
    flat_band = output_band(model)
    if noise_rate < omega / ratio / FLAT_SLOWDOWN and flat_band > e1:
        d.aim = "output"
        d.notes.append(
            f"the map is flat near its top: keeping theta within 1 % of theta* (+-{e1:.3g}) "
            f"against the noise would take a loop {omega / ratio / noise_rate:.3g}x slower "
            "than the plant's lag allows, while y is within "
            f"{100 * LOSS_BAND:g} % of y* over +-{flat_band:.3g}: the design aims for the "
            "output (that band), not for an exact theta")
        e1 = flat_band
        noise_rate = allowed_rate(e1)
    band_name = "1 % band" if d.aim == "theta" else "output band"
    if noise_rate < omega / ratio:
        omega = noise_rate * ratio
        c_loop = loop_gain(omega, omega / FILTER_RATIO, *lag, filtered, model.tau2)
        omega_rule = (f"{ratio:g} x the rate the noise allows ({noise_rate:.3g} 1/s: theta_hat"
                      f"'s noise within the {band_name} / {SNR:g} at a0 = {a_most:.3g}), below "
                      f"the lag's limit ({omega_rule})")
        d.notes.append(f"the noise ({model.noise_std:.3g}) sets the pace: the loop runs at "
                       f"{noise_rate:.3g} 1/s, slower than the plant's lag allows, so that "
                       f"theta_hat stays within the {band_name}")
    if omega > omega_cap:
        omega_rule = (f"lowered to the dither the plant was seen to follow (the dither test), "
                      f"from {omega:.4g} ({omega_rule})")
        omega = omega_cap
        c_loop = loop_gain(omega, omega / FILTER_RATIO, *lag, filtered, model.tau2)
    d.set("omega", omega, omega_rule)
    d.band = e1
    corner = omega / FILTER_RATIO
    if filtered:
        d.set("omega_h", corner, f"omega / {FILTER_RATIO:g}: the high-pass removes the level")
        d.set("omega_l", corner, f"omega / {FILTER_RATIO:g}: the low-pass removes the 2 w "
              "ripple")
    d.loop_gain = c_loop
    rate = omega / ratio
    d.rate = rate
    # (y - eta) sin(w t) carries the noise as white noise of density sigma^2 Ts / 2, which
    # theta_hat' = -r theta_hat + k n integrates to a standard deviation k sigma sqrt(Ts /
    # (4 r)) = sigma sqrt(r Ts) / (a0 c_loop |J''|) (k from the rate rule below). r falls
    # with the amplitude while k n does not, so the variance grows as 1 / a until the loop
    # settles at a0 / SETTLE_RATIO: a0 keeps the standard deviation there below the band / SNR
    a_snr = SNR * model.noise_std * math.sqrt(rate * ts * SETTLE_RATIO) / (
        c_loop * curvature * e1)
    xi_noise = model.noise_std * math.sqrt(0.5 * corner * ts / 2.0)  # the low-passed noise
    candidates = {"share": A0_SHARE * model.width, "noise": a_snr}
    wanted = max(candidates, key=candidates.get)
    bounds = {"most": MAX_A0_SHARE * model.width,
              "limit": LIMIT_SHARE * to_limit if to_limit > 0 else math.inf}
    bound = min(bounds, key=bounds.get)
    a0 = min(candidates[wanted], bounds[bound])
    steep = _steep_limit(model, a0)
    why = {"share": f"{A0_SHARE:g} of the range",
           "noise": f"holds theta_hat's noise to the {band_name} / {SNR:g}"}[wanted]
    if steep < a0:
        a0, why = steep, (f"keeps abs(J'') over theta* +- 2 a0 within {CURVATURE_SPREAD:g}x "
                          "its value at theta* (the map's steep side)")
    elif a0 < candidates[wanted]:
        why = {"most": f"at most {MAX_A0_SHARE:g} of the range",
               "limit": f"{LIMIT_SHARE:g} of the way from theta* to the nearer limit"}[bound]
    if a_snr > a0:
        d.notes.append(f"the noise ({model.noise_std:.3g}) asks for a0 >= {a_snr:.3g} to hold "
                       f"theta_hat within the {band_name} / {SNR:g}, more than {a0:.3g} ({why}): "
                       "theta_hat will wander more")
    spread = model.noise_std * math.sqrt(rate * ts * SETTLE_RATIO) / (a0 * c_loop * curvature)
    d.set("a0", a0, why + f"; theta_hat's noise when it settles {spread:.3g} = "
          f"{spread / e1:.2f} x the {band_name}")
    signal = a0 if scheme != "classical" else a0 * a0
    k = 2.0 * rate / (signal * c_loop * curvature)
    d.set("k", k, f"convergence rate r = k {'a0^2' if scheme == 'classical' else 'a0'} "
          f"c_loop abs(J'') / 2 = {rate:.3g} 1/s ({'w_l' if filtered else 'w / 5'} / "
          f"{RATE_RATIO:g}), c_loop = {c_loop:.3f}, abs(J''(theta*)) = {curvature:.4g}")
    if scheme != "classical":
        d.set("decay_rate", rate / DECAY_RATIO, f"r / {DECAY_RATIO:g}: theta_hat moves "
              f"{DECAY_RATIO:g} time constants while the amplitude decays")
        d.set("settle_amplitude", a0 / SETTLE_RATIO, f"a0 / {SETTLE_RATIO:g}: the search is "
              "over, the dither stops")
        if d.aim == "theta":
            d.set("reseek_drop", 0.5 * curvature * (2.0 * e1) ** 2,
                  "the loss of y at twice the 1 % band: theta* moved out of it")
        else:  # the goal is the loss itself: a move that costs more than it is seen
            d.set("reseek_drop", LOSS_BAND * abs(model.y_best),
                  f"the output band's loss, {100 * LOSS_BAND:g} % of abs(y*): the goal")
        d.set("level_window", LEVEL_PERIODS * 2.0 * math.pi / omega, f"{LEVEL_PERIODS:g} "
              "dither periods: the settled level's filter")
        d.set("reseek_sigmas", RESEEK_SIGMAS, f"{RESEEK_SIGMAS:g} std of the settled level, "
              "which the best level's running maximum rises by sqrt(2 ln N)")
    e_hold = BRAKE_BAND * e1
    if scheme == "scheme2":
        measure = 0.5 * a0 * curvature * e_hold * c_loop  # |xi| at e_hold
        gamma, why = BRAKE_EXPONENT / measure, ""
        if gamma * xi_noise > NOISE_HOLD:
            gamma, why = NOISE_HOLD / xi_noise, f" (capped: gamma x xi noise <= {NOISE_HOLD})"
        d.set("gamma", gamma, f"gamma abs(xi) = {BRAKE_EXPONENT:g} at {BRAKE_BAND:g}x the 1 % "
              f"band, abs(xi) = a0 abs(J'') e c_loop / 2{why}")
    elif scheme == "scheme1":
        d.set("gamma", BRAKE_EXPONENT / (curvature * e_hold), f"gamma abs(J') = "
              f"{BRAKE_EXPONENT:g} at {BRAKE_BAND:g}x the {band_name}")
        r_density = max(model.noise_std ** 2 * ts, 1e-12)
        gradient_q = (curvature * e_hold) ** 2 * rate
        d.set("kalman_r", r_density, "the measured noise as a density: sigma^2 Ts")
        d.set("kalman_q", [gradient_q, gradient_q, (curvature * e_hold ** 2) ** 2 * rate +
                           r_density * rate],
              "J' and J change by abs(J'') e and abs(J'') e^2 per convergence time constant")
        d.set("kalman_p0", max(model.y_best ** 2, (curvature * model.width) ** 2),
              "covers J(theta*)^2 and the gradient over the range")
    d.set("theta_hat0", model.theta_best, "the model's optimum (where the experiment ended)")
    d.set("theta_min", model.theta_min, "the range the map was measured over")
    d.set("theta_max", model.theta_max, "the range the map was measured over")
    if filtered:
        d.set("eta0_first_y", True, "the high-pass starts at the plant's level")
    return d
