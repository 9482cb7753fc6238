"""docs/parameters.md's tables are the ones generated from the code's parameter tables."""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from parameter_table import table  # noqa: E402

from esc_ros.core.parameters import CONTROLLER_PARAMETERS  # noqa: E402
from plant_sim.config import PLANT_PARAMETERS  # noqa: E402


def test_the_documented_parameter_tables_are_current():
    page = (ROOT / "docs" / "parameters.md").read_text()
    found = re.search(r"<!-- parameters:begin -->\n(.*?)\n<!-- parameters:end -->", page, re.S)
    assert found, "docs/parameters.md has no parameters markers"
    assert found.group(1) == table(), \
        "run: python scripts/parameter_table.py --update docs/parameters.md"


def test_every_parameter_has_one_row_and_a_description():
    text = table()
    for parameter in (*CONTROLLER_PARAMETERS, *PLANT_PARAMETERS):
        assert parameter.description
        assert text.count(f"| `{parameter.name}` |") >= 1
