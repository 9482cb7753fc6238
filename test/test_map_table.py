"""A plant whose map is a table of measured points (plant_sim's map_table): the form the tune
verifies a design on where no polynomial fits the map. References from the points
themselves and from the monotone cubic's defining properties, not from the code."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_sim.batch import BatchPlant
from plant_sim.config import PlantConfig
from plant_sim.objectives import TableObjective


def _table(xs, ys) -> list[float]:
    return [float(v) for pair in zip(xs, ys, strict=True) for v in pair]


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-100.0, 100.0), min_size=3, max_size=15))
def test_the_map_passes_through_its_points_and_never_overshoots_them(values):
    """Each segment stays between its two points (the monotone cubic's promise), so an
    optimum of the map is one of the measured points."""
    xs = np.cumsum(np.linspace(0.5, 1.5, len(values)))
    table = TableObjective(tuple(_table(xs, values)))
    assert np.allclose(table(xs), values, atol=1e-9)
    for i in range(len(xs) - 1):
        inside = table(np.linspace(xs[i], xs[i + 1], 50))
        low, high = sorted(values[i:i + 2])
        assert inside.min() >= low - 1e-9 and inside.max() <= high + 1e-9


def test_a_batch_of_table_plants_gives_what_each_plant_gives_alone():
    xs = np.linspace(0.0, 10.0, 11)
    configs = [PlantConfig.from_params({
        "model": "static_map", "map_table": _table(xs, -(xs - 4.0) ** 2 * scale),
        "lag_tau": 0.2, "lag_tau2": 0.05, "x0": [1.0], "dt": 0.01, "noise_std": 0.01,
        "seed": seed}) for seed, scale in ((1, 1.0), (2, 0.5))]
    batch = BatchPlant(configs)
    alone = [config.build() for config in configs]
    assert batch.optimum() == pytest.approx([4.0, 4.0])
    assert batch.optimum_value() == pytest.approx([0.0, 0.0])
    for k in range(300):
        theta = 1.0 + 0.01 * k
        together = batch.step(np.array([theta, theta]), 0.01)
        assert together == pytest.approx([plant.step(theta, 0.01).y for plant in alone],
                                         abs=1e-12)


@pytest.mark.parametrize("params, words", [
    ({"map_table": [0.0, 1.0, 1.0]}, "need (theta, J) pairs, at least 3"),
    ({"map_table": [0.0, 1.0, 2.0, 3.0, 1.0, 0.0]}, "theta must increase"),
    ({"map_table": [0.0, 1.0, 1.0, 2.0, 2.0, 0.0], "polynomial": [1.0, 0.0, -1.0]},
     "give one of the two"),
])
def test_a_bad_map_table_is_refused_naming_the_parameter(params, words):
    with pytest.raises(ValueError, match="map_table") as error:
        PlantConfig.from_params({"model": "static_map", **params})
    assert words in str(error.value)
