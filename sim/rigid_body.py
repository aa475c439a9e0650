"""A rigid-body plant of a differential-drive robot for fast closed-loop tests.

Independent of ``controller``'s dynamics on purpose: it is the reference the controller is
tested against, so its dynamics are derived here from Newton-Euler at the centre of mass
with the no-slip constraint, not from the controller's spatial algebra. What it shares with
the robot side is the convention for angles (headings wrapped to (-pi, pi], DESIGN.md),
through ``diffbot_hw.odometry.wrap_angle``, and the motor curve of
``diffbot_hw.torque_model``.

Model (body frame {B}: middle of the axle, x forward, y left; COM at ``(x_o, y_o)``):

* State ``(x, y, heading, v, omega)``; the axle midpoint has no lateral velocity.
* Wheel ``i`` at ``(0, y_i)`` (left ``+w/2``, right ``-w/2``) pushes with ``F_i`` along x:
  the commanded force clamped to the true motor's torque-speed window (eq. 33)
  ``hi = min(f_s, f_s (1 - v_i/v_max))``, ``lo = max(-f_s, -f_s (1 + v_i/v_max))`` at the
  wheel speed ``v_i = v - omega y_i``, minus rolling resistance
  ``mu_r (m g / 2) tanh(v_i / v_eps)`` and viscous resistance ``c_v v_i``.
* The lateral wheel-ground force ``lambda`` acts on the axle line and is a constraint force.
* Environment: a wrench ``(tau_e, f_xe)`` at {B} in body axes (constant and/or a function of
  time and state) and a world-frame force ``(F_X, F_Y)`` at the COM.

Newton at the COM, in body axes, with ``a`` = dv/dt and the COM acceleration
``(a - alpha_dd y_o - omega^2 x_o,  v omega + alpha_dd x_o - omega^2 y_o)``::

    m (a - alpha_dd y_o - omega^2 x_o)           = F_1 + F_2 + f_xe + F_t
    m (v omega + alpha_dd x_o - omega^2 y_o)     = lambda + F_n
    I_o alpha_dd = -(y_1 - y_o) F_1 - (y_2 - y_o) F_2 + y_o f_xe + tau_e - x_o lambda

Eliminating ``lambda`` gives ``(I_o + m x_o^2) alpha_dd`` and ``a`` in closed form
(:func:`accelerations`). Integrated with RK4 (or semi-implicit Euler) at 1 ms; the motor
window is evaluated at the start of each 1 ms substep and held across it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from diffbot_hw.odometry import wrap_angle
from diffbot_hw.torque_model import TorqueModel

__all__ = ["PlantParams", "PlantState", "RigidBodyPlant", "motor_window", "accelerations"]


@dataclass(frozen=True)
class PlantState:
    """Plant state at time ``t`` [s]: pose ``(x, y)`` [m], ``heading`` [rad] in (-pi, pi],
    forward speed ``v`` [m/s], yaw rate ``omega`` [rad/s], and the wheel forces the motors
    applied during the last substep ``f_left``, ``f_right`` [N] (after the motor window,
    before resistance)."""

    t: float = 0.0
    x: float = 0.0
    y: float = 0.0
    heading: float = 0.0
    v: float = 0.0
    omega: float = 0.0
    f_left: float = 0.0
    f_right: float = 0.0


EnvFn = Callable[[float, PlantState], tuple[float, float]]


@dataclass(frozen=True)
class PlantParams:
    """True physical parameters of the simulated robot (defaults: Table I, setup A).

    ``env_body``: constant ``(tau [Nm], f_x [N])`` at {B} in body axes; ``env_fn``: an
    optional ``(t, state) -> (tau, f_x)`` added to it; ``env_world``: a constant world-frame
    force ``(F_X, F_Y)`` [N] at the COM.
    """

    m: float = 70.0
    I_o: float = 21.0
    x_o: float = -0.17
    y_o: float = 0.10
    track: float = 0.6
    f_stall: float = 300.0
    v_max: float = 5.0
    rolling_coeff: float = 0.0
    rolling_v_eps: float = 0.05
    viscous: float = 0.0
    g: float = 9.81
    env_body: tuple[float, float] = (0.0, 0.0)
    env_world: tuple[float, float] = (0.0, 0.0)
    env_fn: EnvFn | None = field(default=None, compare=False)
    dt: float = 1e-3
    method: str = "rk4"

    def __post_init__(self) -> None:
        for name in ("m", "I_o", "track", "f_stall", "v_max", "rolling_v_eps", "dt"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"PlantParams.{name} must be finite and > 0, got {val!r}")
        for name in ("x_o", "y_o", "rolling_coeff", "viscous", "g"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"PlantParams.{name} must be finite")
        if self.rolling_coeff < 0.0 or self.viscous < 0.0:
            raise ValueError("resistance coefficients must be >= 0")
        if self.method not in ("rk4", "semi_implicit"):
            raise ValueError(f"method must be 'rk4' or 'semi_implicit', got {self.method!r}")


def motor_window(v_wheel: float, f_stall: float, v_max: float) -> tuple[float, float]:
    """Force window ``(lo, hi)`` [N] of a voltage- and current-limited motor (eq. 33): the
    driver's own :class:`diffbot_hw.torque_model.TorqueModel` with the true motor's numbers."""
    return _motor(f_stall, v_max).window(v_wheel)


@functools.lru_cache(maxsize=8)
def _motor(f_stall: float, v_max: float) -> TorqueModel:
    return TorqueModel(f_stall, v_max)


def accelerations(
    p: PlantParams,
    v: float,
    omega: float,
    f1: float,
    f2: float,
    tau_e: float = 0.0,
    f_xe: float = 0.0,
    f_t: float = 0.0,
    f_n: float = 0.0,
) -> tuple[float, float, float]:
    """``(alpha_dd [rad/s^2], a [m/s^2], lambda [N])`` from Newton-Euler at the COM.

    ``f1, f2``: total longitudinal wheel forces (left, right) [N]; ``tau_e, f_xe``: wrench
    at {B}; ``f_t, f_n``: a force at the COM in body axes. ``lambda`` is the lateral
    constraint force of the wheels.
    """
    m, xo, yo = p.m, p.x_o, p.y_o
    y1 = 0.5 * p.track
    y2 = -y1
    torque_com = -(y1 - yo) * f1 - (y2 - yo) * f2 + yo * f_xe + tau_e
    alpha_dd = (torque_com - m * xo * (v * omega - omega * omega * yo) + xo * f_n) / (
        p.I_o + m * xo * xo
    )
    a = (f1 + f2 + f_xe + f_t) / m + alpha_dd * yo + omega * omega * xo
    lam = m * (v * omega + alpha_dd * xo - omega * omega * yo) - f_n
    return alpha_dd, a, lam


class RigidBodyPlant:
    """Constrained planar rigid-body robot with torque-limited wheels.

    ``step(f_left_cmd, f_right_cmd, duration)`` holds the commands for ``duration`` [s]
    (rounded to whole substeps of ``params.dt``) and returns the new :class:`PlantState`.
    """

    def __init__(
        self,
        params: PlantParams | None = None,
        x: float = 0.0,
        y: float = 0.0,
        heading: float = 0.0,
        v: float = 0.0,
        omega: float = 0.0,
    ) -> None:
        self.params = params if params is not None else PlantParams()
        self._t = 0.0
        self._s = [x, y, heading, v, omega]
        self._f_applied = (0.0, 0.0)
        self._state = self._snapshot()

    @property
    def state(self) -> PlantState:
        return self._state

    def set_params(self, params: PlantParams) -> None:
        """Replace the physical parameters while running (e.g. a new payload or motor)."""
        self.params = params

    def wheel_speeds(self) -> tuple[float, float]:
        """Speeds of the left and right wheel contact points [m/s]."""
        y1 = 0.5 * self.params.track
        v, w = self._s[3], self._s[4]
        return v - w * y1, v + w * y1

    def motor_limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The true motors' current windows ``((lo_l, hi_l), (lo_r, hi_r))`` [N]."""
        p = self.params
        v1, v2 = self.wheel_speeds()
        return motor_window(v1, p.f_stall, p.v_max), motor_window(v2, p.f_stall, p.v_max)

    def kinetic_energy(self) -> float:
        """``0.5 m |v_com|^2 + 0.5 I_o omega^2`` [J]."""
        p = self.params
        v, w = self._s[3], self._s[4]
        vcx = v - w * p.y_o
        vcy = w * p.x_o
        return 0.5 * p.m * (vcx * vcx + vcy * vcy) + 0.5 * p.I_o * w * w

    def _snapshot(self) -> PlantState:
        x, y, h, v, w = self._s
        return PlantState(
            self._t, x, y, wrap_angle(h), v, w, self._f_applied[0], self._f_applied[1]
        )

    def _deriv(self, t: float, s: list[float], f1: float, f2: float) -> tuple[float, ...]:
        p = self.params
        _, _, h, v, w = s
        y1 = 0.5 * p.track
        tau_e, f_xe = p.env_body
        if p.env_fn is not None:
            st = PlantState(t, s[0], s[1], h, v, w, f1, f2)
            de_tau, de_fx = p.env_fn(t, st)
            tau_e += de_tau
            f_xe += de_fx
        ch, sh = math.cos(h), math.sin(h)
        fw_x, fw_y = p.env_world
        f_t = fw_x * ch + fw_y * sh
        f_n = -fw_x * sh + fw_y * ch
        g1 = f1 + self._resistance(v - w * y1)
        g2 = f2 + self._resistance(v + w * y1)
        add, a, _ = accelerations(p, v, w, g1, g2, tau_e, f_xe, f_t, f_n)
        return v * ch, v * sh, w, a, add

    def _resistance(self, v_wheel: float) -> float:
        p = self.params
        r = 0.0
        if p.rolling_coeff:
            r -= p.rolling_coeff * 0.5 * p.m * p.g * math.tanh(v_wheel / p.rolling_v_eps)
        if p.viscous:
            r -= p.viscous * v_wheel
        return r

    def step(self, f_left_cmd: float, f_right_cmd: float, duration: float = 0.01) -> PlantState:
        """Apply the commanded wheel forces [N] for ``duration`` [s]; returns the new state."""
        if not (math.isfinite(f_left_cmd) and math.isfinite(f_right_cmd)):
            raise ValueError(f"non-finite wheel force command ({f_left_cmd}, {f_right_cmd})")
        p = self.params
        n = max(1, round(duration / p.dt))
        dt = p.dt
        for _ in range(n):
            (lo1, hi1), (lo2, hi2) = self.motor_limits()
            f1 = min(max(f_left_cmd, lo1), hi1)
            f2 = min(max(f_right_cmd, lo2), hi2)
            self._f_applied = (f1, f2)
            s, t = self._s, self._t
            if p.method == "rk4":
                k1 = self._deriv(t, s, f1, f2)
                s2 = [si + 0.5 * dt * ki for si, ki in zip(s, k1, strict=True)]
                k2 = self._deriv(t + 0.5 * dt, s2, f1, f2)
                s3 = [si + 0.5 * dt * ki for si, ki in zip(s, k2, strict=True)]
                k3 = self._deriv(t + 0.5 * dt, s3, f1, f2)
                s4 = [si + dt * ki for si, ki in zip(s, k3, strict=True)]
                k4 = self._deriv(t + dt, s4, f1, f2)
                self._s = [
                    si + dt / 6.0 * (a + 2.0 * b + 2.0 * c + d)
                    for si, a, b, c, d in zip(s, k1, k2, k3, k4, strict=True)
                ]
            else:
                _, _, _, a, add = self._deriv(t, s, f1, f2)
                v = s[3] + dt * a
                w = s[4] + dt * add
                h = s[2] + dt * w
                self._s = [s[0] + dt * v * math.cos(h), s[1] + dt * v * math.sin(h), h, v, w]
            self._t = t + dt
        self._state = self._snapshot()
        return self._state
