"""Classical Krstic-Wang ESC (Section 2): constant amplitude, demodulation multiplied by a
(equations.py), which is what leaves the steady-state oscillation."""

from __future__ import annotations

from esc_ros.core.filtered import FilteredEsc


class Classical(FilteredEsc):
    scheme = "classical"
