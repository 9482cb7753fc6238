"""Scheme-2 (eqs. 13/15): amplitude decay driven by the filtered demodulated signal xi.

    a' = -lambda_2 g_2(a) exp(-gamma_2 |xi|)

xi is a scaled gradient of J at theta_hat (Krstic and Wang, Section 3), so no estimator is
needed: scheme-2 costs the same per sample as classical ESC (equations.py).
"""

from __future__ import annotations

from esc_ros.core.filtered import FilteredEsc


class Scheme2(FilteredEsc):
    scheme = "scheme2"
