"""Stall/no-load torque model of a drive (paper eq. 33), at the wheel.

A motor with a current limit (stall force f_s) and a voltage limit (no-load speed v_max)
can exert at wheel speed v a force in

    hi = min(f_s, f_s (1 - v / v_max)),    lo = max(-f_s, -f_s (1 + v / v_max)).

The driver clamps every outgoing command to this window; the controller uses the same
window for its feasibility rectangle; the plant uses it (with the true motor's numbers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["TorqueModel"]


@dataclass(frozen=True)
class TorqueModel:
    """Force window of one wheel's drive (eq. 33).

    stall_force: f_s [N] at the wheel (> 0); no_load_speed: v_max [m/s] at the wheel (> 0).
    """

    stall_force: float
    no_load_speed: float

    def __post_init__(self) -> None:
        for name in ("stall_force", "no_load_speed"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"TorqueModel.{name} must be finite and > 0, got {value!r}")

    def window(self, v: float) -> tuple[float, float]:
        """(lo, hi) force [N] available at wheel speed v [m/s] (eq. 33).

        Beyond |v| = 2 v_max the voltage-limited range lies wholly outside the current limit
        (back-EMF drives more current than the limit even at full reverse voltage); the
        drive's current loop then saturates at the braking bound, so the window collapses
        to that single force: -f_s for v > 0, +f_s for v < 0.
        Raises ValueError for a non-finite v.
        """
        if not math.isfinite(v):
            raise ValueError(f"wheel speed must be finite, got {v!r}")
        fs = self.stall_force
        ratio = v / self.no_load_speed
        # eq. 33, min() and max() written out (the same comparisons and results; the
        # window is taken at every read of an axis, twice a cycle, and in the plant)
        hi = fs * (1.0 - ratio)
        hi = hi if hi < fs else fs  # min(fs, fs (1 - v/v_max))
        lo = -fs * (1.0 + ratio)
        lo = lo if lo > -fs else -fs  # max(-fs, -fs (1 + v/v_max))
        if hi < lo:
            if v > 0.0:
                hi = lo
            else:
                lo = hi
        return lo, hi

    def clamp(self, force: float, v: float) -> float:
        """`force` [N] limited to window(v). NaN/inf force or speed raise ValueError."""
        if not math.isfinite(force):
            raise ValueError(f"force must be finite, got {force!r}")
        lo, hi = self.window(v)
        if force < lo:
            return lo
        if force > hi:
            return hi
        return float(force)
