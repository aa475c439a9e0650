"""Wheel force allocation (III.F-G, corrected eqs. 25, 27 and 31).

A wheel ``i`` at ``(0, y_i)`` in {B} pushes with force ``f_i`` [N] along x, so the
wheel-plane spatial force is ``tau = -y_1 f_1 - y_2 f_2`` [Nm] and ``f_x = f_1 + f_2`` [N].
The paper's printed (25)/(27)/(31) do not invert each other; these do, for any two
distinct wheel y-positions (DESIGN.md).
"""

from __future__ import annotations

__all__ = ["wheel_forces", "resultant"]


def _refuse(y: float) -> None:
    raise ValueError(f"wheel y-positions must differ, both are {y!r} m")


def wheel_forces(tau: float, f_x: float, y1: float = 0.3, y2: float = -0.3) -> tuple[float, float]:
    """Wheel forces ``(f_1, f_2)`` [N] that produce ``(tau [Nm], f_x [N])`` (eqs. 25/27).

    ``f_1 = (tau + y_2 f_x)/(y_2 - y_1)``, ``f_2 = (tau + y_1 f_x)/(y_1 - y_2)``; with
    symmetric wheels at ``+-w/2`` this is ``f_x/2 -+ tau/w``. Wheel 1 is the left wheel.
    """
    d = y2 - y1
    if d == 0.0:
        _refuse(y1)
    return (tau + y2 * f_x) / d, -(tau + y1 * f_x) / d


def resultant(f1: float, f2: float, y1: float = 0.3, y2: float = -0.3) -> tuple[float, float]:
    """Spatial force ``(tau [Nm], f_x [N])`` of the wheel forces ``f_1, f_2`` (eq. 31)."""
    if y2 - y1 == 0.0:
        _refuse(y1)
    return -y1 * f1 - y2 * f2, f1 + f2
