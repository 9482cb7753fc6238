"""The controller's parameter table (esc_common.parameters says what a table generates).

The schemes' parameters, each declared once: type, default, range, live or not, the schemes
that use it, per axis or not, and how a batch of loops takes it (core/batch.py).
"""

from __future__ import annotations

import math

from esc_common.parameters import Parameter, by_name

SCHEMES = ("scheme1", "scheme2", "tan", "classical")
FILTERED = ("scheme1", "scheme2", "classical")
DECAYING = ("scheme1", "scheme2", "tan")
_ANY = dict(kind="float", default=0.0)
_POSITIVE = dict(kind="float", minimum=0.0, exclusive_minimum=True)
_NON_NEGATIVE = dict(kind="float", minimum=0.0)

CONTROLLER_PARAMETERS: tuple[Parameter, ...] = (
    Parameter("scheme", "str", None, "ESC scheme: scheme1, scheme2 (the paper's), tan or "
              "classical (baselines)", choices=SCHEMES, live=False, batch="shared"),
    Parameter("goal", "str", "maximize", "maximize (the paper's case) or minimize the "
              "measured output y", choices=("maximize", "minimize"), live=False, batch="loop"),
    Parameter("omega", default=None, description="dither frequency w in rad/s", live=False,
              per_axis=True, **_POSITIVE, batch="loop"),
    Parameter("a0", default=1.0, description="initial dither amplitude a(t0); the constant "
              "amplitude for classical", per_axis=True, **_POSITIVE, batch="loop"),
    Parameter("theta_hat0", description="initial estimate theta_hat(t0) of the optimizer",
              per_axis=True, **_ANY, batch="loop"),
    Parameter("eta0", description="initial high-pass filter state eta(t0) (0 as in the "
              "paper's figures)", schemes=FILTERED, **_ANY, batch="loop"),
    Parameter("eta0_first_y", "bool", False, "take the first y as eta(t0) instead of eta0: "
              "on a plant whose y is far from 0 the high-pass then starts without a transient "
              "of size y (recommended on a real plant)", schemes=FILTERED, live=False,
              batch="loop"),
    Parameter("xi0", description="initial low-pass filter state xi(t0)", schemes=FILTERED,
              per_axis=True, **_ANY, batch="loop"),
    Parameter("gamma", default=0.0, description="gamma_i of eqs. (12)/(13): how strongly the "
              "gradient measure holds the decay", schemes=("scheme1", "scheme2"),
              **_NON_NEGATIVE, batch="loop"),
    Parameter("delta", default=None, description="normalized time-scale parameter delta; "
              "gains are w delta times their ' value", **_POSITIVE, batch="none"),
    Parameter("epsilon", default=None, description="normalized decay time-scale eps: lambda "
              "= w delta eps lambda'", schemes=DECAYING, **_POSITIVE, batch="none"),
    Parameter("k_prime", default=None, description="normalized integrator gain K': k = w "
              "delta K'", schemes=FILTERED, **_POSITIVE, batch="none"),
    Parameter("omega_h_prime", default=None, description="normalized high-pass corner w'_H: "
              "w_h = w delta w'_H", schemes=FILTERED, **_POSITIVE, batch="none"),
    Parameter("omega_l_prime", default=None, description="normalized low-pass corner w'_L: "
              "w_l = w delta w'_L", schemes=FILTERED, **_POSITIVE, batch="none"),
    Parameter("lambda_prime", default=None, description="normalized decay rate lambda'_i: "
              "lambda_i = w delta eps lambda'_i", schemes=("scheme1", "scheme2"), **_POSITIVE,
              batch="none"),
    Parameter("k", default=None, description="raw integrator gain k, instead of k_prime "
              "(Tan: w delta)", required_for=SCHEMES, per_axis=True, **_NON_NEGATIVE,
              batch="loop"),
    Parameter("omega_h", default=None, description="raw high-pass corner w_h in rad/s, instead "
              "of omega_h_prime", schemes=FILTERED, required_for=FILTERED, **_NON_NEGATIVE,
              batch="loop"),
    Parameter("omega_l", default=None, description="raw low-pass corner w_l in rad/s, instead "
              "of omega_l_prime", schemes=FILTERED, required_for=FILTERED, **_NON_NEGATIVE,
              batch="loop"),
    Parameter("decay_rate", default=None, description="raw amplitude decay rate lambda_i in "
              "1/s, instead of lambda_prime (Tan: w delta eps)", schemes=DECAYING,
              required_for=DECAYING, **_NON_NEGATIVE, batch="loop"),
    Parameter("decay_shape", "str", "linear", "g(a): linear (g = a, the paper's) or power "
              "(g = a**decay_exponent)", choices=("linear", "power"), schemes=DECAYING,
              batch="loop"),
    Parameter("decay_exponent", default=1.0, description="exponent p of g(a) = a**p for "
              "decay_shape power (g must be locally Lipschitz)", schemes=DECAYING,
              kind="float", minimum=1.0, batch="loop"),
    Parameter("kalman_q", "floats", [0.01, 0.01, 0.01], "scheme-1 Kalman process noise "
              "density: one value or the 3 diagonal entries", minimum=0.0,
              schemes=("scheme1",), sizes=(1, 3), batch="loop"),
    Parameter("kalman_r", default=0.01, description="scheme-1 Kalman measurement noise "
              "density r", schemes=("scheme1",), **_POSITIVE, batch="loop"),
    Parameter("kalman_p0", default=1.0, description="scheme-1 Kalman initial covariance P0 = "
              "p0 I", schemes=("scheme1",), **_POSITIVE, batch="loop"),
    Parameter("theta_min", "float", -math.inf, "lowest theta sent to the plant (-inf: none); "
              "must be < theta_max", finite=False, per_axis=True, batch="loop"),
    Parameter("theta_max", "float", math.inf, "highest theta sent to the plant (inf: none); "
              "must be > theta_min", finite=False, per_axis=True, batch="loop"),
    Parameter("slew_rate", "float", math.inf, "largest |d theta / dt| sent to the plant, in "
              "1/s (inf: none)", minimum=0.0, exclusive_minimum=True, finite=False,
              per_axis=True, batch="loop"),
    Parameter("settle_amplitude", default=0.0, description="settle (theta kept at "
              "theta_hat) once the amplitude falls below this (0: never, the paper's law)",
              schemes=DECAYING,
              **_NON_NEGATIVE, batch="loop"),
    Parameter("level_window", default=0.0, description="time constant in s of the settled "
              "output level filter (0: one dither period)", schemes=DECAYING, **_NON_NEGATIVE,
              batch="loop"),
    Parameter("reseek_drop", default=0.0, description="settled: seek again when the output "
              "level falls this far (y units) below the settled level (0: never)",
              schemes=DECAYING, **_NON_NEGATIVE, batch="loop"),
    Parameter("reseek_sigmas", default=0.0, description="settled: the drop must also exceed "
              "this many standard deviations of the level estimate (0: no such bound)",
              schemes=DECAYING, **_NON_NEGATIVE, batch="loop"),
    Parameter("reseek_amplitude", default=0.0, description="dither amplitude a new search "
              "starts with (0: a0)", schemes=DECAYING, **_NON_NEGATIVE, batch="loop"),
    Parameter("probe_interval", default=0.0, description="settled: seconds between gradient "
              "probes (0: no probing)", schemes=DECAYING, **_NON_NEGATIVE, batch="loop"),
    Parameter("probe_amplitude", default=0.0, description="dither amplitude of a probe (> 0 "
              "when probe_interval > 0)", schemes=DECAYING, **_NON_NEGATIVE, batch="loop"),
    Parameter("probe_periods", "int", 3, "length of a probe in dither periods",
              minimum=1, schemes=DECAYING, batch="loop"),
    Parameter("probe_threshold", default=5.0, description="a probe starts a new search when "
              "its gradient is this many standard errors from zero", schemes=DECAYING,
              **_POSITIVE, batch="loop"),
    Parameter("probe_tracking", "bool", False, "settled: follow a drifting optimum with the "
              "probes (a probe pair measures the curvature, then windows of probes step "
              "theta_hat to the optimum and learn its drift rate; an optimum beyond "
              "probe_amplitude starts a new search; one axis; needs probe_interval > 0)",
              schemes=DECAYING, live=False, batch="refused"),
    Parameter("probe_interval_min", default=0.0, description="probe_tracking: the pause "
              "after a tracking window that moved theta_hat (after a quiet one the pause "
              "doubles, up to probe_interval)", schemes=DECAYING, **_NON_NEGATIVE,
              batch="refused"),
    Parameter("axis_names", "strs", [], "names of the axes of theta (several parameters: "
              "one per axis; also publishes theta/<name>)", live=False, batch="none"),
    Parameter("decay_coupling", "str", "norm", "several axes: norm (every amplitude decays "
              "by the gradient norm) or per_axis (each by its own component)",
              choices=("norm", "per_axis"), schemes=("scheme1", "scheme2"), live=False,
              batch="shared"),
)

CONTROLLER = by_name(CONTROLLER_PARAMETERS)
# What may not change while running, and what a checkpoint must have been made with.
FIXED_WHILE_RUNNING = tuple(p.name for p in CONTROLLER_PARAMETERS if not p.live)
