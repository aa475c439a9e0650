"""One emulated ODrive axis (CANSimple, firmware 0.6) per wheel: what the daemon talks to.

The emulator is bus-agnostic: `DriveAxis.handle` takes a decoded frame and returns the
frames to answer with, `DriveAxis.feedback` returns the cyclic frames due at a simulated
time, and `DriveAxis.wheel_torque(dt)` runs the drive's controller for one physics step
and returns the torque that reaches the wheel. The plant (sim/plant.py) and the real-time
test rig (sim/drive_rig.py) move frames between these and a bus.

What is emulated (all at simulated time, no wall clock here):
  - the axis controller of firmware 0.6 (sim/drive_control.py VelocityTorqueController):
    TORQUE_CONTROL and VELOCITY_CONTROL, input modes INACTIVE, PASSTHROUGH, VEL_RAMP,
    TORQUE_RAMP, vel_gain / vel_integrator_gain with the saturation anti-windup, the
    torque-mode velocity limit, the overspeed error, the torque limit from Set_Limits'
    current limit (k_t I_lim); run once per physics step in CLOSED_LOOP_CONTROL;
  - the *true* motor's stall/no-load window (paper eq. 33) at the wheel's surface speed
    on the controller's torque, from diffbot_hw.drive.WheelDrive (the robot side's
    description of a wheel drive) with this drive's own stall force and no-load speed
    (which may differ from what the daemon believes);
  - read-outs from that motor: Get_Iq, Get_Torques (controller target, delivered
    estimate), Get_Powers, Get_Bus_Voltage_Current, Get_Temperature (first-order thermal
    model), Get_Version, Get_Error, Get_Encoder_Estimates, heartbeat; each answers an RTR
    and each can be cyclic with its own period (DriveParams *_period, 0 = off);
  - the watchdog, fed by every host command frame addressed to the axis (firmware 0.6;
    RTR requests do not feed it); Estop, Clear_Errors, state requests (calibration and
    other procedures complete at once: the emulated motor is calibrated);
  - Reboot: the axis is silent for `reboot_time` (no frames out, none taken in, no
    torque), then boots IDLE with errors cleared and the boot configuration.
Refused, never silently ignored: control modes VOLTAGE_CONTROL and POSITION_CONTROL and
input modes POS_FILTER, MIX_CHANNELS, TRAP_TRAJ, MIRROR. Set_Controller_Mode to one of
them in closed loop, or a closed-loop request with one set, disarms the axis with
BAD_CONFIG (what 0.6 raises for a configuration the axis cannot run). Set_Input_Pos,
Set_Pos_Gain, Set_Traj_* and Set_Absolute_Position are taken (they feed the watchdog and
are kept in `DriveAxis.stored`) and, as on the firmware outside position control, move
nothing.

Motor torque tau [N m] and wheel force f [N] are related as in DESIGN.md:
tau = f r / N * direction, and the wheel joint gets the torque f r. Rotor inertia is not
added here (see sim/robot.py: neglected by default).

Direction: node 0 drives the left wheel with direction +1, node 1 the right wheel with
direction -1, as two identical motors mounted mirror-image on the frame: a positive motor
turn drives the left wheel forward and the right wheel backward. Encoder estimates are
motor turns [rev] and turns/s, with the same sign.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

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
    SetInputVel,
    SetLimits,
    SetVelGains,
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
from sim.drive_control import (
    ControllerConfig,
    ThermalModel,
    VelocityTorqueController,
    iq,
    powers,
    version,
)

__all__ = ["CYCLIC_MESSAGES", "DriveAxis", "DriveCounters", "DriveParams"]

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

#: Cyclic messages: DriveParams field of the period -> the message it sends, in the order
#: they go out when several are due at once (firmware 0.6's *_msg_rate_ms settings).
CYCLIC_MESSAGES: dict[str, Cmd] = {
    "encoder_period": Cmd.GET_ENCODER_ESTIMATES,
    "heartbeat_period": Cmd.HEARTBEAT,
    "error_period": Cmd.GET_ERROR,
    "iq_period": Cmd.GET_IQ,
    "torques_period": Cmd.GET_TORQUES,
    "temperature_period": Cmd.GET_TEMPERATURE,
    "bus_voltage_period": Cmd.GET_BUS_VOLTAGE_CURRENT,
    "powers_period": Cmd.GET_POWERS,
}


@dataclass(frozen=True)
class DriveParams:
    """One axis (each field is a key of the sim TOML's [motor] / [drive] / [drive.left]
    / [drive.right] tables).

    node_id on the bus; direction +1/-1 (motor turn sign per forward wheel turn); the
    true motor: stall_force [N] and no_load_speed [m/s] at the wheel (eq. 33),
    torque_constant [N m/A], phase_resistance [ohm], bus_voltage [V]; boot-time limits
    current_limit [A] (current_soft_max) and vel_limit [rev/s at the motor];
    watchdog_timeout [s] (<= 0 disables); reboot_time [s] silent after a Reboot.
    Cyclic periods [s] (0 = not cyclic; every message also answers an RTR):
    heartbeat_period, encoder_period, error_period, iq_period, torques_period,
    temperature_period, bus_voltage_period, powers_period.
    Controller (firmware names and units, see sim/drive_control.py): vel_gain
    [Nm/(rev/s)], vel_integrator_gain [Nm/rev], vel_integrator_limit [Nm],
    vel_ramp_rate [rev/s²], torque_ramp_rate [Nm/s], vel_limit_tolerance; boot
    control_mode and input_mode."""

    node_id: int
    direction: int
    stall_force: float = 300.0
    no_load_speed: float = 5.0
    torque_constant: float = 0.05
    current_limit: float = 80.0
    vel_limit: float = 100.0
    watchdog_timeout: float = 0.2
    reboot_time: float = 0.5
    heartbeat_period: float = 0.1
    encoder_period: float = 0.01
    error_period: float = 0.0
    iq_period: float = 0.0
    torques_period: float = 0.0
    temperature_period: float = 0.0
    bus_voltage_period: float = 0.0
    powers_period: float = 0.0
    bus_voltage: float = 24.0
    phase_resistance: float = 0.05
    vel_gain: float = ControllerConfig.vel_gain
    vel_integrator_gain: float = ControllerConfig.vel_integrator_gain
    # The firmware's default is inf (no limit); config values must be finite, and 1e6 Nm
    # is never reached by this robot's integrator.
    vel_integrator_limit: float = 1e6
    vel_ramp_rate: float = ControllerConfig.vel_ramp_rate
    torque_ramp_rate: float = ControllerConfig.torque_ramp_rate
    vel_limit_tolerance: float = ControllerConfig.vel_limit_tolerance
    control_mode: int = ControlMode.TORQUE_CONTROL
    input_mode: int = InputMode.PASSTHROUGH

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {self.direction!r}")
        if not 0 <= self.node_id <= 63:
            raise ValueError(f"node id {self.node_id} outside 0..63")
        for name in (*CYCLIC_MESSAGES, "reboot_time"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0 s, got {value!r}")
        self.controller_config()  # the controller's own checks name the bad key

    def controller_config(self) -> ControllerConfig:
        """The boot configuration of this axis's controller: the fields the two share by
        name, and the current limit as the controller's current_soft_max."""
        shared = _CONTROLLER_FIELDS & {f.name for f in fields(self)}
        values = {name: getattr(self, name) for name in shared}
        return ControllerConfig(**values, current_soft_max=self.current_limit)


_CONTROLLER_FIELDS = frozenset(f.name for f in fields(ControllerConfig))


@dataclass
class DriveCounters:
    """Frames this axis saw, by outcome (for diagnosis and tests)."""

    commands: int = 0
    torque_commands: int = 0
    rtr_answered: int = 0
    ignored: int = 0  # malformed, non-finite, unknown, not a host command, or rebooting
    reboots: int = 0


class DriveAxis:
    """State machine, controller and motor of one emulated axis.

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
        # eq. 33), with the true motor's numbers.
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
        self.thermal = ThermalModel()  # survives a reboot: the copper stays warm
        self._wheel_angle = 0.0
        self._wheel_speed = 0.0
        self.rebooting = False
        self.silent_until = -math.inf  # rebooting until this simulated time
        # The cyclic messages this drive sends (period > 0), looked up once: feedback()
        # runs every cycle.
        self._cyclic = tuple(
            (name, cmd, getattr(params, name))
            for name, cmd in CYCLIC_MESSAGES.items()
            if getattr(params, name) > 0
        )
        self._boot(0.0)

    def _boot(self, now: float) -> None:
        self.state = AxisState.IDLE
        self.active_errors = 0
        self.disarm_reason = 0
        self.procedure_result = ProcedureResult.SUCCESS
        self.ctrl = VelocityTorqueController(self.params.controller_config())
        self.torque_estimate = 0.0
        self.applied_force = 0.0
        self.last_command_time = now
        self.stored: dict[str, object] = {}  # taken commands that move nothing here
        self._pos_offset = self._raw_pos()
        self._frozen_pos = 0.0
        self._next_due = dict.fromkeys(CYCLIC_MESSAGES, now)

    # -- the controller's inputs, as the host set them ----------------------------------

    @property
    def input_torque(self) -> float:
        """Set_Input_Torque (or Set_Input_Vel's torque feed-forward) [N m at the motor]."""
        return self.ctrl.input_torque

    @input_torque.setter
    def input_torque(self, torque: float) -> None:
        self.ctrl.set_input_torque(torque)

    @property
    def control_mode(self) -> int:
        return self.ctrl.control_mode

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
        """DC bus figures: the electrical power of Get_Powers drawn at the bus voltage."""
        p = self.params
        return BusVoltageCurrent(p.bus_voltage, self._powers().electrical / p.bus_voltage)

    def _powers(self):
        p = self.params
        return powers(
            self.torque_estimate, self._motor_vel(), p.torque_constant, p.phase_resistance
        )

    # -- state machine --------------------------------------------------------------------

    def disarm(self, error: int, now: float) -> None:
        """Go to IDLE with `error` (AxisError bits) active and as the disarm reason."""
        self.state = AxisState.IDLE
        self.active_errors |= int(error)
        self.disarm_reason = int(error)
        self.procedure_result = ProcedureResult.DISARMED
        self._zero_output()

    def _zero_output(self) -> None:
        self.ctrl.reset()
        self.torque_estimate = 0.0
        self.applied_force = 0.0

    def reboot(self, now: float) -> None:
        """Reboot: silent (and powerless) for reboot_time, then a fresh boot."""
        self.state = AxisState.IDLE
        self._zero_output()
        self.counters.reboots += 1
        self.silent_until = now + self.params.reboot_time
        self.rebooting = True
        if self.params.reboot_time <= 0.0:
            self._finish_reboot(now)

    def _finish_reboot(self, now: float) -> None:
        self.rebooting = False
        self._boot(now)

    def update(self, now: float) -> None:
        """Advance timers to simulated time `now` (the end of a reboot, the watchdog)."""
        if self.rebooting:
            if now + _EPS >= self.silent_until:
                self._finish_reboot(now)
            return
        timeout = self.params.watchdog_timeout
        if (
            self.state == AxisState.CLOSED_LOOP_CONTROL
            and timeout > 0.0
            and now - self.last_command_time > timeout + _EPS
        ):
            self.disarm(AxisError.WATCHDOG_TIMER_EXPIRED, now)

    def request_state(self, requested: int, now: float) -> None:
        if requested == AxisState.IDLE:
            self.state = AxisState.IDLE
            self._zero_output()
            self.procedure_result = ProcedureResult.SUCCESS
        elif requested == AxisState.CLOSED_LOOP_CONTROL:
            if self.active_errors:
                self.state = AxisState.IDLE
                self.procedure_result = ProcedureResult.DISARMED
                return
            err = self.ctrl.mode_error()
            if err:
                self.disarm(err, now)
                return
            if self.state != AxisState.CLOSED_LOOP_CONTROL:
                self.ctrl.reset()  # arming never carries an old command into motion
                self.last_command_time = now
            self.state = AxisState.CLOSED_LOOP_CONTROL
            self.procedure_result = ProcedureResult.SUCCESS
        elif requested in _INSTANT_PROCEDURES:
            self.state = AxisState.IDLE
            self._zero_output()
            self.procedure_result = ProcedureResult.SUCCESS
        else:
            self.procedure_result = ProcedureResult.INVALID_STATE

    def handle(self, decoded: Decoded, now: float) -> list[can.Message]:
        """Act on one frame addressed to this node; return the answer frames (RTR).

        Never raises: frames it cannot use are counted in `counters.ignored`.
        """
        if decoded.node_id != self.node_id:
            return []
        if self.rebooting:
            self.counters.ignored += 1
            return []
        try:
            return self._handle(decoded, now)
        except Exception:  # a frame must never stop the drive
            self.counters.ignored += 1
            return []

    def _handle(self, d: Decoded, now: float) -> list[can.Message]:
        if d.kind == FrameKind.RTR:
            answer = self.message(d.cmd)
            if answer is None:
                self.counters.ignored += 1
                return []
            self.counters.rtr_answered += 1
            return [self.codec.encode(self.node_id, answer)]
        if d.kind != FrameKind.OK or d.cmd not in self.codec.host_commands:
            # Malformed, or a drive -> host message (heartbeat, encoder, ...) seen on the bus.
            self.counters.ignored += 1
            return []
        self.counters.commands += 1
        self.last_command_time = now  # firmware 0.6: every command feeds the watchdog
        msg = d.msg
        ctrl = self.ctrl
        if isinstance(msg, SetInputTorque):
            ctrl.set_input_torque(msg.torque)
            self.counters.torque_commands += 1
        elif isinstance(msg, SetInputVel):
            ctrl.set_input_vel(msg.vel, msg.torque_ff)
        elif isinstance(msg, SetAxisState):
            self.request_state(int(msg.requested_state), now)
        elif isinstance(msg, Estop):
            self.disarm(AxisError.ESTOP_REQUESTED, now)
        elif isinstance(msg, ClearErrors):
            self.active_errors = 0
            self.disarm_reason = 0
        elif isinstance(msg, SetControllerMode):
            err = ctrl.set_controller_mode(int(msg.control_mode), int(msg.input_mode))
            if err and self.state == AxisState.CLOSED_LOOP_CONTROL:
                self.disarm(err, now)
        elif isinstance(msg, SetLimits):
            ctrl.set_limits(msg.vel_limit, msg.current_limit)
        elif isinstance(msg, SetVelGains):
            ctrl.set_vel_gains(msg.vel_gain, msg.vel_integrator_gain)
        elif isinstance(msg, Reboot):
            if int(msg.action) == RebootAction.REBOOT:
                self.reboot(now)
            else:  # nothing to save or erase: the configuration is the sim TOML's
                self.stored[type(msg).__name__] = msg
        else:  # position-control and trajectory settings: kept, they move nothing here
            self.stored[type(msg).__name__] = msg
        return []

    def message(self, cmd: int) -> object | None:
        """The drive -> host message `cmd` as it stands now (RTR answers, cyclic frames)."""
        p = self.params
        if cmd == Cmd.GET_ENCODER_ESTIMATES:
            return self.encoder()
        if cmd == Cmd.HEARTBEAT:
            return self.heartbeat()
        if cmd == Cmd.GET_ERROR:
            return GetError(int(self.active_errors), int(self.disarm_reason))
        if cmd == Cmd.GET_TORQUES:
            return Torques(float(self.ctrl.torque), float(self.torque_estimate))
        if cmd == Cmd.GET_IQ:
            return iq(self.ctrl.torque, self.torque_estimate, p.torque_constant)
        if cmd == Cmd.GET_BUS_VOLTAGE_CURRENT:
            return self.bus_voltage_current()
        if cmd == Cmd.GET_POWERS:
            return self._powers()
        if cmd == Cmd.GET_TEMPERATURE:
            return self.thermal.reading()
        if cmd == Cmd.GET_VERSION:
            return version()
        return None

    # -- cyclic messages ----------------------------------------------------------------

    def feedback(self, now: float) -> list[can.Message]:
        """Cyclic frames due at simulated time `now` (none while rebooting)."""
        if self.rebooting:
            return []
        out = []
        due = self._next_due
        for name, cmd, period in self._cyclic:
            if now + _EPS >= due[name]:
                out.append(self.codec.encode(self.node_id, self.message(cmd)))
                due[name] = _next_due(due[name], period, now)
        return out

    # -- the motor --------------------------------------------------------------------------

    def wheel_torque(self, dt: float) -> float:
        """Torque [N m] the motor puts on the wheel axle over the next physics step of
        `dt` [s] (forward positive): the controller's torque, then the true motor's
        window (module docstring). Also advances the thermal model."""
        force = 0.0
        if self.state == AxisState.CLOSED_LOOP_CONTROL:
            # The controller sees what the firmware sees: the encoder's estimate (encoder()'s
            # velocity, without building the message every physics step).
            vel = 0.0 if self.encoder_frozen else self._motor_vel()
            out = self.ctrl.step(vel, dt)
            if out.error:
                self.disarm(out.error, math.nan)
            else:
                # Even a zero command meets the window: beyond no-load speed the motor
                # generates whatever the controller asks.
                force = self.true_motor.clamp(
                    self.drive.torque_to_force(out.torque), self._wheel_speed * self.radius
                )
        self.applied_force = force
        # + 0.0: no negative zero from a mirrored axis in the read-outs.
        self.torque_estimate = self.drive.force_to_torque(force) + 0.0
        p = self.params
        self.thermal.step(self.torque_estimate / p.torque_constant, p.phase_resistance, dt)
        return force * self.radius


def _next_due(previous: float, period: float, now: float) -> float:
    """Next deadline on the period grid after `now` (skipping missed slots)."""
    nxt = previous + period
    if nxt + _EPS <= now:
        nxt = previous + period * (math.floor((now - previous) / period + _EPS) + 1)
    return nxt
