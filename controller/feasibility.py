"""Acceleration feasibility (III.G): fit the low-priority wheel forces into what is left.

The high-priority wheel forces ``f_hp`` shift each wheel's available window
``[lo_i, hi_i]`` to ``[lo_i - f_i,hp, hi_i - f_i,hp]`` (Fig. 2, left). The low-priority
forces ``p = (f_1,lp, f_2,lp)`` are kept on the line ``k p`` (eq. 28), which keeps the ratio
of ``alpha_ddot_lp`` to ``a_x,lp`` and therefore keeps the robot on the path.

Two rules:

``"paper"``
    Inside: ``p``. Otherwise the line (any ``k``, sign changes allowed) is intersected with
    the window and the intersection nearest to ``p`` is taken; without an intersection
    the window corner nearest to the line is taken.
``"robust"`` (default)
    Inside: ``p``. Otherwise the largest ``k`` in ``[0, 1]`` with ``k p`` in the window;
    if no such ``k`` exists, the window point nearest to ``p`` (the per-wheel clamp of
    the ideal total force ``f_hp + p``). Measured on a rigid-body plant (issue 2): the
    paper's corner rule with sign changes lets setup B spin out with a corrupted inertia
    estimate, this rule kept every lap within 10 cm.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import NamedTuple

__all__ = [
    "FeasibilityCase",
    "Window",
    "Feasible",
    "RULES",
    "shifted_window",
    "fit_forces",
    "saturate",
]

RULES = ("robust", "paper")


class FeasibilityCase(Enum):
    """Which branch of III.G produced the final low-priority forces."""

    INSIDE = "inside"  # fully feasible, eq. (29)
    SCALED = "scaled"  # on the line k p, eq. (30)
    NO_INTERSECTION = "no_intersection"  # the rule's fallback, both wheels saturated
    SATURATED = "saturated"  # feasibility switched off: plain per-wheel clamp (Fig. 8 ablation)


class Window(NamedTuple):
    """A rectangle of wheel forces ``[lo1, hi1] x [lo2, hi2]`` [N]; wheel 1 is left.

    This and :class:`Feasible` are named tuples (immutable, like the frozen dataclasses
    they were) because every control cycle builds one of each: a tuple allocation costs
    about a third of a frozen dataclass's per-field ``object.__setattr__`` (issue 14)."""

    lo1: float
    hi1: float
    lo2: float
    hi2: float

    def contains(self, f1: float, f2: float, tol: float = 0.0) -> bool:
        lo1, hi1, lo2, hi2 = self
        return lo1 - tol <= f1 <= hi1 + tol and lo2 - tol <= f2 <= hi2 + tol


class Feasible(NamedTuple):
    """Result of :func:`fit_forces`: the feasible low-priority forces and how they came to be.

    ``scale`` is ``k`` of ``k p`` (1 when inside, NaN for the no-intersection fallback).
    """

    f1: float
    f2: float
    scale: float
    case: FeasibilityCase


def shifted_window(
    lo1: float, hi1: float, lo2: float, hi2: float, f1_hp: float, f2_hp: float
) -> Window:
    """The force window left for the low-priority forces after ``f_hp`` (III.F, Fig. 2)."""
    return Window(lo1 - f1_hp, hi1 - f1_hp, lo2 - f2_hp, hi2 - f2_hp)


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _line_interval(p1: float, p2: float, w: Window) -> tuple[float, float]:
    """Range ``[k_lo, k_hi]`` of ``k`` with ``k p`` in ``w`` (empty when ``k_lo > k_hi``)."""
    k_lo, k_hi = -math.inf, math.inf
    for p, lo, hi in ((p1, w.lo1, w.hi1), (p2, w.lo2, w.hi2)):
        if p == 0.0:
            if not lo <= 0.0 <= hi:
                return math.inf, -math.inf
            continue
        a, b = lo / p, hi / p
        if a > b:
            a, b = b, a
        if a > k_lo:
            k_lo = a
        if b < k_hi:
            k_hi = b
    return k_lo, k_hi


def _nearest_corner_to_line(p1: float, p2: float, w: Window) -> tuple[float, float]:
    best = (w.lo1, w.lo2)
    best_d = math.inf
    for c1 in (w.lo1, w.hi1):
        for c2 in (w.lo2, w.hi2):
            # |c x p| is proportional to the distance from c to the line through 0 along p;
            # for a degenerate p the line is the origin itself.
            d = abs(c1 * p2 - c2 * p1) if (p1 or p2) else math.hypot(c1, c2)
            if d < best_d:
                best_d, best = d, (c1, c2)
    return best


# The cases as module constants: an Enum member look-up through its class costs about
# 1k instructions in Python 3.11, and fit_forces runs every cycle.
_INSIDE = FeasibilityCase.INSIDE
_SCALED = FeasibilityCase.SCALED
_NO_INTERSECTION = FeasibilityCase.NO_INTERSECTION


def fit_forces(p1: float, p2: float, window: Window, rule: str = "robust") -> Feasible:
    """Scale the low-priority wheel forces ``(p1, p2)`` [N] into ``window`` (III.G).

    Always returns a point of ``window`` (clipped against rounding). See the module
    docstring for the two rules.
    """
    if rule not in RULES:
        raise ValueError(f"unknown feasibility rule {rule!r}; expected one of {RULES}")
    w = window
    if w.contains(p1, p2):
        return Feasible(p1, p2, 1.0, _INSIDE)
    k_lo, k_hi = _line_interval(p1, p2, w)
    if rule == "paper":
        if k_lo <= k_hi:
            k = _clamp(1.0, k_lo, k_hi)
            return Feasible(
                _clamp(k * p1, w.lo1, w.hi1),
                _clamp(k * p2, w.lo2, w.hi2),
                k,
                _SCALED,
            )
        c1, c2 = _nearest_corner_to_line(p1, p2, w)
        return Feasible(c1, c2, math.nan, _NO_INTERSECTION)
    lo = max(k_lo, 0.0)
    hi = min(k_hi, 1.0)
    if lo <= hi:
        return Feasible(
            _clamp(hi * p1, w.lo1, w.hi1),
            _clamp(hi * p2, w.lo2, w.hi2),
            hi,
            _SCALED,
        )
    return Feasible(
        _clamp(p1, w.lo1, w.hi1),
        _clamp(p2, w.lo2, w.hi2),
        math.nan,
        _NO_INTERSECTION,
    )


def saturate(
    f1: float, f2: float, lo1: float, hi1: float, lo2: float, hi2: float
) -> tuple[float, float]:
    """Per-wheel clamp of total forces: the paper's "no feasibility estimation" ablation."""
    # _clamp written out: this runs every cycle (two calls fewer)
    return (
        lo1 if f1 < lo1 else hi1 if f1 > hi1 else f1,
        lo2 if f2 < lo2 else hi2 if f2 > hi2 else f2,
    )
