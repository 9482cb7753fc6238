"""Times as a ROS clock carries them (integer nanoseconds) and as the core steps them (s)."""

from __future__ import annotations

import math

from esc_common.parameters import out_of_range

NS_PER_S = 1_000_000_000


def seconds(nanoseconds: int) -> float:
    """The one conversion used by every node and the offline runner (bit-identical times)."""
    return nanoseconds / 1e9


def to_nanoseconds(duration_s: float, name: str = "dt") -> int:
    """A positive duration in whole nanoseconds; ValueError naming ``name`` otherwise."""
    if not math.isfinite(duration_s) or round(duration_s * NS_PER_S) <= 0:
        raise ValueError(out_of_range(name, duration_s, ">= 1 ns"))
    return round(duration_s * NS_PER_S)
