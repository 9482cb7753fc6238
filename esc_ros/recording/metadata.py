"""Standard JSON for everything we publish or record as text (``~/config``, run metadata),
and the run's metadata record (``METADATA_NAME``) every recording carries.

JSON has no infinities or NaN, and non-Python readers refuse Python's ``Infinity`` literals.
Parameters can be infinite on purpose (``theta_max: inf`` is "no limit"), so a non-finite number
is written as the string "inf", "-inf" or "nan", and read back as the float.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from esc_ros import __version__

if TYPE_CHECKING:
    from esc_ros.recording.writer import BagWriter

METADATA_NAME = "esc_ros"  # the MCAP metadata record of a run's configuration

_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _finite_only(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {key: _finite_only(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_only(item) for item in value]
    return value


def _revived(value: Any) -> Any:
    if isinstance(value, str):
        return _NON_FINITE.get(value, value)
    if isinstance(value, dict):
        return {key: _revived(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_revived(item) for item in value]
    return value


def dumps(value: Any) -> str:
    """Standard JSON (RFC 8259): non-finite numbers as "inf", "-inf", "nan"."""
    return json.dumps(_finite_only(value), allow_nan=False)


def loads(text: str) -> Any:
    """The inverse of ``dumps``; also reads the Python literals older files hold."""
    return _revived(json.loads(text))


def write_run_metadata(writer: BagWriter, source: str, **sections: Mapping[str, Any]) -> None:
    """The configuration of the run as one metadata record, each section as JSON."""
    record = {"source": source, "esc_ros_version": __version__, **sections}
    writer.add_metadata(METADATA_NAME, {key: dumps(value) for key, value in record.items()})
