"""Configuration: the paper's normalized parameters, raw gains, and every refusal."""

from __future__ import annotations

import json
import math
import re

import pytest

from esc_ros.core import ConfigError, EscConfig, make_controller
from esc_ros.params import node_params, shipped_params_file

PAPER_EX1_SCHEME2 = dict(
    scheme="scheme2", omega=0.1, delta=0.02, epsilon=0.1, k_prime=15.0, omega_h_prime=15.0,
    omega_l_prime=5.0, lambda_prime=5.0, gamma=8.0, a0=1.0, theta_hat0=-1.0,
)


def test_normalized_parameters_become_section3_gains():
    config = EscConfig.from_params(PAPER_EX1_SCHEME2)
    # w_h = w delta w'_H, w_l = w delta w'_L, k = w delta K', lambda = w delta eps lambda'
    assert config.omega_h == pytest.approx(0.1 * 0.02 * 15)
    assert config.omega_l == pytest.approx(0.1 * 0.02 * 5)
    assert config.k == pytest.approx(0.1 * 0.02 * 15)
    assert config.decay_rate == pytest.approx(0.1 * 0.02 * 0.1 * 5)


def test_tan_gains_are_w_delta_and_w_delta_eps():
    config = EscConfig.from_params(node_params(shipped_params_file(2, "tan"), "controller"))
    assert config.k == pytest.approx(0.1 * 0.0075)
    assert config.decay_rate == pytest.approx(0.1 * 0.0075 * 0.1)
    assert config.a0 == 3.5


def test_raw_gains_round_trip():
    config = EscConfig.from_params(PAPER_EX1_SCHEME2)
    assert EscConfig.from_params(config.to_params()) == config


def test_list_parameters_go_out_as_lists_as_a_params_file_holds_them():
    """to_params() is what checkpoints and the recorded metadata hold: the list parameters
    as lists (JSON and YAML have no tuples), each round-tripping to the same config."""
    config = EscConfig.from_params({
        "scheme": "scheme1", "omega": [0.5, 0.7], "k": [0.2, 0.1], "omega_h": 0.2,
        "omega_l": 0.1, "decay_rate": 0.05, "axis_names": ["x", "y"],
        "kalman_q": [0.1, 0.2, 0.3], "a0": 0.5})
    params = config.to_params()
    assert params["omega"] == [0.5, 0.7] and params["k"] == [0.2, 0.1]
    assert params["axis_names"] == ["x", "y"]
    assert params["kalman_q"] == [0.1, 0.2, 0.3]
    assert params["a0"] == [0.5, 0.5]  # one value given: each axis its own from then on
    assert EscConfig.from_params(json.loads(json.dumps(params))) == config


@pytest.mark.parametrize(
    ("name", "value", "allowed"),
    [
        ("omega", 0.0, "> 0"),
        ("omega", -1.0, "> 0"),
        ("omega", math.nan, "finite"),
        ("a0", 0.0, "> 0"),
        ("a0", -0.5, "> 0"),
        ("a0", math.inf, "finite"),
        ("gamma", -1.0, ">= 0"),
        ("delta", 0.0, "> 0"),
        ("epsilon", -0.1, "> 0"),
        ("k_prime", -15.0, "> 0"),
        ("omega_h_prime", math.nan, "finite"),
        ("lambda_prime", 0.0, "> 0"),
        ("theta_hat0", math.nan, "finite"),
        ("scheme", "scheme3", "one of scheme1, scheme2, tan, classical"),
        ("goal", "maximise", "one of maximize, minimize"),
        ("decay_exponent", 0.5, ">= 1"),
        ("kalman_r", 0.0, "> 0"),
        ("kalman_q", -0.01, ">= 0"),
        ("a0", "1.0", "a number"),
        ("omega", True, "a number"),
    ],
)
def test_bad_values_name_the_parameter_value_and_range(name, value, allowed):
    params = {**PAPER_EX1_SCHEME2, name: value}
    with pytest.raises(ConfigError) as error:
        EscConfig.from_params(params)
    message = str(error.value)
    assert f"'{name}'" in message and repr(value) in message and allowed in message


RAW = dict(scheme="scheme2", omega=0.1, k=0.03, omega_h=0.03, omega_l=0.01, decay_rate=0.001)
TAN_NORMALIZED = {**{k: v for k, v in PAPER_EX1_SCHEME2.items()
                     if k not in ("k_prime", "lambda_prime")}, "scheme": "tan"}


@pytest.mark.parametrize(("params", "message"), [
    ({}, "parameter 'scheme' is missing: must be one of scheme1, scheme2, tan, classical"),
    ({**RAW, "scheme": None},
     "parameter 'scheme' is missing: must be one of scheme1, scheme2, tan, classical"),
    ({"scheme": "scheme2"}, "parameter 'omega' is missing: must be > 0"),
    ({**RAW, "omega": []}, "parameter 'omega' = [] is out of range: must be one number or a "
     "non-empty list of numbers"),
    ({**RAW, "omega": [0.1, "x"]}, "parameter 'omega' = 'x' has the wrong type: must be a "
     "number"),
    ({**PAPER_EX1_SCHEME2, "omega": [0.1, 0.2]}, "parameters delta, epsilon, k_prime, "
     "lambda_prime, omega_h_prime, omega_l_prime: normalized gains need one dither frequency "
     "w; with several axes give the raw gains (k, omega_h, omega_l, decay_rate)"),
    ({k: v for k, v in PAPER_EX1_SCHEME2.items() if k != "delta"},
     "parameter 'delta' is missing: normalized gains need delta > 0"),
    ({k: v for k, v in PAPER_EX1_SCHEME2.items() if k != "epsilon"},
     "parameter 'epsilon' is missing: the decay rate needs eps > 0"),
    ({**TAN_NORMALIZED, "k_prime": 1.0}, "parameter 'k_prime' is not used by scheme tan: Tan "
     "et al. 2009 uses the gains w delta and w delta eps (the paper's Remark on the "
     "differences)"),
    ({**TAN_NORMALIZED, "lambda_prime": 1.0}, "parameter 'lambda_prime' is not used by scheme "
     "tan: Tan et al. 2009 uses the gains w delta and w delta eps (the paper's Remark on the "
     "differences)"),
    ({**PAPER_EX1_SCHEME2, "k": 0.03}, "parameters 'k' and 'k_prime' both given: give the raw "
     "gain or the normalized one, not both"),
    ({"scheme": "scheme2", "omega": 0.1}, "parameter 'k' is missing for scheme scheme2: give "
     "k > 0, or k_prime > 0 with delta (and epsilon for the decay rate)"),
    ({**RAW, "k": 0.0}, "parameter 'k' = 0.0 is out of range: must be > 0"),  # scheme2 needs k
    ({**RAW, "theta_min": 1.0, "theta_max": 1.0},
     "parameter 'theta_max' = 1.0 is out of range: must be > theta_min = 1.0"),
    ({**RAW, "omega": [0.5, 0.7], "a0": [1, 1, 1]}, "parameter 'omega' has 2 value(s) but 'a0' "
     "has 3: give one value (every axis) or one per axis"),
    ({**RAW, "scheme": "classical", "decay_rate": None, "settle_amplitude": 0.1},
     "parameter 'settle_amplitude' = 0.1 is out of range: must be 0 for scheme classical (its "
     "amplitude is constant, it never settles)"),
    ({**RAW, "settle_amplitude": 1.0},
     "parameter 'settle_amplitude' = 1.0 is out of range: must be < a0 = 1.0 (0: never "
     "settle)"),
    ({**RAW, "settle_amplitude": 0.1, "reseek_amplitude": 0.1},
     "parameter 'reseek_amplitude' = 0.1 is out of range: must be > settle_amplitude = 0.1 (0: "
     "a0)"),
])
def test_each_refusal_says_which_parameter_and_what_it_must_be(params, message):
    """Word for word: what an operator reads when a params file is wrong."""
    with pytest.raises(ConfigError, match=f"^{re.escape(message)}$"):
        EscConfig.from_params(params)


def test_normalized_gains_take_a_list_of_one_frequency_as_that_frequency():
    """omega: [0.1] is one axis (a params file's list of one), so the normalized gains of
    Section 3 apply to it as to omega: 0.1."""
    assert EscConfig.from_params({**PAPER_EX1_SCHEME2, "omega": [0.1]}) == \
        EscConfig.from_params(PAPER_EX1_SCHEME2)
    tan = EscConfig.from_params(TAN_NORMALIZED)  # k = w delta, decay = w delta eps
    assert (tan.k, tan.decay_rate) == pytest.approx((0.1 * 0.02, 0.1 * 0.02 * 0.1), rel=1e-15)


def test_list_values_are_held_as_tuples_and_numbers_as_floats():
    """A config is frozen and compared whole (live changes, checkpoints): lists from a params
    file become tuples; one Kalman density stands for all three."""
    config = EscConfig.from_params({**RAW, "omega": [0.5, 0.7], "scheme": "scheme1",
                                    "kalman_q": [0.2], "kalman_r": 1, "kalman_p0": 2})
    assert config.omega == (0.5, 0.7) and config.k == (0.03, 0.03)
    assert config.kalman.q == (0.2, 0.2, 0.2)
    assert (config.kalman.r, config.kalman.p0) == (1.0, 2.0)
    assert type(config.kalman.r) is float and type(config.kalman.p0) is float
    hash(config)


def test_the_kalman_settings_must_be_a_kalman_config():
    with pytest.raises(ConfigError, match=r"^parameter 'kalman' = \{\}: must be a KalmanConfig$"):
        EscConfig(scheme="scheme2", omega=0.1, k=0.1, omega_h=0.1, omega_l=0.01,
                  decay_rate=0.1, kalman={})


def test_raw_negative_gain_is_refused():
    params = dict(scheme="scheme2", omega=0.1, k=-0.03, omega_h=0.03, omega_l=0.01,
                  decay_rate=0.001, gamma=8.0)
    with pytest.raises(ConfigError, match="'k' = -0.03"):
        EscConfig.from_params(params)


def test_raw_and_normalized_for_the_same_gain_are_refused():
    with pytest.raises(ConfigError, match="'k' and 'k_prime' both given"):
        EscConfig.from_params({**PAPER_EX1_SCHEME2, "k": 0.03})


def test_unknown_parameter_is_refused_not_ignored():
    with pytest.raises(ConfigError, match="unknown controller parameter.*gamma_2"):
        EscConfig.from_params({**PAPER_EX1_SCHEME2, "gamma_2": 8.0})


def test_every_unknown_parameter_is_named_with_a_hint_only_for_a_near_miss():
    with pytest.raises(ConfigError) as error:
        EscConfig.from_params({**PAPER_EX1_SCHEME2, "zzzz": 1.0, "omgea": 0.1})
    message = str(error.value)
    listed, known = message.split("; known: ")
    assert listed == "unknown controller parameter(s) omgea, zzzz (did you mean 'omega'?)"
    names = known.split(", ")
    assert names == sorted(names) and {"omega", "a0", "slew_rate"} <= set(names)


def test_every_shipped_configuration_loads_and_matches_section4():
    expected_a0 = {(1, "tan"): 1.0, (2, "tan"): 3.5}
    expected_start = {1: -1.0, 2: 4.0}
    for example in (1, 2):
        for scheme in ("scheme1", "scheme2", "tan", "classical"):
            params = node_params(shipped_params_file(example, scheme), "controller")
            config = EscConfig.from_params(params)
            assert make_controller(config).scheme == scheme
            assert config.a0 == expected_a0.get((example, scheme), 1.0)
            assert config.theta_hat0 == expected_start[example]
            assert config.omega == 0.1


def _other_values(parameter) -> list:
    """Values of an entry other than its default, for the round trip below."""
    default = parameter.default
    if parameter.kind == "bool":
        return [not default]
    if parameter.choices:
        return [choice for choice in parameter.choices if choice != default]
    if parameter.kind == "int":
        return [default + 1]
    if parameter.kind == "strs":
        return [["x"]]
    if parameter.kind == "floats":
        return [[2.0 * value + 0.001 for value in default]]
    if default is None or not math.isfinite(default):
        return [0.5, 1.5]
    return [1.5 * default + 0.001, 0.5]


def test_every_table_entry_is_a_config_field_and_comes_back_from_it():
    """One declaration per parameter: each entry of the controller's table (but the
    normalized gains, which from_params turns into raw ones) set to a value other than its
    default reaches EscConfig and comes back from to_params unchanged; and the config's
    fields are the table's entries (the Kalman ones as its ``kalman``)."""
    from dataclasses import fields

    from esc_ros.core.config import KALMAN_FIELDS, NORMALIZED_GAINS, RAW_FOR_NORMALIZED
    from esc_ros.core.parameters import CONTROLLER_PARAMETERS

    entries = [p for p in CONTROLLER_PARAMETERS if p.name not in NORMALIZED_GAINS]
    assert [f.name for f in fields(EscConfig)] == [
        p.name for p in entries if p.name not in KALMAN_FIELDS] + ["kalman"]
    normalized_of = {raw: normalized for normalized, raw in RAW_FOR_NORMALIZED.items()}
    base = {**node_params(shipped_params_file(1, "scheme1"), "controller"),
            "settle_amplitude": 0.02, "probe_interval": 100.0, "probe_amplitude": 0.05}
    for parameter in entries:
        params = {key: value for key, value in base.items()
                  if key != normalized_of.get(parameter.name)}
        for value in _other_values(parameter):
            try:
                config = EscConfig.from_params({**params, parameter.name: value})
            except ConfigError:
                continue  # a value another parameter's range rules out; try the next
            back = config.to_params()
            assert back[parameter.name] == value, parameter.name
            assert EscConfig.from_params(back) == config, parameter.name
            break
        else:
            pytest.fail(f"no value other than the default reaches {parameter.name}")
