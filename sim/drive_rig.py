"""Emulated drives on a bench: sim/drive.py's axes on a python-can bus in wall-clock time.

The plant (sim/plant.py) runs the emulated drives on the robot, in simulated time. The
rig runs the same DriveAxis objects (or sim/faults.py's MisbehavingDrive) in one thread on
a python-can bus at wall-clock time, each turning a free wheel instead of the robot: what
a host tool or test sees of drives on a test bench. No PyBullet, so the host's tests do
not depend on physics timing.

Free wheel (per axis, wheel coordinates): I dΩ/dt = T − b Ω with inertia I [kg m²],
viscous damping b [N m s/rad] (b = 0: a frictionless wheel keeps its speed), Ω the wheel
speed [rad/s] and T the torque the drive puts on the axle; integrated semi-implicitly at
each loop step of at most `step` seconds.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import can

from diffbot_hw.protocol.codec import CanSimpleCodec, FrameKind
from sim.drive import DriveAxis
from sim.worker import Worker

__all__ = ["DriveRig", "FreeWheel"]


@dataclass(frozen=True)
class FreeWheel:
    """inertia [kg m²] and damping [N m s/rad] of the wheel on the bench; speed [rad/s]
    it turns at when the rig starts."""

    inertia: float = 0.1
    damping: float = 2.0
    speed: float = 0.0

    def __post_init__(self) -> None:
        if not self.inertia > 0.0 or self.damping < 0.0:
            raise ValueError(f"free wheel needs inertia > 0 and damping >= 0: {self}")


class DriveRig(Worker):
    """A thread that serves `axes` on `bus`: commands in, RTR answers and cyclic frames out,
    every axis's wheel stepped. Every host command it takes is recorded (`commands`,
    `messages`) for tests to assert on."""

    def __init__(
        self,
        bus: can.BusABC,
        axes: Sequence[DriveAxis],
        wheel: FreeWheel | None = None,
        *,
        step: float = 0.002,
        codec: CanSimpleCodec | None = None,
    ) -> None:
        self.bus = bus
        self.axes = list(axes)
        self.by_node = {a.node_id: a for a in self.axes}
        if len(self.by_node) != len(self.axes):
            raise ValueError("two axes with the same node id")
        self.wheel = wheel or FreeWheel()
        self.step = step
        self.codec = codec or CanSimpleCodec()
        self.lock = threading.Lock()
        self.received: list[tuple[float, int, object]] = []  # (rig time, node, command)
        self._angle = dict.fromkeys(self.by_node, 0.0)
        self._speed = dict.fromkeys(self.by_node, self.wheel.speed)
        self.send_errors = 0
        self.error: BaseException | None = None
        super().__init__("drive-rig")
        self._t0 = time.monotonic()
        for axis in self.axes:
            axis.observe(0.0, self.wheel.speed)

    # -- life cycle ---------------------------------------------------------------------------

    def start(self) -> DriveRig:
        self._t0 = time.monotonic()
        return super().start()

    @property
    def time(self) -> float:
        """Rig time [s]: wall seconds since start."""
        return time.monotonic() - self._t0

    def turn(self, node: int, speed: float) -> None:
        """Spin `node`'s wheel to `speed` [rad/s] by hand (it then runs free)."""
        with self.lock:
            self._speed[node] = float(speed)

    # -- what the host sent -----------------------------------------------------------------

    def commands(self, node: int) -> list:
        """Host commands `node` took, in order."""
        with self.lock:
            return [m for _, n, m in self.received if n == node]

    def messages(self, node: int, cls: type) -> list:
        return [m for m in self.commands(node) if isinstance(m, cls)]

    # -- the thread -------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            last = self.time
            while not self._stop.is_set():
                frame = self.bus.recv(self.step)
                now = self.time
                if frame is not None:
                    self._take(frame, now)
                dt = now - last
                if dt >= self.step or frame is None:
                    self._advance(min(dt, 5 * self.step), now)
                    last = now
        except BaseException as exc:  # surfaced to the test through .error
            self.error = exc

    def _take(self, frame: can.Message, now: float) -> None:
        decoded = self.codec.decode(frame)
        axis = self.by_node.get(decoded.node_id)
        if axis is None:
            return
        if decoded.kind is FrameKind.OK and decoded.cmd in self.codec.host_commands:
            with self.lock:
                self.received.append((now, axis.node_id, decoded.msg))
        self._send(axis.handle(decoded, now))

    def _advance(self, dt: float, now: float) -> None:
        w = self.wheel
        frames = []
        for axis in self.axes:
            axis.update(now)
            node = axis.node_id
            torque = axis.wheel_torque(dt) if dt > 0 else 0.0
            with self.lock:
                speed = self._speed[node]
                speed += (torque - w.damping * speed) / w.inertia * dt
                self._speed[node] = speed
                self._angle[node] += speed * dt
            axis.observe(self._angle[node], speed)
            frames.extend(axis.feedback(now))
        self._send(frames)

    def _send(self, frames: list[can.Message]) -> None:
        for frame in frames:
            try:
                self.bus.send(frame, timeout=0.1)
            except can.CanError:
                self.send_errors += 1
