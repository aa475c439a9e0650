"""Baseline: regulated pure pursuit with per-wheel PI speed loops (what people run today).

This is the controller the paper's follower is compared against (issue 7): Nav2's
*Regulated Pure Pursuit* producing a body twist ``(v, omega)``, a ros2_control
``diff_drive_controller`` turning the twist into wheel speeds (with its acceleration
limits), and a velocity-mode motor drive closing a PI loop per wheel whose force output
saturates at the motor's torque-speed window (eq. 33). It knows nothing of the robot's
inertia, so :meth:`PurePursuitFollower.set_inertia` is a no-op.

One cycle (:meth:`PurePursuitFollower.step`):

1. progress: ``s`` = the nearest path point, searched within ``progress_window`` [m] of the
   last one (keeps the figure-eight's crossing from switching branches); a wrap of ``s``
   on a closed path counts a lap.
2. lookahead distance ``L = clamp(|v| lookahead_time, min_lookahead, max_lookahead)``
   (velocity-scaled lookahead) and the lookahead point: the first path point ahead of
   ``s`` at Euclidean distance ``L`` from the robot.
3. curvature ``kappa = 2 y_r / d^2`` of the arc through the lookahead point, ``(x_r, y_r)``
   in the robot frame, ``d`` its distance.
4. linear speed: the desired ``v_B,cl(t)`` (:class:`controller.params.SpeedProfile`, the
   same profile the paper's follower is given), reduced by the curvature heuristic
   (``v r / r_min`` when the arc radius ``r = 1/|kappa|`` is below ``r_min``) and, near a
   stop, by approach scaling (``v d_rem / approach_dist``, not below
   ``min_approach_speed``) and the braking cap ``sqrt(2 decel d_rem)``; ``omega = v kappa``.
   Rotate to heading (Nav2's ``use_rotate_to_heading``): when the lookahead point lies more
   than ``rotate_min_angle`` off the heading (e.g. behind the robot after it was thrown
   off the path, where ``kappa`` of a point straight behind is 0 and pure pursuit would
   drive away), ``v = 0`` and ``omega = +-rotate_speed`` towards it.
5. diff_drive_controller: ``v`` and ``omega`` rate-limited to ``max_accel`` [m/s^2] and
   ``max_angular_accel`` [rad/s^2]; wheel speed references ``v_i = v - omega y_i``.
6. ``drive_velocity = True`` (the default, the baseline as people run it: diff_drive_controller
   with odrive_ros2_control): the wheel speed references are the command
   (``Command.speed_left``/``speed_right``, zero feed-forward force); the drive's own
   velocity loop (ODrive's vel_gain / vel_integrator_gain, set from ``[axes.*]`` at arming,
   :class:`diffbot_hw.drive.WheelDrive`) turns them into torque. ``drive_velocity = False``:
   the drive PI runs here, per wheel: ``f_i = kp e_i + I_i``, ``e_i = v_i,ref - v_i``,
   clamped to the wheel's force window [lo_i, hi_i]. Anti-windup by conditional integration
   (clamping): the integrator does not integrate while the output is saturated and the error pushes
   further into the limit, and is itself kept inside the window.

The PI gains ``kp``, ``ki`` (used with ``drive_velocity = False``) come from the grid search
``tools/experiments/tune_pure_pursuit.py`` on the rigid-body plant ``sim/rigid_body.py``
(figure-eight, one lap each of setup A and B of Table I, true motor = believed motor,
rolling resistance 0.01; score = mean of the two laps' RMS cross-track error [m] + 0.01 per
second of lap time above the nominal, a run over 0.5 m or not finishing disqualified). Grid:
``kp`` in {600, 1200, 2400, 4800} N/(m/s), ``ki`` in {0, 1500, 6000, 24000} N/m,
``lookahead_time`` in {0.3, 0.6, 1.0} s (a first grid with kp from 300 and lookahead_time up
to 1.5 s had its best at the smallest lookahead, hence this one); the rest at Nav2's
defaults (min/max lookahead 0.3 / 0.9 m, r_min 0.9 m). Result (full table in the script's
docstring)::

    best: kp = 2400 N/(m/s), ki = 1500 N/m, lookahead_time = 0.6 s   score 0.021
    setup A: lap 31.1 s, RMS 0.014 m, max 0.05 m; setup B: lap 20.6 s, RMS 0.021 m, max 0.06 m

``lookahead_time = 0.3`` s tracks setup A to 2 mm but oscillates in setup B (max 0.5 m);
every ``kp`` of 1200-4800 with ``lookahead_time = 0.6`` scores within 0.003 of the best.

The same search over the bus on the PyBullet plant (``--plant pybullet``: caster, wheel
inertia, tyre contact; 48 points in two grids, the second repeated after rotate-to-heading
was added) found *no* gains that keep setup B within 0.5 m: with 150 N the PI outputs
chatter between the limits and the robot loops round the path. The least bad by the same
score, ``kp = 300``, ``ki = 0``, ``lookahead_time = 1.5`` s, ``max_lookahead = 1.5`` m
(setup A: RMS 0.109 m, max 0.29 m; setup B: RMS 0.18 m, max 0.52 m, lap 30.5 s), is
chaotic in its neighbours (max_lookahead 0.9 m: B max 0.83 m, no lap in 40 s). The
defaults stay the rigid-body winner, which on PyBullet tracks setup A best (RMS 0.013 m);
the experiments also run the soft PyBullet gains on setup B (``pp_B_soft``).

With ``drive_velocity = True`` the speed loop is the drive's (ODrive 0.6's vel_gain 1.0
Nm/(rev/s) = 1592 N/(m/s) at the wheel, vel_integrator_gain 5.0 Nm/rev; no grid search:
the gains tuned for the drive's step response, README "The emulated drives"). On the
PyBullet plant, two laps (docs/results.md): setup A RMS 0.015 m, max 0.053 m (PI in the
daemon: 0.013 / 0.050 m); setup B finishes both laps, RMS 0.11 m, max 0.47 m (PI in the
daemon: RMS 0.16 m, max 0.46 m, 66 % saturated, first lap 72 s).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, fields, replace

from controller.feasibility import FeasibilityCase, Window
from controller.follower import Command, RobotState, WheelLimits, safe_command
from controller.params import FollowerCommon
from controller.path import BezierPath, PathPoint
from controller.progress import PathProgress
from controller.spatial import Inertia

__all__ = ["PurePursuitParams", "PurePursuitFollower", "WheelPI"]


@dataclass(frozen=True)
class PurePursuitParams(FollowerCommon):
    """Tuning of :class:`PurePursuitFollower` (Nav2 RPP names where they exist).

    Lookahead: ``lookahead_time`` [s], ``min_lookahead``/``max_lookahead`` [m].
    Regulation: ``min_radius`` [m] (``regulated_linear_scaling_min_radius``),
    ``min_regulated_speed`` [m/s], ``approach_dist`` [m], ``min_approach_speed`` [m/s].
    Rotate to heading: ``rotate_min_angle`` [rad], ``rotate_speed`` [rad/s].
    diff_drive_controller limits: ``max_accel`` [m/s^2], ``max_angular_accel`` [rad/s^2].
    Drive PI per wheel: ``kp`` [N/(m/s)], ``ki`` [N/m] (force at the wheel from wheel speed
    error). ``progress_window`` [m]: nearest-point search around the last progress.
    ``y_left``/``y_right`` [m], ``speed``: see :class:`controller.params.FollowerCommon`.
    ``drive_velocity``: output wheel speeds for
    the drives' velocity mode (default) rather than forces from the PI here (``kp``, ``ki``
    then unused).
    """

    lookahead_time: float = 0.6
    min_lookahead: float = 0.3
    max_lookahead: float = 0.9
    min_radius: float = 0.9
    min_regulated_speed: float = 0.25
    approach_dist: float = 0.6
    min_approach_speed: float = 0.05
    max_accel: float = 2.0
    max_angular_accel: float = 4.0
    rotate_min_angle: float = 0.785
    rotate_speed: float = 1.8
    kp: float = 2400.0
    ki: float = 1500.0
    progress_window: float = 1.0
    drive_velocity: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            if f.name == "drive_velocity":
                if not isinstance(val, bool):
                    raise ValueError(
                        f"PurePursuitParams.drive_velocity must be a bool, got {val!r}"
                    )
                continue
            if isinstance(val, float | int) and not isinstance(val, bool):
                if not math.isfinite(val):
                    raise ValueError(f"PurePursuitParams.{f.name} must be finite, got {val!r}")
        positive = (
            "lookahead_time",
            "min_lookahead",
            "max_lookahead",
            "min_radius",
            "approach_dist",
            "max_accel",
            "max_angular_accel",
            "rotate_min_angle",
            "rotate_speed",
            "progress_window",
        )
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"PurePursuitParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("kp", "ki", "min_regulated_speed", "min_approach_speed"):
            if getattr(self, name) < 0.0:
                raise ValueError(
                    f"PurePursuitParams.{name} must be >= 0, got {getattr(self, name)}"
                )
        if self.min_lookahead > self.max_lookahead:
            raise ValueError("PurePursuitParams: min_lookahead must be <= max_lookahead")
        self._check_wheels()
        if not callable(self.speed):
            raise ValueError("PurePursuitParams.speed must be callable t -> v [m/s]")


class WheelPI:
    """A velocity-mode drive's PI speed loop with a saturating force output.

    ``step(ref, meas, lo, hi, dt)`` -> force [N] in ``[lo, hi]``. Anti-windup by
    conditional integration: the error is integrated only when the unclamped output is
    inside the window or the error drives it back out of the limit; the integrator is
    also kept inside ``[lo, hi]`` so that it never holds more than the motor can give.
    """

    def __init__(self, kp: float, ki: float) -> None:
        self.kp = kp
        self.ki = ki
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def step(self, ref: float, meas: float, lo: float, hi: float, dt: float) -> float:
        e = ref - meas
        p = self.kp * e
        trial = self.integral + self.ki * e * dt
        u = p + trial
        if lo <= u <= hi or (u > hi and e < 0.0) or (u < lo and e > 0.0):
            self.integral = trial
        self.integral = min(max(self.integral, lo), hi)
        u = p + self.integral
        return min(max(u, lo), hi)


class PurePursuitFollower(PathProgress):
    """Regulated pure pursuit + per-wheel PI, with :class:`controller.follower.PathFollower`'s
    interface (step, set_stop, set_inertia, travelled, laps, path)."""

    def __init__(
        self,
        path: BezierPath,
        params: PurePursuitParams | None = None,
        inertia: Inertia | None = None,
        start_s: float | None = None,
    ) -> None:
        self.path = path
        self.params = params if params is not None else PurePursuitParams()
        self._inertia = inertia if inertia is not None else Inertia()
        self._pi = (
            WheelPI(self.params.kp, self.params.ki),
            WheelPI(self.params.kp, self.params.ki),
        )
        self.reset(start_s)

    def reset(self, start_s: float | None = None) -> None:
        self._reset_progress(start_s)
        self._v_ref = 0.0
        self._w_ref = 0.0
        for pi in self._pi:
            pi.reset()

    # ---- PathFollower interface ----------------------------------------------------------
    def set_inertia(self, inertia: Inertia) -> None:
        """No-op: the baseline uses no model (kept for the daemon's IV.A schedule)."""
        self._inertia = inertia

    @property
    def inertia(self) -> Inertia:
        return self._inertia

    @property
    def laps(self) -> int:
        return self._laps

    @property
    def drive_velocity(self) -> bool:
        """True: the commands are wheel speeds for drives in velocity mode."""
        return self.params.drive_velocity

    @property
    def integrators(self) -> tuple[float, float]:
        """The PI integrator states (left, right) [N]."""
        return self._pi[0].integral, self._pi[1].integral

    # ---- cycle ---------------------------------------------------------------------------
    def _initial_s(self, state: RobotState) -> float:
        """Nearest path point whose tangent agrees with the heading (at a crossing the
        global nearest point may lie on the other branch)."""
        path = self.path
        n = max(8, int(path.length / 0.05))
        best, best_cost = 0.0, math.inf
        for k in range(n + 1):
            s = path.length * k / n
            pt = path.at(s)
            cost = math.hypot(pt.x - state.x, pt.y - state.y) + 0.5 * (
                1.0 - math.cos(pt.alpha - state.heading)
            )
            if cost < best_cost:
                best, best_cost = s, cost
        s, _ = path.nearest(state.x, state.y, s_hint=best, window=0.2)
        return s

    def _advance(self, state: RobotState) -> tuple[float, float]:
        path = self.path
        if self._s is None:
            self._s = self._start_s if self._start_s is not None else self._initial_s(state)
            self._t0 = state.t
            self._s_origin = self._s
        s_old = self._s
        s, d = path.nearest(state.x, state.y, s_hint=s_old, window=self.params.progress_window)
        if path.closed:
            if s < s_old - 0.5 * path.length:
                self._laps += 1
            elif s > s_old + 0.5 * path.length:
                # A step backwards across s = 0: keep the progress monotone.
                s = s_old
        self._s = s
        return s, d

    def _lookahead_point(
        self, state: RobotState, s: float, lookahead: float
    ) -> tuple[float, float]:
        """First path point ahead of ``s`` at distance ``lookahead`` from the robot.

        Past the end of an open path the path is extended along its end tangent (as Nav2
        interpolates beyond the goal), so the arc does not swing round the end point.
        """
        path = self.path
        x, y = state.x, state.y
        if not path.closed:
            end = path.at(path.length)
            if math.hypot(end.x - x, end.y - y) < lookahead:
                # |E + u T - R| = L for u >= 0: u = -b + sqrt(b^2 - c).
                ex, ey = end.x - x, end.y - y
                b = ex * end.dx + ey * end.dy
                c = ex * ex + ey * ey - lookahead * lookahead
                u = -b + math.sqrt(max(b * b - c, 0.0))
                return end.x + u * end.dx, end.y + u * end.dy

        def dist(sq: float) -> float:
            pt = path.at(sq)
            return math.hypot(pt.x - x, pt.y - y)

        lo = s
        if dist(lo) >= lookahead:
            pt = path.at(lo)
            return pt.x, pt.y
        hi = s + lookahead
        limit = s + 4.0 * lookahead
        while dist(hi) < lookahead and hi < limit:
            lo, hi = hi, hi + 0.5 * lookahead
        if not path.closed and hi > path.length:
            hi = path.length
        for _ in range(24):
            mid = 0.5 * (lo + hi)
            if dist(mid) < lookahead:
                lo = mid
            else:
                hi = mid
        pt = path.at(hi)
        return pt.x, pt.y

    def step(self, state: RobotState, limits: WheelLimits, dt: float) -> Command:
        """One control cycle; ``dt`` [s] is the control period."""
        p = self.params
        vals = (state.t, state.x, state.y, state.heading, state.v, state.omega, dt)
        if not all(math.isfinite(v) for v in vals) or dt <= 0.0:
            return self._safe_command(limits)
        path = self.path
        s, cross = self._advance(state)
        pt = path.at(s)
        lookahead = min(max(abs(state.v) * p.lookahead_time, p.min_lookahead), p.max_lookahead)
        lx, ly = self._lookahead_point(state, s, lookahead)
        c, sn = math.cos(state.heading), math.sin(state.heading)
        dx, dy = lx - state.x, ly - state.y
        xr, yr = c * dx + sn * dy, -sn * dx + c * dy
        d2 = xr * xr + yr * yr
        kappa = 2.0 * yr / d2 if d2 > 1e-12 else 0.0

        v_des = p.speed(state.t - self._t0)
        v = v_des
        if kappa != 0.0:
            radius = 1.0 / abs(kappa)
            if radius < p.min_radius:
                v = max(v * radius / p.min_radius, min(p.min_regulated_speed, v_des))
        at_end = not path.closed and s >= path.length - 1e-6
        remaining = math.inf
        if self._stop_at is not None:
            remaining = self._stop_at - self.travelled
        elif not path.closed:
            remaining = path.length - s
        if at_end or remaining <= 0.0:
            v = 0.0
        elif remaining < p.approach_dist:
            v = min(v, max(v * remaining / p.approach_dist, p.min_approach_speed))
        if math.isfinite(remaining):
            v = min(v, math.sqrt(2.0 * self._stop_decel * max(remaining, 0.0)))
        w = v * kappa
        bearing = math.atan2(yr, xr)
        if abs(bearing) > p.rotate_min_angle and v > 0.0:
            v, w = 0.0, math.copysign(p.rotate_speed, bearing)

        # diff_drive_controller acceleration limits on the twist.
        dv_max, dw_max = p.max_accel * dt, p.max_angular_accel * dt
        self._v_ref += min(max(v - self._v_ref, -dv_max), dv_max)
        self._w_ref += min(max(w - self._w_ref, -dw_max), dw_max)
        v_ref, w_ref = self._v_ref, self._w_ref

        y1, y2 = p.y_left, p.y_right
        ref1, ref2 = v_ref - w_ref * y1, v_ref - w_ref * y2
        if p.drive_velocity:
            return self._command(
                _clamp(0.0, limits.left_lo, limits.left_hi),
                _clamp(0.0, limits.right_lo, limits.right_hi),
                limits, pt, s, v_ref, v, v_des, cross, False, ref1, ref2, state.heading,
            )  # fmt: skip
        f1 = self._pi[0].step(ref1, state.v - state.omega * y1, limits.left_lo, limits.left_hi, dt)
        f2 = self._pi[1].step(
            ref2, state.v - state.omega * y2, limits.right_lo, limits.right_hi, dt
        )
        tol = 1e-6
        saturated = (
            f1 <= limits.left_lo + tol
            or f1 >= limits.left_hi - tol
            or f2 <= limits.right_lo + tol
            or f2 >= limits.right_hi - tol
        )
        return self._command(
            f1,
            f2,
            limits,
            pt,
            s,
            v_ref,
            v,
            v_des,
            cross,
            saturated,
            math.nan,
            math.nan,
            state.heading,
        )

    def _command(
        self,
        f1: float,
        f2: float,
        limits: WheelLimits,
        pt: PathPoint,
        s: float,
        v_ref: float,
        v: float,
        v_des: float,
        cross: float,
        saturated: bool,
        speed_left: float,
        speed_right: float,
        heading: float,
    ) -> Command:
        return Command.toward(
            pt,
            s,
            heading,
            f_left=f1,
            f_right=f2,
            v_t=v_ref,
            v_cmd=v,
            position_error=cross,
            tau_env=0.0,
            fx_env=0.0,
            case=FeasibilityCase.SATURATED if saturated else FeasibilityCase.INSIDE,
            window=Window(limits.left_lo, limits.left_hi, limits.right_lo, limits.right_hi),
            scale=v / v_des if v_des > 0.0 else math.nan,
            laps=self._laps,
            speed_left=speed_left,
            speed_right=speed_right,
        )

    def _twin(self) -> PurePursuitFollower:
        # the wheel PIs' integrators change in place; all else a step rebinds
        twin = copy.copy(self)
        twin._pi = tuple(copy.copy(pi) for pi in self._pi)
        return twin

    def _safe_command(self, limits: WheelLimits) -> Command:
        """Zero force (clipped into the window) for a non-finite state or period; in
        velocity mode also zero wheel speeds (a stop, not the last setpoint)."""
        cmd = safe_command(limits, self._s, (0.0, 0.0), self._laps)
        if self.params.drive_velocity:
            self._v_ref = self._w_ref = 0.0
            cmd = replace(cmd, speed_left=0.0, speed_right=0.0)
        return cmd


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x
