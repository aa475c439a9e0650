"""One motor drive (ODrive axis) on the bus: receipt, judgement, one sample per cycle, writes.

The hardware boundary (DESIGN.md), in the manner of ros2_control's read/update/write:

* receipt (bus reader thread): every frame of the node is judged when it arrives. A
  non-finite value or bad length, an encoder estimate no real wheel makes (speed beyond
  ``speed_factor`` x no-load speed, a position jump no such speed makes), an axis error or
  a state other than ``expected_state`` in a heartbeat latch a typed
  :class:`~diffbot_hw.fault.Fault`; the first one stays latched until
  :meth:`Axis.clear_faults` (arming), so a good frame right after a bad one hides nothing.
* read: :meth:`Axis.read` returns one immutable :class:`AxisSample` (encoder, heartbeat,
  errors, ages, the latched fault, the drive's windows at the sampled speed).
* write: :meth:`Axis.write` clamps a wheel force against that same sample's window and
  sends it as the float32 motor torque; no second window from a later encoder frame.

Gearing, direction, radius, eq. 33 and the absolute limit are the drive's
(:class:`diffbot_hw.drive.WheelDrive`). Each kind of feedback is one immutable
``Stamped(value, time)`` swapped in by a single reference assignment, so a read is
self-consistent without locks.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, NamedTuple

from diffbot_hw.bus import DriveBus
from diffbot_hw.drive import WheelDrive, f32
from diffbot_hw.fault import Fault, FaultKind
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
    SetInputVel,
    SetLimits,
    SetVelGains,
    Torques,
)
from diffbot_hw.protocol.enums import (
    AxisState,
    ControlMode,
    InputMode,
    RebootAction,
    error_names,
)
from diffbot_hw.protocol.frozen import tuple_new

__all__ = [
    "Axis",
    "AxisCommandError",
    "AxisConfig",
    "AxisErrorReported",
    "AxisFault",
    "AxisSample",
    "AxisStateTimeout",
    "Stamped",
    "TorqueCommand",
    "VelocityCommand",
]


AxisConfig = WheelDrive
"""An axis is configured by its wheel drive: the same class as the config section."""

_OK = FrameKind.OK


class Stamped(NamedTuple):
    """A decoded message and its local receive time (time.monotonic() of the bus)."""

    value: Any
    time: float


class TorqueCommand(NamedTuple):
    """What write/write_torque did. Torques at the motor [Nm], force at the wheel [N]."""

    requested: float  # Nm asked for
    torque: float  # Nm sent (float32 as on the wire)
    force: float  # N at the wheel corresponding to `torque`
    lo: float  # Nm, window used (torque model at the measured speed ∩ ±torque_limit)
    hi: float
    sent: bool  # the frame went out


class VelocityCommand(NamedTuple):
    """What write_velocity did: the wheel speed asked for [m/s], the setpoint sent [rev/s at
    the motor, float32 as on the wire, inside ± the no-load speed], the torque feed-forward
    sent [Nm, clamped to the sample's torque window], whether the frame went out."""

    requested: float  # m/s asked for
    vel: float  # rev/s sent
    speed: float  # m/s at the wheel corresponding to `vel`
    torque_ff: float  # Nm sent
    sent: bool


class AxisSample(NamedTuple):
    """What one axis had received by `time`, judged on receipt: the one input of a cycle.

    Receive times are the bus's clock; a Stamped is None until received. `fault` is the
    first fault latched since the axis was armed (:meth:`Axis.clear_faults`), or None.
    The windows are the drive's at `wheel_speed` (WheelDrive.torque_window/force_window);
    :meth:`Axis.write` clamps against exactly these.

    Immutable, as Stamped: a NamedTuple rather than a frozen dataclass because it is
    built twice a cycle and has 13 fields: one tuple is ~1.6k instructions, the frozen
    dataclass's 13 slot stores (even protocol.frozen.fast_init's) ~11k (issue 14,
    bench/host_frames.py).
    """

    node_id: int
    time: float
    encoder: Stamped | None
    heartbeat: Stamped | None
    errors: Stamped | None
    torques: Stamped | None
    bus_voltage_current: Stamped | None
    fault: Fault | None
    bad_frames: int  # corrupt frames of this node since armed
    wheel_position: float | None  # m of travel
    wheel_speed: float | None  # m/s
    torque_window: tuple[float, float]  # Nm at the motor
    force_window: tuple[float, float]  # N at the wheel

    @property
    def state(self) -> int | None:
        return None if self.heartbeat is None else self.heartbeat.value.axis_state

    @property
    def axis_error(self) -> int:
        return 0 if self.heartbeat is None else self.heartbeat.value.axis_error

    @property
    def encoder_age(self) -> float:
        return math.inf if self.encoder is None else self.time - self.encoder.time

    @property
    def heartbeat_age(self) -> float:
        return math.inf if self.heartbeat is None else self.time - self.heartbeat.time

    def judge(self, encoder_timeout: float, heartbeat_timeout: float) -> Fault | None:
        """The latched fault, else a missing or stale encoder estimate or heartbeat."""
        if self.fault is not None:
            return self.fault
        hb, enc = self.heartbeat, self.encoder
        if (
            hb is not None
            and enc is not None
            and not self.time - hb.time > heartbeat_timeout
            and not self.time - enc.time > encoder_timeout
        ):
            return None  # every cycle's verdict, without the loop below
        for name, what, age, timeout in (
            ("heartbeat", "heartbeat", self.heartbeat_age, heartbeat_timeout),
            ("encoder estimate", "encoder feedback", self.encoder_age, encoder_timeout),
        ):
            if age > timeout:
                detail = (
                    f"no {name} received"
                    if math.isinf(age)
                    else f"{what} {age * 1e3:.0f} ms old (timeout {timeout * 1e3:.0f} ms)"
                )
                return Fault(FaultKind.NO_FEEDBACK, self.node_id, detail, self.time)
        return None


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
        speed_factor: float = 1.5,
        jump_span: float = 0.01,
    ) -> None:
        self.bus = bus
        self.config = config
        self.node_id = config.node_id
        self.drive = config
        self.torque_model = config.torque_model
        self.on_encoder = on_encoder
        self._clock = bus.clock
        self._m_per_turn = config.metres_per_turn
        self._encoder: Stamped | None = None
        self._heartbeat: Stamped | None = None
        self._heartbeat_seq = 0
        self._torques: Stamped | None = None
        self._bus_vi: Stamped | None = None
        self._errors: Stamped | None = None
        self._bad_frames = 0
        self._fault: Fault | None = None
        self._plausible: Stamped | None = None  # reference of the position-jump check
        # Encoder plausibility: no wheel faster than speed_factor x its no-load speed
        # (eq. 33: beyond v_max the motor only brakes); positions compared over at least
        # jump_span s (frames that arrive bunched were sent a feedback period apart).
        self._speed_limit = config.max_plausible_speed(speed_factor)
        self.jump_span = jump_span
        self._cond = threading.Condition()
        self._waiters = 0
        self.expected_state: int | None = None
        bus.register(self.node_id, self._on_frame)

    def close(self) -> None:
        """Stop receiving for this node."""
        self.bus.unregister(self.node_id)

    # ---- receive (bus reader thread) ----------------------------------------------------

    def _on_frame(self, decoded: Decoded, t: float) -> None:
        kind, _, _, msg = decoded
        if kind is _OK:
            # Stamped(msg, t) without its generated __new__ (a Python call around this
            # tuple.__new__): every frame of the node comes here.
            stamped = tuple_new(Stamped, (msg, t))
            cls = type(msg)
            if cls is EncoderEstimates:
                self._judge_encoder(stamped)
                self._encoder = stamped
                callback = self.on_encoder
                if callback is not None:
                    callback(self, stamped)
            elif cls is Heartbeat:
                self._judge_heartbeat(msg, t)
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
            self._latch(
                FaultKind.CORRUPT_FRAME,
                f"{self._bad_frames} corrupt frame(s), last {kind.value}",
                t,
            )

    def _latch(self, kind: FaultKind, detail: str, t: float) -> None:
        # Only the reader thread writes; the first fault since arming is kept, so the stop
        # names the cause, not whatever a later frame or check says.
        if self._fault is None:
            self._fault = Fault(kind, self.node_id, detail, t)

    def _judge_encoder(self, enc: Stamped) -> None:
        """Latch a fault for an encoder estimate no real wheel of this drive can give: a
        speed beyond speed_factor x no-load speed, or a position step no such speed makes
        since the last plausible estimate (what a bit flip in a float's exponent delivers).
        An implausible estimate does not become the reference for the next one."""
        value = enc.value
        speed = value.vel * self._m_per_turn
        limit = self._speed_limit
        if not abs(speed) <= limit:
            self._latch(
                FaultKind.IMPLAUSIBLE,
                f"implausible encoder estimate: wheel speed {speed:.4g} m/s beyond "
                f"{limit:g} m/s (corrupt frame?)",
                enc.time,
            )
            return
        prev = self._plausible
        if prev is not None:
            step = abs((value.pos - prev.value.pos) * self._m_per_turn)
            dt = enc.time - prev.time
            span = dt if dt > self.jump_span else self.jump_span  # max(jump_span, dt)
            if not step <= limit * span:
                self._latch(
                    FaultKind.IMPLAUSIBLE,
                    f"implausible encoder estimate: wheel position jumped {step:.4g} m in "
                    f"{span * 1e3:.0f} ms (> {limit:g} m/s; corrupt frame?)",
                    enc.time,
                )
                return
        self._plausible = enc

    def _judge_heartbeat(self, msg: Heartbeat, t: float) -> None:
        expected = self.expected_state
        if msg.axis_error:
            self._latch(
                FaultKind.AXIS_ERROR,
                f"axis error 0x{msg.axis_error:x} ({', '.join(error_names(msg.axis_error))})",
                t,
            )
        elif expected is not None and msg.axis_state != expected:
            self._latch(
                FaultKind.UNEXPECTED_STATE,
                f"axis in {_state_name(msg.axis_state)}, expected {_state_name(expected)}",
                t,
            )

    # ---- feedback ------------------------------------------------------------------------

    @property
    def encoder(self) -> Stamped | None:
        """Latest EncoderEstimates (motor rev, rev/s) with receive time."""
        return self._encoder

    @property
    def heartbeat(self) -> Stamped | None:
        return self._heartbeat

    @property
    def state(self) -> int | None:
        hb = self._heartbeat
        return None if hb is None else hb.value.axis_state

    @property
    def fault(self) -> Fault | None:
        """The fault latched since the last clear_faults(), or None."""
        return self._fault

    def encoder_age(self, now: float | None = None) -> float:
        """Seconds since the latest encoder estimate was received (inf if never)."""
        enc = self._encoder
        return math.inf if enc is None else (self._clock() if now is None else now) - enc.time

    def wheel_speed(self) -> float | None:
        """Measured wheel speed [m/s] from the latest encoder estimate, None before any."""
        enc = self._encoder
        return None if enc is None else enc.value.vel * self._m_per_turn

    def read(self, now: float | None = None) -> AxisSample:
        """One immutable sample of everything received and judged so far (see AxisSample).
        A latched fault stays latched: every later read reports it until clear_faults()."""
        now = self._clock() if now is None else now
        enc = self._encoder
        heartbeat = self._heartbeat
        # The fault last: the reader thread latches before it stores the frame, so a bad
        # frame seen here always comes with its fault.
        fault = self._fault
        drive = self.drive
        if enc is None:
            position = speed = None
        else:
            position = enc.value.pos * self._m_per_turn
            speed = enc.value.vel * self._m_per_turn
        window = drive.torque_window(speed)
        # AxisSample(...) without its generated __new__ (a Python call around this very
        # tuple.__new__), its fields in order: node_id, time, encoder, heartbeat, errors,
        # torques, bus_voltage_current, fault, bad_frames, wheel_position, wheel_speed,
        # torque_window, force_window
        return tuple_new(AxisSample, (
            self.node_id, now, enc, heartbeat, self._errors, self._torques, self._bus_vi,
            fault, self._bad_frames, position, speed, window, drive.force_window_of(window),
        ))  # fmt: skip

    def clear_faults(self) -> None:
        """Forget latched faults (after arming): the next fault is latched afresh."""
        self._fault = None
        self._bad_frames = 0
        self._plausible = self._encoder if self._encoder_plausible() else None

    def _encoder_plausible(self) -> bool:
        speed = self.wheel_speed()
        return speed is not None and abs(speed) <= self._speed_limit

    # ---- conversions and limits (the drive's) --------------------------------------------

    def turns_to_metres(self, turns: float) -> float:
        return self.drive.turns_to_metres(turns)

    def metres_to_turns(self, metres: float) -> float:
        return self.drive.metres_to_turns(metres)

    def force_to_torque(self, force: float) -> float:
        return self.drive.force_to_torque(force)

    def torque_to_force(self, torque: float) -> float:
        return self.drive.torque_to_force(torque)

    # ---- commands ------------------------------------------------------------------------

    def write(self, force: float, sample: AxisSample) -> TorqueCommand:
        """Send a wheel force [N] as motor torque, clamped against `sample`'s window (the
        one the cycle computed its limits from). NaN/inf raise ValueError, send nothing."""
        if not math.isfinite(force):
            raise ValueError(f"axis node {self.node_id}: force must be finite, got {force!r}")
        return self.write_torque(self.drive.force_to_torque(force), sample)

    def write_torque(self, nm: float, sample: AxisSample) -> TorqueCommand:
        """Send a motor torque [Nm] clamped to `sample.torque_window`, as the float32 on the
        wire (inside the window). NaN/inf raise ValueError and send nothing."""
        window = sample.torque_window
        lo, hi = window
        drive = self.drive
        t = drive.clamp_to(nm, window)
        sent = self.bus.send_msg(self.node_id, SetInputTorque(t))
        # TorqueCommand(...) without its generated __new__ (twice a cycle)
        return tuple_new(TorqueCommand, (float(nm), t, drive.torque_to_force(t), lo, hi, sent))

    def write_velocity(
        self, wheel_speed: float, sample: AxisSample, torque_ff: float = 0.0
    ) -> VelocityCommand:
        """Send a wheel speed [m/s] as Set_Input_Vel (the drive's own PI closes the loop, in
        VELOCITY_CONTROL): one conversion, :meth:`WheelDrive.speed_to_vel` (gear, radius,
        direction; bounded by the no-load speed), and a feed-forward wheel force
        `torque_ff` [N] converted and clamped to `sample`'s torque window. NaN/inf raise
        ValueError and send nothing."""
        if not math.isfinite(torque_ff):
            raise ValueError(f"axis node {self.node_id}: feed-forward must be finite")
        drive = self.drive
        vel = f32(drive.speed_to_vel(wheel_speed))
        ff = drive.clamp_to(drive.force_to_torque(torque_ff), sample.torque_window)
        sent = self.bus.send_msg(self.node_id, SetInputVel(vel, ff))
        return VelocityCommand(float(wheel_speed), vel, drive.turns_to_metres(vel), ff, sent)

    def zero_velocity(self) -> bool:
        """A literal 0 rev/s, 0 Nm feed-forward frame (the velocity-mode stop)."""
        return self.bus.send_msg(self.node_id, SetInputVel(0.0, 0.0))

    def set_vel_gains(self, vel_gain: float, vel_integrator_gain: float) -> bool:
        """The drive's velocity loop gains [Nm/(rev/s)], [Nm/rev]. Non-finite raise."""
        if not (math.isfinite(vel_gain) and math.isfinite(vel_integrator_gain)):
            raise ValueError(f"axis node {self.node_id}: gains must be finite")
        return self.bus.send_msg(
            self.node_id, SetVelGains(float(vel_gain), float(vel_integrator_gain))
        )

    def set_torque(self, nm: float) -> TorqueCommand:
        """write_torque against a fresh sample (tools; the loop uses read/write)."""
        return self.write_torque(nm, self.read())

    def zero(self) -> bool:
        """A literal 0 Nm frame. Not a clamped write: the window at (a corrupt encoder's)
        over-speed excludes zero and would turn "stop" into full braking torque."""
        return self.bus.send_msg(self.node_id, SetInputTorque(0.0))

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
        self.expected_state = AxisState.IDLE
        ok = self.zero()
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
