"""The parameter schema (core/parameters.py): each kind's check, the value it normalizes to,
and the words of each refusal, which are what an operator reads (node logs, ``ros2 param
set`` results, the README tables).
"""

from __future__ import annotations

import math
import re

import pytest

from esc_common.parameters import ConfigError, Parameter, closest_name, refuse_unknown

FRACTION = Parameter("fraction", "float", 0.5, "d", minimum=0.0, maximum=1.0,
                     exclusive_minimum=True)
LIMIT = Parameter("limit", "float", math.inf, "d", finite=False)
COUNT = Parameter("count", "int", 2, "d", minimum=1.0)
MODE = Parameter("mode", "str", "a", "d", choices=("a", "b"))
FLAG = Parameter("flag", "bool", False, "d")
NAME = Parameter("label", "str", "", "d")
NAMES = Parameter("names", "strs", [], "d")
DENSITIES = Parameter("q", "floats", [0.1], "d", minimum=0.0, sizes=(1, 3))
GAIN = Parameter("gain", "float", None, "d", minimum=0.0, per_axis=True)


@pytest.mark.parametrize(("parameter", "allowed", "range_text"), [
    (FRACTION, "a finite number > 0 and <= 1", "> 0 and <= 1"),
    (Parameter("p", "float", 0.0, "d", maximum=2.0, exclusive_maximum=True),
     "a finite number < 2", "< 2"),
    (LIMIT, "a number or +-inf (not NaN)", "a number or +-inf (not NaN)"),
    (COUNT, "an integer >= 1", ">= 1"),
    (MODE, "one of a, b", "one of a, b"),
    (FLAG, "true or false", "true or false"),
    (NAME, "a string", "a string"),
    (NAMES, "a list of strings", "a list of strings"),
    (DENSITIES, "1 or 3 finite numbers >= 0", ">= 0"),
    (Parameter("v", "floats", [], "d"), "finite numbers", "finite numbers"),
])
def test_the_allowed_values_in_words(parameter, allowed, range_text):
    """What the README tables and the rclpy descriptors say each parameter takes."""
    assert parameter.allowed == allowed and parameter.range_text == range_text


@pytest.mark.parametrize(("parameter", "value", "normalized"), [
    (FRACTION, 1, 1.0), (FRACTION, 1e-9, 1e-9), (LIMIT, -math.inf, -math.inf),
    (COUNT, 1, 1), (MODE, "b", "b"), (FLAG, True, True), (NAME, "x", "x"),
    (NAMES, ("x", "y"), ["x", "y"]), (DENSITIES, 0.2, [0.2]), (DENSITIES, (0, 1, 2),
                                                                 [0.0, 1.0, 2.0]),
])
def test_a_good_value_comes_back_normalized(parameter, value, normalized):
    checked = parameter.check(value)
    assert checked == normalized and type(checked) is type(normalized)
    if isinstance(checked, list):
        assert [type(item) for item in checked] == [type(item) for item in normalized]


@pytest.mark.parametrize(("parameter", "value", "message"), [
    (FRACTION, 0.0, "parameter 'fraction' = 0.0 is out of range: must be > 0 and <= 1"),
    (FRACTION, 1.5, "parameter 'fraction' = 1.5 is out of range: must be > 0 and <= 1"),
    (FRACTION, math.nan, "parameter 'fraction' = nan is out of range: must be a finite number"),
    (FRACTION, math.inf, "parameter 'fraction' = inf is out of range: must be a finite number"),
    (FRACTION, "0.5", "parameter 'fraction' = '0.5' has the wrong type: must be a number"),
    (FRACTION, True, "parameter 'fraction' = True has the wrong type: must be a number"),
    (Parameter("p", "float", 0.0, "d", maximum=2.0, exclusive_maximum=True), 2.0,
     "parameter 'p' = 2.0 is out of range: must be < 2"),
    (LIMIT, math.nan, "parameter 'limit' = nan is out of range: must be a number or +-inf "
     "(not NaN)"),
    (COUNT, 2.5, "parameter 'count' = 2.5 is out of range: must be an integer >= 1"),
    (COUNT, True, "parameter 'count' = True is out of range: must be an integer >= 1"),
    (COUNT, 0, "parameter 'count' = 0 is out of range: must be an integer >= 1"),
    (MODE, "c", "parameter 'mode' = 'c' is out of range: must be one of a, b"),
    (FLAG, 1, "parameter 'flag' = 1 is out of range: must be true or false"),
    (NAME, 3, "parameter 'label' = 3 is out of range: must be a string"),
    (NAMES, ["x", 1], "parameter 'names' = ['x', 1] is out of range: must be a list of "
     "strings"),
    (NAMES, "xy", "parameter 'names' = 'xy' is out of range: must be a list of strings"),
    (DENSITIES, [0.1, 0.2], "parameter 'q' = [0.1, 0.2] is out of range: must be 1 or 3 "
     "finite numbers"),
    (DENSITIES, [0.1, -1.0, 0.1], "parameter 'q' = [0.1, -1.0, 0.1] is out of range: must "
     "be >= 0"),
    (DENSITIES, [0.1, "x", 0.1], "parameter 'q' = [0.1, 'x', 0.1] has the wrong type: must "
     "be numbers"),
])
def test_a_bad_value_is_named_with_what_it_must_be(parameter, value, message):
    with pytest.raises(ConfigError, match=f"^{re.escape(message)}$"):
        parameter.check(value)


def test_a_gain_required_by_the_scheme_is_held_to_a_tighter_bound_for_that_use():
    """``check(value, 0.0, exclusive=True)``: a gain the scheme needs must be > 0, although
    the table allows 0 (an unused one)."""
    assert GAIN.check(0.0) == 0.0
    with pytest.raises(ConfigError, match=re.escape("parameter 'gain' = 0.0 is out of range: "
                                                    "must be > 0")):
        GAIN.check(0.0, 0.0, exclusive=True)
    with pytest.raises(ConfigError, match=re.escape("parameter 'gain' = -1.0 is out of range: "
                                                    "must be >= -0.5")):
        GAIN.check(-1.0, -0.5)
    assert GAIN.check(-0.5, -0.5) == -0.5 and GAIN.check(1e-12, 0.0, exclusive=True) == 1e-12
    assert GAIN.check_axes(0.0, 0.0) == 0.0  # inclusive unless told
    for parameter, value in ((GAIN, 0.0), (COUNT, 1), (DENSITIES, [0.0])):
        bound = 0.0 if parameter is not COUNT else 1.0
        with pytest.raises(ConfigError, match=re.escape(f"must be > {bound:g}")):
            parameter.check_axes(value, bound, exclusive=True)


def test_a_per_axis_parameter_takes_one_value_or_one_per_axis():
    assert GAIN.check_axes(2) == 2.0 and GAIN.check_axes([2]) == 2.0  # a list of one: one
    assert GAIN.check_axes([1, 2.5]) == (1.0, 2.5)
    with pytest.raises(ConfigError, match=re.escape(
            "parameter 'gain' = [] is out of range: must be one number or a non-empty list of "
            "numbers")):
        GAIN.check_axes([])
    with pytest.raises(ConfigError, match=re.escape(
            "parameter 'gain' = 0.0 is out of range: must be > 0")):
        GAIN.check_axes([1.0, 0.0], 0.0, exclusive=True)
    # not per axis: a list is that parameter's own kind of value, checked as such
    with pytest.raises(ConfigError, match="has the wrong type"):
        FRACTION.check_axes([0.5, 0.5])


def test_an_unknown_name_is_refused_with_the_known_ones_and_a_hint_for_a_near_miss():
    table = (FRACTION, COUNT, MODE)
    refuse_unknown({"count": 1, "mode": "a"}, table, "test")  # all known: nothing to say
    with pytest.raises(ConfigError, match=re.escape(
            "unknown test parameter(s) cuont, zzz (did you mean 'count'?); known: count, "
            "fraction, mode")):
        refuse_unknown({"zzz": 1, "cuont": 1, "mode": "a"}, table, "test")
    assert closest_name("fractoin", ["fraction", "friction"]) == " (did you mean 'fraction'?)"
    assert closest_name("xyz", ["fraction"]) == ""
