"""The path follower: steps 1-9 of Section III in one stateful object.

Each :meth:`PathFollower.step` (one control cycle):

1. (III.A) advance the target, ``s += v_T dt`` (``v_T`` of the previous cycle), wrap on
   closed paths and count laps; interpolate the path at ``s``.
9. (III.H) update the UKF with the acceleration measured over the last cycle and the force
   that was commanded during it (see *Measurement* below). The paper runs this last, "for
   the next control cycle"; here it runs as soon as its measurement exists, which is the
   same estimate one cycle sooner.
2. (III.B) the target's path speed ``v_T`` (eqs. 9-12).
3. (III.D) the low-priority accelerations (eqs. 14-16).
4. (III.E) the high-priority accelerations (eqs. 17-23).
5. (III.F) the high-priority spatial force (eq. 24) and its wheel forces (eq. 25).
6.-7. (III.G) the shifted window and the feasible low-priority wheel forces (eqs. 26-28).
8. (III.G) the wheel force commands (eqs. 29-31), clipped once more to the given limits.

Measurement. ``z = [alpha_ddot_B, a_B]`` is the backward difference of the measured
``omega`` and ``v`` over the last cycle, i.e. the mean acceleration over the interval in
which the previous command was held; it is paired with that command and with the bias
force at the interval's mean velocity. Differencing at 100 Hz amplifies speed noise by
``sqrt(2)/dt``. With ``FollowerParams.accel_filter_tau > 0`` the same first-order low-pass
filters both ``z`` and the model input ``f_cl - b`` ("matched" filtering): the model is
linear in the force, so the filtered measurement still matches the filtered input and
the estimate stays unbiased for slowly varying environmental forces; only its bandwidth
drops. Measured on the rigid-body plant with speed noise of 0.01 m/s and 0.02 rad/s:
tau = 0.05 s cuts the estimate's standard deviation from 24 Nm / 13 N to 4 Nm / 3 N and
the cycle-to-cycle wheel-force jitter from 74 N to 14 N, with unchanged tracking. The
price is a slower absorption of inertia errors (setup B with the corrupted inertia: worst
lap 10 cm at tau = 0, 14 cm at 0.02 s). Default 0 (the paper's unfiltered estimate, best
on a noise-free plant); set 0.02-0.05 s for noisy encoders.

Time. ``v_B,cl(t)`` is evaluated at ``t`` since the first :meth:`step`.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from controller.accelerations import (
    curvature_change_accel,
    forward_accel_command,
    low_priority,
    orientation_spring,
    orientation_target,
    orientation_target_rate,
    wrap_angle,
)
from controller.allocation import resultant, wheel_forces
from controller.feasibility import FeasibilityCase, Window, fit_forces, saturate
from controller.ground import delivered_acceleration, traction_limits, wheel_loads
from controller.params import FollowerParams
from controller.path import BezierPath, PathPoint
from controller.progress import PathProgress
from controller.spatial import TABLE_I_INERTIA, Inertia, bias_force_scalar
from controller.speed_plan import SpeedPlan
from controller.target import target_speed
from controller.ukf import EnvironmentUKF

__all__ = ["RobotState", "WheelLimits", "Command", "PathFollower", "safe_command"]


@dataclass(slots=True)
class RobotState:
    """Measured robot state: time ``t`` [s], pose of {B} ``(x, y)`` [m] and ``heading`` [rad]
    in {G}, forward speed ``v`` [m/s] and yaw rate ``omega`` [rad/s].

    ``slip``: a wheel slips (the estimator's judgement, e.g. wheels against a gyro). The
    measured accelerations of III.H are then not the body's, so the UKF's update with the
    interval ending or starting in such a state is skipped and the estimate held.

    Slotted and not frozen, as :class:`WheelLimits` and :class:`Command`: the loop builds
    one each cycle, and a frozen dataclass's ``object.__setattr__`` per field costs
    about four times the plain slot stores (issue 14). The follower keeps copies of the
    values it needs, never the object, so a caller may reuse one."""

    t: float
    x: float
    y: float
    heading: float
    v: float
    omega: float
    slip: bool = False


@dataclass(slots=True)
class WheelLimits:
    """Available wheel force windows [N] at the current wheel speeds (eq. 33, from the
    driver's torque model). Left is wheel 1 (``y > 0``). Checked at construction: finite,
    ``lo <= hi`` (slotted and not frozen: see :class:`RobotState`)."""

    left_lo: float
    left_hi: float
    right_lo: float
    right_hi: float

    def __post_init__(self) -> None:
        lo1, hi1, lo2, hi2 = self.left_lo, self.left_hi, self.right_lo, self.right_hi
        isfinite = math.isfinite
        if not (isfinite(lo1) and isfinite(hi1) and isfinite(lo2) and isfinite(hi2)):
            raise ValueError(f"wheel limits must be finite, got {(lo1, hi1, lo2, hi2)}")
        if lo1 > hi1 or lo2 > hi2:
            raise ValueError(f"wheel limits need lo <= hi, got {(lo1, hi1, lo2, hi2)}")


@dataclass(slots=True)
class Command:
    """Output of one cycle: wheel forces ``f_left``, ``f_right`` [N] (always finite and
    inside the given :class:`WheelLimits`) and diagnostics.

    ``target_*``: pose of {T}; ``s`` [m] its path distance; ``v_t`` [m/s] its speed (eq. 9);
    ``v_cmd`` [m/s] the commanded ``v_B,cl``; ``position_error`` [m] distance {B}-{T};
    ``heading_error`` [rad] ``alpha_B - alpha_T`` wrapped; ``tau_env`` [Nm], ``fx_env`` [N]
    the environmental force used this cycle (eq. 32); ``case`` the III.G branch;
    ``window`` the shifted window (eq. 25 shift) [N]; ``scale`` the low-priority scale
    ``k`` (NaN when not on the line); ``laps`` completed laps of a closed path.
    ``v_limit`` [m/s]: the speed plan's ``v_plan`` at the previewed path point (NaN
    without a plan); ``load_left``, ``load_right`` [N]: the predicted wheel normal loads the
    traction window used (NaN with the motor-only window); ``traction_left``,
    ``traction_right`` [N]: the half-widths ``t`` of the traction windows ``[-t, t]``
    (NaN with the motor-only window); ``wheel_window`` [N]: ``(lo_left, hi_left, lo_right,
    hi_right)``, the effective wheel force window, the motor window (eq. 33) intersected
    with the traction window, before the eq. 25 shift (None where a controller used the
    given limits unchanged). ``speed_left``, ``speed_right`` [m/s]: wheel speed setpoints
    for the drives' velocity loops, finite only from a controller that runs the drives in
    velocity mode (then ``f_*`` are the feed-forward forces sent with them).
    """

    f_left: float
    f_right: float
    target_x: float
    target_y: float
    target_heading: float
    s: float
    v_t: float
    v_cmd: float
    position_error: float
    heading_error: float
    tau_env: float
    fx_env: float
    case: FeasibilityCase
    window: Window
    scale: float
    laps: int
    v_limit: float = math.nan
    load_left: float = math.nan
    load_right: float = math.nan
    traction_left: float = math.nan
    traction_right: float = math.nan
    wheel_window: tuple[float, float, float, float] | None = None
    speed_left: float = math.nan
    speed_right: float = math.nan

    @classmethod
    def toward(cls, pt: PathPoint, s: float, heading: float, **rest: Any) -> Command:
        """The command of a cycle whose target {T} is the path point ``pt`` at path distance
        ``s`` [m]: the target pose from ``pt``, ``heading_error`` = ``heading - alpha_T``
        wrapped, with ``heading`` the body's ``alpha_B`` [rad]; ``rest`` the other fields."""
        return cls(
            target_x=pt.x,
            target_y=pt.y,
            target_heading=pt.alpha,
            s=s,
            heading_error=wrap_angle(heading - pt.alpha),
            **rest,
        )


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


#: Least speed cap [m/s] a speed plan imposes (see PathFollower._capped_speed).
_CREEP = 0.05


def _intersect(lo: float, hi: float, t: float) -> tuple[float, float]:
    """Motor window ``[lo, hi]`` intersected with the traction window ``[-t, t]`` [N].

    Where they do not overlap (a motor beyond its no-load speed can only brake, eq. 33)
    the motor's bound nearest to zero wins: the motor cannot do otherwise.
    """
    a = lo if lo > -t else -t
    b = hi if hi < t else t
    if a <= b:
        return a, b
    edge = hi if hi < 0.0 else lo
    return edge, edge


class PathFollower(PathProgress):
    """Path follower of Pitkänen et al. for a differential-drive robot (Section III).

    ``path``: a :class:`controller.path.BezierPath`; ``params``: :class:`FollowerParams`;
    ``inertia``: the (possibly wrong) inertia estimate, replaceable with
    :meth:`set_inertia`. The target starts at ``start_s`` [m] if given, else at the path
    point nearest to the first state (give ``start_s`` where branches cross, as at the
    middle of a figure-eight).

    ``load_inertia``: the robot's mass properties for the wheel-load model of the traction
    window. It describes the physical robot and is not replaced by :meth:`set_inertia`:
    the paper's deliberately corrupted estimates (IV.A) must not shrink or grow what the
    tyres can take (with IV.A's first estimate, a quarter of the mass, the window starved
    the wheels and stalled the robot at the start). Without it the loads are Table I's
    robot's, which is allowed only when the estimate ``inertia`` is that robot too; any
    other estimate with the traction window (``wheel_window = "ground"``) is refused
    (ValueError): the follower cannot tell a corrupted estimate from a different robot.

    ``speed_plan``: a :class:`controller.speed_plan.SpeedPlan` of ``path`` (computed once,
    e.g. by :func:`controller.speed_plan.plan_speed`). With it the requested ``v_B,cl(t)``
    stays the request but is capped, at the robot's path point (``speed_preview`` seconds
    ahead, default 0), by the speed for which eq. (14) (``a_max tanh(k_bv e / 2)`` of the
    speed error ``e``) produces the plan's acceleration (:meth:`_capped_speed`): a cap of
    ``v_limit`` alone would reach a braking point too fast by eq. 14's lag of
    ``2/(a_max k_bv)`` s.
    """

    def __init__(
        self,
        path: BezierPath,
        params: FollowerParams | None = None,
        inertia: Inertia = TABLE_I_INERTIA,
        start_s: float | None = None,
        speed_plan: SpeedPlan | None = None,
        load_inertia: Inertia | None = None,
    ) -> None:
        self.path = path
        if load_inertia is not None and not isinstance(load_inertia, Inertia):
            raise TypeError(f"expected Inertia, got {type(load_inertia).__name__}")
        self.params = params if params is not None else FollowerParams()
        if load_inertia is None:
            if self.params.wheel_window == "ground" and inertia != TABLE_I_INERTIA:
                raise ValueError(
                    "PathFollower: the traction window (wheel_window 'ground') needs "
                    "load_inertia, the physical robot's mass properties, when the estimate "
                    f"is not Table I's robot (got {inertia}); pass load_inertia=inertia if "
                    "the estimate is the true robot"
                )
            load_inertia = TABLE_I_INERTIA
        self._load_inertia = load_inertia
        self.set_speed_plan(speed_plan)
        self._inertia = inertia
        p = self.params
        self._ukf = EnvironmentUKF(
            p_init=p.p_init,
            pnc=p.pnc,
            mnc=p.mnc,
            alpha=p.ukf_alpha,
            beta=p.ukf_beta,
            kappa=p.ukf_kappa,
            model=p.ukf_model,
        )
        self.reset(start_s)

    # ------------------------------------------------------------------ state
    def reset(self, start_s: float | None = None) -> None:
        """Forget the target, the laps, the UKF estimate and the measurement history.

        The next :meth:`step` starts the target at ``start_s`` [m] (wrapped/clamped to the
        path), or at the path point nearest to that step's state when None.
        """
        if start_s is not None and not math.isfinite(start_s):
            raise ValueError(f"start_s must be finite, got {start_s!r}")
        self._reset_progress(start_s)
        self._v_t = 0.0
        # (t, v, omega, slip) of the last cycle's state: values, not the caller's object
        self._prev: tuple[float, float, float, bool] | None = None
        self._prev_cl = (0.0, 0.0)  # (tau, f_x) commanded in the last cycle
        self._zf: tuple[float, float] | None = None  # filtered measurement
        self._acc = (0.0, 0.0)  # (alpha_ddot, a) measured over the last cycle
        self._uf: tuple[float, float, float] | None = None  # filtered model input
        self._env = (0.0, 0.0)
        self._env_hist: deque[tuple[float, tuple[float, float]]] = deque()
        self._ukf.reset()

    def _stop_speed(self, remaining: float, v: float) -> float:
        """Largest v_B,cl [m/s] from which the robot at speed ``v`` [m/s] still stops within
        ``remaining`` [m]: the stop of :meth:`set_stop` caps v_B,cl by it. It acts on the
        low-priority forward command, so the feasibility scaling still keeps the robot on
        the path while it brakes.

        Eq. (14) tracks v_B,cl like a first-order lag of time constant
        ``tau = 2 / (a_max k_bv)`` (its slope at zero error is ``a_max k_bv / 2``): while
        v_B,cl falls at ``d`` [m/s^2] the robot runs ``tau d`` faster than it, and once
        v_B,cl is zero it coasts another ``v tau``. Braking from ``v_B,cl + tau d`` thus
        takes ``(v_B,cl + tau d)^2 / (2 d) + tau^2 d / 2`` metres; solved for v_B,cl:
        ``d (sqrt(2 remaining / d - tau^2) - tau)``, zero where that is negative.

        The last ``tau^2 d`` metres are that coast, which ends at the stop only for a robot
        that arrives at ``tau d``. One that arrives slower (a speed plan that already
        slowed it to a crawl) would halt short of the end (measured: 0.10 m on the open
        hook at setup A). So within those metres the cap is ``remaining / tau - v``, the
        v_B,cl under which eq. (14) keeps the robot on the coast ``v = remaining / tau``
        (zero on it, as the formula at its start) and draws a slower robot onto it: every
        robot closes the remaining distance with time constant tau.
        """
        p = self.params
        tau = 2.0 / (p.a_max * p.k_bv)
        d = self._stop_decel
        q = 2.0 * remaining / d - tau * tau
        if q > tau * tau:
            return d * (math.sqrt(q) - tau)
        coast = remaining / tau - v
        return coast if coast > 0.0 else 0.0

    @property
    def speed_plan(self) -> SpeedPlan | None:
        return self._plan

    def set_speed_plan(self, plan: SpeedPlan | None) -> None:
        """Use ``plan`` (of this follower's path) from the next cycle on; None removes it."""
        if plan is not None:
            if not isinstance(plan, SpeedPlan):
                raise TypeError(f"expected SpeedPlan, got {type(plan).__name__}")
            if plan.closed != self.path.closed or not math.isclose(
                plan.length, self.path.length, rel_tol=1e-9
            ):
                raise ValueError(
                    f"speed plan of a {plan.length:.6g} m path does not match the "
                    f"{self.path.length:.6g} m path being followed"
                )
        self._plan = plan

    def _capped_speed(self, v_cl: float, s_robot: float, v: float) -> tuple[float, float]:
        """``(v_B,cl, v_limit)``: the request capped by the plan (see the class doc).

        The cap is the ``v_B,cl`` for which eq. (14) yields the acceleration that tracks the
        plan: ``a = a_plan + (a_max k_bv / 2)(v_plan - v)`` (the planned acceleration plus
        eq. 14's own gain on the speed error), i.e. ``v + (2/k_bv) atanh(a / a_max)``. A
        robot well below the limit is not held back; one on it follows the plan's
        braking without eq. 14's lag.
        """
        p = self.params
        v_lim, a_plan = self._plan.lookup(s_robot)  # type: ignore[union-attr]
        a = a_plan + 0.5 * p.a_max * p.k_bv * (v_lim - v)
        r = a / p.a_max
        if r >= 0.95:  # eq. (14) saturates at a_max: the request is not capped
            return v_cl, v_lim
        if r < -0.95:
            r = -0.95
        cap = v + (2.0 / p.k_bv) * math.atanh(r)
        if cap < _CREEP:
            # an open path's plan ends at rest; the target must still reach the end
            # (where the follower stops by itself), not approach it asymptotically
            cap = _CREEP
        return (cap if cap < v_cl else v_cl), v_lim

    @property
    def inertia(self) -> Inertia:
        return self._inertia

    def set_inertia(self, inertia: Inertia) -> None:
        """Replace the inertia estimate used from the next cycle on (e.g. Section IV.A)."""
        if not isinstance(inertia, Inertia):
            raise TypeError(f"expected Inertia, got {type(inertia).__name__}")
        self._inertia = inertia

    @property
    def laps(self) -> int:
        return self._laps

    @property
    def environment_estimate(self) -> tuple[float, float]:
        """``(tau_env [Nm], f_x,env [N])`` that the next cycle will compensate."""
        return self._env

    # ------------------------------------------------------------------ cycle
    def _advance_target(self, state: RobotState, dt: float) -> tuple[float, bool]:
        """Step 1 (III.A): ``s += v_T dt`` (the first cycle places the target instead),
        wrapped and laps counted on a closed path, clamped on an open one. Returns the
        target's ``s`` [m] and whether it stands at the end of an open path."""
        length, closed = self._path_length, self._path_closed
        s = self._s
        if s is None:
            if self._start_s is not None:
                s = self._start_s
            else:
                s, _ = self.path.nearest(state.x, state.y)
            self._t0 = state.t
            self._s_origin = s
        else:
            s += self._v_t * dt
            if closed:
                if s >= length:
                    # floor division, not a subtraction loop: an absurd (finite) speed
                    # must cost one step, not hang the cycle.
                    wraps = math.floor(s / length)
                    self._laps += wraps
                    s -= wraps * length
            elif s > length:
                s = length
        self._s = s
        return s, not closed and s >= length

    def _update_environment(self, t: float, v: float, w: float, slip: bool) -> None:
        """Step 9 (III.H) for the interval that ends in the state at ``t`` [s] with speeds
        ``v`` [m/s], ``w`` [rad/s] and its ``slip`` flag."""
        prev = self._prev
        if prev is None:
            return
        t_prev, v_prev, w_prev, slip_prev = prev
        h = t - t_prev
        if not h > 0.0:
            return
        if slip or slip_prev:
            # A slipping wheel's speed is not the body's: (v, ω) differences would feed
            # the UKF accelerations that never happened (1000 N m swings on the plant).
            # Neither the filtered measurement nor the estimate takes this interval.
            if slip and not slip_prev:
                self._rewind_environment(t)
            return
        inertia = self._inertia
        z0 = (w - w_prev) / h
        z1 = (v - v_prev) / h
        bt, bx, by = bias_force_scalar(0.5 * (v + v_prev), 0.5 * (w + w_prev), inertia)
        u0, u1 = self._prev_cl
        u0, u1, u2 = u0 - bt, u1 - bx, -by
        p = self.params
        tau_f = p.accel_filter_tau
        zf, uf = self._zf, self._uf
        if tau_f > 0.0 and zf is not None and uf is not None:
            beta = h / (tau_f + h)
            z0 = zf[0] + beta * (z0 - zf[0])
            z1 = zf[1] + beta * (z1 - zf[1])
            u0 = uf[0] + beta * (u0 - uf[0])
            u1 = uf[1] + beta * (u1 - uf[1])
            u2 = uf[2] + beta * (u2 - uf[2])
        self._zf, self._uf = (z0, z1), (u0, u1, u2)
        if not (math.isfinite(z0) and math.isfinite(z1)):
            return
        self._env = env = self._ukf.step(z0, z1, u0, u1, u2, inertia)
        rewind = p.slip_rewind
        if rewind > 0.0:
            hist = self._env_hist
            hist.append((t, env))
            while len(hist) > 1 and hist[1][0] <= t - rewind:
                hist.popleft()

    def _rewind_environment(self, t: float) -> None:
        """At the start of a slip, go back to the estimate of ``slip_rewind`` seconds ago.

        The slip flag rises a few cycles after what caused it (the estimator's filter and
        threshold), and those cycles' measurements (a wheel meeting an edge, 170 rad/s^2)
        have already pulled the estimate: held through the slip, such an estimate pushed
        the robot 0.3 m/s over its request for two seconds after a 5 cm step
        (``obstacles_5cm``, fx_env held at -46 N). The estimate from before the event is
        the one to hold; the UKF restarts from it when the slip ends."""
        hist = self._env_hist
        if self.params.slip_rewind <= 0.0 or not hist:
            return
        t_then, env = hist[0]
        if t_then > t - self.params.slip_rewind:
            return  # not enough history (a slip right after the start)
        self._ukf.set_estimate(*env)
        self._env = env
        self._zf = self._uf = None
        hist.clear()

    def step(self, state: RobotState, limits: WheelLimits, dt: float) -> Command:
        """One control cycle (steps 1-9); ``dt`` [s] is the control period."""
        p = self.params
        inertia = self._inertia
        t, xb, yb, ab, v, w = state.t, state.x, state.y, state.heading, state.v, state.omega
        isfinite = math.isfinite
        if not (
            isfinite(t)
            and isfinite(xb)
            and isfinite(yb)
            and isfinite(ab)
            and isfinite(v)
            and isfinite(w)
            and isfinite(dt)
            and dt > 0.0
        ):
            return self._safe_command(limits)

        # Step 1 (III.A)
        s, at_end = self._advance_target(state, dt)
        pt = self.path.at(s)
        x_t, y_t, alpha_t = pt.x, pt.y, pt.alpha
        # Step 9 of the previous cycle (III.H): its measurement is available now.
        if p.estimate_environment:
            self._update_environment(t, v, w, state.slip)
            tau_env, fx_env = self._env
        else:
            tau_env = fx_env = 0.0

        L = p.L
        ca, sa = math.cos(alpha_t), math.sin(alpha_t)
        cb, sb = math.cos(ab), math.sin(ab)
        x_h, y_h = x_t + L * ca, y_t + L * sa  # eq. (11)
        x_c, y_c = xb + L * cb, yb + L * sb  # eq. (12)

        # Step 2 (III.B, eqs. 9-10)
        hxc = (x_c - x_h) * ca + (y_c - y_h) * sa
        v_t = target_speed(v, hxc, p.k_tv)
        if at_end:
            v_t = 0.0
        self._v_t = v_t

        # Step 3 (III.D)
        dist = math.hypot(xb - x_t, yb - y_t)
        v_cl = 0.0 if at_end else p.speed(t - self._t0)
        if self._stop_at is not None:
            # The robot is hxc [m] ahead of the target along the path (eq. 10): stop it,
            # not the target, at the end.
            v_cl = min(v_cl, self._stop_speed(self._stop_at - self.travelled - hxc, v))
        v_limit = math.nan
        if self._plan is not None and not at_end:
            s_robot = s + hxc + (v if v > 0.0 else 0.0) * p.speed_preview
            v_cl, v_limit = self._capped_speed(v_cl, s_robot, v)
        a_vc = forward_accel_command(v_cl, v, p.a_max, p.k_bv)
        c_t = pt.c
        add_lp, a_lp = low_priority(a_vc, c_t, dist)

        # Step 4 (III.E)
        add_cc = curvature_change_accel(pt.dc, v, dist)
        a_trgt = orientation_target(xb, yb, x_h, y_h)
        rate = orientation_target_rate(xb, yb, ab, v, x_h, y_h, pt.dx, pt.dy, c_t, alpha_t, v_t, L)
        add_ec = orientation_spring(ab, w, a_trgt, rate, p.K_c, p.K_K, p.K_M)
        add_hp = add_cc + add_ec

        # Step 5 (III.F, eqs. 24-25)
        m, yo = inertia.m, inertia.y_o
        i_b = inertia.I_b
        bt, bx, _ = bias_force_scalar(v, w, inertia)
        tau_hp = -tau_env + bt + i_b * add_hp
        fx_hp = -fx_env + bx - m * yo * add_hp
        y1, y2 = p.y_left, p.y_right
        f1_hp, f2_hp = wheel_forces(tau_hp, fx_hp, y1, y2)

        # Steps 6-7 (III.G, eqs. 26-28)
        tau_lp = i_b * add_lp - m * yo * a_lp
        fx_lp = -m * yo * add_lp + m * a_lp
        f1_lp, f2_lp = wheel_forces(tau_lp, fx_lp, y1, y2)
        lo1, hi1, lo2, hi2 = limits.left_lo, limits.left_hi, limits.right_lo, limits.right_hi
        n1 = n2 = t1 = t2 = math.nan
        if p.wheel_window == "ground":
            # Loads at the acceleration the last cycle's wheel forces give the robot
            # (controller.ground, "Which acceleration"), with the COM's acceleration of
            # controller.ground.com_acceleration written out; no braking credit.
            li = self._load_inertia
            xo, yo_l = li.x_o, li.y_o
            if p.load_acceleration == "measured":
                prev = self._prev  # still the last cycle's: measured over that interval
                if prev is not None and t > prev[0]:
                    h = t - prev[0]
                    self._acc = ((w - prev[2]) / h, (v - prev[1]) / h)
                add_m, a_m = self._acc
            else:
                tau_cl, fx_cl = self._prev_cl
                add_m, a_m = delivered_acceleration(tau_cl, fx_cl, v, w, li)
            w2 = w * w
            a_x = a_m - add_m * yo_l - w2 * xo
            a_y = add_m * xo + w * v - w2 * yo_l
            g = p.ground
            n1, n2, _ = wheel_loads(a_x, a_y, li, g, y1, y2, braking_credit=False)
            t1, t2 = traction_limits(n1, n2, li.m * a_y, g, margin=1.0)
            lo1, hi1 = _intersect(lo1, hi1, t1)
            lo2, hi2 = _intersect(lo2, hi2, t2)
        window = Window(lo1 - f1_hp, hi1 - f1_hp, lo2 - f2_hp, hi2 - f2_hp)

        # Step 8 (eqs. 29-31)
        if p.feasibility:
            fit_1, fit_2, scale, case = fit_forces(f1_lp, f2_lp, window, p.feasibility_rule)
            f1, f2 = f1_hp + fit_1, f2_hp + fit_2
        else:
            f1, f2 = f1_hp + f1_lp, f2_hp + f2_lp
            case = (
                FeasibilityCase.INSIDE
                if window.contains(f1_lp, f2_lp)
                else FeasibilityCase.SATURATED
            )
            scale = 1.0
        if not (isfinite(f1) and isfinite(f2)):
            f1 = f2 = 0.0
        f1, f2 = saturate(f1, f2, lo1, hi1, lo2, hi2)
        self._prev_cl = resultant(f1, f2, y1, y2)
        self._prev = (t, v, w, state.slip)

        # Positional, in Command's field order (a keyword call of its 22 fields cost
        # three times as much, issue 14); test_follower checks each field.
        return Command(
            f1,  # f_left
            f2,  # f_right
            x_t,  # target_x
            y_t,  # target_y
            alpha_t,  # target_heading
            s,  # s
            v_t,  # v_t
            v_cl,  # v_cmd
            dist,  # position_error
            wrap_angle(ab - alpha_t),  # heading_error
            tau_env,  # tau_env
            fx_env,  # fx_env
            case,  # case
            window,  # window
            scale,  # scale
            self._laps,  # laps
            v_limit,  # v_limit
            n1,  # load_left
            n2,  # load_right
            t1,  # traction_left
            t2,  # traction_right
            (lo1, hi1, lo2, hi2),  # wheel_window
        )

    def _twin(self) -> PathFollower:
        # Attributes a step rebinds are the twin's own after copy.copy; the filter and
        # the estimate history are changed in place, so the twin gets copies of them.
        twin = copy.copy(self)
        twin._ukf = self._ukf.copy()
        twin._env_hist = self._env_hist.copy()
        return twin

    def _safe_command(self, limits: WheelLimits) -> Command:
        """Zero force (clipped into the window) for a non-finite state or period."""
        self._prev = None  # the next difference would span the bad sample
        return safe_command(limits, self._s, self._env, self._laps)


def safe_command(
    limits: WheelLimits, s: float | None, env: tuple[float, float], laps: int
) -> Command:
    """The command for a cycle that cannot be computed (non-finite state or period): zero
    force clipped into the window, diagnostics NaN where unknown. ``s`` [m] is the
    target's path distance (None before the first cycle), ``env`` the estimate in use."""
    nan = math.nan
    return Command(
        f_left=_clamp(0.0, limits.left_lo, limits.left_hi),
        f_right=_clamp(0.0, limits.right_lo, limits.right_hi),
        target_x=nan,
        target_y=nan,
        target_heading=nan,
        s=nan if s is None else s,
        v_t=0.0,
        v_cmd=0.0,
        position_error=nan,
        heading_error=nan,
        tau_env=env[0],
        fx_env=env[1],
        case=FeasibilityCase.SATURATED,
        window=Window(limits.left_lo, limits.left_hi, limits.right_lo, limits.right_hi),
        scale=nan,
        laps=laps,
    )
