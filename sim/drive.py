"""One emulated ODrive axis (CANSimple, firmware 0.6) per wheel: what the daemon talks to.

The emulator is bus-agnostic: `DriveAxis.handle` takes a decoded frame and returns the
frames to answer with, `DriveAxis.feedback` returns the cyclic frames due at a simulated
time, and `DriveAxis.wheel_torque` turns the held torque command into the torque that
reaches the wheel. The plant (sim/plant.py) moves frames between these and the bus.

What reaches the wheel (all at simulated time, no wall clock here):
  1. nothing unless the axis is in CLOSED_LOOP_CONTROL with control mode TORQUE_CONTROL;
  2. the torque-mode velocity limit (ODrive's enable_torque_mode_vel_limit): no torque that
     would push the motor further beyond Set_Limits' vel_limit;
  3. the *true* motor's stall/no-load window (paper eq. 33) at the wheel's surface speed,
     from diffbot_hw.drive.WheelDrive (the robot side's description of a wheel drive) with
     this drive's own stall force and no-load speed (which may differ from what the daemon
     believes);
  4. the current limit: |tau_motor| <= k_t I_lim (Set_Limits' current_limit).
Motor torque tau [N m] and wheel force f [N] are related as in DESIGN.md:
tau = f r / N * direction, and the wheel joint gets the torque f r. Rotor inertia is not
added here (see sim/robot.py: neglected by default).

Direction: node 0 drives the left wheel with direction +1, node 1 the right wheel with
direction -1, as two identical motors mounted mirror-image on the frame: a positive motor
turn drives the left wheel forward and the right wheel backward. Encoder estimates are
motor turns [rev] and turns/s, with the same sign.

Watchdog: fed by Set_Input_Torque only (the command that must keep coming); if none
arrives for watchdog_timeout seconds in closed loop, the axis disarms to IDLE with
WATCHDOG_TIMER_EXPIRED in both active_errors and disarm_reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can

from diffbot_hw.drive import WheelDrive
from diffbot_hw.protocol.codec import (
    BusVoltageCurrent,
    CanSimpleCodec,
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
    AxisError,
    AxisState,
    ControlMode,
    InputMode,
    ProcedureResult,
    RebootAction,
)

__all__ = ["DriveAxis", "DriveParams", "DriveCounters"]

_TWO_PI = 2.0 * math.pi
_EPS = 1e-9  # s, slack when comparing simulated times built from sums of periods

# Requests for procedures an emulated (already calibrated) motor completes at once.
_INSTANT_PROCEDURES = {
    AxisState.STARTUP_SEQUENCE,
    AxisState.FULL_CALIBRATION_SEQUENCE,
    AxisState.MOTOR_CALIBRATION,
    AxisState.ENCODER_INDEX_SEARCH,
    AxisState.ENCODER_OFFSET_CALIBRATION,
    AxisState.ENCODER_DIR_FIND,
    AxisState.HOMING,
    AxisState.ENCODER_HALL_POLARITY_CALIBRATION,
    AxisState.ENCODER_HALL_PHASE_CALIBRATION,
    AxisState.ANTICOGGING_CALIBRATION,
}


@dataclass(frozen=True)
class DriveParams:
    """One axis. node_id on the bus; direction +1/-1 (motor turn sign per forward wheel
    turn); the true motor: stall_force [N] and no_load_speed [m/s] at the wheel (eq. 33),
    torque_constant [N m/A]; boot-time limits current_limit [A], vel_limit [rev/s at the
    motor]; watchdog_timeout [s] (<= 0 disables); heartbeat_period, encoder_period [s];
    bus_voltage [V] and phase_resistance [ohm] for Get_Bus_Voltage_Current."""

    node_id: int
    direction: int
    stall_force: float = 300.0
    no_load_speed: float = 5.0
    torque_constant: float = 0.05
    current_limit: float = 80.0
    vel_limit: float = 100.0
    watchdog_timeout: float = 0.2
    heartbeat_period: float = 0.1
    encoder_period: float = 0.01
    bus_voltage: float = 24.0
    phase_resistance: float = 0.05
    control_mode: int = ControlMode.TORQUE_CONTROL
    input_mode: int = InputMode.PASSTHROUGH

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {self.direction!r}")
        if not 0 <= self.node_id <= 63:
            raise ValueError(f"node id {self.node_id} outside 0..63")


@dataclass
class DriveCounters:
    """Frames this axis saw, by outcome (for diagnosis and tests)."""

    commands: int = 0
    torque_commands: int = 0
    rtr_answered: int = 0
    ignored: int = 0  # malformed, non-finite, unknown, or not a host command


class DriveAxis:
    """State machine and motor of one emulated axis.

    wheel_radius [m] and gear_ratio (motor turns per wheel turn) come from the robot.
    """

    def __init__(
        self,
        params: DriveParams,
        wheel_radius: float,
        gear_ratio: float,
        codec: CanSimpleCodec,
    ) -> None:
        self.params = params
        self.node_id = params.node_id
        self.radius = wheel_radius
        self.gear_ratio = gear_ratio
        self.codec = codec
        # The same description of a wheel drive the robot side uses (gearing, direction,
        # eq. 33), with the true motor's numbers; the drive's own current limit stands in
        # for the host's absolute torque limit (see wheel_torque).
        self.drive = WheelDrive(
            node_id=params.node_id,
            direction=params.direction,
            gear_ratio=gear_ratio,
            wheel_radius=wheel_radius,
            stall_force=params.stall_force,
            no_load_speed=params.no_load_speed,
        )
        self.true_motor = self.drive.torque_model
        self.counters = DriveCounters()
        self.encoder_frozen = False
        self._wheel_angle = 0.0
        self._wheel_speed = 0.0
        self._boot(0.0)

    def _boot(self, now: float) -> None:
        p = self.params
        self.state = AxisState.IDLE
        self.active_errors = 0
        self.disarm_reason = 0
        self.procedure_result = ProcedureResult.SUCCESS
        self.control_mode = int(p.control_mode)
        self.input_mode = int(p.input_mode)
        self.current_limit = p.current_limit
        self.vel_limit = p.vel_limit
        self.input_torque = 0.0
        self.torque_estimate = 0.0
        self.applied_force = 0.0
        self.last_torque_time = now
        self._pos_offset = self._raw_pos()
        self._frozen_pos = 0.0
        self._next_heartbeat = now
        self._next_encoder = now

    # -- measurements -------------------------------------------------------------------

    def observe(self, wheel_angle: float, wheel_speed: float) -> None:
        """Latest wheel angle [rad] and speed [rad/s] (forward positive) from physics."""
        self._wheel_angle = wheel_angle
        self._wheel_speed = wheel_speed

    def _raw_pos(self) -> float:
        return self.drive.metres_to_turns(self._wheel_angle * self.radius)

    def _motor_vel(self) -> float:
        """Motor turns per second [rev/s] at the wheel's angular speed."""
        return self.drive.metres_to_turns(self._wheel_speed * self.radius)

    def encoder(self) -> EncoderEstimates:
        """Motor position [rev] and velocity [rev/s]; a frozen encoder repeats its last
        position with zero velocity (what a stuck sensor's estimator settles to)."""
        if self.encoder_frozen:
            return EncoderEstimates(self._frozen_pos, 0.0)
        return EncoderEstimates(self._raw_pos() - self._pos_offset, self._motor_vel())

    def freeze_encoder(self) -> None:
        """From now on the encoder reports its current position and zero velocity."""
        if not self.encoder_frozen:
            self._frozen_pos = self._raw_pos() - self._pos_offset
            self.encoder_frozen = True

    def heartbeat(self) -> Heartbeat:
        return Heartbeat(
            axis_error=int(self.active_errors | self.disarm_reason),
            axis_state=int(self.state),
            procedure_result=int(self.procedure_result),
            trajectory_done=True,
        )

    def bus_voltage_current(self) -> BusVoltageCurrent:
        """DC bus figures from mechanical power plus copper loss (3/2 I_q^2 R)."""
        p = self.params
        omega_motor = _TWO_PI * self._motor_vel()
        iq = self.torque_estimate / p.torque_constant
        power = self.torque_estimate * omega_motor + 1.5 * iq * iq * p.phase_resistance
        return BusVoltageCurrent(p.bus_voltage, power / p.bus_voltage)

    # -- state machine --------------------------------------------------------------------

    def disarm(self, error: int, now: float) -> None:
        """Go to IDLE with `error` (AxisError bits) active and as the disarm reason."""
        self.state = AxisState.IDLE
        self.active_errors |= int(error)
        self.disarm_reason = int(error)
        self.procedure_result = ProcedureResult.DISARMED
        self.input_torque = 0.0

    def update(self, now: float) -> None:
        """Advance timers to simulated time `now` (the watchdog)."""
        timeout = self.params.watchdog_timeout
        if (
            self.state == AxisState.CLOSED_LOOP_CONTROL
            and timeout > 0.0
            and now - self.last_torque_time > timeout + _EPS
        ):
            self.disarm(AxisError.WATCHDOG_TIMER_EXPIRED, now)

    def request_state(self, requested: int, now: float) -> None:
        if requested == AxisState.IDLE:
            self.state = AxisState.IDLE
            self.input_torque = 0.0
            self.procedure_result = ProcedureResult.SUCCESS
        elif requested == AxisState.CLOSED_LOOP_CONTROL:
            if self.active_errors:
                self.state = AxisState.IDLE
                self.procedure_result = ProcedureResult.DISARMED
                return
            if self.state != AxisState.CLOSED_LOOP_CONTROL:
                self.input_torque = 0.0
                self.last_torque_time = now
            self.state = AxisState.CLOSED_LOOP_CONTROL
            self.procedure_result = ProcedureResult.SUCCESS
        elif requested in _INSTANT_PROCEDURES:
            self.state = AxisState.IDLE
            self.input_torque = 0.0
            self.procedure_result = ProcedureResult.SUCCESS
        else:
            self.procedure_result = ProcedureResult.INVALID_STATE

    def handle(self, decoded: Decoded, now: float) -> list[can.Message]:
        """Act on one frame addressed to this node; return the answer frames (RTR).

        Never raises: frames it cannot use are counted in `counters.ignored`.
        """
        if decoded.node_id != self.node_id:
            return []
        try:
            return self._handle(decoded, now)
        except Exception:  # a frame must never stop the drive
            self.counters.ignored += 1
            return []

    def _handle(self, d: Decoded, now: float) -> list[can.Message]:
        if d.kind == FrameKind.RTR:
            answer = self._answer(d.cmd)
            if answer is None:
                self.counters.ignored += 1
                return []
            self.counters.rtr_answered += 1
            return [self.codec.encode(self.node_id, answer)]
        if d.kind != FrameKind.OK:
            self.counters.ignored += 1
            return []
        msg = d.msg
        if isinstance(msg, SetInputTorque):
            self.input_torque = float(msg.torque)
            self.last_torque_time = now
            self.counters.torque_commands += 1
        elif isinstance(msg, SetAxisState):
            self.request_state(int(msg.requested_state), now)
        elif isinstance(msg, Estop):
            self.disarm(AxisError.ESTOP_REQUESTED, now)
        elif isinstance(msg, ClearErrors):
            self.active_errors = 0
            self.disarm_reason = 0
        elif isinstance(msg, SetControllerMode):
            self.control_mode = int(msg.control_mode)
            self.input_mode = int(msg.input_mode)
        elif isinstance(msg, SetLimits):
            if msg.vel_limit >= 0.0:
                self.vel_limit = float(msg.vel_limit)
            if msg.current_limit >= 0.0:
                self.current_limit = float(msg.current_limit)
        elif isinstance(msg, Reboot):
            if int(msg.action) == RebootAction.REBOOT:
                self._boot(now)
        else:  # a drive -> host message (heartbeat, encoder, ...) seen on the bus
            self.counters.ignored += 1
            return []
        self.counters.commands += 1
        return []

    def _answer(self, cmd: int) -> object | None:
        if cmd == Cmd.GET_ERROR:
            return GetError(int(self.active_errors), int(self.disarm_reason))
        if cmd == Cmd.GET_ENCODER_ESTIMATES:
            return self.encoder()
        if cmd == Cmd.GET_BUS_VOLTAGE_CURRENT:
            return self.bus_voltage_current()
        if cmd == Cmd.GET_TORQUES:
            return Torques(float(self.input_torque), float(self.torque_estimate))
        if cmd == Cmd.HEARTBEAT:
            return self.heartbeat()
        return None

    # -- cyclic messages ----------------------------------------------------------------

    def feedback(self, now: float) -> list[can.Message]:
        """Cyclic frames due at simulated time `now`: encoder estimates, heartbeat."""
        out = []
        p = self.params
        if p.encoder_period > 0 and now + _EPS >= self._next_encoder:
            out.append(self.codec.encode(self.node_id, self.encoder()))
            self._next_encoder = _next_due(self._next_encoder, p.encoder_period, now)
        if p.heartbeat_period > 0 and now + _EPS >= self._next_heartbeat:
            out.append(self.codec.encode(self.node_id, self.heartbeat()))
            self._next_heartbeat = _next_due(self._next_heartbeat, p.heartbeat_period, now)
        return out

    # -- the motor --------------------------------------------------------------------------

    def wheel_torque(self) -> float:
        """Torque [N m] the motor puts on the wheel axle now (forward positive), from the
        held command through the limits listed in the module docstring."""
        p = self.params
        if (
            self.state != AxisState.CLOSED_LOOP_CONTROL
            or self.control_mode != ControlMode.TORQUE_CONTROL
        ):
            self.torque_estimate = 0.0
            self.applied_force = 0.0
            return 0.0
        tau = self.input_torque
        motor_vel = self._motor_vel()
        if (motor_vel >= self.vel_limit and tau > 0.0) or (
            motor_vel <= -self.vel_limit and tau < 0.0
        ):
            tau = 0.0
        drive = self.drive
        force = self.true_motor.clamp(drive.torque_to_force(tau), self._wheel_speed * self.radius)
        f_current = abs(drive.torque_to_force(p.torque_constant * self.current_limit))
        force = max(-f_current, min(f_current, force))
        self.applied_force = force
        self.torque_estimate = drive.force_to_torque(force)
        return force * self.radius


def _next_due(previous: float, period: float, now: float) -> float:
    """Next deadline on the period grid after `now` (skipping missed slots)."""
    nxt = previous + period
    if nxt + _EPS <= now:
        nxt = previous + period * (math.floor((now - previous) / period + _EPS) + 1)
    return nxt
