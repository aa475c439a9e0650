"""The IMU node on the bus: J1939 angular rate and acceleration, judged on receipt, in {B}.

`ImuNode.attach(bus)` adds a frame listener to a DriveBus (its public API only): the bus's
reader thread hands every received 29-bit frame to `ImuNode.on_frame`, which keeps those of
the configured source address (any priority, see diffbot_hw.protocol.j1939_imu) and
ignores everything else. The CANSimple codec of the bus classifies those 29-bit frames as
EXTENDED_ID (counted, logged once), which is harmless.

Each frame is judged when it arrives, like an encoder frame:
  - values J1939 marks as not available / error / reserved, or a figure of merit of
    ERROR or NOT_AVAILABLE, on an axis the body component needs -> NOT_AVAILABLE or
    SENSOR_ERROR;
  - a body rate above `max_rate` or a specific force above `max_accel` -> IMPLAUSIBLE
    (the sensor saturates at ±252 deg/s, so a value at full scale is not a measurement);
  - a measurement latency the sensor reports above `timeout` -> STALE;
  - a short frame -> BAD_DLC.
A frame that fails is counted and named in `ImuSample.fault`; the last good reading is kept.
`ImuNode.fault(now)` adds the read-time judgement: no good rate frame for `timeout` -> STALE
(NO_DATA before the first).

Mounting: the sensor's axes are configuration (DESIGN.md). `Mounting.matrix` R maps sensor
axes to {B} (x forward, y left, z up): v_B = R · v_sensor; `Mounting.from_rpy(roll,
pitch, yaw)` builds R = Rz(yaw) · Ry(pitch) · Rx(roll) [rad], the sensor frame's
orientation in {B}. Body yaw rate = (R · ω_sensor)_z [rad/s]; accelerations are specific
force (a − g) in {B} [m/s²], so a level robot at rest reads (0, 0, +9.81).

Threading: the reader thread writes, the control loop reads; the latest `ImuSample` is
immutable and swapped in by one reference assignment.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, NamedTuple

import can

from diffbot_hw.bus import DriveBus
from diffbot_hw.odometry import GyroOdometryParams
from diffbot_hw.protocol.frozen import tuple_new
from diffbot_hw.protocol.j1939_imu import (
    ALL_OK,
    ALL_VALID,
    DEFAULT_SOURCE_ADDRESS,
    PGN_ARI,
    FigureOfMerit,
    ImuAccel,
    ImuCodec,
    ImuFrameKind,
    ImuRate,
    SignalStatus,
)
from diffbot_hw.settings import check_fields, from_table, spec

__all__ = [
    "ImuCycle",
    "ImuFault",
    "ImuFaultKind",
    "ImuNode",
    "ImuParams",
    "ImuReading",
    "ImuSample",
    "Mounting",
]

_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
_VALID = SignalStatus.VALID
_VALID3 = ALL_VALID
_FOM_OK3 = ALL_OK
_ALL_VALID = (True, True, True)
_BAD_FOM = (FigureOfMerit.ERROR, FigureOfMerit.NOT_AVAILABLE)
_FRAME_OK = ImuFrameKind.OK


@dataclass(frozen=True)
class Mounting:
    """Rotation R from the sensor's axes to {B} (v_B = R · v_sensor), rows of floats."""

    matrix: tuple[tuple[float, float, float], ...] = _IDENTITY

    def __post_init__(self) -> None:
        m = self.matrix
        if len(m) != 3 or any(len(row) != 3 for row in m):
            raise ValueError(f"mounting must be a 3x3 matrix, got {m!r}")
        rows = tuple(tuple(float(v) for v in row) for row in m)
        if not all(math.isfinite(v) for row in rows for v in row):
            raise ValueError(f"mounting must be finite, got {m!r}")
        for i in range(3):
            for j in range(3):
                dot = sum(rows[i][k] * rows[j][k] for k in range(3))
                if abs(dot - (1.0 if i == j else 0.0)) > 1e-6:
                    raise ValueError(f"mounting must be a rotation (orthonormal), got {m!r}")
        if _det(rows) < 0:
            raise ValueError(f"mounting must be a rotation, not a reflection: {m!r}")
        object.__setattr__(self, "matrix", rows)
        # to_body runs for every IMU frame: which terms each body axis sums, worked out once.
        terms = tuple(
            tuple((rows[i][j], j) for j in range(3) if abs(rows[i][j]) > 1e-12) for i in range(3)
        )
        object.__setattr__(self, "_terms", terms)
        # The usual mounting (axes aligned, perhaps reversed or swapped): one term a row.
        single = tuple(row[0] for row in terms) if all(len(row) == 1 for row in terms) else None
        object.__setattr__(self, "_single", single)

    @classmethod
    def from_rpy(cls, roll: float, pitch: float, yaw: float) -> Mounting:
        """R = Rz(yaw) · Ry(pitch) · Rx(roll), angles [rad] of the sensor frame in {B}."""
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        return cls(
            (
                (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
                (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
                (-sp, cp * sr, cp * cr),
            )
        )

    @classmethod
    def parse(cls, value: Any) -> Mounting:
        """From configuration: [roll, pitch, yaw] in degrees, or a 3x3 matrix (rows)."""
        if isinstance(value, Mounting):
            return value
        if isinstance(value, Sequence) and len(value) == 3:
            if all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
                return cls.from_rpy(*(math.radians(float(v)) for v in value))
            if all(isinstance(r, Sequence) for r in value):
                return cls(tuple(tuple(r) for r in value))
        raise ValueError(
            f"mounting must be [roll, pitch, yaw] in degrees or a 3x3 matrix, got {value!r}"
        )

    def row_uses(self, i: int) -> tuple[int, ...]:
        """Sensor axes that body axis i depends on."""
        return tuple(j for j in range(3) if abs(self.matrix[i][j]) > 1e-12)

    def to_body(self, v: Sequence[float], valid: Sequence[bool] = (True, True, True)) -> tuple:
        """R · v; a body component is NaN if a sensor axis it depends on is not valid."""
        all_valid = valid[0] and valid[1] and valid[2]
        single = self._single  # type: ignore[attr-defined]
        if all_valid and single is not None:
            # sum() of one float term, written out: 0.0 + c v (bit for bit, -0.0 too)
            (c0, j0), (c1, j1), (c2, j2) = single
            return (0.0 + c0 * v[j0], 0.0 + c1 * v[j1], 0.0 + c2 * v[j2])
        out = []
        for terms in self._terms:  # type: ignore[attr-defined]
            if all_valid or all(valid[j] for _, j in terms):
                out.append(sum([c * v[j] for c, j in terms]))
            else:
                out.append(math.nan)
        return tuple(out)


def _det(m: tuple[tuple[float, ...], ...]) -> float:
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


@dataclass(frozen=True)
class ImuParams:
    """The ``[imu]`` config section and the IMU node's runtime parameters: one class.

    source_address 0..255 (J1939); mounting sensor → {B} ([roll, pitch, yaw] in degrees or
    a 3x3 matrix in the file, a :class:`Mounting` at run time); timeout [s] without a good
    rate frame before the IMU is stale (also the largest latency a frame may report);
    max_rate [rad/s] about any body axis and max_accel [m/s²] along any body axis before a
    frame is implausible; stuck_frames: that many consecutive rate frames with the same
    three raw values are a stuck sensor (a live gyro's noise moves its last bits every
    frame), 0 = no check; settle [s]: the daemon holds the robot still (zero torque) this
    long before it starts on the path, so that the odometry measures the gyro's bias at
    standstill (cycles not counted, no telemetry; the control time starts after them, so
    the plant's simulated time leads it by round(settle · rate_hz) periods);
    max_slip_time [s]: the wheels' yaw rate and the gyro's disagreeing beyond slip_rate,
    one-signed, for longer than this (GyroOdometryState.disagree_for: the rate check
    alone, not the accelerometer's, and not a string of excesses of either sign that
    timing skew on a loaded host makes) is a gyro that is wrong (a bias step beyond
    slip_rate, a broken sensor), not slip; smaller bias steps are corrected by the
    odometry (GyroOdometryParams.step_threshold);
    required: whether the daemon must stop (True) or fall back to the encoders (False) when
    the IMU is silent or faulty; odometry: the
    :class:`~diffbot_hw.odometry.GyroOdometryParams` (``[imu.odometry]``; its ``track`` is
    the robot's)."""

    source_address: int = spec(DEFAULT_SOURCE_ADDRESS, min=0, max=0xFF, doc="J1939 source address")
    # The file's form ([roll, pitch, yaw] or rows) is turned into a Mounting on construction.
    mounting: Mounting | tuple = spec(
        default_factory=Mounting, doc="sensor axes in {B}: [roll, pitch, yaw] deg or a 3x3 matrix"
    )
    timeout: float = spec(0.1, gt=0.0, doc="[s] without a good rate frame: the IMU is silent")
    max_rate: float = spec(4.0, gt=0.0, doc="[rad/s] body rate beyond which a frame is implausible")
    max_accel: float = spec(
        40.0, gt=0.0, doc="[m/s^2] specific force beyond which a frame is implausible"
    )
    stuck_frames: int = spec(
        50, min=0, doc="identical consecutive rate frames that mean a stuck sensor; 0 = off"
    )
    settle: float = spec(
        0.0,
        min=0.0,
        max=60.0,
        doc="[s] the daemon holds still (zero torque) at the start: the gyro bias is measured",
    )
    max_slip_time: float = spec(
        2.0,
        gt=0.0,
        doc="[s] wheels and gyro disagreeing longer than this is a faulty gyro, not slip",
    )
    required: bool = spec(
        False, doc="true: IMU silence or a bad frame stops the robot; false: encoders"
    )
    odometry: GyroOdometryParams = spec(
        default_factory=GyroOdometryParams, doc="[imu.odometry]: GyroOdometryParams"
    )

    def __post_init__(self) -> None:
        if not isinstance(self.mounting, Mounting):
            try:
                object.__setattr__(self, "mounting", Mounting.parse(self.mounting))
            except ValueError as exc:
                raise ValueError(f"imu.mounting: {exc}") from None
        try:
            check_fields(self)
        except ValueError as exc:
            raise ValueError(str(exc).replace("config key '", "config key 'imu.")) from None

    @classmethod
    def from_mapping(cls, section: Mapping[str, Any]) -> ImuParams:
        """From a config table [imu] (diffbot_hw.settings.from_table; errors name the key)."""
        return from_table(cls, section, "imu")


class ImuFaultKind(Enum):
    """Why an IMU frame or the IMU as a whole is not usable."""

    NOT_AVAILABLE = "not_available"  # J1939 "not available"/reserved on a needed axis
    SENSOR_ERROR = "sensor_error"  # J1939 error indicator or figure of merit ERROR
    IMPLAUSIBLE = "implausible"  # beyond max_rate / max_accel
    BAD_DLC = "bad_dlc"
    STALE = "stale"  # no good rate frame within timeout, or a reported latency beyond it
    NO_DATA = "no_data"  # no good rate frame yet


@dataclass(frozen=True, slots=True)
class ImuFault:
    """A fault as a value: kind, the node (J1939 source address), detail, time [s]."""

    kind: ImuFaultKind
    source_address: int
    detail: str = ""
    time: float = math.nan


# ImuReading and ImuSample are NamedTuples, not frozen dataclasses: both are built for
# every IMU frame (two a cycle), and one tuple costs a fraction of a frozen dataclass's
# slot stores, even protocol.frozen.fast_init's (ImuSample ~1.3k instructions against
# ~7.4k; issue 14, bench/host_frames.py). Immutable either way.


class ImuReading(NamedTuple):
    """One good frame in {B}: body (x, y, z) [rad/s or m/s²], NaN where the mounting needs
    an axis the frame did not carry; time = local receive time [s]; latency [s] the sensor
    reported (None if not); raw the decoded sensor-frame message."""

    body: tuple[float, float, float]
    time: float
    latency: float | None
    raw: ImuRate | ImuAccel

    @property
    def measured_at(self) -> float:
        """Receive time less the reported latency: when the sensor sampled."""
        return self.time - (self.latency or 0.0)


class ImuSample(NamedTuple):
    """Consistent snapshot of the IMU: the latest good rate and acceleration readings (None
    until received), the verdicts on the latest frame of each group (None: it was good)
    and counters."""

    rate: ImuReading | None = None
    accel: ImuReading | None = None
    rate_fault: ImuFault | None = None
    accel_fault: ImuFault | None = None
    rate_frames: int = 0
    accel_frames: int = 0
    bad_frames: int = 0
    latched: ImuFault | None = None  # the first bad frame's fault, kept (like an axis's)

    @property
    def fault(self) -> ImuFault | None:
        """The latest rate frame's fault, else the latest acceleration frame's."""
        return self.rate_fault or self.accel_fault

    @property
    def yaw_rate(self) -> float | None:
        """Body yaw rate [rad/s] of the latest good rate frame."""
        return None if self.rate is None else self.rate.body[2]

    @property
    def accel_x(self) -> float | None:
        """Longitudinal specific force [m/s²] in {B} of the latest good acceleration frame."""
        return None if self.accel is None else self.accel.body[0]

    @property
    def accel_y(self) -> float | None:
        """Lateral specific force [m/s²] in {B} of the latest good acceleration frame (NaN if
        the mounting needs an axis that frame lacked)."""
        return None if self.accel is None else self.accel.body[1]

    def rate_age(self, now: float) -> float:
        return math.inf if self.rate is None else now - self.rate.time

    def accel_age(self, now: float) -> float:
        return math.inf if self.accel is None else now - self.accel.time


class ImuCycle(NamedTuple):
    """What one control cycle may use of the IMU (ImuNode.reading): yaw_rate [rad/s] and
    accel_x, accel_y [m/s², specific force in {B}], each None when missing, stale, faulty
    or NaN; fault: ImuNode.fault(now) (None when the rate is usable). A NamedTuple like
    ImuSample: ImuNode.inputs's tuple, named."""

    yaw_rate: float | None
    accel_x: float | None
    accel_y: float | None
    fault: ImuFault | None


def _with_rate(s: ImuSample, reading: ImuReading) -> ImuSample:
    """s._replace(rate=reading, rate_fault=None, rate_frames=s.rate_frames + 1), written
    out (one tuple.__new__, not _replace's keyword walk): a good rate frame's sample
    (every cycle's). tests/test_imu_node.py checks both against _replace over every
    field, so a new field cannot be dropped."""
    return tuple_new(ImuSample, (
        reading, s.accel, None, s.accel_fault, s.rate_frames + 1, s.accel_frames,
        s.bad_frames, s.latched,
    ))  # fmt: skip


def _with_accel(s: ImuSample, reading: ImuReading) -> ImuSample:
    """s._replace(accel=reading, accel_fault=None, accel_frames=s.accel_frames + 1),
    written out: a good acceleration frame's sample."""
    return tuple_new(ImuSample, (
        s.rate, reading, s.rate_fault, None, s.rate_frames, s.accel_frames + 1,
        s.bad_frames, s.latched,
    ))  # fmt: skip


class ImuNode:
    """Receives and judges the IMU's frames; `sample` is the latest ImuSample."""

    def __init__(self, params: ImuParams | None = None, codec: ImuCodec | None = None) -> None:
        self.params = params or ImuParams()
        self.codec = codec or ImuCodec(self.params.source_address)
        if self.codec.source_address != self.params.source_address:
            raise ValueError(
                f"codec source address {self.codec.source_address} differs from "
                f"imu.source_address {self.params.source_address}"
            )
        self._sample = ImuSample()
        m = self.params.mounting
        # Only the body axes the daemon uses must be valid for a frame to count as good:
        # z for the rate (yaw), x for the acceleration (slip along the wheels).
        self._needs_rate = m.row_uses(2)
        self._needs_accel = m.row_uses(0)
        self._same_raw = 0  # consecutive rate frames with the previous frame's raw values
        self._last_raw: tuple | None = None

    def attach(self, bus: DriveBus) -> ImuNode:
        """Listen to every extended-id frame `bus` receives (DriveBus.add_frame_listener;
        the drives' 11-bit frames are not the IMU's)."""
        bus.add_frame_listener(self.on_frame, extended_only=True)
        return self

    @property
    def sample(self) -> ImuSample:
        return self._sample

    def receive(self, frame: can.Message, rx_time: float) -> ImuFault | None:
        """Judge and keep one frame; returns its fault (None if good or not the IMU's)."""
        return self.on_frame(frame, None, rx_time)

    def on_frame(self, frame: can.Message, _decoded: object, rx_time: float) -> ImuFault | None:
        """:meth:`receive` with DriveBus's frame-listener signature (the CANSimple decode is
        not used): the bus calls it for every 29-bit frame, and the IMU codec's decode
        tells the IMU's frames from any other (OTHER: ignored, None)."""
        kind, pgn, _, msg = self.codec.decode(frame)
        is_rate = pgn == PGN_ARI
        what = "rate" if is_rate else "accel"
        if kind is not _FRAME_OK:
            if kind is ImuFrameKind.BAD_DLC:
                detail = f"{what} dlc {frame.dlc}"
                return self._bad(is_rate, ImuFaultKind.BAD_DLC, detail, rx_time)
            return None
        status = msg.status
        # A frame of a healthy sensor carries the decoder's shared all-valid, all-OK
        # tuples: nothing for the per-axis checks to find (every IMU frame comes here).
        if status is not _VALID3 or msg.fom is not _FOM_OK3:
            for j in self._needs_rate if is_rate else self._needs_accel:
                st, fom, axis = status[j], msg.fom[j], "xyz"[j]
                if st is SignalStatus.ERROR or fom is FigureOfMerit.ERROR:
                    return self._bad(is_rate, ImuFaultKind.SENSOR_ERROR, f"{what} {axis}", rx_time)
                if st is not SignalStatus.VALID or fom in _BAD_FOM:
                    detail = f"{what} {axis}: {st.name.lower()}, fom {fom.name.lower()}"
                    return self._bad(is_rate, ImuFaultKind.NOT_AVAILABLE, detail, rx_time)
        valid = (
            _ALL_VALID
            if status is _VALID3 or status == _VALID3
            else tuple(st is _VALID for st in status)
        )
        params = self.params
        values = (msg.x, msg.y, msg.z)
        body = params.mounting.to_body(values, valid)
        limit = params.max_rate if is_rate else params.max_accel
        b0, b1, b2 = body
        # NaN compares False; an infinite component is not judged (as below)
        if abs(b0) > limit or abs(b1) > limit or abs(b2) > limit:
            for i, v in enumerate(body):
                if math.isfinite(v) and abs(v) > limit:
                    detail = f"body {what} {'xyz'[i]} = {v:.4g} beyond {limit:g}"
                    return self._bad(is_rate, ImuFaultKind.IMPLAUSIBLE, detail, rx_time)
        latency = msg.latency
        if latency is not None and latency > params.timeout:
            detail = f"{what} latency {latency * 1e3:.1f} ms"
            return self._bad(is_rate, ImuFaultKind.STALE, detail, rx_time)
        if is_rate and params.stuck_frames:
            # A live gyro's noise (several LSB of 1/128 deg/s) changes some axis's raw
            # value every frame; the same three values frame after frame are a frozen
            # sensor or a gateway repeating its last frame.
            self._same_raw = self._same_raw + 1 if values == self._last_raw else 0
            self._last_raw = values
            if self._same_raw >= params.stuck_frames:
                detail = f"rate values unchanged for {self._same_raw + 1} frames"
                return self._bad(is_rate, ImuFaultKind.IMPLAUSIBLE, detail, rx_time)
        reading = tuple_new(ImuReading, (body, rx_time, latency, msg))  # (NamedTuple, as above)
        s = self._sample
        if is_rate:
            self._sample = _with_rate(s, reading)
        else:
            self._sample = _with_accel(s, reading)
        return None

    def _bad(self, is_rate: bool, kind: ImuFaultKind, detail: str, t: float) -> ImuFault:
        fault = ImuFault(kind, self.params.source_address, detail, t)
        s = self._sample
        latched = s.latched or fault
        if is_rate:
            self._sample = s._replace(
                rate_fault=fault, bad_frames=s.bad_frames + 1, latched=latched
            )
        else:
            self._sample = s._replace(
                accel_fault=fault, bad_frames=s.bad_frames + 1, latched=latched
            )
        return fault

    def fault(self, now: float) -> ImuFault | None:
        """The IMU's state for a control cycle at `now` (the bus clock): NO_DATA before the
        first good rate frame, STALE when the latest is older than timeout, else the latest
        rate frame's fault (None when it was good). Acceleration faults are in `sample`:
        without acceleration only the slip check along the wheels is lost."""
        return self.inputs(now)[3]

    def reading(self, now: float) -> ImuCycle:
        """The inputs of GyroOdometry.update for a cycle at `now` (the bus clock): values of
        good frames no older than timeout, else None (a NaN one too); the rate's fault
        alongside (:meth:`fault`)."""
        return tuple_new(ImuCycle, self.inputs(now))

    def inputs(
        self, now: float
    ) -> tuple[float | None, float | None, float | None, ImuFault | None]:
        """:meth:`reading`'s fields as a plain tuple (yaw_rate, accel_x, accel_y, fault):
        what the control loop unpacks every cycle, without building the ImuCycle."""
        s = self._sample
        params = self.params
        timeout = params.timeout
        rate = s.rate
        yaw = None
        if rate is None:
            sa = params.source_address
            fault = ImuFault(ImuFaultKind.NO_DATA, sa, "no good rate frame yet", now)
        else:
            age = now - rate.time
            if age > timeout:
                sa = params.source_address
                fault = ImuFault(ImuFaultKind.STALE, sa, f"rate {age * 1e3:.0f} ms old", now)
            else:
                fault = s.rate_fault
                if fault is None:
                    yaw = rate.body[2]
                    if not math.isfinite(yaw):
                        yaw = None
        accel_x = accel_y = None
        accel = s.accel
        if accel is not None and s.accel_fault is None and not now - accel.time > timeout:
            accel_x, accel_y, _ = accel.body
            if not math.isfinite(accel_x):
                accel_x = None
            if not math.isfinite(accel_y):
                accel_y = None
        return yaw, accel_x, accel_y, fault
