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

from controller.accelerations import wrap_angle  # the one wrap to (-π, π]

__all__ = [
    "GyroOdometry",
    "GyroOdometryParams",
    "GyroOdometryState",
    "Pose",
    "WheelOdometry",
    "wrap_angle",
]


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


@dataclass(frozen=True)
class GyroOdometryParams:
    """GyroOdometry's parameters (SI units).

    track [m]: wheel distance, for the wheels' own yaw rate (slip check, fallback).
    bias [rad/s]: initial gyro bias estimate; bias_limit [rad/s]: the estimate is clamped
        to ±bias_limit (a larger offset is a broken sensor, not a bias).
    still_speed [m/s], still_time [s]: both wheels slower than still_speed for still_time
        is standstill. At standstill the heading is held and the gyro's reading is the bias:
        b ← b + (ω_gyro − b)·g with g = max(dt/(bias_tau_still + dt), 1/n), n the still
        samples so far (the first standstill is a plain mean: a start-up hold of a second or
        two measures the bias to ~σ/√n instead of e^(−T/τ) of it); the longitudinal accelerometer's
        reading is likewise taken as its offset (sensor bias plus g·sin(pitch) on a slope).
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
    scale_tau [s]: the gyro's scale factor k (ω_gyro − b = k·ω_true) is estimated against
        the wheels by least squares with an intercept (which takes the wheels' own small
        yaw offset from tyre creep, so that it reaches neither k nor b), over the samples
        moving without slip, forgetting with time constant scale_tau; 0 = off (k = 1).
        scale_limit: |k − 1| is clamped to it; scale_min_rate [rad/s]: k is used only once
        the wheels' yaw rates seen have at least this standard deviation (turns to learn
        from). The heading step is then (ω_gyro − b)/k: a 0.2 % scale error on the plant
        costs a figure-eight lap ~5 cm of drift in one direction (the loops' errors add).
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
    scale_tau: float = 0.0
    scale_limit: float = 0.05
    scale_min_rate: float = 0.2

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
        for name in ("still_time", "slip_filter_tau", "slip_hold", "scale_tau"):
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
        if len(self.imu_position) != 2 or not all(math.isfinite(c) for c in self.imu_position):
            raise ValueError(f"imu_position must be (x, y) finite, got {self.imu_position!r}")


@dataclass(frozen=True, slots=True)
class GyroOdometryState:
    """One GyroOdometry update.

    pose; yaw_rate [rad/s] used for the heading (gyro less bias, or the wheels' when no gyro
    reading was given); speed [m/s] of {B} from the wheels (while slipping: see
    GyroOdometryParams.slip_distance); lateral [m/s] sideways speed of {B} (0 but while
    slipping with a lateral accelerometer); wheel_yaw_rate [rad/s] from the wheels; bias
    [rad/s] estimate; still: at standstill; slip: the slip flag; rate_error [rad/s] and
    accel_error [m/s²]: the filtered wheels-minus-IMU differences (NaN where not
    measured); gyro_used: the heading step came from the gyro."""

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
        self._scale = 1.0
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
        """Set the pose (e.g. from an external fix); the wheel baseline and bias are kept."""
        self._odo.set_pose(pose)

    def reset(self, pose: Pose | None = None, *, forget_wheels: bool = False) -> None:
        """Pose back to `pose`; forget_wheels=True also drops the wheel baseline."""
        self._odo.set_pose(pose or Pose())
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
    ) -> GyroOdometryState:
        """Advance by one step of dt [s] to cumulative wheel travel left, right [m], with the
        gyro's body yaw rate [rad/s] and the longitudinal and lateral specific force [m/s²]
        in {B} of the step (None: not available). Non-finite wheels or dt raise ValueError,
        state unchanged; a non-finite gyro or accelerometer value counts as None."""
        if not (math.isfinite(left) and math.isfinite(right)):
            raise ValueError(f"wheel positions must be finite, got {left!r}, {right!r}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        if yaw_rate is not None and not math.isfinite(yaw_rate):
            yaw_rate = None
        if accel_x is not None and not math.isfinite(accel_x):
            accel_x = None
        if accel_y is not None and not math.isfinite(accel_y):
            accel_y = None
        p = self.params
        if self._left is None or self._right is None:
            self._left, self._right = float(left), float(right)
            return self._report(0.0, 0.0, yaw_rate, gyro_used=False)
        dl = left - self._left
        dr = right - self._right
        self._left, self._right = float(left), float(right)
        speed = 0.5 * (dl + dr) / dt
        wheel_rate = (dr - dl) / (p.track * dt)
        moving = max(abs(dl), abs(dr)) / dt >= p.still_speed
        self._still_for = 0.0 if moving else self._still_for + dt
        still = self._still_for >= p.still_time and not moving

        # Bias: at standstill the gyro reads its bias; moving straight, its excess over the
        # wheels (slowly, and never while slipping).
        if yaw_rate is not None:
            if still:
                self._still_n += 1
                gain = max(dt / (p.bias_tau_still + dt), 1.0 / self._still_n)
                self._bias += (yaw_rate - self._bias) * gain
            elif (
                math.isfinite(p.bias_tau_moving)
                and not self._slip_left > 0.0
                and abs(wheel_rate) < p.track_max_rate
            ):
                err = yaw_rate - wheel_rate - self._bias
                self._bias += err * dt / (p.bias_tau_moving + dt)
            self._bias = min(max(self._bias, -p.bias_limit), p.bias_limit)
            if p.scale_tau > 0.0 and moving and not self._slip_left > 0.0:
                self._learn_scale(wheel_rate, yaw_rate - self._bias, dt)
            gyro = (yaw_rate - self._bias) / self._scale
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
            self._rate_err += (target - self._rate_err) * k
            rate_err = self._rate_err
            excess = abs(rate_err) > p.slip_rate
        prev_speed, self._speed = self._speed, speed
        if accel_x is not None and prev_speed is not None:
            if still:
                self._accel_offset += (accel_x - self._accel_offset) * dt / (p.bias_tau_still + dt)
            a_wheels = (speed - prev_speed) / dt
            a_imu = accel_x - self._accel_offset
            if gyro is not None:
                # From the accelerometer's position back to {B}: a_x = f_x + ω² x + ω̇ y.
                x_i, y_i = p.imu_position
                dw = 0.0 if self._gyro_prev is None else (gyro - self._gyro_prev) / dt
                a_imu += gyro * gyro * x_i + dw * y_i
            a_body = a_imu
            if not self._acc_seeded:
                self._acc_wheels, self._acc_imu, self._acc_seeded = a_wheels, a_imu, True
            else:
                self._acc_wheels += (a_wheels - self._acc_wheels) * k
                self._acc_imu += (a_imu - self._acc_imu) * k
            acc_err = self._acc_wheels - self._acc_imu
            excess = excess or abs(acc_err) > p.slip_accel
        a_lat = None
        if accel_y is not None and gyro is not None:
            x_i, y_i = p.imu_position
            dw = 0.0 if self._gyro_prev is None else (gyro - self._gyro_prev) / dt
            a_lat = accel_y - dw * x_i + gyro * gyro * y_i
        self._gyro_prev = gyro
        if excess:
            self._slip_left = max(p.slip_hold, dt)
        else:
            self._slip_left = max(0.0, self._slip_left - dt)
        slip = self._slip_left > 0.0

        # Heading: held at standstill (zero-velocity update), else the gyro's, else the
        # wheels'. Distance: the wheels' mean; while slipping, see params.slip_distance.
        if still:
            da = 0.0
        elif gyro is not None and (slip or p.heading == "gyro"):
            da = gyro * dt
        else:
            da = (dr - dl) / p.track
        ds = 0.5 * (dl + dr)
        mode = p.slip_distance if slip and gyro is not None else "mean"
        if mode == "accel" and (a_body is None or self._v_body is None):
            mode = "slower_wheel"
        lat0 = self._v_lat
        lat = 0.0
        if mode == "accel":
            w = da / dt
            v_end = self._v_body + (a_body + w * lat0) * dt
            ds = 0.5 * (self._v_body + v_end) * dt
            speed = v_end
            if a_lat is not None:
                lat = lat0 + (a_lat - w * self._v_body) * dt
        elif mode == "slower_wheel":
            half = 0.5 * p.track * da
            ds = dl + half if abs(dl) <= abs(dr) else dr - half
            speed = ds / dt
        self._v_body = speed
        self._v_lat = lat
        self._integrate(ds, da)
        side = 0.5 * (lat0 + lat) * dt
        if side != 0.0:
            pose = self._odo.pose
            mid = pose.heading - 0.5 * da
            self._odo.set_pose(
                Pose(pose.x - side * math.sin(mid), pose.y + side * math.cos(mid), pose.heading)
            )
        self._state = GyroOdometryState(
            pose=self._odo.pose,
            yaw_rate=gyro if gyro is not None else wheel_rate,
            speed=speed,
            lateral=lat,
            wheel_yaw_rate=wheel_rate,
            bias=self._bias,
            still=still,
            slip=slip,
            rate_error=rate_err,
            accel_error=acc_err,
            gyro_used=gyro is not None and not still and (slip or p.heading == "gyro"),
            scale=self._scale,
        )
        return self._state

    def _learn_scale(self, x: float, y: float, dt: float) -> None:
        # Weighted least squares y = k x + c with exponential forgetting (time constant
        # scale_tau): k is the gyro's scale against the wheels, c absorbs their offset.
        p = self.params
        keep = 1.0 - dt / (p.scale_tau + dt)
        ls = self._ls
        for i, v in enumerate((1.0, x, y, x * x, x * y)):
            ls[i] = ls[i] * keep + v
        n, sx, sy, sxx, sxy = ls
        var = sxx / n - (sx / n) ** 2
        if var < p.scale_min_rate**2:
            return
        k = (sxy / n - sx * sy / (n * n)) / var
        self._scale = min(max(k, 1.0 - p.scale_limit), 1.0 + p.scale_limit)

    def _integrate(self, ds: float, da: float) -> None:
        # The WheelOdometry arc with the heading step from the gyro: d_right − d_left = w·da.
        half = 0.5 * self.params.track * da
        self._odo.integrate(ds - half, ds + half)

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
        )
