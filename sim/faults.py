"""Fault injection between the emulated drives and the bus, and timed plant faults.

Bus faults act on frames (all decisions from one seeded random.Random, so a run with the
same seed and inputs is reproducible):
  - loss_pct: each frame is dropped with this probability [%]; `loss_direction` picks the
    frames the plant sends ("tx"), the commands it receives ("rx") or both. A lost command
    still counts as "this cycle's command arrived" for lockstep pacing (it was on the
    wire), but the drive never acts on it: the previous command is held.
  - delay: every frame the plant sends leaves `delay` seconds of simulated time late.
  - corrupt_pct: each sent frame has one random bit of its payload flipped with this
    probability [%] (what a CRC-escaping error or a faulty transceiver delivers).
Timed faults (simulated time `at` [s]):
  - EncoderFreeze(node, at): that axis's encoder reports a fixed position, zero velocity.
  - Disarm(node, at, error): that axis drops to IDLE with `error` (an AxisError name).
  - PayloadShift(at, dx, dy, mass): the payload moves by (dx, dy) [m] in {B} and,
    if mass is given, becomes that many kg (inertia scaled with it).
Misbehaving drives (the host's tests): MisbehavingDrive is the emulated drive of
sim/drive.py departing from the firmware in one declared way (Misbehaviour): silent,
refusing state requests, failing to arm with an error, dropping out of closed loop,
stuck in closed loop, or reaching requested states late.
"""

from __future__ import annotations

import heapq
import random
from dataclasses import dataclass, field

import can

from diffbot_hw.protocol.codec import Decoded
from diffbot_hw.protocol.enums import AxisError, AxisState
from sim.drive import DriveAxis

#: The error names a Disarm may raise (AxisError's bits; NONE would disarm with no error).
DISARM_ERRORS = tuple(e.name for e in AxisError if e.name != "NONE")

__all__ = [
    "BusFaults",
    "DISARM_ERRORS",
    "Disarm",
    "EncoderFreeze",
    "FaultConfig",
    "MISBEHAVIOURS",
    "Misbehaviour",
    "MisbehavingDrive",
    "PayloadShift",
    "TimedFaults",
]


@dataclass(frozen=True)
class EncoderFreeze:
    node: int
    at: float


@dataclass(frozen=True)
class Disarm:
    node: int
    at: float
    error: str = "DRV_FAULT"

    def __post_init__(self) -> None:
        # Refused here, not when the fault fires: a typo must not crash a run mid-way.
        if self.error not in DISARM_ERRORS:
            raise ValueError(
                f"disarm error {self.error!r} is not an AxisError name; one of "
                f"{', '.join(DISARM_ERRORS)}"
            )


@dataclass(frozen=True)
class PayloadShift:
    at: float
    dx: float = 0.0
    dy: float = 0.0
    mass: float | None = None


@dataclass(frozen=True)
class FaultConfig:
    """All faults of a run; the defaults inject nothing."""

    loss_pct: float = 0.0
    loss_direction: str = "tx"
    delay: float = 0.0
    corrupt_pct: float = 0.0
    encoder_freeze: tuple[EncoderFreeze, ...] = field(default_factory=tuple)
    disarm: tuple[Disarm, ...] = field(default_factory=tuple)
    payload_shift: tuple[PayloadShift, ...] = field(default_factory=tuple)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("loss_pct", "corrupt_pct"):
            v = getattr(self, name)
            if not 0.0 <= v <= 100.0:
                raise ValueError(f"{name} must be within 0..100 %, got {v}")
        if self.delay < 0.0:
            raise ValueError(f"delay must be >= 0, got {self.delay}")
        if self.loss_direction not in ("tx", "rx", "both"):
            raise ValueError(f"loss_direction must be tx, rx or both, got {self.loss_direction!r}")


class BusFaults:
    """Applies loss, delay and corruption to frames; `tx` returns what leaves now."""

    def __init__(self, config: FaultConfig) -> None:
        self.config = config
        self._rng = random.Random(config.seed)
        self._queue: list[tuple[float, int, can.Message]] = []
        self._seq = 0
        self.dropped_tx = 0
        self.dropped_rx = 0
        self.corrupted = 0
        # (the config is frozen: decided once, tx runs for every frame batch the plant sends)
        self._active = config.loss_pct > 0 or config.delay > 0 or config.corrupt_pct > 0

    @property
    def active(self) -> bool:
        """Whether any fault acts on frames (loss, delay or corruption)."""
        return self._active

    def tx(self, frames: list[can.Message], now: float) -> list[can.Message]:
        """Frames handed to the bus at simulated time `now` -> frames to send now."""
        if not self._active:
            return frames
        c = self.config
        for frame in frames:
            if c.loss_direction in ("tx", "both") and c.loss_pct > 0:
                if self._rng.random() * 100.0 < c.loss_pct:
                    self.dropped_tx += 1
                    continue
            if c.corrupt_pct > 0 and frame.dlc > 0:
                if self._rng.random() * 100.0 < c.corrupt_pct:
                    frame = _flip_bit(frame, self._rng)
                    self.corrupted += 1
            heapq.heappush(self._queue, (now + c.delay, self._seq, frame))
            self._seq += 1
        return self.release(now)

    def release(self, now: float) -> list[can.Message]:
        """Delayed frames whose time has come."""
        out = []
        while self._queue and self._queue[0][0] <= now + 1e-9:
            out.append(heapq.heappop(self._queue)[2])
        return out

    def rx_lost(self) -> bool:
        """Whether the next received frame is lost before the drive sees it."""
        c = self.config
        if c.loss_pct > 0 and c.loss_direction in ("rx", "both"):
            if self._rng.random() * 100.0 < c.loss_pct:
                self.dropped_rx += 1
                return True
        return False


def _flip_bit(frame: can.Message, rng: random.Random) -> can.Message:
    data = bytearray(frame.data)
    bit = rng.randrange(len(data) * 8)
    data[bit // 8] ^= 1 << (bit % 8)
    return can.Message(
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        data=bytes(data),
        dlc=frame.dlc,
    )


class TimedFaults:
    """The timed faults of a config, handed out once each as simulated time passes."""

    def __init__(self, config: FaultConfig) -> None:
        events = [*config.encoder_freeze, *config.disarm, *config.payload_shift]
        self._pending = sorted(events, key=lambda e: e.at)

    def due(self, now: float) -> list[EncoderFreeze | Disarm | PayloadShift]:
        out = []
        while self._pending and self._pending[0].at <= now + 1e-9:
            out.append(self._pending.pop(0))
        return out


#: What a misbehaving drive does instead of the firmware's behaviour:
MISBEHAVIOURS = {
    "normal": "behaves as the emulated firmware",
    "silent": "sends nothing (not there, or its feedback line cut); still hears commands",
    "refuse": "heartbeats, but ignores state requests",
    "error": "a CLOSED_LOOP request sets error_bits and leaves the axis IDLE",
    "drop": "reaches CLOSED_LOOP, then after drop_after s falls to IDLE with drop_error "
    "(0: a silent drop, no error)",
    "stuck_closed": "once in CLOSED_LOOP ignores every other state request and its watchdog",
}


@dataclass(frozen=True)
class Misbehaviour:
    """One declared departure from the firmware (MISBEHAVIOURS names `kind`);
    error_bits / drop_error are AxisError bits, drop_after [s]."""

    kind: str = "normal"
    error_bits: int = int(AxisError.DRV_FAULT)
    drop_after: float = 0.15
    drop_error: int = 0

    def __post_init__(self) -> None:
        if self.kind not in MISBEHAVIOURS:
            raise ValueError(f"misbehaviour {self.kind!r}: known {sorted(MISBEHAVIOURS)}")


class MisbehavingDrive(DriveAxis):
    """The emulated drive of sim/drive.py with one Misbehaviour. `silent` can be set at any
    time (a feedback line cut mid-run); `state_delay` [s] delays every state request."""

    def __init__(self, *args, how: Misbehaviour = Misbehaviour(), state_delay: float = 0.0):
        self.how = how
        self.silent = how.kind == "silent"
        self.state_delay = state_delay
        self._pending: tuple[float, int] | None = None
        self._drop_at: float | None = None
        super().__init__(*args)

    def request_state(self, requested: int, now: float) -> None:
        kind = self.how.kind
        closed = AxisState.CLOSED_LOOP_CONTROL
        if kind == "refuse":
            return
        if kind == "error" and requested == closed:
            self.disarm(self.how.error_bits, now)
            return
        if kind == "stuck_closed" and self.state == closed:
            return
        if self.state_delay > 0.0:
            self._pending = (now + self.state_delay, int(requested))
            return
        self._reach(int(requested), now)

    def _reach(self, requested: int, now: float) -> None:
        super().request_state(requested, now)
        if self.how.kind == "drop" and self.state == AxisState.CLOSED_LOOP_CONTROL:
            self._drop_at = now + self.how.drop_after

    def update(self, now: float) -> None:
        if self._pending is not None and now >= self._pending[0]:
            requested, self._pending = self._pending[1], None
            self._reach(requested, now)
        if self._drop_at is not None and now >= self._drop_at:
            self._drop_at = None
            if self.how.drop_error:
                self.disarm(self.how.drop_error, now)
            else:
                super().request_state(AxisState.IDLE, now)
        if self.how.kind == "stuck_closed" and self.state == AxisState.CLOSED_LOOP_CONTROL:
            return
        super().update(now)

    def handle(self, decoded: Decoded, now: float) -> list[can.Message]:
        answers = super().handle(decoded, now)
        return [] if self.silent else answers

    def feedback(self, now: float) -> list[can.Message]:
        frames = super().feedback(now)
        return [] if self.silent else frames
