"""Low- and high-priority acceleration commands (III.C-E, eqs. 13-23).

Low priority (scaled by III.G when forces are short): the forward acceleration toward the
commanded speed and the rotation it implies on a curved path, ``alpha_T' a_B`` (eq. 13's
second term). High priority: the rotation a changing curvature needs, ``alpha_T'' v_B^2``,
and a critically damped orientation spring that turns {B} toward {H}.
"""

from __future__ import annotations

import math

__all__ = [
    "wrap_angle",
    "forward_accel_command",
    "low_priority",
    "curvature_change_accel",
    "orientation_target",
    "orientation_target_rate",
    "orientation_spring",
]


def wrap_angle(a: float) -> float:
    """Wrap an angle [rad] to (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def forward_accel_command(v_cl: float, v_b: float, a_max: float, k_bv: float) -> float:
    """Sigmoid forward acceleration command ``a_B,vc`` [m/s^2] (eq. 14), in ``(-a_max, a_max)``."""
    z = k_bv * (v_cl - v_b)
    # tanh(z/2) = 2/(1+e^-z) - 1, without overflow for large |z|.
    return a_max * math.tanh(0.5 * z)


def low_priority(a_vc: float, c_t: float, dist: float) -> tuple[float, float]:
    """Low-priority acceleration ``(alpha_ddot_lp [rad/s^2], a_x,lp [m/s^2])`` (eqs. 15-16).

    ``c_t`` is the path curvature ``alpha_T'`` [1/m], ``dist`` the distance {B}-{T} [m].
    """
    return c_t * a_vc / (1.0 + dist), a_vc


def curvature_change_accel(dc_t: float, v_b: float, dist: float) -> float:
    """``alpha_ddot_B,cc = alpha_T'' v_B^2 / (1 + dist)`` [rad/s^2] (eq. 17)."""
    return dc_t * v_b * v_b / (1.0 + dist)


def orientation_target(x_b: float, y_b: float, x_h: float, y_h: float) -> float:
    """Heading from {B} toward {H} [rad] (eq. 18, written with atan2)."""
    return math.atan2(y_h - y_b, x_h - x_b)


def orientation_target_rate(
    x_b: float,
    y_b: float,
    alpha_b: float,
    v_b: float,
    x_h: float,
    y_h: float,
    dx_t: float,
    dy_t: float,
    c_t: float,
    alpha_t: float,
    v_t: float,
    L: float,
) -> float:
    """Rate of the target heading ``alpha_dot_B,trgt`` [rad/s] (eqs. 19-21).

    ``dx_t, dy_t`` are the path tangent ``(x_T', y_T')``; {H} moves with
    ``(x_T' - c_T L sin alpha_T, y_T' + c_T L cos alpha_T) v_T`` and {B} with
    ``v_B (cos alpha_B, sin alpha_B)``. Zero when {H} coincides with {B}.
    """
    xh_dot = (dx_t - c_t * L * math.sin(alpha_t)) * v_t
    yh_dot = (dy_t + c_t * L * math.cos(alpha_t)) * v_t
    rx, ry = x_h - x_b, y_h - y_b
    d2 = rx * rx + ry * ry
    if d2 < 1e-12:
        return 0.0
    return ((yh_dot - v_b * math.sin(alpha_b)) * rx - (xh_dot - v_b * math.cos(alpha_b)) * ry) / d2


def orientation_spring(
    alpha_b: float,
    omega: float,
    alpha_trgt: float,
    rate_trgt: float,
    K_c: float,
    K_K: float,
    K_M: float,
) -> float:
    """Critically damped orientation correction ``alpha_ddot_B,ec`` [rad/s^2] (eq. 22).

    The angle error is wrapped to (-pi, pi] so the spring turns the short way round.
    """
    return -(K_c * (omega - rate_trgt) + K_K * wrap_angle(alpha_b - alpha_trgt)) / K_M
