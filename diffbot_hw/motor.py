"""One motor drive (ODrive axis) on the bus: feedback, commands, conversions, clamping.

Conventions (DESIGN.md): encoder estimates are motor turns [rev] and turns/s; the wheel turns
once per `gear_ratio` motor turns; `direction` (+1/-1) maps positive motor motion to
forward wheel motion. Hence

    wheel speed [m/s] = vel [rev/s] · 2π r / gear_ratio · direction
    motor torque [Nm] = force [N] · r / gear_ratio · direction.

Every torque sent is finite and inside the torque model's window (eq. 33) at the measured
wheel speed and inside ±torque_limit; see `Axis.set_torque`.

Threading: the bus's reader thread writes feedback; the control loop reads it. Each kind of
feedback is one immutable `Stamped(value, time)` swapped in by a single reference
assignment, so a read is one attribute load and always self-consistent.
"""

from __future__ import annotations

import math
import struct
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, NamedTuple

from diffbot_hw.bus import DriveBus
from diffbot_hw.protocol.codec import (
    BusVoltageCurrent,
    ClearErrors,
    Cmd,
    Decoded,
    EncoderEstimates,
    Estop,
    FrameKind,
    GetError,
    Heartbeat,
    Reboot,
    SetAxisState,
    SetControllerMode,
    SetInputTorque,
    SetLimits,
    Torques,
)
from diffbot_hw.protocol.enums import (
    AxisState,
    ControlMode,
    InputMode,
    RebootAction,
    error_names,
)
from diffbot_hw.torque_model import TorqueModel

__all__ = [
    "Axis",
    "AxisCommandError",
    "AxisConfig",
    "AxisErrorReported",
    "AxisFault",
    "AxisFeedback",
    "AxisStateTimeout",
    "Stamped",
    "TorqueCommand",
]

_TWO_PI = 2.0 * math.pi
_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")


@dataclass(frozen=True)
class AxisConfig:
    """One drive. node_id 0..63; direction +1/-1; gear_ratio motor turns per wheel turn;
    wheel_radius [m]; stall_force [N] and no_load_speed [m/s] at the wheel (eq. 33);
    torque_limit [Nm] at the motor, an absolute limit applied on top of the window."""

    node_id: int
    direction: int = 1
    gear_ratio: float = 20.0
    wheel_radius: float = 0.2
    stall_force: float = 300.0
    no_load_speed: float = 5.0
    torque_limit: float = 3.0

    def __post_init__(self) -> None:
        if (
            isinstance(self.node_id, bool)
            or not isinstance(self.node_id, int)
            or not (0 <= self.node_id <= 63)
        ):
            raise ValueError(f"node_id must be an integer 0..63, got {self.node_id!r}")
        if self.direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {self.direction!r}")
        for name in ("gear_ratio", "wheel_radius", "stall_force", "no_load_speed", "torque_limit"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")


class Stamped(NamedTuple):
    """A decoded message and its local receive time (time.monotonic() of the bus)."""

    value: Any
    time: float


class TorqueCommand(NamedTuple):
    """What set_torque/set_force did. Torques at the motor [Nm], force at the wheel [N]."""

    requested: float  # Nm asked for
    torque: float  # Nm sent (float32 as on the wire)
    force: float  # N at the wheel corresponding to `torque`
    lo: float  # Nm, window used (torque model at the measured speed ∩ ±torque_limit)
    hi: float
    sent: bool  # the frame went out


@dataclass(frozen=True, slots=True)
class AxisFeedback:
    """Consistent snapshot of one axis. Times are bus receive times; None until received."""

    node_id: int
    encoder: Stamped | None
    heartbeat: Stamped | None
    torques: Stamped | None
    bus_voltage_current: Stamped | None
    errors: Stamped | None
    bad_frame: Stamped | None  # last NON_FINITE/BAD_DLC frame of this node: (FrameKind, t)
    bad_frames: int
    wheel_position: float | None  # m of travel
    wheel_speed: float | None  # m/s

    @property
    def state(self) -> int | None:
        return None if self.heartbeat is None else self.heartbeat.value.axis_state

    @property
    def axis_error(self) -> int:
        return 0 if self.heartbeat is None else self.heartbeat.value.axis_error


class AxisFault(Exception):
    """Base of the errors an axis command raises; `node_id` names the drive."""

    def __init__(self, node_id: int, message: str) -> None:
        self.node_id = node_id
        super().__init__(f"axis node {node_id}: {message}")


class AxisStateTimeout(AxisFault, TimeoutError):
    """The heartbeat did not confirm the requested state in time."""

    def __init__(self, node_id: int, requested: int, stayed: int | None, timeout: float) -> None:
        self.requested = requested
        self.stayed = stayed
        if stayed is None:
            what = f"no heartbeat within {timeout:g} s"
        else:
            what = f"axis stayed in {_state_name(stayed)} for {timeout:g} s"
        super().__init__(node_id, f"requested {_state_name(requested)}: {what}")


class AxisErrorReported(AxisFault):
    """The drive reported an axis error while a command waited for confirmation."""

    def __init__(self, node_id: int, errors: int, requested: int, state: int) -> None:
        self.errors = errors
        self.names = error_names(errors)
        self.requested = requested
        self.state = state
        super().__init__(
            node_id,
            f"requested {_state_name(requested)}, drive reports error 0x{errors:x} "
            f"({', '.join(self.names)}) in state {_state_name(state)}",
        )


class AxisCommandError(AxisFault):
    """A command frame could not be sent."""


def _state_name(state: int) -> str:
    try:
        return AxisState(state).name
    except ValueError:
        return f"state {state}"


def _f32(x: float) -> float:
    return _F32.unpack(_F32.pack(x))[0]


def _next_f32(x: float, up: bool) -> float:
    """Adjacent float32 of float32 `x` towards +inf (up) or -inf."""
    if x == 0.0:
        return 2.0**-149 if up else -(2.0**-149)
    bits = _U32.unpack(_F32.pack(x))[0]
    bits += 1 if (x > 0.0) == up else -1
    return _F32.unpack(_U32.pack(bits))[0]


def _f32_inside(t: float, lo: float, hi: float) -> float:
    """float32 nearest to t (lo <= t <= hi) that lies in [lo, hi]. If no float32 lies there
    (a single non-representable point), the float32 next to it towards zero: less torque."""
    f = _f32(t)
    if lo <= f <= hi:
        return f
    g = _next_f32(f, up=f < lo)
    if lo <= g <= hi:
        return g
    return f if abs(f) < abs(g) else g


class Axis:
    """One drive on a DriveBus (registers itself for its node id).

    on_encoder, if set, is called in the bus reader thread after every encoder frame with
    (axis, stamped) — e.g. to trigger a control cycle when both axes have reported.
    """

    def __init__(
        self,
        bus: DriveBus,
        config: AxisConfig,
        *,
        on_encoder: Callable[[Axis, Stamped], None] | None = None,
    ) -> None:
        self.bus = bus
        self.config = config
        self.node_id = config.node_id
        self.torque_model = TorqueModel(config.stall_force, config.no_load_speed)
        self.on_encoder = on_encoder
        self._clock = bus.clock
        # Wheel metres per motor turn, and motor Nm per wheel newton (direction included).
        self._m_per_turn = _TWO_PI * config.wheel_radius / config.gear_ratio * config.direction
        self._nm_per_n = config.wheel_radius / config.gear_ratio * config.direction
        self._encoder: Stamped | None = None
        self._heartbeat: Stamped | None = None
        self._heartbeat_seq = 0
        self._torques: Stamped | None = None
        self._bus_vi: Stamped | None = None
        self._errors: Stamped | None = None
        self._bad_frame: Stamped | None = None
        self._bad_frames = 0
        self._cond = threading.Condition()
        self._waiters = 0
        self.expected_state: int | None = None
        bus.register(self.node_id, self._on_frame)

    def close(self) -> None:
        """Stop receiving for this node."""
        self.bus.unregister(self.node_id)

    # ---- receive (bus reader thread) ----------------------------------------------------

    def _on_frame(self, decoded: Decoded, t: float) -> None:
        kind = decoded.kind
        if kind is FrameKind.OK:
            msg = decoded.msg
            stamped = Stamped(msg, t)
            cls = type(msg)
            if cls is EncoderEstimates:
                self._encoder = stamped
                callback = self.on_encoder
                if callback is not None:
                    callback(self, stamped)
            elif cls is Heartbeat:
                self._heartbeat = stamped
                self._heartbeat_seq += 1
            elif cls is Torques:
                self._torques = stamped
            elif cls is BusVoltageCurrent:
                self._bus_vi = stamped
            elif cls is GetError:
                self._errors = stamped
            else:
                return  # host→drive commands seen from another host
            # Waiters register under the lock before checking, so this unlocked read cannot
            # miss one; the hot path (no waiter) takes no lock.
            if self._waiters:
                with self._cond:
                    self._cond.notify_all()
        elif kind is FrameKind.NON_FINITE or kind is FrameKind.BAD_DLC:
            self._bad_frames += 1
            self._bad_frame = Stamped(kind, t)

    # ---- feedback ------------------------------------------------------------------------

    @property
    def encoder(self) -> Stamped | None:
        """Latest EncoderEstimates (motor rev, rev/s) with receive time."""
        return self._encoder

    @property
    def heartbeat(self) -> Stamped | None:
        return self._heartbeat

    @property
    def torques(self) -> Stamped | None:
        return self._torques

    @property
    def bus_voltage_current(self) -> Stamped | None:
        return self._bus_vi

    @property
    def errors(self) -> Stamped | None:
        """Latest Get_Error answer (active errors, disarm reason)."""
        return self._errors

    @property
    def state(self) -> int | None:
        hb = self._heartbeat
        return None if hb is None else hb.value.axis_state

    def age(self, stamped: Stamped | None, now: float | None = None) -> float:
        """Seconds since `stamped` was received (inf if never)."""
        if stamped is None:
            return math.inf
        return (self._clock() if now is None else now) - stamped.time

    def encoder_age(self, now: float | None = None) -> float:
        return self.age(self._encoder, now)

    def heartbeat_age(self, now: float | None = None) -> float:
        return self.age(self._heartbeat, now)

    def wheel_speed(self) -> float | None:
        """Measured wheel speed [m/s] from the latest encoder estimate, None before any."""
        enc = self._encoder
        return None if enc is None else enc.value.vel * self._m_per_turn

    def wheel_position(self) -> float | None:
        """Wheel travel [m] from the latest encoder estimate, None before any."""
        enc = self._encoder
        return None if enc is None else enc.value.pos * self._m_per_turn

    def feedback(self) -> AxisFeedback:
        enc = self._encoder
        return AxisFeedback(
            node_id=self.node_id,
            encoder=enc,
            heartbeat=self._heartbeat,
            torques=self._torques,
            bus_voltage_current=self._bus_vi,
            errors=self._errors,
            bad_frame=self._bad_frame,
            bad_frames=self._bad_frames,
            wheel_position=None if enc is None else enc.value.pos * self._m_per_turn,
            wheel_speed=None if enc is None else enc.value.vel * self._m_per_turn,
        )

    def fault(self, max_age: float | None = None, now: float | None = None) -> str | None:
        """Why this axis is not fit to drive, or None: missing/old heartbeat or encoder
        (older than max_age s), an axis error, a state other than expected_state, or a
        corrupt frame (non-finite/short) seen for this node."""
        now = self._clock() if now is None else now
        hb = self._heartbeat
        if hb is None:
            return f"node {self.node_id}: no heartbeat received"
        if self._encoder is None:
            return f"node {self.node_id}: no encoder estimate received"
        if max_age is not None:
            for name, stamped in (("heartbeat", hb), ("encoder estimate", self._encoder)):
                age = now - stamped.time
                if age > max_age:
                    return f"node {self.node_id}: {name} is {age:.3f} s old (> {max_age:g} s)"
        msg = hb.value
        if msg.axis_error:
            return (
                f"node {self.node_id}: axis error 0x{msg.axis_error:x} "
                f"({', '.join(error_names(msg.axis_error))})"
            )
        if self.expected_state is not None and msg.axis_state != self.expected_state:
            return (
                f"node {self.node_id}: axis in {_state_name(msg.axis_state)}, expected "
                f"{_state_name(self.expected_state)}"
            )
        if self._bad_frame is not None:
            return (
                f"node {self.node_id}: {self._bad_frames} corrupt frame(s), last "
                f"{self._bad_frame.value.value}"
            )
        return None

    def clear_bad_frames(self) -> None:
        self._bad_frame = None
        self._bad_frames = 0

    # ---- conversions ---------------------------------------------------------------------

    def turns_to_metres(self, turns: float) -> float:
        """Motor turns [rev] (or rev/s) → wheel travel [m] (or m/s)."""
        return turns * self._m_per_turn

    def metres_to_turns(self, metres: float) -> float:
        """Wheel travel [m] (or m/s) → motor turns [rev] (or rev/s)."""
        return metres / self._m_per_turn

    def force_to_torque(self, force: float) -> float:
        """Wheel force [N] → motor torque [Nm]."""
        return force * self._nm_per_n

    def torque_to_force(self, torque: float) -> float:
        """Motor torque [Nm] → wheel force [N]."""
        return torque / self._nm_per_n

    # ---- limits --------------------------------------------------------------------------

    def force_window(self) -> tuple[float, float]:
        """(lo, hi) wheel force [N] the torque model allows at the measured wheel speed
        (eq. 33). (0, 0) before the first encoder estimate: nothing is safe without a speed.
        Not narrowed by torque_limit; see torque_window for what set_torque applies."""
        v = self.wheel_speed()
        if v is None:
            return 0.0, 0.0
        return self.torque_model.window(v)

    def torque_window(self) -> tuple[float, float]:
        """(lo, hi) motor torque [Nm]: force_window converted, intersected with ±torque_limit.

        If the model's window lies wholly outside ±torque_limit (far over-speed with a small
        limit) the absolute limit wins and the window is the limit bound nearest to it.
        """
        lo_f, hi_f = self.force_window()
        a = lo_f * self._nm_per_n
        b = hi_f * self._nm_per_n
        lo, hi = (a, b) if a <= b else (b, a)
        limit = self.config.torque_limit
        lo_c = lo if lo > -limit else -limit
        hi_c = hi if hi < limit else limit
        if lo_c > hi_c:
            lo_c = hi_c = -limit if hi < -limit else limit
        return lo_c, hi_c

    # ---- commands ------------------------------------------------------------------------

    def set_torque(self, nm: float) -> TorqueCommand:
        """Send a motor torque [Nm] clamped to torque_window(). NaN/inf raise ValueError and
        send nothing. The value sent is the float32 on the wire, inside the window (if the
        window is a single non-representable point: the float32 next to it towards zero)."""
        if not math.isfinite(nm):
            raise ValueError(f"axis node {self.node_id}: torque must be finite, got {nm!r}")
        lo, hi = self.torque_window()
        t = lo if nm < lo else hi if nm > hi else float(nm)
        t = _f32_inside(t, lo, hi)
        sent = self.bus.send_msg(self.node_id, SetInputTorque(t))
        return TorqueCommand(float(nm), t, t / self._nm_per_n, lo, hi, sent)

    def set_force(self, newtons: float) -> TorqueCommand:
        """Send a wheel force [N] as motor torque, clamped like set_torque."""
        if not math.isfinite(newtons):
            raise ValueError(f"axis node {self.node_id}: force must be finite, got {newtons!r}")
        return self.set_torque(newtons * self._nm_per_n)

    def clear_errors(self, identify: bool = False) -> bool:
        return self.bus.send_msg(self.node_id, ClearErrors(int(identify)))

    def set_controller_mode(
        self,
        control_mode: int = ControlMode.TORQUE_CONTROL,
        input_mode: int = InputMode.PASSTHROUGH,
    ) -> bool:
        return self.bus.send_msg(
            self.node_id, SetControllerMode(int(control_mode), int(input_mode))
        )

    def set_limits(self, vel_limit: float, current_limit: float) -> bool:
        """Drive-side limits: velocity [rev/s], current [A]. Non-finite raise ValueError."""
        if not (math.isfinite(vel_limit) and math.isfinite(current_limit)):
            raise ValueError(f"axis node {self.node_id}: limits must be finite")
        return self.bus.send_msg(self.node_id, SetLimits(float(vel_limit), float(current_limit)))

    def estop(self) -> bool:
        """Emergency stop: the drive disarms (and reports ESTOP_REQUESTED)."""
        self.expected_state = None
        return self.bus.send_msg(self.node_id, Estop())

    def reboot(self, action: int = RebootAction.REBOOT) -> bool:
        self.expected_state = None
        return self.bus.send_msg(self.node_id, Reboot(int(action)))

    def idle(self, timeout: float | None = None) -> bool:
        """Zero torque, then request IDLE. Never raises. With a timeout, also wait for the
        heartbeat to confirm IDLE; True only if every frame went out (and IDLE confirmed)."""
        ok = self.bus.send_msg(self.node_id, SetInputTorque(0.0))
        self.expected_state = AxisState.IDLE
        if timeout is None:
            return self.bus.send_msg(self.node_id, SetAxisState(AxisState.IDLE)) and ok
        try:
            self.request_state(AxisState.IDLE, timeout)
        except AxisFault:
            return False
        return ok

    def request_state(self, state: int, timeout: float = 1.0) -> Heartbeat:
        """Request an axis state and wait until a heartbeat received after the request
        confirms it. Returns that heartbeat.

        Raises AxisStateTimeout (naming the node and the state it stayed in) when no
        confirming heartbeat arrives within `timeout` s; AxisErrorReported when a drive in
        error keeps reporting it (two heartbeats after the request: the first may have been
        in flight before the drive saw the request) — except when requesting IDLE, which an
        axis in error reaches too; AxisCommandError if the request cannot be sent.
        """
        state = int(state)
        with self._cond:
            seq0 = self._heartbeat_seq
        t_sent = self._clock()
        if not self.bus.send_msg(self.node_id, SetAxisState(state)):
            raise AxisCommandError(
                self.node_id, f"could not send Set_Axis_State {_state_name(state)}"
            )
        deadline = t_sent + timeout
        error_beats = 0
        seen = seq0
        with self._cond, self._waiting():
            while True:
                hb = self._heartbeat
                if self._heartbeat_seq != seen and hb is not None:
                    seen = self._heartbeat_seq
                    msg = hb.value
                    if msg.axis_state == state and (msg.axis_error == 0 or state == AxisState.IDLE):
                        self.expected_state = state
                        return msg
                    if msg.axis_error and state != AxisState.IDLE:
                        error_beats += 1
                        if error_beats >= 2:
                            raise AxisErrorReported(
                                self.node_id, msg.axis_error, state, msg.axis_state
                            )
                remaining = deadline - self._clock()
                if remaining <= 0.0:
                    stayed = None if self._heartbeat_seq == seq0 else hb.value.axis_state
                    raise AxisStateTimeout(self.node_id, state, stayed, timeout)
                self._cond.wait(remaining)

    @contextmanager
    def _waiting(self) -> Iterator[None]:
        self._waiters += 1  # under self._cond
        try:
            yield
        finally:
            self._waiters -= 1

    def request(self, cmd: Cmd) -> bool:
        """Send an RTR for a Get_* message (GET_TORQUES, GET_BUS_VOLTAGE_CURRENT, ...)."""
        return self.bus.request(self.node_id, cmd)

    def fetch(self, cmd: Cmd, timeout: float = 0.5) -> Stamped | None:
        """RTR-request `cmd` and wait for an answer received after the request; None on
        timeout or send failure."""
        attr = _FETCH_ATTR.get(Cmd(cmd))
        if attr is None:
            raise ValueError(f"{cmd!r} cannot be fetched")
        t0 = self._clock()
        if not self.bus.request(self.node_id, cmd):
            return None
        deadline = t0 + timeout
        with self._cond, self._waiting():
            while True:
                stamped = getattr(self, attr)
                if stamped is not None and stamped.time >= t0:
                    return stamped
                remaining = deadline - self._clock()
                if remaining <= 0.0:
                    return None
                self._cond.wait(remaining)


_FETCH_ATTR = {
    Cmd.HEARTBEAT: "_heartbeat",
    Cmd.GET_ERROR: "_errors",
    Cmd.GET_ENCODER_ESTIMATES: "_encoder",
    Cmd.GET_BUS_VOLTAGE_CURRENT: "_bus_vi",
    Cmd.GET_TORQUES: "_torques",
}
