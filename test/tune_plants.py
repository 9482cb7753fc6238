"""Three plants whose scales are nothing like the paper's, nor like each other's, for the tune's
acceptance tests (test_tuning.py, test_tune_live.py):

* ``heater``: a slow thermal process on the lockstep plant: theta a heater power in % over
  1-100, y an efficiency figure of about 0.3-8, a 20 s lag behind a 5 s dead time, sampled
  every 0.5 s, noise 0.5 % of y.
* ``tracker``: a solar panel's power against its voltage on the realtime plant at 100 Hz:
  theta 0-45 V, y up to 600 W, a 10 ms lag, noise 0.5 % of y; the map falls steeply past the
  maximum-power voltage (the cubic term), an asymmetric map with a steep side.
* ``valve``: a valve opening 0.2-1.2 against a flow of up to 1000 units, a 0.5 s lag, sampled
  every 50 ms on the lockstep plant, noise 0.1 % of y.

Each has the tune's settings (range, start, budget), the move of its optimum for the re-find
check, and the best gains found by hand (``HAND``, see there).

And plants unlike those, from real processes, for test_tune_unseen.py and test_tune_live.py:
``Chemostat`` (a culture that washes out past a dilution rate), ``CoolingTower`` (a fan
whose power answers at once and whose saving comes minutes later), ``CULTURE`` (a culture's
pH against its growth rate, the cardinal pH model behind a 30 s lag and an 8 s dead time: a
slow plant with a steep side), and maps no polynomial fits behind two lags (``LaggedMap``):
``pv_power`` (a PV module's exponential knee; ``KNEE`` as a live plant's map table) and
``haldane_growth`` (substrate inhibition: a sharp rise, then a long flat decline).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _polynomial(peak: float, centre: float, curvature: float, cubic: float = 0.0) -> list:
    """Ascending coefficients of peak - curvature (x - c)^2 - cubic (x - c)^3."""
    x = np.polynomial.Polynomial([-centre, 1.0])
    return [float(c) for c in (peak - curvature * x**2 - cubic * x**3).coef]


@dataclass(frozen=True)
class TunePlant:
    name: str
    plant: dict  # the plant node's parameters
    theta_min: float
    theta_max: float
    theta_start: float
    max_duration: float
    shift: float  # the optimum's move for the re-find check
    theta_star: float
    hand_gains: tuple[float, float, float, float] = ()  # omega, a0, k, decay_rate: HAND

    @property
    def hand(self) -> dict:
        """The best gains found by hand (scripts/hand_tuning.py: a grid search on the true
        plant from three starts, 32 seeds each) as a controller's parameters."""
        omega, a0, k, decay_rate = self.hand_gains
        return {"scheme": "scheme2", "omega": omega, "omega_h": omega / 5,
                "omega_l": omega / 5, "a0": a0, "k": k, "decay_rate": decay_rate,
                "gamma": 0.0, "settle_amplitude": a0 / 4, "eta0_first_y": True,
                "theta_min": self.theta_min, "theta_max": self.theta_max}

    @property
    def y_star(self) -> float:
        return float(np.polynomial.Polynomial(self.plant["polynomial"])(self.theta_star))


PLANTS = {
    "heater": TunePlant(
        "heater", {"model": "static_map", "polynomial": _polynomial(8.0, 63.0, 0.002),
                   "lag_tau": 20.0, "dead_time": 5.0, "dt": 0.5, "noise_std": 0.04,
                   "seed": 2, "mode": "lockstep"},
        1.0, 100.0, 30.0, 1500.0, shift=-15.0, theta_star=63.0,
        hand_gains=(0.052473313442946284, 29.7, 0.17667782304022317, 0.0013118328360736571)),
    "tracker": TunePlant(
        "tracker", {"model": "static_map", "polynomial": _polynomial(600.0, 30.0, 0.8, 0.02),
                    "lag_tau": 0.01, "dt": 0.01, "noise_std": 3.0, "seed": 4,
                    "mode": "realtime"},
        0.0, 45.0, 10.0, 20.0, shift=-5.0, theta_star=30.0,
        hand_gains=(25.0, 9.0, 0.6944444444444445, 0.625)),
    "valve": TunePlant(
        "valve", {"model": "static_map", "polynomial": _polynomial(1000.0, 0.8, 2000.0),
                  "lag_tau": 0.5, "dt": 0.05, "noise_std": 1.0, "seed": 6,
                  "mode": "lockstep"},
        0.2, 1.2, 0.5, 120.0, shift=-0.15, theta_star=0.8,
        hand_gains=(3.0, 0.3, 0.001, 0.0375)),
}


def run_experiment(plant: TunePlant, **settings):
    """The experiment on the plant in lockstep (each y answered before the plant steps)."""
    from esc_ros.tuning.experiment import ExperimentSettings
    from plant_sim.config import PlantConfig

    config = PlantConfig.from_params({**plant.plant, "x0": [plant.theta_start]})
    experiment_settings = ExperimentSettings(
        settings.pop("theta_min", plant.theta_min), settings.pop("theta_max", plant.theta_max),
        settings.pop("theta_start", plant.theta_start), settings.pop("goal", "maximize"),
        settings.pop("max_duration", plant.max_duration), settings.pop("y_floor", None))
    assert not settings, settings
    return experiment_on(config.build(), config.dt, experiment_settings)


def experiment_on(model, dt: float, settings):
    """The experiment with ``settings`` on ``model`` (``output()``, ``step(theta, dt)``,
    each with ``.y``), stepped every dt s in lockstep."""
    from esc_ros.tuning.driver import run_experiment

    return run_experiment(model, dt, settings)[0]


def time_to_1_percent(plant: TunePlant, gains: dict, duration: float, seeds: int = 8) -> float:
    """The 95th percentile over ``seeds`` noise seeds of the time from which theta_hat stays
    within 1 % of theta* (inf if a run never does): the controller of ``gains`` from where
    the plant was before the tune, at rest there, in one batch."""
    from esc_ros.sweep.runner import run_chunk

    controller = {k: v for k, v in gains.items() if k != "use_sim_time"}
    controller["theta_hat0"] = plant.theta_start
    rows = run_chunk([(seed, controller, {**plant.plant, "x0": [plant.theta_start],
                                          "seed": seed, "duration": duration,
                                          "mode": "lockstep"}) for seed in range(seeds)])
    times = [math.inf if row["t_1"] is None else row["t_1"] for row in rows]
    return float(np.percentile(times, 95, method="inverted_cdf"))


@dataclass
class ControllerRun:
    """A controller run from the tuned file's parameters: the optimum moves at ``moved_at``."""

    t: np.ndarray
    theta_hat: np.ndarray
    theta: np.ndarray
    y: np.ndarray
    settled: np.ndarray
    moved_at: float

    def time_to(self, band: float, target: float, start: float = 0.0,
                end: float = np.inf) -> float:
        """From when (counted from ``start``) theta_hat stays within band x |target| of target
        until ``end``; inf if it is not there at the end."""
        window = (self.t >= start) & (self.t < end)
        t, theta_hat = self.t[window], self.theta_hat[window]
        outside = np.nonzero(np.abs(theta_hat - target) > band * abs(target))[0]
        if not len(outside):
            return 0.0
        if outside[-1] == len(t) - 1:
            return np.inf
        return float(t[outside[-1] + 1] - start)


def run_controller(plant: TunePlant, params: dict, moved_at: float,
                   shift: float | None = None, seed: int = 11) -> ControllerRun:
    """The tuned controller (the params file's values) on the plant, which starts at rest
    where the tune left it and moves its optimum by ``shift`` at ``moved_at``."""
    from plant_sim.config import PlantConfig

    config = PlantConfig.from_params({
        **plant.plant, "x0": [params["theta_hat0"]], "seed": seed, "shift_at": moved_at,
        "shift": plant.shift if shift is None else shift})
    return controller_run(config.build(), config.dt, params, moved_at)


def controller_run(model, dt: float, params: dict, moved_at: float) -> ControllerRun:
    """The params file's controller on ``model`` (``output()``, ``step(theta, dt)``) for
    2 x ``moved_at`` s, stepped every dt s."""
    from esc_ros.core import EscConfig, make_controller
    from esc_ros.offline.loop import run, step_times

    controller_params = {k: v for k, v in params.items() if k != "use_sim_time"}
    rows = []
    run(make_controller(EscConfig.from_params(controller_params)), model,
        step_times(dt, 2.0 * moved_at),
        lambda s: rows.append((s.t_ns / 1e9, s.signals.theta_hat, s.signals.theta,
                               s.plant.y, s.signals.phase != "seeking")))
    t, theta_hat, theta, y, settled = np.array(rows).T
    return ControllerRun(t, theta_hat, theta, y, settled.astype(bool), moved_at)


@dataclass
class _Output:
    y: float


class Chemostat:
    """A continuous culture (a chemostat with Monod kinetics; e.g. Bailey & Ollis,
    *Biochemical Engineering Fundamentals*, ch. 9): theta is the dilution rate D (1/h), y
    the biomass productivity D X (g/L/h), measured with 1 % noise. Per hour

        X' = (mu(S) - D) X,   S' = D (S_in - S) - mu(S) X / Y,   mu(S) = mu_max S / (K + S)

    with mu_max 0.5 1/h, K 0.2 g/L, S_in 10 g/L, Y 0.5. A step up in D raises y at once (X
    has not changed yet), then X washes out toward its new steady state over hours, so y
    sinks: the fast gain and the steady gain differ in sign past the optimum. The steady
    productivity peaks at D* = 0.4300 1/h (1.886 g/L/h); past D_crit = mu_max S_in / (K +
    S_in) = 0.4902 1/h the culture washes out (X -> 0, y -> 0) and recovers at the slow
    rate mu - D once D is lowered. The slow time scale is 15 min at D = 0.3, 2.2 h at D*
    and grows without bound toward D_crit. From ``shift_at`` (s) mu_max is ``mu_factor``
    times as large (a cooler culture, an inhibitor): D* and D_crit move in proportion. Time
    in s (the tune's), state from the steady state at ``theta0``."""

    K, S_IN, YIELD = 0.2, 10.0, 0.5
    D_STAR, D_CRIT = 0.42998, 0.5 * 10.0 / 10.2

    def __init__(self, theta0: float, noise: float = 0.01, seed: int = 3,
                 shift_at: float = math.inf, mu_factor: float = 1.0) -> None:
        self.mu_max = 0.5
        self.s = self.K * theta0 / (self.mu_max - theta0)
        self.x = self.YIELD * (self.S_IN - self.s)
        self.d = theta0
        self.noise = noise
        self.random = np.random.default_rng(seed)
        self.t, self.shift_at, self.mu_factor = 0.0, shift_at, mu_factor

    def steady_productivity(self, d: float, mu_max: float = 0.5) -> float:
        if d >= mu_max * self.S_IN / (self.K + self.S_IN):
            return 0.0
        s = self.K * d / (mu_max - d)
        return max(d * self.YIELD * (self.S_IN - s), 0.0)

    def optimum(self, mu_max: float) -> float:
        """D* for mu_max, from the steady productivity on a dense grid."""
        grid = np.linspace(0.01, mu_max, 200_001)
        return float(grid[np.argmax([self.steady_productivity(d, mu_max) for d in grid])])

    def _rates(self, x: float, s: float, d: float) -> tuple[float, float]:
        mu = self.mu_max * s / (self.K + s)
        return (mu - d) * x, d * (self.S_IN - s) - mu * x / self.YIELD

    def output(self) -> _Output:
        y = self.d * self.x
        return _Output(y * (1.0 + self.noise * float(self.random.standard_normal())))

    def step(self, theta: float, dt: float) -> _Output:
        """theta held for dt s (RK4 in steps of at most 0.05 h)."""
        self.d = float(theta)
        self.t += dt
        if self.t > self.shift_at:
            self.mu_max = 0.5 * self.mu_factor
        hours = dt / 3600.0
        n = max(1, math.ceil(hours / 0.05))
        h = hours / n
        for _ in range(n):
            x, s = self.x, self.s
            k1 = self._rates(x, s, self.d)
            k2 = self._rates(x + h / 2 * k1[0], s + h / 2 * k1[1], self.d)
            k3 = self._rates(x + h / 2 * k2[0], s + h / 2 * k2[1], self.d)
            k4 = self._rates(x + h * k3[0], s + h * k3[1], self.d)
            self.x = max(x + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]), 0.0)
            self.s = max(s + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]), 0.0)
        return self.output()


class LaggedMap:
    """y = f(z2) + noise: a static map f that is no polynomial behind a dead time D and two
    first-order lags in series (z1' = (theta(t - D) - z1) / tau1, z2' = (z1 - z2) / tau2,
    exact for a held theta: plant_sim.plants.second_lag). From ``shift_at`` on the map is
    f(theta - shift): its optimum moves by ``shift``. ``output()`` and ``step(theta, dt)``
    as plant_sim's plants, so ``experiment_on`` and ``esc_ros.offline.loop.run`` drive it."""

    def __init__(self, steady, theta0: float, tau1: float, tau2: float, dead_time: float,
                 noise_std: float, seed: int = 3, shift_at: float = math.inf,
                 shift: float = 0.0) -> None:
        self.steady = steady
        self.z1 = self.z2 = float(theta0)
        self.tau1, self.tau2, self.dead_time = tau1, tau2, dead_time
        self.noise_std, self.random = noise_std, np.random.default_rng(seed)
        self.shift_at, self.shift = shift_at, shift
        self.t = 0.0
        self.pending: list[tuple[float, float]] = []  # (arrives at, theta) behind the dead time
        self.u = float(theta0)

    def _map(self, z: float) -> float:
        return float(self.steady(z - (self.shift if self.t >= self.shift_at else 0.0)))

    def output(self) -> _Output:
        return _Output(self._map(self.z2) + self.noise_std * float(self.random.standard_normal()))

    def _advance(self, span: float) -> None:
        from plant_sim.plants import second_lag

        if span <= 0.0:
            return
        self.z2 = float(second_lag(self.z2, self.z1, self.u, span, self.tau1, self.tau2))
        self.z1 = self.u + (self.z1 - self.u) * math.exp(-span / self.tau1)

    def step(self, theta: float, dt: float) -> _Output:
        self.pending.append((self.t + self.dead_time, float(theta)))
        end, now = self.t + dt, self.t
        while self.pending and self.pending[0][0] < end:
            arrives, value = self.pending.pop(0)
            self._advance(max(arrives, now) - now)
            now, self.u = max(arrives, now), value
        self._advance(end - now)
        self.t = end
        return self.output()


class CoolingTower:
    """A chilled-water plant's power against its cooling tower's fan speed (theta, 0.2-1 of
    full speed; y in kW, to minimize), the process extremum seeking runs on in Li, Li & Seem
    2010 (*HVAC&R Research* 16(4)): the fan's power follows the fan law, 30 kW s^3, and
    answers at once (a 10 s drive ramp), while the chiller's 300 kW rises 3 % per K of the
    condenser water's temperature, which settles to T_wb + 12 / (1 + 2 s) K (more air, a
    closer approach to the wet bulb) only through the basin's and the loop's thermal lag of
    300 s. So a step up in speed raises y at once and lowers it minutes later: the fast and
    the steady gradient differ in sign below the optimum, s* = 0.6649 (310.17 kW). Noise
    1 kW."""

    FAN, CHILLER, TAU_WATER, TAU_FAN = 30.0, 300.0, 300.0, 10.0
    S_STAR = 0.66493

    def __init__(self, s0: float, noise: float = 1.0, seed: int = 3) -> None:
        self.s, self.water = s0, self.steady_water(s0)
        self.noise, self.random = noise, np.random.default_rng(seed)

    @staticmethod
    def steady_water(s: float) -> float:
        return 20.0 + 12.0 / (1.0 + 2.0 * s)

    def power(self, s: float, water: float) -> float:
        return self.CHILLER * (1.0 + 0.03 * (water - 25.0)) + self.FAN * s ** 3

    def steady(self, s: float) -> float:
        return self.power(s, self.steady_water(s))

    def output(self) -> _Output:
        return _Output(self.power(self.s, self.water) +
                       self.noise * float(self.random.standard_normal()))

    def step(self, theta: float, dt: float) -> _Output:
        """theta held for dt s: the drive's lag exact, the water's in ten steps of dt / 10,
        each toward the temperature the speed at its start settles to."""
        h = dt / 10.0
        for _ in range(10):
            self.s = theta + (self.s - theta) * math.exp(-h / self.TAU_FAN)
            target = self.steady_water(self.s)
            self.water = target + (self.water - target) * math.exp(-h / self.TAU_WATER)
        return self.output()


def pv_power(volts: float) -> float:
    """A 200 W PV module's power (W) at its terminal voltage (V): the single-diode model
    without resistances, I = Isc - I0 (exp(V / (a Ns Vt)) - 1), with the Kyocera KC200GT's
    datasheet figures (Villalva, Gazoli & Ruppert 2009, IEEE Trans. Power Electron. 24(5)):
    Isc 8.21 A, Voc 32.9 V, 54 cells, ideality a = 1.3, at 25 C (Vt = 25.69 mV). Power climbs
    nearly linearly with V, then collapses steeply past the maximum power point (the diode's
    exponential knee)."""
    thermal = 1.3 * 54 * 0.025693
    saturation = 8.21 / math.expm1(32.9 / thermal)
    return volts * (8.21 - saturation * math.expm1(volts / thermal))


def haldane_growth(substrate: float) -> float:
    """The specific growth rate (1/h) of phenol-degrading Pseudomonas putida on its substrate
    (mg/L), Haldane-Andrews kinetics mu = mu_max S / (Ks + S + S^2 / Ki) with mu_max 0.57 1/h,
    Ks 2.2 mg/L, Ki 245 mg/L (within the ranges reported for P. putida on phenol, e.g.
    Kumar, Kumar & Kumar 2005, Biochem. Eng. J. 22): a sharp rise to the optimum at
    sqrt(Ks Ki) = 23.2 mg/L, then a long, flat decline (substrate inhibition)."""
    return 0.57 * substrate / (2.2 + substrate + substrate * substrate / 245.0)


def cardinal_ph_growth(ph: float) -> float:
    """The specific growth rate (1/h) of a culture at a pH, the cardinal pH model of Rosso,
    Lobry, Bajard & Flandrois 1995 (*Appl. Environ. Microbiol.* 61(2)):
    mu = mu_opt (pH - pH_min)(pH - pH_max) / ((pH - pH_min)(pH - pH_max) - (pH - pH_opt)^2),
    with mu_opt 0.8 1/h, pH_min 4.0, pH_opt 7.0, pH_max 7.5 (an E. coli-like strain): a slow
    rise from the acid side, a fall three times as steep past the optimum, and no growth at
    all past pH_max."""
    low, best, high = 4.0, 7.0, 7.5
    if not low < ph < high:
        return 0.0
    product = (ph - low) * (ph - high)
    return 0.8 * product / (product - (ph - best) ** 2)


def _table(function, grid) -> list[float]:
    """``function`` as plant_sim's map_table: (theta, y) pairs at the thetas of ``grid``."""
    return [float(v) for pair in zip(grid, (function(x) for x in grid), strict=True)
            for v in pair]


def loss_times(t: np.ndarray, theta: np.ndarray, function, y_star: float, shift: float,
               moved_at: float) -> tuple[float, float]:
    """From when the loss of y that theta gives away (``function`` the true map, past the
    lag; from ``moved_at`` on moved by ``shift``) stays within 0.1 % of y*: before the move
    (counted from the first t), and after it (counted from the move); inf if not at the
    end."""
    moved = t >= moved_at
    loss = y_star - np.array([function(x - (shift if m else 0.0))
                              for x, m in zip(theta, moved, strict=True)])
    times = []
    for window, start in ((~moved, float(t[0])), (moved, moved_at)):
        times_in, inside = t[window], loss[window] <= 1e-3 * y_star
        outside = np.nonzero(~inside)[0]
        times.append(math.inf if len(outside) and outside[-1] == len(times_in) - 1 else
                     0.0 if not len(outside) else float(times_in[outside[-1] + 1] - start))
    return times[0], times[1]


# The knee as a live plant: the PV module's map as a table behind its two lags at 50 Hz on the
# lockstep plant; the optimum moves by 15 % of theta* (the MPP voltage falls as the cells
# warm). Not in PLANTS: it has no hand grid (the knee's offline tests: test_tune_unseen.py).
KNEE = TunePlant(
    "knee", {"model": "static_map", "map_table": _table(pv_power, np.linspace(0.0, 33.0, 166)),
             "lag_tau": 0.02,
             "lag_tau2": 0.01, "dt": 0.02, "noise_std": 1.0, "seed": 5, "mode": "lockstep"},
    0.0, 32.0, 15.0, 60.0, shift=-4.18, theta_star=27.8)

# A culture's pH set point against its growth rate (cardinal_ph_growth) as the off-gas
# analyser reports it: the pH loop and the culture's response a 30 s lag, the gas line to the
# analyser an 8 s dead time, a sample a second, noise 0.5 % of y; the optimum moves by 15 %
# of the range (0.29 pH: the strain's optimum shifts as the culture ages). Not in PLANTS (an
# unseen plant: test_tune_unseen.py), with a hand grid of its own (scripts/hand_tuning.py).
CULTURE = TunePlant(
    "culture", {"model": "static_map",
                "map_table": _table(cardinal_ph_growth, np.linspace(4.0, 8.0, 401)),
                "lag_tau": 30.0, "dead_time": 8.0, "dt": 1.0, "noise_std": 0.004, "seed": 7,
                "mode": "lockstep"},
    5.5, 7.45, 6.2, 3000.0, shift=-0.29, theta_star=7.0,
    hand_gains=(0.02290882430099538, 0.39000000000000007, 0.031408355748484586,
                0.0005727206075248845))

# The flat decline as a live plant: haldane_growth as a table (knots every 0.25 mg/L up to 60,
# where it rises and turns, then every 2) behind 50 + 5 ms lags at 100 Hz; its optimum moves
# up by 15 % (3.5 mg/L). The design aims for the output: what is checked is the loss of y.
FLAT = TunePlant(
    "flat", {"model": "static_map", "map_table": _table(haldane_growth, np.concatenate(
        [np.arange(0.0, 60.0, 0.25), np.arange(60.0, 311.0, 2.0)])), "lag_tau": 0.05,
        "lag_tau2": 0.005, "dt": 0.01, "noise_std": 0.001, "seed": 8, "mode": "lockstep"},
    1.0, 300.0, 100.0, 60.0, shift=3.48, theta_star=23.22)
