"""The virtual target {T} and its path velocity (III.B, eqs. 9-12).

{C} sits ``L`` ahead of {B} along the robot's x axis, {H} sits ``L`` ahead of {T} along the
path tangent. The target speeds up when {C} is ahead of {H} and waits when it is behind,
so small position errors are absorbed by the target rather than by the robot.
"""

from __future__ import annotations

import math

__all__ = ["lookahead_point", "hx_c", "target_speed"]


def lookahead_point(x: float, y: float, heading: float, L: float) -> tuple[float, float]:
    """Point ``L`` [m] ahead of ``(x, y)`` along ``heading`` [rad]: {C} (eq. 12) or {H} (eq. 11)."""
    return x + L * math.cos(heading), y + L * math.sin(heading)


def hx_c(
    x_b: float, y_b: float, alpha_b: float, x_t: float, y_t: float, alpha_t: float, L: float
) -> float:
    """Longitudinal offset of {C} as seen from {H}, ``^H x_C`` [m] (eq. 10)."""
    ca, sa = math.cos(alpha_t), math.sin(alpha_t)
    x_c = x_b + L * math.cos(alpha_b)
    y_c = y_b + L * math.sin(alpha_b)
    x_h = x_t + L * ca
    y_h = y_t + L * sa
    return (x_c - x_h) * ca + (y_c - y_h) * sa


def target_speed(v_b: float, hxc: float, k_tv: float) -> float:
    """Path speed of {T}, ``v_T`` [m/s] (eq. 9); never negative.

    Zero when the robot reverses or when {C} lags {H} by more than ``1/k_Tv``.
    """
    if v_b < 0.0 or k_tv * hxc < -1.0:
        return 0.0
    return v_b * (1.0 + k_tv * hxc)
