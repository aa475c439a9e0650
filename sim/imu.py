"""The plant's IMU: a J1939 angular-rate and acceleration node fed by PyBullet's body state.

What a real MEMS IMU bolted to the chassis reports, at `rate_hz` (default 100 Hz):
  gyro  ω_s = M^T R^T ω_world · (1 + scale) + bias + noise
  accel f_s = M^T R^T (a_p − g_world) · (1 + scale) + bias + noise
with R the base's orientation in the world (PyBullet), M the mounting (sensor axes in {B},
ImuConfig.mounting_rpy_deg, the same R = Rz(yaw)·Ry(pitch)·Rx(roll) as
diffbot_hw.imu.Mounting.from_rpy), a_p the acceleration of the sensor's point p (`position`
in {B}) and g_world PyBullet's gravity vector (on a slope it is tilted, see sim/world.py).
An accelerometer measures specific force, so a level sensor at rest reads +g on its up axis.

a_p is the change of the point's velocity (v_com + ω × r, from getBaseVelocity) between
two samples over their interval: the mean acceleration over the sample period, what a
sensor's anti-alias filter delivers, and exact for the straight-line case. Noise is white
with the given density: per sample σ = density / √Δt. Bias = constant + a random walk
(σ = walk · √Δt per sample) + the bias steps injected so far. One seeded random.Random:
a run with the same seed and inputs is reproducible (lockstep determinism).

Faults (simulated time `at` [s]):
  ImuSilence(at, duration): no frames for `duration` s (default: for good).
  ImuStuck(at, duration): the frames repeat the last values sent before `at`.
  ImuBiasStep(at, gyro, accel): the biases jump by (x, y, z) [rad/s], [m/s²].

In lockstep the plant publishes at cycle boundaries, so the effective rate is at most one
sample of each message per cycle (100 Hz at the default 10 ms); in real time it can reach
one per physics step.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np
from scipy.spatial.transform import Rotation

from diffbot_hw.protocol.frozen import fast_init
from diffbot_hw.protocol.j1939_imu import (
    DEFAULT_PRIORITY,
    DEFAULT_SOURCE_ADDRESS,
    ImuAccel,
    ImuCodec,
    ImuRate,
)

__all__ = ["ImuBiasStep", "ImuConfig", "ImuEmulator", "ImuMeasurement", "ImuSilence", "ImuStuck"]

_EPS = 1e-9
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ImuSilence:
    at: float
    duration: float = math.inf


@dataclass(frozen=True)
class ImuStuck:
    at: float
    duration: float = math.inf


@dataclass(frozen=True)
class ImuBiasStep:
    at: float
    gyro: Vec3 = (0.0, 0.0, 0.0)
    accel: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ImuConfig:
    """The emulated IMU. Units SI: rad/s, m/s², s, m; mounting in degrees (TOML-friendly).

    enabled: the plant carries the IMU (diffbot-sim --no-imu, or `enabled = false`).
    source_address, priority: J1939 addressing of its frames.
    position: the sensor's point in {B} [m] (the chassis top, above the axle, by default).
    mounting_rpy_deg: the sensor frame's roll, pitch, yaw in {B} [deg].
    *_noise_density: white noise [rad/s/√Hz], [m/s²/√Hz]; *_bias: constant (x, y, z);
    *_bias_walk: random walk [rad/s/√s], [m/s²/√s]; *_scale_error: fraction (0.01 = 1 %).
    The defaults are those of a good automotive MEMS IMU: 0.01 deg/s/√Hz, 100 µg/√Hz,
    biases of a few tenths of a deg/s and a few hundredths of m/s².
    What the gyro's walk q = gyro_bias_walk costs a robot that drives without stopping
    (nothing on it observes the bias then: the wheels' yaw rate is ~1e-3 rad/s off on
    this plant): the bias moves by q·√T (1.6e-4 rad/s in 64 s), the heading by
    q·T^1.5/√3 rms (6 mrad over 2 laps of setup A, 22 mrad over 5), which the lap-5
    cross-track of a 5-lap odometry run shows (diffbot_hw.odometry.GyroOdometryParams).
    """

    enabled: bool = True
    source_address: int = DEFAULT_SOURCE_ADDRESS
    priority: int = DEFAULT_PRIORITY
    rate_hz: float = 100.0
    position: Vec3 = (0.0, 0.0, 0.30)
    mounting_rpy_deg: Vec3 = (0.0, 0.0, 0.0)
    gyro_noise_density: float = 1.7e-4
    gyro_bias: Vec3 = (0.002, -0.001, 0.004)
    gyro_bias_walk: float = 2e-5
    gyro_scale_error: float = 0.002
    accel_noise_density: float = 1e-3
    accel_bias: Vec3 = (0.03, -0.02, 0.05)
    accel_bias_walk: float = 1e-4
    accel_scale_error: float = 0.003
    seed: int = 0
    silence: tuple[ImuSilence, ...] = field(default_factory=tuple)
    stuck: tuple[ImuStuck, ...] = field(default_factory=tuple)
    bias_step: tuple[ImuBiasStep, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"imu.rate_hz must be > 0, got {self.rate_hz!r}")
        for name in (
            "gyro_noise_density",
            "gyro_bias_walk",
            "accel_noise_density",
            "accel_bias_walk",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"imu.{name} must be finite and >= 0, got {v!r}")
        for name in ("position", "mounting_rpy_deg", "gyro_bias", "accel_bias"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise ValueError(f"imu.{name} must be three finite numbers, got {v!r}")
        for name in ("gyro_scale_error", "accel_scale_error"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > -1.0):
                raise ValueError(f"imu.{name} must be finite and > -1, got {v!r}")
        ImuCodec(self.source_address, priority=self.priority)  # validates the addressing

    @property
    def mounting(self) -> np.ndarray:
        """M: sensor axes → {B}, v_B = M v_s."""
        r, p, y = (math.radians(a) for a in self.mounting_rpy_deg)
        return Rotation.from_euler("ZYX", (y, p, r)).as_matrix()


@fast_init  # one a sample: diffbot_hw.protocol.frozen
@dataclass(frozen=True, slots=True)
class ImuMeasurement:
    """One sample at simulated time t: truth in {B} and what the sensor reports in its axes.

    rate_body [rad/s], accel_body [m/s², specific force] are the error-free values in {B};
    rate, accel the sensor's readings (its axes, with scale, bias and noise)."""

    t: float
    rate_body: Vec3
    accel_body: Vec3
    rate: Vec3
    accel: Vec3


class ImuEmulator:
    """Produces the IMU's frames from the robot's state; see the module docstring."""

    def __init__(
        self,
        config: ImuConfig,
        gravity: Vec3 = (0.0, 0.0, -9.81),
        codec: ImuCodec | None = None,
    ) -> None:
        self.config = config
        self.codec = codec or ImuCodec(config.source_address, priority=config.priority)
        self.period = 1.0 / config.rate_hz
        # Plain floats throughout: numpy's per-call overhead on 3-vectors cost more than
        # the physics step this runs beside (measured: 100 us per sample against 20 us).
        self._g = tuple(float(x) for x in gravity)
        self._mt = tuple(tuple(float(x) for x in row) for row in config.mounting.T)
        self._p = tuple(float(x) for x in config.position)
        self._rng = random.Random(config.seed)
        self._gyro_bias = [float(x) for x in config.gyro_bias]
        self._accel_bias = [float(x) for x in config.accel_bias]
        sq = math.sqrt(self.period)
        self._walk = (config.gyro_bias_walk * sq, config.accel_bias_walk * sq)
        self._noise = (config.gyro_noise_density / sq, config.accel_noise_density / sq)
        self._scale = (1.0 + config.gyro_scale_error, 1.0 + config.accel_scale_error)
        # The twelve draw slots of a sample in measure's order; None when every stream
        # draws, else which slots do (a stream of sigma 0 draws nothing).
        slots = (*(bool(w) for _ in range(3) for w in self._walk),
                 *(bool(n) for n in self._noise for _ in range(3)))  # fmt: skip
        self._draws = sum(slots)
        self._skipped = None if all(slots) else slots
        self._steps = sorted(config.bias_step, key=lambda s: s.at)
        self._next: float | None = None
        self._prev: tuple[float, Vec3] | None = None  # (t, point velocity in world)
        self._last_sent: tuple[ImuRate, ImuAccel] | None = None
        self.last: ImuMeasurement | None = None
        self.frames_sent = 0

    def _active(self, faults, now: float):
        return bool(faults) and any(f.at - _EPS <= now < f.at + f.duration - _EPS for f in faults)

    def measure(self, now: float, raw: tuple) -> ImuMeasurement:
        """Sample at `now` from `SimRobot.raw_state()` (advances noise, walk and the
        acceleration's differencing window).

        Written out on local floats (the rotation, the mounting and the 3-vectors unpacked
        once), not as calls of `_mul` / `_mul_t` on tuples: this runs every control cycle
        and the calls, tuples and subscripts cost more than the arithmetic (~84k
        instructions a sample against ~60k). Every product and sum is the one the matrix
        helpers would form, in their order, so the floats are the same;
        tests/test_sim_imu.py checks it against a reference written with the helpers."""
        (_, q), ((vx, vy, vz), (wx, wy, wz)), _, offset = raw
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = _quat_matrix(q)
        p = self._p
        # COM -> sensor point in the world, and the point's velocity v + w x r.
        d0, d1, d2 = p[0] - offset[0], p[1] - offset[1], p[2] - offset[2]
        rx = r00 * d0 + r01 * d1 + r02 * d2
        ry = r10 * d0 + r11 * d1 + r12 * d2
        rz = r20 * d0 + r21 * d1 + r22 * d2
        px = vx + wy * rz - wz * ry
        py = vy + wz * rx - wx * rz
        pz = vz + wx * ry - wy * rx
        prev = self._prev
        if prev is None or now - prev[0] <= _EPS:
            ax = ay = az = 0.0
        else:
            h = now - prev[0]
            ux, uy, uz = prev[1]
            ax, ay, az = (px - ux) / h, (py - uy) / h, (pz - uz) / h
        self._prev = (now, (px, py, pz))
        gx, gy, gz = self._g
        # R^T w and R^T (a - g): the truth in {B}
        fx, fy, fz = ax - gx, ay - gy, az - gz
        rate_body = (
            r00 * wx + r10 * wy + r20 * wz,
            r01 * wx + r11 * wy + r21 * wz,
            r02 * wx + r12 * wy + r22 * wz,
        )
        accel_body = (
            r00 * fx + r10 * fy + r20 * fz,
            r01 * fx + r11 * fy + r21 * fz,
            r02 * fx + r12 * fy + r22 * fz,
        )
        while self._steps and self._steps[0].at <= now + _EPS:
            step = self._steps.pop(0)
            for k in range(3):
                self._gyro_bias[k] += step.gyro[k]
                self._accel_bias[k] += step.accel[k]
        wg, wa = self._walk
        ng, na = self._noise
        kg, ka = self._scale
        gb, ab = self._gyro_bias, self._accel_bias
        # The draws random.gauss(0, sigma) would make, in the same order (walks x, y, z
        # interleaved, then the rate's and the acceleration's noise), one batch a sample;
        # a stream of sigma 0 draws nothing and adds 0.0 (its slot: 0.0 + 0.0 * 0.0).
        draws = _normals(self._rng, self._draws)
        if self._skipped:
            it = iter(draws).__next__
            draws = [it() if on else 0.0 for on in self._skipped]
        zgx, zax, zgy, zay, zgz, zaz, zrx, zry, zrz, zfx, zfy, zfz = draws
        gb[0] = gbx = gb[0] + (0.0 + zgx * wg)
        ab[0] = abx = ab[0] + (0.0 + zax * wa)
        gb[1] = gby = gb[1] + (0.0 + zgy * wg)
        ab[1] = aby = ab[1] + (0.0 + zay * wa)
        gb[2] = gbz = gb[2] + (0.0 + zgz * wg)
        ab[2] = abz = ab[2] + (0.0 + zaz * wa)
        # M^T applied to the truth: the sensor's axes
        (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = self._mt
        bx, by, bz = rate_body
        sx = m00 * bx + m01 * by + m02 * bz
        sy = m10 * bx + m11 * by + m12 * bz
        sz = m20 * bx + m21 * by + m22 * bz
        bx, by, bz = accel_body
        tx = m00 * bx + m01 * by + m02 * bz
        ty = m10 * bx + m11 * by + m12 * bz
        tz = m20 * bx + m21 * by + m22 * bz
        rate = (
            kg * sx + gbx + (0.0 + zrx * ng),
            kg * sy + gby + (0.0 + zry * ng),
            kg * sz + gbz + (0.0 + zrz * ng),
        )
        accel = (
            ka * tx + abx + (0.0 + zfx * na),
            ka * ty + aby + (0.0 + zfy * na),
            ka * tz + abz + (0.0 + zfz * na),
        )
        m = ImuMeasurement(now, rate_body, accel_body, rate, accel)
        self.last = m
        return m

    def frames(self, now: float, raw: tuple | Callable[[], tuple]) -> list[can.Message]:
        """The frames due at simulated time `now` (an ARI and an ACCS per sample). `raw` is
        `SimRobot.raw_state()` or that method itself (then read only when a sample is due)."""
        if self._next is not None and now + _EPS < self._next:
            return []
        if self._next is None:
            self._next = now
        nxt = self._next + self.period
        if nxt + _EPS <= now:  # missed samples (a slow caller): back on the grid
            nxt = self._next + self.period * (math.floor((now - self._next) / self.period) + 1)
        self._next = nxt
        c = self.config
        m = self.measure(now, raw() if callable(raw) else raw)
        if c.silence and self._active(c.silence, now):
            return []
        if c.stuck and self._active(c.stuck, now) and self._last_sent is not None:
            rate_msg, accel_msg = self._last_sent
        else:
            rate_msg = ImuRate(*m.rate)
            accel_msg = ImuAccel(*m.accel)
            self._last_sent = (rate_msg, accel_msg)
        self.frames_sent += 2
        return [self.codec.encode(rate_msg), self.codec.encode(accel_msg)]


_TWO_PI = 2.0 * math.pi  # random.gauss's constant


def _normals(rng: random.Random, n: int) -> list[float]:
    """n standard normal draws, exactly those n calls of rng.gauss(0.0, 1.0) would return
    (Box-Muller pairs, cos first, the sin kept as the spare in rng.gauss_next), without n
    method calls."""
    spare = rng.gauss_next
    out = []
    if spare is not None and n:
        out.append(spare)
        spare = None
    uniform = rng.random
    log, sqrt, cos, sin = math.log, math.sqrt, math.cos, math.sin
    for _ in range((n - len(out) + 1) // 2):
        x2pi = uniform() * _TWO_PI
        g2rad = sqrt(-2.0 * log(1.0 - uniform()))
        out.append(cos(x2pi) * g2rad)
        out.append(sin(x2pi) * g2rad)
    if len(out) > n:  # an odd count: the last pair's sin waits for the next call
        spare = out.pop()
    rng.gauss_next = spare
    return out


def _quat_matrix(q) -> tuple[Vec3, Vec3, Vec3]:
    """Rotation matrix (rows) of PyBullet's (x, y, z, w) quaternion."""
    x, y, z, w = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )
