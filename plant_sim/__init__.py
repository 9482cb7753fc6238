"""Plant models for extremum seeking experiments, free of any ROS dependency.

The Example-1/2 plant of the paper (Section 4) and a generic static map with a first-order lag,
also with several inputs (a quadratic map and a curved valley); the static map as a
polynomial or as a table of measured points (``TableObjective``); and a user's own plant
(``user.py``, for ``esc_ros simulate --plant``).
Each model is stepped with the reference theta held constant over the step (zero-order hold),
which is what a controller publishing theta at discrete instants applies to a real plant.
"""

from plant_sim.objectives import (
    EXAMPLE_OBJECTIVES,
    CurvedValleyMap,
    Objective,
    PolynomialObjective,
    QuadraticMap,
    TableObjective,
    example_objective,
)
from plant_sim.plants import ExamplePlant, Plant, PlantChange, PlantOutput, StaticMapPlant

__all__ = [
    "EXAMPLE_OBJECTIVES",
    "CurvedValleyMap",
    "ExamplePlant",
    "Objective",
    "Plant",
    "PlantChange",
    "PlantOutput",
    "PolynomialObjective",
    "QuadraticMap",
    "StaticMapPlant",
    "TableObjective",
    "example_objective",
]
