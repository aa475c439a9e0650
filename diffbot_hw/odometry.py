"""Wheel odometry: pose of {B} from the two wheels' travel, integrated exactly along arcs.

Wheel 1 (left) sits at y = +w/2, wheel 2 (right) at y = -w/2. Between two updates each wheel
is taken to have moved at constant speed, so {B} moved along a constant-curvature arc:

    ds = (d_left + d_right) / 2,      dα = (d_right - d_left) / w,
    x += ds · sinc(dα/2) · cos(α + dα/2),   y += ds · sinc(dα/2) · sin(α + dα/2),
    α += dα,

which is exact for that arc (chord length ds·sinc(dα/2) at the mean heading) and reduces
to the straight line as dα → 0. Headings are wrapped to (-π, π].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.accelerations import wrap_angle  # the one wrap to (-π, π]

__all__ = ["Pose", "WheelOdometry", "wrap_angle"]


def _sinc(u: float) -> float:
    # sin(u)/u; the series keeps full precision near the straight-line limit.
    if abs(u) < 1e-4:
        u2 = u * u
        return 1.0 - u2 / 6.0 + u2 * u2 / 120.0
    return math.sin(u) / u


@dataclass(frozen=True, slots=True)
class Pose:
    """Pose of {B} in the world: x, y [m], heading α [rad] in (-π, π]."""

    x: float = 0.0
    y: float = 0.0
    heading: float = 0.0


class WheelOdometry:
    """Integrates cumulative wheel travel [m] (left, right) into a Pose.

    The first update after construction only records the wheel positions; later updates
    integrate the difference. reset()/set_pose() change the pose and keep that baseline, so
    motion is neither lost nor double counted.
    """

    def __init__(self, track: float = 0.6, pose: Pose | None = None) -> None:
        if not (math.isfinite(track) and track > 0.0):
            raise ValueError(f"track must be finite and > 0, got {track!r}")
        self.track = float(track)
        self._x = self._y = self._a = 0.0
        self._left: float | None = None
        self._right: float | None = None
        self.set_pose(pose or Pose())

    @property
    def pose(self) -> Pose:
        return Pose(self._x, self._y, self._a)

    def set_pose(self, pose: Pose) -> None:
        """Set the pose (e.g. from an external fix); the wheel baseline is kept."""
        for value in (pose.x, pose.y, pose.heading):
            if not math.isfinite(value):
                raise ValueError(f"pose must be finite, got {pose!r}")
        self._x, self._y, self._a = float(pose.x), float(pose.y), wrap_angle(pose.heading)

    def reset(self, pose: Pose | None = None, *, forget_wheels: bool = False) -> None:
        """Pose back to `pose` (origin by default). forget_wheels=True also drops the wheel
        baseline, e.g. after the drives rebooted and their encoder counts restarted."""
        self.set_pose(pose or Pose())
        if forget_wheels:
            self._left = self._right = None

    def update(self, left: float, right: float) -> Pose:
        """New cumulative wheel travel [m]; returns the integrated pose.

        Non-finite inputs raise ValueError and leave the state unchanged.
        """
        if not (math.isfinite(left) and math.isfinite(right)):
            raise ValueError(f"wheel positions must be finite, got {left!r}, {right!r}")
        if self._left is None or self._right is None:
            self._left, self._right = float(left), float(right)
            return self.pose
        dl = left - self._left
        dr = right - self._right
        self._left, self._right = float(left), float(right)
        self.integrate(dl, dr)
        return self.pose

    def integrate(self, d_left: float, d_right: float) -> None:
        """Advance along the arc of one step of wheel travel d_left, d_right [m]."""
        ds = 0.5 * (d_left + d_right)
        da = (d_right - d_left) / self.track
        chord = ds * _sinc(0.5 * da)
        mid = self._a + 0.5 * da
        self._x += chord * math.cos(mid)
        self._y += chord * math.sin(mid)
        self._a = wrap_angle(self._a + da)
