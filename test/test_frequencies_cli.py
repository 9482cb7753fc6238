"""``esc_ros frequencies N --base W``: dither frequencies a user can paste into a params file
for several axes (issue: several knobs, item 1), checked here by hand."""

from __future__ import annotations

import itertools
import re
import subprocess
import sys

import pytest
import yaml

from esc_ros.core import EscConfig


def _frequencies(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "esc_ros.cli", "frequencies", *args],
                          capture_output=True, text=True)


@pytest.mark.parametrize("axes", [2, 3, 4, 6])
def test_the_frequencies_are_distinct_free_of_harmonics_and_combinations(axes):
    result = _frequencies(str(axes), "--base", "2.0")
    assert result.returncode == 0, result.stderr
    omegas = yaml.safe_load(result.stdout)["omega"]
    assert len(omegas) == axes and min(omegas) == pytest.approx(2.0)
    apart = 0.01 * 2.0  # well beyond any rounding of the printed values
    for a, b in itertools.permutations(omegas, 2):
        assert abs(a - b) > apart and abs(a - 2 * b) > apart
    for w, (a, b) in itertools.product(omegas, itertools.combinations(omegas, 2)):
        if w not in (a, b):
            assert abs(w - (a + b)) > apart and abs(w - abs(a - b)) > apart
    spacing = float(re.search(r"omega_l below ([0-9.]+) rad/s", result.stdout).group(1))
    assert spacing == pytest.approx(min(b - a for a, b in itertools.pairwise(sorted(omegas))),
                                    rel=1e-5)
    # what the printed line promises: a controller takes them with omega_l just below
    EscConfig.from_params({"scheme": "scheme2", "omega": omegas, "k": 1.0,
                           "omega_h": 0.9 * spacing, "omega_l": 0.9 * spacing,
                           "decay_rate": 0.1, "theta_hat0": [0.0] * axes})


@pytest.mark.parametrize("args, words", [(["0", "--base", "1"], "N = 0"),
                                         (["3", "--base", "-1"], "--base = -1")])
def test_bad_input_is_one_line_naming_it(args, words):
    result = _frequencies(*args)
    assert result.returncode == 2 and words in result.stderr
    assert "Traceback" not in result.stderr
