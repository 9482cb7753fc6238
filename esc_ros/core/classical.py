"""Classical Krstic-Wang ESC (Section 2): constant amplitude, demodulation multiplied by a."""

from __future__ import annotations

from esc_ros.core.filtered import FilteredEsc


class Classical(FilteredEsc):
    scheme = "classical"
    demodulate_with_amplitude = True

    def _decayed(self, dt: float, measure: float):
        """The amplitude stays a0: that is what leaves the steady-state oscillation."""
        return self.state.amplitude

    def _gradient_measure(self, dt: float, y: float) -> float:
        return 0.0
