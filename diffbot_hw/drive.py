"""One wheel drive, described once: gearing, direction, radius, motor curve, absolute limit.

:class:`WheelDrive` is at the same time the ``[axes.left]`` / ``[axes.right]`` config section
(its fields carry their schema, see :mod:`diffbot_hw.settings`) and the runtime object the
axis (:class:`diffbot_hw.motor.Axis`), ``diffbot-can send``, the plant's drive emulator
(:mod:`sim.drive`) and the tests compute with. Conventions (DESIGN.md): encoder estimates
are motor turns [rev] and turns/s; the wheel turns once per ``gear_ratio`` motor turns;
``direction`` (+1/-1) maps positive motor motion to forward wheel motion. Hence

    wheel speed [m/s] = vel [rev/s] · 2π r / gear_ratio · direction
    motor torque [Nm] = force [N] · r / gear_ratio · direction.

The force window at a wheel speed is the torque model's (paper eq. 33,
:class:`diffbot_hw.torque_model.TorqueModel`) intersected with ±``torque_limit`` at the
motor; :meth:`WheelDrive.clamp_torque` puts a request inside it as the float32 the wire
carries.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import struct

from diffbot_hw.settings import check_fields, spec
from diffbot_hw.torque_model import TorqueModel

__all__ = ["WheelDrive", "f32", "f32_inside"]

_TWO_PI = 2.0 * math.pi
_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")


def f32(x: float) -> float:
    """`x` rounded to float32, as a CANSimple frame carries it."""
    return _F32.unpack(_F32.pack(x))[0]


def _next_f32(x: float, up: bool) -> float:
    """Adjacent float32 of float32 `x` towards +inf (up) or -inf."""
    if x == 0.0:
        return 2.0**-149 if up else -(2.0**-149)
    bits = _U32.unpack(_F32.pack(x))[0]
    bits += 1 if (x > 0.0) == up else -1
    return _F32.unpack(_U32.pack(bits))[0]


def f32_inside(t: float, lo: float, hi: float) -> float:
    """float32 nearest to t (lo <= t <= hi) that lies in [lo, hi]. If no float32 lies there
    (a single non-representable point), the float32 next to it towards zero: less torque."""
    f = f32(t)
    if lo <= f <= hi:
        return f
    g = _next_f32(f, up=f < lo)
    if lo <= g <= hi:
        return g
    return f if abs(f) < abs(g) else g


@dataclasses.dataclass(frozen=True)
class WheelDrive:
    """One motor drive and its wheel (``[axes.left]`` / ``[axes.right]``).

    node_id 0..63; direction +1/-1; gear_ratio motor turns per wheel turn; wheel_radius [m];
    stall_force [N] and no_load_speed [m/s] at the wheel (eq. 33); torque_limit [Nm] at the
    motor, an absolute limit applied on top of the window. vel_gain [Nm/(rev/s)] and
    vel_integrator_gain [Nm/rev] at the motor: the drive's own PI in velocity mode (sent with
    Set_Vel_Gains when a controller arms the axes in VELOCITY_CONTROL); the defaults are the
    gains tuned for this robot (config/sim.toml: 0.5 m/s within 1 % in ~1 s), not the
    firmware's 1/6, 1/3. At the wheel 1 Nm/(rev/s) is ``gear_ratio² / (2π r²)`` N/(m/s)
    (1592 with the defaults). The ramp rate of input mode VEL_RAMP has no CANSimple message
    (it is the drive's configuration): the velocity path arms in PASSTHROUGH and the
    controller rate-limits the speeds itself, as diff_drive_controller does.
    """

    node_id: int = spec(doc="CANSimple node id", min=0, max=63)
    direction: int = spec(1, choices=(1, -1), doc="+1 if positive motor torque drives forward")
    gear_ratio: float = spec(20.0, gt=0.0, doc="motor turns per wheel turn")
    wheel_radius: float = spec(0.2, gt=0.0, doc="[m]")
    stall_force: float = spec(300.0, gt=0.0, doc="f_stall at the wheel, eq. 33 [N]")
    no_load_speed: float = spec(5.0, gt=0.0, doc="v_max at the wheel, eq. 33 [m/s]")
    torque_limit: float = spec(3.5, gt=0.0, doc="absolute motor torque limit [Nm]")
    vel_gain: float = spec(
        1.0, gt=0.0, doc="drive velocity loop gain, sent at arming in velocity mode [Nm/(rev/s)]"
    )
    vel_integrator_gain: float = spec(
        5.0, min=0.0, doc="drive velocity loop integrator gain, idem [Nm/rev]"
    )

    def __post_init__(self) -> None:
        check_fields(self)

    # ---- gearing -------------------------------------------------------------------------

    @functools.cached_property
    def torque_model(self) -> TorqueModel:
        """The motor curve this drive is believed to have (eq. 33, at the wheel)."""
        return TorqueModel(self.stall_force, self.no_load_speed)

    @functools.cached_property
    def metres_per_turn(self) -> float:
        """Wheel travel [m] per motor turn, direction included."""
        return _TWO_PI * self.wheel_radius / self.gear_ratio * self.direction

    @functools.cached_property
    def nm_per_newton(self) -> float:
        """Motor torque [Nm] per wheel force [N], direction included."""
        return self.wheel_radius / self.gear_ratio * self.direction

    def turns_to_metres(self, turns: float) -> float:
        """Motor turns [rev] (or rev/s) → wheel travel [m] (or m/s)."""
        return turns * self.metres_per_turn

    def metres_to_turns(self, metres: float) -> float:
        """Wheel travel [m] (or m/s) → motor turns [rev] (or rev/s)."""
        return metres / self.metres_per_turn

    def speed_to_vel(self, wheel_speed: float) -> float:
        """Wheel speed [m/s] → velocity setpoint [rev/s at the motor], clamped to ± the
        no-load speed (eq. 33: beyond it the motor only brakes, no setpoint should ask for
        it). NaN/inf raise ValueError."""
        if not math.isfinite(wheel_speed):
            raise ValueError(
                f"node {self.node_id}: wheel speed must be finite, got {wheel_speed!r}"
            )
        limit = self.no_load_speed
        v = -limit if wheel_speed < -limit else limit if wheel_speed > limit else wheel_speed
        return v / self.metres_per_turn

    def force_to_torque(self, force: float) -> float:
        """Wheel force [N] → motor torque [Nm]."""
        return force * self.nm_per_newton

    def torque_to_force(self, torque: float) -> float:
        """Motor torque [Nm] → wheel force [N]."""
        return torque / self.nm_per_newton

    # ---- the window at a speed -----------------------------------------------------------

    def torque_window(self, wheel_speed: float | None) -> tuple[float, float]:
        """(lo, hi) motor torque [Nm] allowed at `wheel_speed` [m/s]: eq. 33 converted to the
        motor, intersected with ±torque_limit. (0, 0) for None (no speed measured yet:
        nothing is safe).

        If the model's window lies wholly outside ±torque_limit (far over-speed with a small
        limit) the absolute limit wins and the window is the limit bound nearest to it.
        """
        if wheel_speed is None:
            return 0.0, 0.0
        lo_f, hi_f = self.torque_model.window(wheel_speed)
        a = lo_f * self.nm_per_newton
        b = hi_f * self.nm_per_newton
        lo, hi = (a, b) if a <= b else (b, a)
        limit = self.torque_limit
        lo_c = lo if lo > -limit else -limit
        hi_c = hi if hi < limit else limit
        if lo_c > hi_c:
            lo_c = hi_c = -limit if hi < -limit else limit
        return lo_c, hi_c

    def force_window(self, wheel_speed: float | None) -> tuple[float, float]:
        """(lo, hi) wheel force [N] the drive will actually apply at `wheel_speed` [m/s]:
        :meth:`torque_window` at the wheel. What the controller is given as its limits."""
        return self.force_window_of(self.torque_window(wheel_speed))

    def force_window_of(self, torque_window: tuple[float, float]) -> tuple[float, float]:
        """A motor torque window [Nm] as the wheel force window [N] (sorted)."""
        a, b = torque_window[0] / self.nm_per_newton, torque_window[1] / self.nm_per_newton
        return (a, b) if a <= b else (b, a)

    def clamp_torque(self, nm: float, wheel_speed: float | None) -> tuple[float, float, float]:
        """(torque, lo, hi): `nm` [Nm] clamped to torque_window(wheel_speed), as the float32
        sent on the wire (inside the window; if the window is a single non-representable
        point, the float32 next to it towards zero). NaN/inf raise ValueError."""
        lo, hi = self.torque_window(wheel_speed)
        return self.clamp_to(nm, (lo, hi)), lo, hi

    def clamp_to(self, nm: float, torque_window: tuple[float, float]) -> float:
        """`nm` [Nm] clamped to a given torque window, as the float32 sent on the wire.
        NaN/inf raise ValueError."""
        if not math.isfinite(nm):
            raise ValueError(f"node {self.node_id}: torque must be finite, got {nm!r}")
        lo, hi = torque_window
        t = lo if nm < lo else hi if nm > hi else float(nm)
        return f32_inside(t, lo, hi)

    def max_plausible_speed(self, factor: float) -> float:
        """Wheel speed [m/s] no real wheel of this drive reaches: `factor` times the no-load
        speed (eq. 33: beyond v_max the motor only brakes)."""
        return factor * self.no_load_speed
