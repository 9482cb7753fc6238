"""Tan et al. 2009 as the paper describes it (Remark on the differences), without filters:

    theta_hat' = w delta y sin(w t),   a' = -w delta eps g(a)

``k`` holds w delta and ``decay_rate`` holds w delta eps (equations.py). With y near
J(theta*) != 0, theta_hat keeps oscillating with amplitude about delta J(theta*), which is the
baseline's weakness.
"""

from __future__ import annotations

from esc_ros.core.base import EscController


class Tan(EscController):
    scheme = "tan"
