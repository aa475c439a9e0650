"""The target's progress along the path and the stop at a distance, shared by the path
followers (:class:`controller.follower.PathFollower`, the pure-pursuit baseline)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from controller.path import BezierPath

if TYPE_CHECKING:
    from controller.follower import Command, RobotState, WheelLimits


class PathProgress:
    """Mixin of a path follower: :attr:`travelled`, :meth:`set_stop` and the reset of both.

    The follower holds ``path``; this holds where the target is to start ``_start_s`` [m]
    (None: nearest the first state), the target's path distance ``_s`` [m] (None before
    the first cycle), ``_s_origin`` [m] where it started, the time ``_t0`` [s] of the first
    cycle, the completed laps ``_laps`` and the stop ``_stop_at`` [m] (None: no stop) with
    its deceleration ``_stop_decel`` [m/s^2]; ``_path_closed``, ``_path_length`` are the
    path's.
    """

    path: BezierPath

    def rehearse(self, state: RobotState, limits: WheelLimits, dt: float) -> Command:
        """:meth:`step` on a twin of this follower: the same code, path tables and
        parameters run, and none of this follower's state changes (its next ``step`` gives
        what it would have given without). The real-time loop rehearses each cycle a
        little before its feedback is due (``[loop] rehearse``), so that the cycle finds
        its code and data in the core's caches rather than in memory."""
        return self._twin().step(state, limits, dt)  # type: ignore[attr-defined]

    def _twin(self) -> PathProgress:
        """A copy whose stepping leaves this follower unchanged: shared immutable parts
        (path, parameters, plan), its own copy of everything a step changes in place.
        Each follower says what that is."""
        raise NotImplementedError

    def _reset_progress(self, start_s: float | None) -> None:
        """No target, laps or stop yet; the target will start at ``start_s`` [m] (wrapped
        or clamped to the path), or nearest the first state when None."""
        self._start_s = None if start_s is None else self.path.wrap(start_s)
        # read every cycle; a BezierPath never changes, and its properties cost calls
        self._path_closed, self._path_length = self.path.closed, self.path.length
        self._s_origin = 0.0
        self._s: float | None = None
        self._t0 = 0.0
        self._laps = 0
        self._stop_at: float | None = None
        self._stop_decel = 0.5

    @property
    def travelled(self) -> float:
        """Distance of the target along the path since its start [m] (laps included)."""
        if self._s is None:
            return 0.0
        s = self._s - self._s_origin
        return self._laps * self._path_length + s if self._path_closed else s

    def set_stop(self, distance: float | None, decel: float = 0.5) -> None:
        """Come to rest after ``distance`` [m] of travel along the path (laps included),
        braking at ``decel`` [m/s^2]; None removes the stop. How the speed is capped is
        the follower's (its ``_stop_speed`` or the like)."""
        if distance is not None and not math.isfinite(distance):
            raise ValueError(f"stop distance must be finite, got {distance!r}")
        if not (math.isfinite(decel) and decel > 0.0):
            raise ValueError(f"stop deceleration must be > 0 m/s^2, got {decel!r}")
        self._stop_at = distance
        self._stop_decel = decel
