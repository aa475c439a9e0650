"""Wheel odometry: pose of {B} from the two wheels' travel, integrated exactly along arcs.

Wheel 1 (left) sits at y = +w/2, wheel 2 (right) at y = -w/2. Between two updates each wheel
is taken to have moved at constant speed, so {B} moved along a constant-curvature arc:

    ds = (d_left + d_right) / 2,      dα = (d_right - d_left) / w,
    x += ds · sinc(dα/2) · cos(α + dα/2),   y += ds · sinc(dα/2) · sin(α + dα/2),
    α += dα,

which is exact for that arc (chord length ds·sinc(dα/2) at the mean heading) and reduces
to the straight line as dα → 0. Headings are wrapped to (-π, π].

`GyroOdometry` keeps the distance ds from the wheels but takes dα from a yaw-rate gyro
(dα = (ω_gyro − b)·dt) on the same arc, estimates the gyro bias b at standstill, and flags
wheel slip by comparing what the wheels say with what the IMU says (see its docstring).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import cos, isfinite, sin
from typing import NamedTuple

from controller.accelerations import wrap_angle  # the one wrap to (-π, π]
from diffbot_hw.protocol.frozen import fast_init, tuple_new

__all__ = [
    "GyroOdometry",
    "GyroOdometryParams",
    "GyroOdometryState",
    "Pose",
    "WheelOdometry",
    "wrap_angle",
]


@fast_init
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

    @property
    def heading(self) -> float:
        """The pose's heading [rad] (no Pose built: GyroOdometry reads it each cycle)."""
        return self._a

    def set_pose(self, pose: Pose) -> None:
        """Set the pose (e.g. from an external fix); the wheel baseline is kept."""
        self.move_to(pose.x, pose.y, pose.heading)

    def move_to(self, x: float, y: float, heading: float) -> None:
        """set_pose(Pose(x, y, heading)) without building the Pose (the per-cycle
        corrections of GyroOdometry). Non-finite values raise ValueError."""
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(heading)):
            raise ValueError(f"pose must be finite, got {Pose(x, y, heading)!r}")
        self._x, self._y, self._a = float(x), float(y), wrap_angle(heading)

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
        u = 0.5 * da
        if -1e-4 < u < 1e-4:
            # sinc(u) = sin(u)/u by its series: full precision near the straight-line limit
            u2 = u * u
            chord = ds * (1.0 - u2 / 6.0 + u2 * u2 / 120.0)
        else:
            chord = ds * (sin(u) / u)
        a = self._a
        mid = a + 0.5 * da
        self._x += chord * cos(mid)
        self._y += chord * sin(mid)
        self._a = wrap_angle(a + da)


@dataclass(frozen=True)
class GyroOdometryParams:
    """GyroOdometry's parameters (SI units).

    track [m]: wheel distance, for the wheels' own yaw rate (slip check, fallback).
    bias [rad/s]: initial gyro bias estimate; bias_limit [rad/s]: the estimate is clamped
        to ±bias_limit (a larger offset is a broken sensor, not a bias).
    still_speed [m/s], still_time [s]: both wheels slower than still_speed for still_time
        is standstill. At standstill the heading is held (and what the gyro turned it by
        since the wheels stopped is taken back) and the gyro's reading is the bias:
        b ← b + (ω_gyro − b)·g with g = max(dt/(bias_tau_still + dt), 1/n), n the still
        samples so far: a plain mean for the first bias_tau_still s, then an exponential
        filter of that time constant (which follows a drifting bias). A start-up hold
        (the daemon's settle) no longer than bias_tau_still is thus a plain mean, σ/√n:
        1.0e-4 rad/s in 3 s of the plant's default IMU at 100 Hz, where τ = 1 s kept
        ~1.2e-4 rad/s of noise however long the hold (on the plant, IMU seeds 0-5, a 3 s
        settle: bias errors up to 1.7e-4 rad/s with τ = 1 s, 5e-5 with τ = 3 s). The
        longitudinal accelerometer's reading is likewise taken as its offset (sensor bias
        plus g·sin(pitch) on a slope).
    bias_tau_moving [s]: while moving straight (|ω_wheels| < track_max_rate) and not slipping,
        the bias is tracked slowly against the wheels: b ← b + (ω_gyro − ω_wheels −
        b)·dt/(bias_tau_moving + dt). math.inf turns that off.
    slip_rate [rad/s]: |ω_wheels − ω_gyro| (both low-passed with slip_filter_tau [s]) above
        this is slip. slip_accel [m/s²]: |a_wheels − a_imu| (low-passed likewise) above this
        is slip; math.inf turns the check off. slip_hold [s]: the flag stays up this long
        after the last excess, so that one slip is one event.
    imu_position (x, y) [m]: the accelerometer's position in {B}; it reads
        (a_x − ω̇·y − ω²·x, a_y + ω̇·x − ω²·y) there, corrected back to {B} before use.
    slip_distance: where the distance comes from while the slip flag is up.
        "accel": the velocity of the last step without slip (lateral 0), integrated with
        the accelerometer in {B}: u' = a_x + ω·v, v' = a_y − ω·u (the lateral part only
        when accel_y is given); "slower_wheel" when there is no accelerometer reading.
        "slower_wheel": the wheel turning slower (a spinning wheel overstates its travel)
        carried to {B} with the gyro, v_B = v_left + ω w/2 = v_right − ω w/2.
        "mean": the wheels' mean, as without slip.
    scale [1]: the gyro's scale factor k until it is learnt (scale_tau) or for good: a
        calibration, e.g. the k a previous run learnt (the daemon logs it at the end).
    scale_tau [s]: the gyro's scale factor k (ω_gyro − b = k·ω_true) is estimated against
        the wheels by least squares with an intercept (which takes the wheels' own small
        yaw offset from tyre creep, so that it reaches neither k nor b), over the samples
        moving without slip, forgetting with time constant scale_tau; 0 = off (k = 1).
        scale_limit: |k − 1| is clamped to it; scale_min_rate [rad/s]: k is used only once
        the wheels' yaw rates seen have at least this standard deviation (turns to learn
        from). scale_prior [s]: > 0 makes `scale` a prior worth that many seconds of
        turning at scale_min_rate: k = (n·cov + w·scale)/(n·var + w), w = scale_prior/dt ·
        scale_min_rate², used from the start, so that k moves from the calibration as the
        turns accrue instead of jumping to the first estimate (whose error on the plant,
        the creep of the first loop, was several times the calibration's: a jump of the
        pose by cm through scale_retro). The heading step is then (ω_gyro − b)/k: a 0.2 %
        scale error on the plant costs a figure-eight lap ~5 cm of drift in one direction
        (the loops' errors add).
    scale_retro [s]: for this long after k is first used, every change of k is applied to
        the path driven since the start (the last reset/set_pose) as well, to first order:
        the heading becomes α₀ + U/k with U = Σ(ω_gyro − b)·dt the gyro's turn so far, and
        the position moves by Δ(1/k)·Σ ds·U·(−sin α, cos α). Without it the turns driven
        before k was learnt keep their 1/k error (on the plant, 0.2 % of the first loop of
        the figure-eight: a heading offset of ~8 mrad that stayed, 2.2-2.9 cm RMS true
        cross-track on setup A for every IMU seed). 0 = off.
    step_threshold [rad/s], step_window [s]: bias steps while driving. Over the last
        step_window s of moving samples without slip (in blocks of step_window/20) the mean
        of the gyro (less bias, over k) minus the wheels' yaw rate is taken; when its size
        exceeds step_threshold the gyro's bias has stepped: a two-segment fit over the
        blocks (0 before an onset, a constant after it) gives the onset and the step s, the
        bias takes s·k, and the heading and position driven since the onset are corrected
        by −s·(t − t_onset) (to first order, as for scale_retro); the window restarts.
        Detectable: the wheels' own yaw-rate error is what a window's mean must rise
        above. Measured on the plant (--pose odometry, 2 laps: setup A, IMU seeds 0-5;
        B with the planner, seeds 0-2; 1 lap of fastest_slippery and payload_shift) the
        largest |mean| of a 5 s window without a step was 7.1e-3 rad/s (A; B 6.1e-3,
        payload_shift 6.7e-3): the tyres' creep in the turns. The default 0.02 rad/s
        keeps a margin of ~3 above that. A step of size s ≥ threshold is found within step_window ·
        threshold / s (5 s at the threshold, 1 s at 0.1 rad/s). A step beyond slip_rate
        (0.15 rad/s) is slip to the rate check, so its samples never reach the window: it
        is the bias-step check's (disagree_for, ImuParams.max_slip_time), a broken gyro.
        Smaller steps stay in the heading (1e-3 rad/s: 0.06 rad a minute). 0 = off.
    heading: "gyro": every heading step from the gyro (less bias). "wheels_unless_slip":
        from the wheels while no slip is flagged, from the gyro while it is: on a floor
        where the wheels grip, the wheels' heading does not carry the gyro's scale error
        (0.2 % of every turn on the plant's default IMU) nor what is left of its bias.
    """

    track: float = 0.6
    bias: float = 0.0
    bias_limit: float = 0.1
    still_speed: float = 0.005
    still_time: float = 0.3
    bias_tau_still: float = 1.0
    bias_tau_moving: float = 100.0
    track_max_rate: float = 0.05
    slip_rate: float = 0.15
    slip_accel: float = 1.5
    slip_filter_tau: float = 0.03
    slip_hold: float = 0.3
    imu_position: tuple[float, float] = (0.0, 0.0)
    slip_distance: str = "accel"
    heading: str = "gyro"
    scale: float = 1.0
    scale_tau: float = 0.0
    scale_limit: float = 0.05
    scale_min_rate: float = 0.2
    scale_retro: float = 60.0
    scale_prior: float = 0.0
    step_threshold: float = 0.02
    step_window: float = 5.0

    def __post_init__(self) -> None:
        positive = (
            "track",
            "bias_limit",
            "still_speed",
            "bias_tau_still",
            "bias_tau_moving",
            "track_max_rate",
            "slip_rate",
            "slip_accel",
        )
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v > 0 and not math.isnan(v)):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        for name in (
            "still_time",
            "slip_filter_tau",
            "slip_hold",
            "scale_tau",
            "scale_retro",
            "scale_prior",
            "step_threshold",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not (math.isfinite(self.bias) and abs(self.bias) <= self.bias_limit):
            raise ValueError(f"bias must be within ±bias_limit, got {self.bias!r}")
        if self.slip_distance not in ("accel", "slower_wheel", "mean"):
            raise ValueError(
                f"slip_distance must be accel, slower_wheel or mean, got {self.slip_distance!r}"
            )
        if self.heading not in ("gyro", "wheels_unless_slip"):
            raise ValueError(f"heading must be gyro or wheels_unless_slip, got {self.heading!r}")
        if not (0.0 < self.scale_limit < 1.0 and self.scale_min_rate > 0.0):
            raise ValueError(
                f"scale_limit must be in (0, 1) and scale_min_rate > 0, got "
                f"{self.scale_limit!r}, {self.scale_min_rate!r}"
            )
        if not (math.isfinite(self.scale) and abs(self.scale - 1.0) <= self.scale_limit):
            raise ValueError(f"scale must be within 1 ± scale_limit, got {self.scale!r}")
        if not (math.isfinite(self.step_window) and self.step_window > 0.0):
            raise ValueError(f"step_window must be finite and > 0, got {self.step_window!r}")
        if len(self.imu_position) != 2 or not all(math.isfinite(c) for c in self.imu_position):
            raise ValueError(f"imu_position must be (x, y) finite, got {self.imu_position!r}")


class GyroOdometryState(NamedTuple):
    """One GyroOdometry update (a NamedTuple, not a frozen dataclass: built every control
    cycle, and one tuple.__new__ of its 14 fields costs a fraction of fast_init's slot
    stores; issue 14, bench/cycle_cpu.py --callgrind. Immutable either way).

    pose; yaw_rate [rad/s] used for the heading (gyro less bias, or the wheels' when no gyro
    reading was given); speed [m/s] of {B} from the wheels (while slipping: see
    GyroOdometryParams.slip_distance); lateral [m/s] sideways speed of {B} (0 but while
    slipping with a lateral accelerometer); wheel_yaw_rate [rad/s] from the wheels; bias
    [rad/s] estimate; still: at standstill; slip: the slip flag; rate_error [rad/s] and
    accel_error [m/s²]: the filtered wheels-minus-IMU differences (NaN where not
    measured); gyro_used: the heading step came from the gyro; scale: the gyro's scale k;
    disagree_for [s]: how long the rate check (wheels against gyro, not the
    accelerometer's) has been exceeded without a break of more than slip_hold, with the
    mean rate error over that time beyond slip_rate (one sign): seconds of it are a gyro
    that is wrong, not slip (ImuParams.max_slip_time); bias_step [rad/s]:
    the bias step found in this update (step_threshold), else 0."""

    pose: Pose
    yaw_rate: float
    speed: float
    lateral: float
    wheel_yaw_rate: float
    bias: float
    still: bool
    slip: bool
    rate_error: float
    accel_error: float
    gyro_used: bool
    scale: float = 1.0
    disagree_for: float = 0.0
    bias_step: float = 0.0


class GyroOdometry:
    """Pose from wheel distance and gyro heading; gyro bias estimation; slip detection.

    Pure: the caller passes dt [s] with each update (no clocks). Wheels as in
    WheelOdometry (cumulative travel [m], left at y = +w/2); the gyro is the body yaw
    rate [rad/s] (diffbot_hw.imu.ImuSample.yaw_rate), the accelerometer the longitudinal
    specific force [m/s²] in {B} (ImuSample.accel_x). Either may be None (missing or
    faulty): without a gyro the heading step is the wheels' (the WheelOdometry fallback)
    and no slip check runs; without an accelerometer only the rate check runs.
    """

    def __init__(self, params: GyroOdometryParams | None = None, pose: Pose | None = None) -> None:
        self.params = params or GyroOdometryParams()
        self._odo = WheelOdometry(self.params.track, pose)
        self._bias = float(self.params.bias)
        self._accel_offset = 0.0
        self._left: float | None = None
        self._right: float | None = None
        self._still_for = 0.0
        self._prestill = 0.0  # heading turned since the wheels stopped, before still_time
        self._speed: float | None = None  # the wheels' mean speed of the previous step
        self._v_body: float | None = None  # the speed of {B} used for the previous step
        self._v_lat = 0.0  # sideways speed of {B}: 0 but while slipping
        self._gyro_prev: float | None = None
        self._rate_err = 0.0
        self._acc_wheels = 0.0
        self._acc_imu = 0.0
        self._acc_seeded = False
        self._slip_left = 0.0  # s the slip flag still stays up
        self._still_n = 0  # standstill samples seen (the bias's fast start)
        self._ls = [0.0, 0.0, 0.0, 0.0, 0.0]  # forgetting sums: 1, x, y, xx, xy (scale)
        self._scale = float(self.params.scale)
        # scale_retro: the gyro's turn U since the start, the moment Σ ds·U·(−sin, cos) and
        # the time left to apply changes of k to that history (None: k not used yet)
        self._turn = 0.0
        self._moment = [0.0, 0.0]
        self._retro_left: float | None = None
        self._rate_left = 0.0  # s the rate check's excess still counts (slip_hold)
        self._disagree_for = 0.0
        self._disagree_sum = 0.0  # ∫ rate_err dt over the disagreement so far
        self._time = 0.0  # s since construction (the step detector's clock)
        # step detector: closed blocks [t0, t1, Σ d·dt, Σ dt, Σ ds·n̂ (2), Σ ds·t·n̂ (2)]
        self._blocks: list[list[float]] = []
        self._block = [0.0] * 8
        self._block[0] = math.nan
        self._state: GyroOdometryState | None = None

    @property
    def pose(self) -> Pose:
        return self._odo.pose

    @property
    def bias(self) -> float:
        return self._bias

    @property
    def scale(self) -> float:
        """The gyro's estimated scale factor k (1 until learnt or with scale_tau = 0)."""
        return self._scale

    def set_pose(self, pose: Pose) -> None:
        """Set the pose (e.g. from an external fix); the wheel baseline and bias are kept.
        The path before the fix no longer takes scale corrections (scale_retro)."""
        self._odo.set_pose(pose)
        self._turn = 0.0
        self._moment = [0.0, 0.0]
        self._blocks.clear()
        self._block = [math.nan] + [0.0] * 7

    def reset(self, pose: Pose | None = None, *, forget_wheels: bool = False) -> None:
        """Pose back to `pose`; forget_wheels=True also drops the wheel baseline."""
        self.set_pose(pose or Pose())
        if forget_wheels:
            self._left = self._right = None
            self._speed = None
            self._v_body = None

    def update(
        self,
        left: float,
        right: float,
        dt: float,
        yaw_rate: float | None = None,
        accel_x: float | None = None,
        accel_y: float | None = None,
        wheel_speeds: tuple[float, float] | None = None,
    ) -> GyroOdometryState:
        """Advance by one step of dt [s] to cumulative wheel travel left, right [m], with the
        gyro's body yaw rate [rad/s] and the longitudinal and lateral specific force [m/s²]
        in {B} of the step (None: not available). Non-finite wheels or dt raise ValueError,
        state unchanged; a non-finite gyro or accelerometer value counts as None.

        wheel_speeds (left, right) [m/s]: the drives' own velocity estimates of the same
        samples (AxisSample.wheel_speed). Given, they are what the gyro and accelerometer
        are compared with (slip, bias, scale, standstill) instead of travel/dt: a velocity
        is a state, so a cycle that got no new encoder frame (or two) in a timer-synced
        loop, or a period that jittered, does not turn into a speed of 0 then 2v (a wheel
        acceleration of ±v/dt, 100 m/s² at 1 m/s, which the slip check took for slip and
        the bias-step check, two seconds of it later, for a broken gyro). The distance
        is always the travel."""
        if not (isfinite(left) and isfinite(right)):
            raise ValueError(f"wheel positions must be finite, got {left!r}, {right!r}")
        if not (isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        if yaw_rate is not None and not isfinite(yaw_rate):
            yaw_rate = None
        if accel_x is not None and not isfinite(accel_x):
            accel_x = None
        if accel_y is not None and not isfinite(accel_y):
            accel_y = None
        p = self.params
        left0, right0 = self._left, self._right
        self._left, self._right = float(left), float(right)
        if left0 is None or right0 is None:
            return self._report(0.0, 0.0, yaw_rate, gyro_used=False)
        dl = left - left0
        dr = right - right0
        # (The conditional expressions below are max() and min() of two floats, which return
        # the first argument unless the second is strictly larger or smaller: the same values,
        # without a builtin call per comparison; update runs every control cycle.)
        a, b = abs(dl), abs(dr)
        moving = (b if b > a else a) / dt >= p.still_speed  # max(|dl|, |dr|) / dt
        v_l = v_r = math.nan
        if wheel_speeds is not None:
            v_l, v_r = wheel_speeds
        if isfinite(v_l) and isfinite(v_r):
            speed = 0.5 * (v_l + v_r)
            wheel_rate = (v_r - v_l) / p.track
            if not moving:
                a, b = abs(v_l), abs(v_r)
                moving = (b if b > a else a) >= p.still_speed
        else:
            speed = 0.5 * (dl + dr) / dt
            wheel_rate = (dr - dl) / (p.track * dt)
        self._still_for = still_for = 0.0 if moving else self._still_for + dt
        still = not moving and still_for >= p.still_time
        slipping = self._slip_left > 0.0  # the flag of the previous step

        # Bias: at standstill the gyro reads its bias; moving straight, its excess over the
        # wheels (slowly, and never while slipping).
        if yaw_rate is not None:
            bias = self._bias
            if still:
                self._still_n += 1
                g_tau, g_mean = dt / (p.bias_tau_still + dt), 1.0 / self._still_n
                bias += (yaw_rate - bias) * (g_mean if g_mean > g_tau else g_tau)
            elif (
                isfinite(p.bias_tau_moving) and not slipping and abs(wheel_rate) < p.track_max_rate
            ):
                err = yaw_rate - wheel_rate - bias
                bias += err * dt / (p.bias_tau_moving + dt)
            limit = p.bias_limit
            if bias < -limit:  # clamped to ±bias_limit
                bias = -limit
            elif bias > limit:
                bias = limit
            self._bias = bias
            if p.scale_tau > 0.0 and moving and not slipping:
                self._learn_scale(wheel_rate, yaw_rate - bias, dt)
            gyro = (yaw_rate - bias) / self._scale
        else:
            gyro = None

        # Slip: wheels against gyro (yaw), and against the accelerometer (along x).
        k = dt / (p.slip_filter_tau + dt)
        rate_err = math.nan
        acc_err = math.nan
        excess = False
        a_body = None
        if gyro is not None:
            target = 0.0 if still else wheel_rate - gyro
            self._rate_err = rate_err = self._rate_err + (target - self._rate_err) * k
            excess = abs(rate_err) > p.slip_rate
            rate_left = self._rate_left
            if excess:
                hold = p.slip_hold
                rate_left = dt if dt > hold else hold  # max(slip_hold, dt)
            if rate_left > 0.0:
                # One-signed and large on average, as a wrong gyro is: excesses of either
                # sign strung together (timing skew between the wheels' and the gyro's
                # samples on a loaded host, a turn's transient) average out and restart the
                # count.
                disagree_for = self._disagree_for + dt
                disagree_sum = self._disagree_sum + rate_err * dt
                if abs(disagree_sum) < p.slip_rate * disagree_for:
                    disagree_for = disagree_sum = 0.0
                self._disagree_for, self._disagree_sum = disagree_for, disagree_sum
                rate_left -= dt
                rate_left = rate_left if rate_left > 0.0 else 0.0  # max(0, rate_left - dt)
            else:
                self._disagree_for = self._disagree_sum = 0.0
            self._rate_left = rate_left
        else:
            self._disagree_for = self._disagree_sum = 0.0
        prev_speed, self._speed = self._speed, speed
        gyro_prev = self._gyro_prev
        if accel_x is not None and prev_speed is not None:
            if still:
                self._accel_offset += (accel_x - self._accel_offset) * dt / (p.bias_tau_still + dt)
            a_wheels = (speed - prev_speed) / dt
            a_imu = accel_x - self._accel_offset
            if gyro is not None:
                # From the accelerometer's position back to {B}: a_x = f_x + ω² x + ω̇ y.
                x_i, y_i = p.imu_position
                dw = 0.0 if gyro_prev is None else (gyro - gyro_prev) / dt
                a_imu += gyro * gyro * x_i + dw * y_i
            a_body = a_imu
            if not self._acc_seeded:
                self._acc_wheels, self._acc_imu, self._acc_seeded = a_wheels, a_imu, True
            else:
                self._acc_wheels += (a_wheels - self._acc_wheels) * k
                self._acc_imu += (a_imu - self._acc_imu) * k
            acc_err = self._acc_wheels - self._acc_imu
            excess = excess or abs(acc_err) > p.slip_accel
        self._gyro_prev = gyro
        if excess:
            hold = p.slip_hold
            slip_left = dt if dt > hold else hold  # max(slip_hold, dt)
        else:
            slip_left = self._slip_left - dt
            slip_left = slip_left if slip_left > 0.0 else 0.0  # max(0, slip_left - dt)
        self._slip_left = slip_left
        slip = slip_left > 0.0

        # Heading: held at standstill (zero-velocity update), else the gyro's, else the
        # wheels'. Distance: the wheels' mean; while slipping, see params.slip_distance.
        odo = self._odo
        from_gyro = gyro is not None and not still and (slip or p.heading == "gyro")
        if still:
            da = 0.0
            if self._prestill:
                # Standstill confirmed: the wheels stood for still_time, so what the gyro
                # (its bias, at the start not yet known) turned the heading in that time
                # was not a turn. At the start of a run: 4e-3 rad/s · 0.3 s = 1.2 mrad
                # that every lap after would have carried.
                odo.move_to(odo._x, odo._y, odo._a - self._prestill)
                self._turn -= self._prestill * self._scale
                self._prestill = 0.0
        elif from_gyro:
            da = gyro * dt
        else:
            da = (dr - dl) / p.track
        self._prestill = 0.0 if moving or still else self._prestill + da
        ds = 0.5 * (dl + dr)
        lat0 = self._v_lat
        lat = 0.0
        if slip and gyro is not None:
            mode = p.slip_distance
            v_body = self._v_body
            if mode == "accel" and (a_body is None or v_body is None):
                mode = "slower_wheel"
            if mode == "accel":
                w = da / dt
                v_end = v_body + (a_body + w * lat0) * dt
                ds = 0.5 * (v_body + v_end) * dt
                speed = v_end
                if accel_y is not None:
                    # the lateral specific force at {B}: a_y = f_y − ω̇ x + ω² y
                    x_i, y_i = p.imu_position
                    dw = 0.0 if gyro_prev is None else (gyro - gyro_prev) / dt
                    a_lat = accel_y - dw * x_i + gyro * gyro * y_i
                    lat = lat0 + (a_lat - w * v_body) * dt
            elif mode == "slower_wheel":
                half = 0.5 * p.track * da
                ds = dl + half if abs(dl) <= abs(dr) else dr - half
                speed = ds / dt
        self._v_body = speed
        self._v_lat = lat
        retro = p.scale_retro > 0.0 and (self._retro_left is None or self._retro_left > 0.0)
        watch = p.step_threshold > 0.0 and gyro is not None and moving and not still and not slip
        if retro or watch:
            # the arc's mean heading of this step, before it is integrated
            mid = odo._a + 0.5 * da
            sin_mid, cos_mid = sin(mid), cos(mid)
        if retro:
            # the history a later change of k corrects (see _learn_scale)
            u = da * self._scale if from_gyro else 0.0
            mid_turn = self._turn + 0.5 * u
            moment = self._moment
            moment[0] -= ds * mid_turn * sin_mid
            moment[1] += ds * mid_turn * cos_mid
            self._turn += u
            if self._retro_left is not None:
                self._retro_left -= dt
        self._time += dt
        step = 0.0
        if watch:
            # the sample's normal n̂·ds = (−sin, cos)·ds at the arc's mean heading
            step = self._watch_steps(gyro - wheel_rate, dt, -sin_mid * ds, cos_mid * ds)
        # The WheelOdometry arc with the heading step from the gyro: d_right − d_left = w·da.
        half = 0.5 * p.track * da
        odo.integrate(ds - half, ds + half)
        side = 0.5 * (lat0 + lat) * dt
        if side != 0.0:
            pose = odo.pose
            mid = pose.heading - 0.5 * da
            odo.set_pose(Pose(pose.x - side * sin(mid), pose.y + side * cos(mid), pose.heading))
        # every field, in order (protocol.frozen.tuple_new; tests/test_gyro_odometry.py
        # checks that each holds its own value)
        self._state = state = tuple_new(GyroOdometryState, (
            Pose(odo._x, odo._y, odo._a),  # pose
            gyro if gyro is not None else wheel_rate,  # yaw_rate
            speed,
            lat,  # lateral
            wheel_rate,  # wheel_yaw_rate
            self._bias,  # bias
            still,
            slip,
            rate_err,  # rate_error
            acc_err,  # accel_error
            from_gyro,  # gyro_used
            self._scale,  # scale
            self._disagree_for,  # disagree_for
            step,  # bias_step
        ))  # fmt: skip
        return state

    def _watch_steps(self, d: float, dt: float, nx: float, ny: float) -> float:
        """One moving sample without slip (the wheels are the reference) of d = gyro −
        wheels [rad/s] for the step detector (see GyroOdometryParams.step_threshold), with
        its normal n̂·ds (nx, ny) [m]; returns the step found, else 0."""
        p = self.params
        b = self._block
        t = self._time
        if math.isnan(b[0]):
            b[0] = t - dt
        b[1] = t
        b[2] += d * dt
        b[3] += dt
        b[4] += nx
        b[5] += ny
        b[6] += nx * t
        b[7] += ny * t
        size = p.step_window / 20.0
        if b[3] < size:
            return 0.0
        blocks = self._blocks
        blocks.append(b)
        self._block = [math.nan] + [0.0] * 7
        while blocks and blocks[-1][1] - blocks[0][0] > p.step_window + 1e-9:
            blocks.pop(0)
        total = sum(x[3] for x in blocks)
        if total < 0.8 * p.step_window:
            return 0.0
        if abs(sum(x[2] for x in blocks)) <= p.step_threshold * total:
            return 0.0
        # Two segments: 0 before block j, s_j after it; the best j explains the most of
        # Σd² (S_j² / T_j is the reduction of the squared residual by s_j = S_j / T_j).
        best, j_best = -1.0, 0
        s_sum = t_sum = 0.0
        for j in range(len(blocks) - 1, -1, -1):
            s_sum += blocks[j][2]
            t_sum += blocks[j][3]
            gain = s_sum * s_sum / t_sum
            if gain > best:
                best, j_best = gain, j
        after = blocks[j_best:]
        t_after = sum(x[3] for x in after)
        step = sum(x[2] for x in after) / t_after
        t_on = after[0][0]
        # The heading since the onset carried step·(t − t_on); the position that heading
        # error moved, to first order Σ ds·δα·n̂.
        m_x = sum(x[6] for x in after) - t_on * sum(x[4] for x in after)
        m_y = sum(x[7] for x in after) - t_on * sum(x[5] for x in after)
        if p.heading == "gyro":  # else the heading was the wheels' (but while slipping)
            pose = self._odo.pose
            self._odo.set_pose(
                Pose(
                    pose.x - step * m_x,
                    pose.y - step * m_y,
                    pose.heading - step * (self._time - t_on),
                )
            )
        self._bias += step * self._scale
        self._bias = min(max(self._bias, -p.bias_limit), p.bias_limit)
        blocks.clear()
        return step

    def _learn_scale(self, x: float, y: float, dt: float) -> None:
        """Weighted least squares y = k x + c with exponential forgetting (time constant
        scale_tau): k is the gyro's scale against the wheels, c absorbs their offset. When
        k changes (scale_retro), the heading and position since the start as if integrated
        with the new k (first order in Δ(1/k), exact for the heading: α₀ + U/k)."""
        p = self.params
        keep = 1.0 - dt / (p.scale_tau + dt)
        n, sx, sy, sxx, sxy = self._ls
        n = n * keep + 1.0
        sx = sx * keep + x
        sy = sy * keep + y
        sxx = sxx * keep + x * x
        sxy = sxy * keep + x * y
        self._ls = [n, sx, sy, sxx, sxy]
        var = sxx / n - (sx / n) ** 2
        cov = sxy / n - sx * sy / (n * n)
        if p.scale_prior > 0.0:
            w = p.scale_prior / dt * p.scale_min_rate**2
            k = (n * cov + w * p.scale) / (n * var + w)
        elif var < p.scale_min_rate**2:
            return
        else:
            k = cov / var
        # clamped to 1 ± scale_limit (min(max(k, lo), hi) written out)
        lo = 1.0 - p.scale_limit
        k = lo if lo > k else k
        hi = 1.0 + p.scale_limit
        k = hi if hi < k else k
        old = self._scale
        if k == old:
            return
        self._scale = k
        if not p.scale_retro > 0.0:
            return
        if self._retro_left is None:
            self._retro_left = p.scale_retro
        if self._retro_left <= 0.0:
            return
        eps = 1.0 / k - 1.0 / old
        odo = self._odo
        moment = self._moment
        odo.move_to(odo._x + eps * moment[0], odo._y + eps * moment[1], odo._a + eps * self._turn)

    def _report(self, speed: float, wheel_rate: float, yaw_rate, *, gyro_used: bool):
        return GyroOdometryState(
            pose=self._odo.pose,
            yaw_rate=wheel_rate if yaw_rate is None else yaw_rate - self._bias,
            speed=speed,
            lateral=0.0,
            wheel_yaw_rate=wheel_rate,
            bias=self._bias,
            still=False,
            slip=False,
            rate_error=math.nan,
            accel_error=math.nan,
            gyro_used=gyro_used,
            scale=self._scale,
        )
