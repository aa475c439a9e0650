"""A fault as a value: what went wrong (kind), on which drive (node), and the detail.

A :class:`Fault` is made where the fault is first seen (an axis judging a frame in the bus
reader thread, the loop checking ages, a failed write) and travels unchanged to the log
line (``str(fault)``) and the exit status (:attr:`Fault.stop_kind`, see
:mod:`diffbot_hw.loop`).
"""

from __future__ import annotations

import dataclasses
import enum

__all__ = ["Fault", "FaultKind"]


class FaultKind(enum.Enum):
    """What a fault is; the value is what logs and telemetry show."""

    NO_FEEDBACK = "no_feedback"  # encoder or heartbeat missing or older than its timeout
    AXIS_ERROR = "axis_error"  # a heartbeat reports an axis error
    UNEXPECTED_STATE = "unexpected_state"  # a heartbeat in a state other than expected
    CORRUPT_FRAME = "corrupt_frame"  # a frame of the node with a non-finite value or bad length
    IMPLAUSIBLE = "implausible"  # finite encoder data no real wheel makes (speed, jump)
    SEND_FAILED = "send_failed"  # a command frame did not go out
    IMU_SILENT = "imu_silent"  # a required IMU sent no good rate frame within its timeout
    IMU_FAULT = "imu_fault"  # a required IMU sent a bad frame (implausible, error, stuck)


@dataclasses.dataclass(frozen=True, slots=True)
class Fault:
    """One fault. node is the CANSimple node id (-1 where none: the IMU, a J1939 node,
    names its source address in the detail); time the local monotonic time [s] it was
    seen (receive time for frames)."""

    kind: FaultKind
    node: int
    detail: str
    time: float = 0.0

    def __str__(self) -> str:
        return f"node {self.node}: {self.detail}" if self.node >= 0 else self.detail
