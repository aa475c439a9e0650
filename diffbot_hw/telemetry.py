"""Per-cycle telemetry written off the control loop's hot path.

The loop hands each record (a tuple of floats/ints/strings in :data:`COLUMNS` order) to
:meth:`TelemetryWriter.put`; a background thread formats and writes the CSV, so disk
latency never reaches the control cycle. Nothing is dropped: ``close`` drains what is left
and flushes before returning.
"""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TextIO

from diffbot_hw.background import BackgroundWriter


@dataclasses.dataclass(frozen=True)
class Field:
    """One field of the per-cycle record: its name (the CSV column), JSON type and unit.

    ``kind`` is ``"number"`` (float; NaN where unknown, e.g. the true pose on a robot),
    ``"integer"``, ``"boolean"`` (written 0/1 in the CSV) or ``"string"``.
    """

    name: str
    unit: str = ""
    doc: str = ""
    kind: str = "number"


#: The per-cycle record, in the order of the tuple the loop builds: the one description
#: the CSV header, the MCAP record schema (:mod:`diffbot_hw.mcap_log`) and readers share.
FIELDS: tuple[Field, ...] = (
    Field("t", "s", "control time of the cycle (simulated time in lockstep)"),
    Field("x", "m", "pose of {B} the controller used"),
    Field("y", "m"),
    Field("heading", "rad"),
    Field("v", "m/s", "v_B from the wheel speeds (with [imu], while slipping: the odometry's)"),
    Field("omega", "rad/s", "omega_B: the gyro less its bias with [imu], else the wheel speeds"),
    Field("target_x", "m", "the target on the path (eqs. 9-12)"),
    Field("target_y", "m"),
    Field("target_heading", "rad"),
    Field("target_s", "m", "arc length of the target"),
    Field("v_cmd", "m/s", "the target's speed along the path"),
    Field("cross_track_error", "m", "distance of {B} to the nearest path point"),
    Field("heading_error", "rad"),
    Field("f_left", "N", "commanded wheel force, left"),
    Field("f_right", "N", "commanded wheel force, right"),
    Field("f_left_lo", "N", "motor force window at the measured speed (eq. 33)"),
    Field("f_left_hi", "N"),
    Field("f_right_lo", "N"),
    Field("f_right_hi", "N"),
    Field("tau_env", "N m", "environmental torque estimate (UKF, III.H)"),
    Field("fx_env", "N", "environmental force estimate (UKF, III.H)"),
    Field("feasibility", "", "feasibility case of III.G", "string"),
    Field("sat_left", "", "left command at a window bound", "boolean"),
    Field("sat_right", "", "right command at a window bound", "boolean"),
    Field("lap", "", "completed laps of the target", "integer"),
    Field("period", "s", "measured time since the previous cycle"),
    Field("latency", "s", "trigger to torque frames sent"),
    Field("true_x", "m", "the plant's ground truth where available, else NaN"),
    Field("true_y", "m"),
    Field("true_heading", "rad"),
    Field("v_limit", "m/s", "the speed plan's v_plan at the previewed point; NaN without a plan"),
    Field("load_left", "N", "predicted wheel normal load, left (ground window; else NaN)"),
    Field("load_right", "N"),
    Field("traction_left", "N", "traction window half-width t of [-t, t], left; else NaN"),
    Field("traction_right", "N"),
    Field("f_left_eff_lo", "N", "effective wheel window: motor window and traction window"),
    Field("f_left_eff_hi", "N"),
    Field("f_right_eff_lo", "N"),
    Field("f_right_eff_hi", "N"),
    Field("slip", "", "a wheel slips (wheels against the IMU); the UKF skips the cycle", "boolean"),
    Field("gyro_yaw_rate", "rad/s", "the IMU's body yaw rate as received; NaN without or lost"),
    Field("gyro_bias", "rad/s", "GyroOdometry's gyro bias estimate; NaN without [imu]"),
    Field("speed_left", "m/s", "commanded wheel speed (drive velocity mode), else NaN"),
    Field("speed_right", "m/s"),
)

#: Column names of the daemon's telemetry CSV, SI units (m, rad, s, N, m/s, rad/s).
COLUMNS: tuple[str, ...] = tuple(f.name for f in FIELDS)


def field_of(name: str) -> Field:
    """The description of column ``name``; a column no one described yet is a number."""
    for f in FIELDS:
        if f.name == name:
            return f
    return Field(name)


class TelemetryWriter(BackgroundWriter):
    """Background CSV writer for one record per control cycle.

    ``put`` is safe to call from the control thread at 1 kHz: it only appends the record
    the caller already built (see :mod:`diffbot_hw.background`). ``transform``, if given,
    completes each record in the writer thread (derived columns that cost time);
    ``forward``, if given, gets each completed record after it was written (another
    writer's ``put``, e.g. the MCAP log's), so the transform runs once for both.
    """

    def __init__(
        self,
        path: str | Path,
        columns: Sequence[str] = COLUMNS,
        flush_interval: float = 0.2,
        transform: Callable[[tuple], tuple] | None = None,
        forward: Callable[[tuple], None] | None = None,
    ) -> None:
        super().__init__("telemetry", flush_interval)
        self.transform = transform
        self.forward = forward
        self.path = Path(path)
        self.columns = tuple(columns)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: TextIO = self.path.open("w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._file)
        self._csv.writerow(self.columns)
        self.start()

    @property
    def records_written(self) -> int:
        return self.written

    def write(self, record: tuple) -> None:
        if self.transform is not None:
            record = self.transform(record)
        if len(record) != len(self.columns):
            raise ValueError(
                f"telemetry record has {len(record)} fields, the header has {len(self.columns)}"
            )
        self._csv.writerow(record)
        if self.forward is not None:
            self.forward(record)

    def flush_sink(self) -> None:
        self._file.flush()

    def close_sink(self) -> None:
        self._file.close()
