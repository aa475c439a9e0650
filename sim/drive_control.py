"""ODrive 0.6 axis controller (torque and velocity control) and motor read-outs, as a pure
model for the drive emulator: no bus, no clock, no physics engine.

What the firmware's controller does every control period, reproduced here once per physics
step ``dt`` (the emulator cannot sample the motor any faster than the physics runs):

1. input mode → setpoints. PASSTHROUGH: vel_setpoint = input_vel, torque_setpoint =
   input_torque. VEL_RAMP: vel_setpoint moves towards input_vel by at most
   vel_ramp_rate·dt [rev/s² · s]; torque_setpoint = inertia · (that step / dt) +
   input_torque (the ramp's acceleration feed-forward plus the caller's torque_ff).
   TORQUE_RAMP: torque_setpoint moves towards input_torque by at most torque_ramp_rate·dt.
   INACTIVE: setpoints are held.
2. velocity limit: vel_des = clamp(vel_setpoint, ±vel_limit) (enable_vel_limit); overspeed
   |vel| > vel_limit_tolerance · vel_limit is VELOCITY_LIMIT_VIOLATION
   (enable_overspeed_error): the axis disarms.
3. torque = torque_setpoint, plus in VELOCITY_CONTROL vel_gain·(vel_des − vel) + the
   integrator's torque (the integrator before this period's update);
   in TORQUE_CONTROL with enable_torque_mode_vel_limit, torque is clamped to
   [(−vel_limit − vel)·vel_gain, (vel_limit − vel)·vel_gain]: the torque that would drive
   the motor past vel_limit fades out proportionally (not a hard cut).
4. torque limit: |torque| <= T_lim = min(torque_lim, current_limit · torque_constant)
   (Set_Limits' Current_Limit is current_soft_max; the firmware's max_available_torque).
5. integrator (VELOCITY_CONTROL only, else reset to 0): when step 4 clipped, it decays by
   0.99 per firmware control period (8 kHz: 0.99**(dt·8000) per step here), else it
   integrates vel_integrator_gain·dt·(vel_des − vel); then it is clamped to
   ±vel_integrator_limit. That decay is the firmware's anti-windup.

Units are ODrive's: rev, rev/s, rev/s², Nm at the motor, A. vel_gain [Nm/(rev/s)],
vel_integrator_gain [Nm/rev] (per rev of accumulated velocity error, i.e. Nm/(rev/s)/s).
What the motor then really delivers (back-EMF, the true motor's eq. 33 window) is the
emulator's business: the controller, like the firmware, only knows its own limit.

Control modes other than TORQUE_CONTROL and VELOCITY_CONTROL (VOLTAGE_CONTROL,
POSITION_CONTROL) and input modes other than INACTIVE, PASSTHROUGH, VEL_RAMP and
TORQUE_RAMP are not emulated. They are refused, not ignored: :meth:`mode_error` and
:meth:`step` report ODriveError BAD_CONFIG (the 0.6 error for a configuration the axis
cannot run), on which the drive disarms, as the firmware does on a failed controller update.

Read-outs from the motor model for the Get_ messages: :func:`iq` (Iq = torque / Kt),
:func:`powers` (mechanical τ·ω, electrical mechanical + 3/2·R·Iq² copper loss), the
first-order :class:`ThermalModel` (Get_Temperature), and :func:`version` (Get_Version).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from diffbot_hw.protocol.codec import Iq, Powers, Temperature, Version
from diffbot_hw.protocol.enums import AxisError, ControlMode, InputMode
from diffbot_hw.protocol.frozen import fast_init

__all__ = [
    "ControlOutput",
    "ControllerConfig",
    "EMULATED_CONTROL_MODES",
    "EMULATED_INPUT_MODES",
    "FIRMWARE_CONTROL_PERIOD",
    "ThermalModel",
    "ThermalParams",
    "VelocityTorqueController",
    "iq",
    "powers",
    "version",
]

_TWO_PI = 2.0 * math.pi
#: The firmware's controller period [s] (current_meas_period, 8 kHz on ODrive Pro/S1).
FIRMWARE_CONTROL_PERIOD = 1.0 / 8000.0
#: Integrator decay per firmware period while the torque saturates (controller.cpp).
_SATURATED_DECAY = 0.99

EMULATED_CONTROL_MODES = frozenset({ControlMode.TORQUE_CONTROL, ControlMode.VELOCITY_CONTROL})
EMULATED_INPUT_MODES = frozenset(
    {InputMode.INACTIVE, InputMode.PASSTHROUGH, InputMode.VEL_RAMP, InputMode.TORQUE_RAMP}
)


@dataclass(frozen=True)
class ControllerConfig:
    """The axis's controller and motor configuration, firmware 0.6 names and defaults.

    vel_gain [Nm/(rev/s)], vel_integrator_gain [Nm/rev], vel_integrator_limit [Nm];
    vel_limit [rev/s], vel_limit_tolerance (overspeed at this multiple of vel_limit);
    vel_ramp_rate [rev/s²], torque_ramp_rate [Nm/s], inertia [Nm/(rev/s²)] for the ramp's
    feed-forward; torque_lim [Nm]; current_soft_max [A] (Set_Limits' Current_Limit);
    torque_constant [Nm/A]; control_mode / input_mode at boot. The gain, limit and ramp
    defaults are the firmware's; the drive emulator passes its own motor (torque_constant,
    current limit, vel_limit) and boot modes (its DriveParams), not these.
    """

    vel_gain: float = 1.0 / 6.0
    vel_integrator_gain: float = 1.0 / 3.0
    vel_integrator_limit: float = math.inf
    vel_limit: float = 2.0
    vel_limit_tolerance: float = 1.2
    enable_vel_limit: bool = True
    enable_torque_mode_vel_limit: bool = True
    enable_overspeed_error: bool = True
    vel_ramp_rate: float = 1.0
    torque_ramp_rate: float = 0.01
    inertia: float = 0.0
    torque_lim: float = math.inf
    current_soft_max: float = 10.0
    torque_constant: float = 0.04
    control_mode: int = ControlMode.VELOCITY_CONTROL
    input_mode: int = InputMode.PASSTHROUGH

    def __post_init__(self) -> None:
        for name in ("vel_gain", "vel_integrator_gain", "vel_ramp_rate", "torque_ramp_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        for name in ("vel_limit", "current_soft_max", "torque_lim", "vel_integrator_limit"):
            value = getattr(self, name)
            if math.isnan(value) or value < 0.0:
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if not (math.isfinite(self.torque_constant) and self.torque_constant > 0.0):
            raise ValueError(f"torque_constant must be positive, got {self.torque_constant!r}")
        if not self.vel_limit_tolerance >= 1.0:
            raise ValueError(f"vel_limit_tolerance must be >= 1, got {self.vel_limit_tolerance}")


@fast_init  # four a control cycle (two axes, two physics steps): protocol.frozen
@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One controller step: torque [Nm] the controller commands the motor (after its own
    limits), whether the torque limit clipped it, and AxisError bits (0: fine; else the
    axis must disarm with them and the torque is 0)."""

    torque: float
    limited: bool
    error: int


class VelocityTorqueController:
    """The controller of one ODrive axis (see the module docstring for the structure).

    Commands (what the CAN messages set): :meth:`set_controller_mode`,
    :meth:`set_input_vel`, :meth:`set_input_torque`, :meth:`set_limits`,
    :meth:`set_vel_gains`. :meth:`reset` when the axis enters closed loop; :meth:`step`
    once per physics step while it is in closed loop.
    """

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()
        c = self.config
        self.control_mode = int(c.control_mode)
        self.input_mode = int(c.input_mode)
        self.vel_gain = c.vel_gain
        self.vel_integrator_gain = c.vel_integrator_gain
        self.vel_limit = c.vel_limit
        self.current_limit = c.current_soft_max
        self.input_vel = 0.0
        self.input_torque = 0.0
        self.reset()

    # -- commands -------------------------------------------------------------------------

    def set_controller_mode(self, control_mode: int, input_mode: int) -> int:
        """Set_Controller_Mode. Like the firmware the modes are stored whatever they are;
        returns mode_error() so a caller can refuse at once (0 when emulated)."""
        self.control_mode = int(control_mode)
        self.input_mode = int(input_mode)
        return self.mode_error()

    def set_input_vel(self, vel: float, torque_ff: float = 0.0) -> None:
        """Set_Input_Vel: velocity setpoint [rev/s] and torque feed-forward [Nm]."""
        self.input_vel = float(vel)
        self.input_torque = float(torque_ff)

    def set_input_torque(self, torque: float) -> None:
        """Set_Input_Torque [Nm]."""
        self.input_torque = float(torque)

    def set_limits(self, vel_limit: float, current_limit: float) -> None:
        """Set_Limits: vel_limit [rev/s], current limit (current_soft_max) [A]. Negative or
        non-finite values are ignored (a frame cannot make the drive unlimited)."""
        if math.isfinite(vel_limit) and vel_limit >= 0.0:
            self.vel_limit = float(vel_limit)
        if math.isfinite(current_limit) and current_limit >= 0.0:
            self.current_limit = float(current_limit)

    def set_vel_gains(self, vel_gain: float, vel_integrator_gain: float) -> None:
        """Set_Vel_Gains: vel_gain [Nm/(rev/s)], vel_integrator_gain [Nm/rev]; negative or
        non-finite gains are ignored."""
        if math.isfinite(vel_gain) and vel_gain >= 0.0:
            self.vel_gain = float(vel_gain)
        if math.isfinite(vel_integrator_gain) and vel_integrator_gain >= 0.0:
            self.vel_integrator_gain = float(vel_integrator_gain)

    def reset(self) -> None:
        """Entering closed loop: setpoints, inputs and the integrator start from zero, so
        arming never carries an old command into motion."""
        self.input_vel = 0.0
        self.input_torque = 0.0
        self.vel_setpoint = 0.0
        self.torque_setpoint = 0.0
        self.vel_integrator_torque = 0.0
        self.torque = 0.0  # the last step's command: Get_Torques' Torque_Target

    # -- the controller -------------------------------------------------------------------

    @property
    def torque_limit(self) -> float:
        """T_lim [Nm]: the firmware's max_available_torque (torque_lim and current limit)."""
        c = self.config
        available = self.current_limit * c.torque_constant
        return available if available < c.torque_lim else c.torque_lim  # min(), as a branch

    def mode_error(self) -> int:
        """AxisError bits for a mode this model does not run (BAD_CONFIG), else 0."""
        if self.control_mode not in EMULATED_CONTROL_MODES:
            return int(AxisError.BAD_CONFIG)
        if self.input_mode not in EMULATED_INPUT_MODES:
            return int(AxisError.BAD_CONFIG)
        return 0

    def step(self, vel_estimate: float, dt: float) -> ControlOutput:
        """Advance `dt` [s] with the motor at `vel_estimate` [rev/s]; the torque to apply."""
        error = self.mode_error()
        if error:
            self.torque = 0.0
            return ControlOutput(0.0, False, error)
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be positive and finite, got {dt!r}")
        c = self.config
        self._update_setpoints(dt)

        # The clamps below are min(hi, max(lo, x)) written as branches (the same result,
        # NaN and signed zeros included: min/max keep the first argument on a tie): this
        # runs for each axis every physics step, and the builtin calls cost more.
        vel_lim = self.vel_limit
        vel_des = self.vel_setpoint
        if c.enable_vel_limit:
            vel_des = vel_des if vel_des > -vel_lim else -vel_lim
            vel_des = vel_des if vel_des < vel_lim else vel_lim
        if c.enable_overspeed_error and abs(vel_estimate) > c.vel_limit_tolerance * vel_lim:
            self.torque = 0.0
            return ControlOutput(0.0, False, int(AxisError.VELOCITY_LIMIT_VIOLATION))

        velocity_mode = self.control_mode == ControlMode.VELOCITY_CONTROL
        v_err = vel_des - vel_estimate
        torque = self.torque_setpoint
        if velocity_mode:
            torque += self.vel_gain * v_err + self.vel_integrator_torque
        elif c.enable_torque_mode_vel_limit:
            t_max = (vel_lim - vel_estimate) * self.vel_gain
            t_min = (-vel_lim - vel_estimate) * self.vel_gain
            torque = torque if torque > t_min else t_min
            torque = torque if torque < t_max else t_max

        t_lim = self.torque_limit
        limited = False
        if torque > t_lim:
            torque, limited = t_lim, True
        elif torque < -t_lim:
            torque, limited = -t_lim, True

        if not velocity_mode:
            self.vel_integrator_torque = 0.0
        else:
            if limited:
                self.vel_integrator_torque *= _SATURATED_DECAY ** (dt / FIRMWARE_CONTROL_PERIOD)
            else:
                self.vel_integrator_torque += self.vel_integrator_gain * dt * v_err
            i_lim = c.vel_integrator_limit
            i = self.vel_integrator_torque
            i = i if i > -i_lim else -i_lim
            self.vel_integrator_torque = i if i < i_lim else i_lim
        self.torque = torque
        return ControlOutput(torque, limited, 0)

    def _update_setpoints(self, dt: float) -> None:
        mode = self.input_mode
        c = self.config
        if mode == InputMode.PASSTHROUGH:
            self.vel_setpoint = self.input_vel
            self.torque_setpoint = self.input_torque
        elif mode == InputMode.VEL_RAMP:
            max_step = abs(c.vel_ramp_rate * dt)
            step = min(max_step, max(-max_step, self.input_vel - self.vel_setpoint))
            self.vel_setpoint += step
            self.torque_setpoint = (step / dt) * c.inertia + self.input_torque
        elif mode == InputMode.TORQUE_RAMP:
            self.vel_setpoint = self.input_vel
            max_step = abs(c.torque_ramp_rate * dt)
            step = min(max_step, max(-max_step, self.input_torque - self.torque_setpoint))
            self.torque_setpoint += step
        # INACTIVE: the setpoints stay where they are.


# -- read-outs from the motor model ---------------------------------------------------------


def iq(torque_command: float, torque_applied: float, torque_constant: float) -> Iq:
    """Get_Iq: setpoint from the controller's torque command, measured from the torque the
    motor delivers (Iq = τ / Kt) [A]."""
    return Iq(torque_command / torque_constant, torque_applied / torque_constant)


def powers(
    torque_applied: float, vel: float, torque_constant: float, phase_resistance: float
) -> Powers:
    """Get_Powers [W]: mechanical τ·ω (ω = 2π·vel, vel in rev/s); electrical = mechanical +
    copper loss 3/2·R·Iq² (amplitude-invariant dq currents, as ODrive's Iq)."""
    mechanical = torque_applied * _TWO_PI * vel
    current = torque_applied / torque_constant
    return Powers(mechanical + 1.5 * phase_resistance * current * current, mechanical)


@dataclass(frozen=True)
class ThermalParams:
    """First-order thermal model of motor and inverter: ambient [°C]; thermal resistance to
    ambient [K/W] and time constant [s] of each; the inverter's loss per A² [W/A²]."""

    ambient: float = 25.0
    motor_resistance: float = 1.5
    motor_time_constant: float = 600.0
    fet_resistance: float = 3.0
    fet_time_constant: float = 60.0
    fet_loss_per_amp2: float = 0.004


class ThermalModel:
    """Motor and FET temperatures [°C] heated by copper and inverter losses:
    τ dT/dt = R_th·P − (T − T_ambient), integrated exactly over each step."""

    def __init__(self, params: ThermalParams | None = None) -> None:
        self.params = params or ThermalParams()
        self.motor = self.params.ambient
        self.fet = self.params.ambient
        # (dt, motor decay, FET decay): the step's exp(-dt/τ) factors, recomputed only when
        # dt changes (every physics step runs this per axis and dt is fixed; the same floats)
        self._decay = (math.nan, 0.0, 0.0)

    def step(self, current: float, phase_resistance: float, dt: float) -> None:
        p = self.params
        decay = self._decay
        if decay[0] != dt:
            decay = self._decay = (
                dt,
                _decay(p.motor_time_constant, dt),
                _decay(p.fet_time_constant, dt),
            )
        i2 = current * current
        # Each relaxes towards its static temperature over the step, integrated exactly:
        # T <- target + (T - target) * exp(-dt/tau) (written out: four calls a physics step)
        target = p.ambient + p.motor_resistance * 1.5 * phase_resistance * i2
        self.motor = target + (self.motor - target) * decay[1]
        target = p.ambient + p.fet_resistance * p.fet_loss_per_amp2 * i2
        self.fet = target + (self.fet - target) * decay[2]

    def reading(self) -> Temperature:
        """Get_Temperature: FET and motor temperature [°C]."""
        return Temperature(self.fet, self.motor)


def _decay(tau: float, dt: float) -> float:
    """The first-order lag's factor over a step of dt [s] with time constant tau [s]."""
    return math.exp(-dt / tau)


def version(
    fw: tuple[int, int, int] = (0, 6, 10), hw: tuple[int, int, int] = (4, 4, 58)
) -> Version:
    """Get_Version: CANSimple protocol version 2 (firmware 0.6), firmware `fw`
    (major, minor, revision) released, hardware `hw` (major, minor, variant)."""
    return Version(2, hw[0], hw[1], hw[2], fw[0], fw[1], fw[2], 0)
