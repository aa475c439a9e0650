"""Planar spatial vector algebra of Section II (eqs. 1-7) with the corrected equations.

Spatial motion vectors are ``[omega, v_x, v_y]`` and spatial force vectors ``[tau, f_x, f_y]``,
both expressed in {B} (the middle of the wheel axle, x forward, y left). A differential drive
has no lateral velocity, so ``v_y = 0`` and the lateral spatial acceleration is zero; the
lateral force is then a constraint force supplied by wheel-ground friction.

Corrections against the printed paper (see DESIGN.md):
- eq. (5): ``det I_B = m^2 I_o``; the inverse used here is the true inverse.
- eq. (7): Featherstone's planar force cross product has ``-omega`` in row 2.
- III.H: the forward dynamics the UKF needs is the constrained 2x2 solve; the paper's
  ``top 2 of Phi_B (f - b)`` (an unconstrained free body) is kept as
  :func:`forward_dynamics_paper` for the ablation only.

The array functions serve tests and offline use; the ``*_scalar`` helpers are the
allocation-free versions the controller calls every cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Inertia",
    "TABLE_I_INERTIA",
    "corrupted",
    "spatial_inertia",
    "inverse_spatial_inertia",
    "force_cross",
    "bias_force",
    "inverse_dynamics",
    "forward_dynamics",
    "forward_dynamics_paper",
]


@dataclass(frozen=True)
class Inertia:
    """Rigid-body inertia of the robot, expressed relative to {B}.

    m: mass [kg]; I_o: rotational inertia about the centre of mass [kg m^2];
    x_o, y_o: centre of mass in {B} [m]. Defaults are Table I of the paper.

    Derived at construction (attributes, not fields): ``I_b = I_o + m (x_o^2 + y_o^2)``
    [kg m^2], the rotational inertia about {B} (eq. 4), and ``I_axle = I_o + m x_o^2``
    [kg m^2], the effective yaw inertia under the no-slip constraint.
    """

    m: float = 70.0
    I_o: float = 21.0
    x_o: float = -0.17
    y_o: float = 0.10

    def __post_init__(self) -> None:
        for name in ("m", "I_o", "x_o", "y_o"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"Inertia.{name} must be finite, got {getattr(self, name)!r}")
        if self.m <= 0.0:
            raise ValueError(f"Inertia.m must be > 0 kg, got {self.m!r}")
        if self.I_o <= 0.0:
            raise ValueError(f"Inertia.I_o must be > 0 kg m^2, got {self.I_o!r}")
        # Derived once here, not as cached properties (each read of one cost four of a
        # plain attribute; the UKF reads I_axle five times a cycle).
        m, x, y = self.m, self.x_o, self.y_o
        object.__setattr__(self, "I_b", self.I_o + m * (x * x + y * y))
        object.__setattr__(self, "I_axle", self.I_o + m * x * x)


TABLE_I_INERTIA = Inertia()


def corrupted(lap: int, real: Inertia = TABLE_I_INERTIA) -> Inertia:
    """The paper's inertia-estimate corruption schedule (Section IV.A).

    ``lap`` is the number of completed laps (0 during the first lap). Initially the
    estimate is ``0.25 m, 0.25 I_o, 3 x_o, 3 y_o``; after each lap mass and inertia double
    and the COM becomes ``(3 - lap)`` times the real one. Lap 0..4 give mass factors
    0.25, 0.5, 1, 2, 4 and COM factors 3, 2, 1, 0, -1: the third lap is exact and in the
    fifth the COM is mirrored outside the robot, as the paper's Section IV.B describes.
    """
    if lap < 0:
        raise ValueError(f"lap must be >= 0, got {lap}")
    scale = 0.25 * 2.0**lap
    com = 3.0 - lap
    return Inertia(m=scale * real.m, I_o=scale * real.I_o, x_o=com * real.x_o, y_o=com * real.y_o)


def spatial_inertia(inertia: Inertia) -> np.ndarray:
    """Spatial inertia ``I_B`` at {B} (eq. 4), 3x3 [kg m^2, kg m, kg]."""
    m, x, y = inertia.m, inertia.x_o, inertia.y_o
    return np.array(
        [
            [inertia.I_b, -m * y, m * x],
            [-m * y, m, 0.0],
            [m * x, 0.0, m],
        ]
    )


def inverse_spatial_inertia(inertia: Inertia) -> np.ndarray:
    """Analytic inverse ``Phi_B`` of eq. (4) (corrected eq. 5; ``det I_B = m^2 I_o``)."""
    m, io, x, y = inertia.m, inertia.I_o, inertia.x_o, inertia.y_o
    return (1.0 / io) * np.array(
        [
            [1.0, y, -x],
            [y, io / m + y * y, -x * y],
            [-x, -x * y, io / m + x * x],
        ]
    )


def force_cross(v_hat: np.ndarray) -> np.ndarray:
    """Planar force cross product matrix ``v x*`` (corrected eq. 7).

    ``v_hat = [omega, v_x, v_y]``; the result maps a spatial force to a spatial force.
    """
    w, vx, vy = float(v_hat[0]), float(v_hat[1]), float(v_hat[2])
    return np.array([[0.0, -vy, vx], [0.0, 0.0, -w], [0.0, w, 0.0]])


def bias_force_scalar(v: float, omega: float, inertia: Inertia) -> tuple[float, float, float]:
    """``b = v x* I_B v`` for ``v_hat = [omega, v, 0]`` as a tuple ``(tau, f_x, f_y)``.

    Equals ``[m x_o v omega, -m x_o omega^2, m v omega - m y_o omega^2]`` [Nm, N, N].
    """
    m, x, y = inertia.m, inertia.x_o, inertia.y_o
    return (m * x * v * omega, -m * x * omega * omega, m * v * omega - m * y * omega * omega)


def bias_force(v: float, omega: float, inertia: Inertia) -> np.ndarray:
    """Bias (velocity-product) spatial force ``v x* I_B v`` of eqs. (6)/(24), shape (3,)."""
    return np.array(bias_force_scalar(v, omega, inertia))


def inverse_dynamics(
    inertia: Inertia,
    alpha_ddot: float,
    a: float,
    v: float,
    omega: float,
    f_env: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """Spatial force that produces ``a_hat = [alpha_ddot, a, 0]`` at ``v_hat = [omega, v, 0]``.

    Eq. (24): ``f = -f_env + v x* I_B v + I_B a_hat``, shape (3,) [Nm, N, N]; ``f_env`` is
    ``(tau_env, f_x,env)``. Its third element is the lateral constraint force the wheels'
    friction must supply; the wheels only choose the first two.
    """
    bt, bx, by = bias_force_scalar(v, omega, inertia)
    m, x, y = inertia.m, inertia.x_o, inertia.y_o
    return np.array(
        [
            -f_env[0] + bt + inertia.I_b * alpha_ddot - m * y * a,
            -f_env[1] + bx - m * y * alpha_ddot + m * a,
            by + m * x * alpha_ddot,
        ]
    )


def forward_dynamics_scalar(tau: float, f_x: float, inertia: Inertia) -> tuple[float, float]:
    """Constrained forward dynamics of the bias-free force ``(tau, f_x)`` (already ``f - b``).

    Solves ``[[I_o + m(x_o^2+y_o^2), -m y_o], [-m y_o, m]] [alpha_ddot, a] = [tau, f_x]``
    in closed form; the determinant is ``m (I_o + m x_o^2)``. Returns
    ``(alpha_ddot [rad/s^2], a [m/s^2])``.
    """
    alpha_ddot = (tau + inertia.y_o * f_x) / inertia.I_axle
    a = f_x / inertia.m + inertia.y_o * alpha_ddot
    return alpha_ddot, a


def forward_dynamics(
    inertia: Inertia, tau: float, f_x: float, v: float, omega: float
) -> np.ndarray:
    """Accelerations ``[alpha_ddot, a]`` caused by the wheel-plane force ``(tau, f_x)``.

    The lateral velocity is constrained to zero, so the lateral force is whatever the
    constraint needs and only the top two rows of eq. (6) remain (DESIGN.md, III.H).
    Consistent with :func:`inverse_dynamics`: both use the same eq. (6).
    """
    bt, bx, _ = bias_force_scalar(v, omega, inertia)
    return np.array(forward_dynamics_scalar(tau - bt, f_x - bx, inertia))


def forward_dynamics_paper_scalar(
    tau: float, f_x: float, f_y: float, inertia: Inertia
) -> tuple[float, float]:
    """The paper's literal G of III.H: top two rows of ``Phi_B f`` for a bias-free ``f``."""
    m, io, x, y = inertia.m, inertia.I_o, inertia.x_o, inertia.y_o
    alpha_ddot = (tau + y * f_x - x * f_y) / io
    a = (y * tau + (io / m + y * y) * f_x - x * y * f_y) / io
    return alpha_ddot, a


def forward_dynamics_paper(
    inertia: Inertia, tau: float, f_x: float, v: float, omega: float
) -> np.ndarray:
    """``[Phi_B (f - b)]_top2`` with ``f = [tau, f_x, 0]`` (the paper's III.H, ablation only).

    This treats the robot as a free body with zero lateral force, which contradicts the
    no-slip constraint; it is kept to reproduce the paper.
    """
    bt, bx, by = bias_force_scalar(v, omega, inertia)
    return np.array(forward_dynamics_paper_scalar(tau - bt, f_x - bx, -by, inertia))
