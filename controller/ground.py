"""What the ground allows: quasi-static wheel loads and the traction window (beyond the paper).

Wheel loads (DESIGN.md, "What the ground allows"). Contacts in {B}: left wheel (0, y_1),
right wheel (0, y_2), caster (x_c, 0); centre of mass (x_o, y_o) at height h. With the
COM's acceleration (a_x, a_y) in {B} the normal loads balance weight and the pitch and
roll moments of the ground forces about the COM (all ground forces act h below it):

    N_1 + N_2 + N_c = m g,
    sum (x_i - x_o) N_i = -h m a_x,
    sum (y_i - y_o) N_i = -h m a_y.

With both driven wheels on the axle (x_i = 0) the second equation gives the caster load
alone, ``N_c = m (x_o g - h a_x) / x_c``, and the third the split of the rest,
``N_1 = (m (y_o g - h a_y) - y_2 S) / (y_1 - y_2)`` with ``S = m g - N_c``.
Along a path the COM's acceleration is ``a_x = a - alpha_ddot y_o - omega^2 x_o``,
``a_y = alpha_ddot x_o + omega v - omega^2 y_o`` (:func:`com_acceleration`).

Braking (a_x < 0) moves load from a trailing caster onto the driven wheels. The
controller gives no credit for it (:func:`wheel_loads` with ``braking_credit=False``):
the deceleration that would earn it is what the loads are being computed to allow, and
the caster's load only shifts as fast as the body pitches.

Traction window. A driven wheel's ground force obeys the friction circle
``f_i^2 + f_yi^2 <= (mu N_i)^2``. The caster swivels, so the lateral force ``m a_y`` is
carried by the driven wheels, shared in proportion to their loads:
``f_yi = m a_y N_i / (N_1 + N_2)``. Then ``|f_i| <= N_i sqrt(mu^2 - r^2)`` with the
common lateral ratio ``r = m a_y / (N_1 + N_2)``; ``mu`` is scaled by a margin (the
planner's ``traction_margin``; the follower uses the full circle). A lifted wheel
(N_i <= 0) has no window. The lift-off guard ``N_min`` is a planning constraint
(:mod:`controller.speed_plan`): here the window shrinks continuously with the load, so
the feasibility step sees no jump as a wheel unloads.

Which acceleration. Load transfer is the moment of the floor's forces, so the loads
follow the acceleration those forces give the body. The follower takes it from the
wheel forces it commanded in the last cycle, which are the floor's longitudinal forces
while the tyres grip, through the constrained 2x2 model of III.H on the physical
robot's inertia (:func:`delivered_acceleration`). Not from the one it is about to
demand: the demand before feasibility scaling (eq. 14 saturated at a_max, the
orientation spring) predicts an unloading that never happens and starves the feedback
(measured on the rigid-body plant at the "fastest" request: 65 mm RMS with the demanded,
6 mm with the measured acceleration). And not from the accelerations differenced from
the measured speeds (``load_acceleration = "measured"``, the earlier choice), which
are the body's only while the floor is the only thing that pushes it: a wheel meeting
a 5 cm step turns the encoders' yaw rate by 1.7 rad/s in one cycle, the differenced
170 rad/s^2 predicted -1481 N on the right wheel, its window collapsed to zero, the
left wheel alone drove and the two windows then collapsed in turn every cycle until the
robot rolled over (``obstacles_5cm``, without the IMU, at the first cuboid).
"""

from __future__ import annotations

import math

from controller.params import GroundParams
from controller.spatial import Inertia

__all__ = ["com_acceleration", "delivered_acceleration", "wheel_loads", "traction_limits"]


def delivered_acceleration(
    tau: float, f_x: float, v: float, omega: float, inertia: Inertia
) -> tuple[float, float]:
    """``(alpha_ddot [rad/s^2], a [m/s^2])`` of {B} under the wheels' resultant ``tau``
    [Nm], ``f_x`` [N] (eq. 31) at ``v`` [m/s], ``omega`` [rad/s]: the constrained 2x2
    forward dynamics of III.H (DESIGN.md), ``[[I_B, -m y_o], [-m y_o, m]] [alpha_ddot, a]
    = [tau, f_x] - b_top2`` with ``b = [m x_o v omega, -m x_o omega^2]``, no environment."""
    m, xo, yo, ib = inertia.m, inertia.x_o, inertia.y_o, inertia.I_b
    rt = tau - m * xo * v * omega
    rx = f_x + m * xo * omega * omega
    det = m * ib - m * m * yo * yo  # = m I_o
    return (m * rt + m * yo * rx) / det, (m * yo * rt + ib * rx) / det


def com_acceleration(
    a: float, alpha_ddot: float, v: float, omega: float, inertia: Inertia
) -> tuple[float, float]:
    """Acceleration ``(a_x, a_y)`` [m/s^2] of the COM in {B} of a robot without lateral
    velocity: {B} accelerates at ``a`` [m/s^2] forward, turns at ``omega`` [rad/s] and
    ``alpha_ddot`` [rad/s^2] while moving at ``v`` [m/s]."""
    xo, yo = inertia.x_o, inertia.y_o
    w2 = omega * omega
    return a - alpha_ddot * yo - w2 * xo, alpha_ddot * xo + omega * v - w2 * yo


def wheel_loads(
    a_x: float,
    a_y: float,
    inertia: Inertia,
    ground: GroundParams,
    y_left: float = 0.3,
    y_right: float = -0.3,
    braking_credit: bool = True,
) -> tuple[float, float, float]:
    """Quasi-static normal loads ``(N_left, N_right, N_caster)`` [N] for the COM's
    acceleration ``(a_x, a_y)`` [m/s^2] in {B} (module docstring). Loads may come out
    negative: that wheel would lift off. ``braking_credit=False`` computes the loads as if
    ``a_x`` were ``max(a_x, 0)``."""
    if not braking_credit and a_x < 0.0:
        a_x = 0.0
    m, g, h = inertia.m, ground.gravity, ground.com_height
    n_c = m * (inertia.x_o * g - h * a_x) / ground.caster_x
    rest = m * g - n_c
    n_1 = (m * (inertia.y_o * g - h * a_y) - y_right * rest) / (y_left - y_right)
    return n_1, rest - n_1, n_c


def traction_limits(
    n_left: float,
    n_right: float,
    lateral: float,
    ground: GroundParams,
    margin: float | None = None,
) -> tuple[float, float]:
    """Largest longitudinal force magnitude [N] each driven wheel can take without
    slipping: friction circle at ``margin * mu`` (default ``ground.traction_margin``)
    with the lateral force ``lateral`` [N] (``m a_y``) shared by load; 0 for a lifted
    wheel and for both when the lateral force alone exceeds the friction available."""
    mu = (ground.traction_margin if margin is None else margin) * ground.mu
    total = (n_left if n_left > 0.0 else 0.0) + (n_right if n_right > 0.0 else 0.0)
    if total <= 0.0:
        return 0.0, 0.0
    r = lateral / total
    q = mu * mu - r * r
    if q <= 0.0:
        return 0.0, 0.0
    k = math.sqrt(q)
    return (k * n_left if n_left > 0.0 else 0.0, k * n_right if n_right > 0.0 else 0.0)
