"""Time-optimal speed profile v_max(s) along a path (beyond the paper; DESIGN.md).

Along a path with ``v = s_dot``, ``omega = kappa s_dot`` and
``alpha_ddot = kappa s_ddot + kappa' s_dot^2``, everything that limits the robot is a
function of the path acceleration ``u = s_ddot`` and ``x = s_dot^2``:

- wheel forces (the constrained 2x2 model of III.H, corrected eq. 25): affine in (u, x),
  ``f_1 + f_2 = m u - m y_o alpha_ddot - m x_o omega^2``,
  ``tau = I_B alpha_ddot - m y_o u + m x_o omega v``;
- the motor window of each wheel (eq. 33) at its speed ``s_dot (1 - kappa y_i)``, scaled
  by ``motor_margin``;
- the wheel loads (:mod:`controller.ground`), affine in (u, x): lift-off ``N_i >= N_min``
  and the friction circle ``|f_i| <= N_i sqrt(mu_t^2 - r^2)`` (``r`` the lateral ratio);
  braking earns no load credit;
- optionally ``|u| <= accel_cap`` (the follower's eq. 14 cannot command more than a_max).

Why not toppra. toppra solves exactly this kind of problem by reachability analysis, but
its constraints must be linear in (u, x) with bounds that are fixed per grid point. Eq. 33
is not: its bounds depend on ``s_dot = sqrt(x)``, so each candidate x has its own window,
and the friction circle is quadratic. Iterating toppra with bounds frozen at the previous
profile's speed would need several full solves and still not be exact. The problem has one
path coordinate, so the classical numerical integration is small and exact for these
constraints: for fixed x every constraint is linear in u (the friction circle with ``r``
evaluated at the current u estimate and refined once), which gives a closed-form interval
``[u_lo(s, x), u_hi(s, x)]``. Then

1. the maximum-velocity curve x_mvc(s): the largest x whose interval is non-empty and
   allows holding the speed (``u_hi >= 0``; bisection, vectorised over the grid). The
   second condition drops states the robot could only pass through while braking (a
   wheel beyond its no-load speed, eq. 33): slightly conservative where a braking arc
   would cross them, but it makes ``v_limit`` a speed the robot can actually hold;
2. a forward pass ``x_{k+1} = min(x_mvc, x_k + 2 ds u_hi)`` and a backward pass
   ``x_k = min(x_mvc, x_{k+1} - 2 ds u_lo)``; the profile is their minimum.

Closed paths wrap: both passes start at the minimum of x_mvc and run two laps, and of
each the lap farther from its start is kept. Open paths start and end at rest.

Cost (bench/speed_planner.py, shared 2-core machine under load): 0.2-0.3 s median for
the 30.5 m figure eight at ds = 0.02 m; the motor-only plan 27 ms.

Curvature jumps (an arc meeting a straight) would ask for infinite yaw acceleration; at
each joint whose curvature jumps, kappa ramps linearly over ``transition`` metres centred
on the joint (kappa' the ramp's slope there). Elsewhere the path's own kappa and kappa'
(eq. 8) are used: a moving average over the whole path would flatten the peaks of
kappa' on smooth paths and plan them too fast (measured: 6 % over the motor window on
the figure eight).

Two profiles come out (:class:`SpeedPlan`): ``v_limit`` (x_mvc and the backward pass: the
fastest the robot may be at s and still stop or slow in time for what comes) and
``v_plan`` (also the forward pass from rest: the time-optimal profile, whose
:attr:`SpeedPlan.lap_time` is the bound a run can be compared with). The follower tracks
``v_plan`` and its acceleration (:meth:`SpeedPlan.lookup`, O(1) on the uniform grid): it
accelerates out of a turn as fast as the motors and tyres allow, and no faster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from controller.params import FollowerParams, GroundParams, PlanParams
from controller.path import BezierPath
from controller.spatial import Inertia

__all__ = [
    "COEFF_COLUMNS",
    "MotorLimits",
    "PlanParams",
    "SpeedPlan",
    "path_constraints",
    "plan_for_follower",
    "plan_speed",
    "u_interval",
]


@dataclass(frozen=True)
class MotorLimits:
    """Eq. (33) of one drive at the wheel: stall force [N] and no-load speed [m/s]. The
    driver's torque model holds the same two numbers; the planner needs them as numbers
    (not a window at a measured speed) because it evaluates the window at every planned
    speed."""

    stall_force: float
    no_load_speed: float

    def __post_init__(self) -> None:
        for name in ("stall_force", "no_load_speed"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"MotorLimits.{name} must be finite and > 0, got {v!r}")


# Columns of the per-grid-point coefficient table (path_constraints): each quantity is
# ``c0 + cu u + cx x``; the loads ``n1z``/``n2z`` are those at a_x = 0 (no braking credit).
COEFF_COLUMNS = (
    "f1_u", "f1_x", "f2_u", "f2_x",  # wheel forces [N]
    "sp1", "sp2",  # wheel speed / s_dot
    "n1_0", "n1_u", "n1_x", "n2_0", "n2_u", "n2_x",  # loads [N]
    "n1z_0", "n1z_u", "n1z_x", "n2z_0", "n2z_u", "n2z_x",
    "lat_u", "lat_x",  # lateral force m a_y [N]
)  # fmt: skip


def path_constraints(
    kappa: NDArray,
    dkappa: NDArray,
    inertia: Inertia,
    ground: GroundParams,
    y_left: float,
    y_right: float,
) -> NDArray:
    """The affine forms in (u, x) of wheel forces, loads and lateral force along the grid
    (module docstring), one row per grid point, columns :data:`COEFF_COLUMNS`."""
    m, xo, yo, ib = inertia.m, inertia.x_o, inertia.y_o, inertia.I_b
    k, dk = np.asarray(kappa, dtype=float), np.asarray(dkappa, dtype=float)
    y1, y2 = y_left, y_right
    # alpha_ddot = k u + dk x; F = f1 + f2; tau = -y1 f1 - y2 f2 (2x2 model of III.H)
    F_u, F_x = m - m * yo * k, -m * yo * dk - m * xo * k * k
    T_u, T_x = ib * k - m * yo, ib * dk + m * xo * k
    d = y2 - y1
    # COM acceleration in {B} (controller.ground.com_acceleration)
    ax_u, ax_x = 1.0 - yo * k, -yo * dk - xo * k * k
    ay_u, ay_x = xo * k, xo * dk + k - yo * k * k
    g, h, xc = ground.gravity, ground.com_height, ground.caster_x
    zero = np.zeros_like(k)

    def loads(axu: NDArray, axx: NDArray) -> list[NDArray]:
        # controller.ground.wheel_loads, term by term
        nc0, ncu, ncx = m * xo * g / xc + zero, -m * h * axu / xc, -m * h * axx / xc
        s0, su, sx = m * g - nc0, -ncu, -ncx
        n10 = (m * yo * g - y2 * s0) / (y1 - y2)
        n1u = (-m * h * ay_u - y2 * su) / (y1 - y2)
        n1x = (-m * h * ay_x - y2 * sx) / (y1 - y2)
        return [n10, n1u, n1x, s0 - n10, su - n1u, sx - n1x]

    cols = [
        (T_u + y2 * F_u) / d,
        (T_x + y2 * F_x) / d,
        -(T_u + y1 * F_u) / d,
        -(T_x + y1 * F_x) / d,
        1.0 - k * y1,
        1.0 - k * y2,
        *loads(ax_u, ax_x),
        *loads(zero, zero),
        m * ay_u,
        m * ay_x,
    ]
    return np.column_stack(cols)


class _Np:
    sqrt = staticmethod(lambda q: np.sqrt(np.maximum(q, 0.0)))
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)


class _Py:
    sqrt = staticmethod(lambda q: math.sqrt(q) if q > 0.0 else 0.0)
    minimum = staticmethod(min)
    maximum = staticmethod(max)


def _constraints(row, x, u_est, ground: GroundParams, motor: MotorLimits, p: PlanParams, xp):
    """Every limit at ``x = s_dot^2`` as ``(a, b)`` with ``a u + b <= 0``; ``row`` holds
    the columns of :data:`COEFF_COLUMNS` (arrays over the grid or floats of one point);
    ``u_est`` is where the lateral ratio of the friction circle is evaluated."""
    (f1u, f1x, f2u, f2x, sp1, sp2, *rest) = row
    sd = xp.sqrt(x)
    fs, vmax, mm = motor.stall_force, motor.no_load_speed, ground.motor_margin
    out = []
    wheels = ((f1u, f1x * x, sp1), (f2u, f2x * x, sp2))
    for fu, fxx, sp in wheels:
        vi = sd * sp
        f_hi = mm * xp.minimum(fs, fs * (1.0 - vi / vmax))  # eq. (33)
        f_lo = mm * xp.maximum(-fs, -fs * (1.0 + vi / vmax))
        out.append((fu, fxx - f_hi))
        out.append((-fu, f_lo - fxx))
    if p.accel_cap > 0.0:
        out.append((1.0 + 0.0 * x, -p.accel_cap + 0.0 * x))
        out.append((-1.0 + 0.0 * x, -p.accel_cap + 0.0 * x))
    if p.motor_only:
        return out
    n = [(rest[3 * j], rest[3 * j + 1], rest[3 * j + 2] * x) for j in range(4)]
    lat_u, lat_x = rest[12], rest[13] * x
    mu = ground.traction_margin * ground.mu
    n_tot = n[0][0] + n[0][1] * u_est + n[0][2] + n[1][0] + n[1][1] * u_est + n[1][2]
    r = (lat_u * u_est + lat_x) / xp.maximum(n_tot, 1e-9)
    kq = xp.sqrt(mu * mu - r * r)
    nmin = ground.min_wheel_load
    for i, (fu, fxx, _) in enumerate(wheels):
        for n0, nu, nxx in (n[i], n[i + 2]):
            out.append((-nu, nmin - n0 - nxx))  # N_i >= N_min
            out.append((fu - kq * nu, fxx - kq * (n0 + nxx)))  # f_i <= kq N_i
            out.append((-fu - kq * nu, -fxx - kq * (n0 + nxx)))  # -f_i <= kq N_i
    return out


def _interval_np(cons) -> tuple[NDArray, NDArray]:
    lo = np.full(np.shape(cons[0][0]), -np.inf)
    hi = np.full(np.shape(cons[0][0]), np.inf)
    for a, b in cons:
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = -b / a
        np.minimum(hi, np.where(a > 0.0, bound, np.inf), out=hi)
        np.maximum(lo, np.where(a < 0.0, bound, -np.inf), out=lo)
        bad = (a == 0.0) & (b > 0.0)
        lo[bad] = np.inf
        hi[bad] = -np.inf
    return lo, hi


def _interval_py(cons) -> tuple[float, float]:
    lo, hi = -math.inf, math.inf
    for a, b in cons:
        if a > 0.0:
            q = -b / a
            if q < hi:
                hi = q
        elif a < 0.0:
            q = -b / a
            if q > lo:
                lo = q
        elif b > 0.0:
            return math.inf, -math.inf
    return lo, hi


def u_interval(
    table: NDArray, x: NDArray, ground: GroundParams, motor: MotorLimits, p: PlanParams
) -> tuple[NDArray, NDArray]:
    """``[u_lo, u_hi]`` [m/s^2] of feasible path accelerations at ``x = s_dot^2`` per grid
    point (empty where ``u_lo > u_hi``). The friction circle's lateral ratio is evaluated
    at u = 0 and then once more inside the interval found."""
    cols = table.T
    x = np.asarray(x, dtype=float)
    lo, hi = _interval_np(_constraints(cols, x, 0.0 * x, ground, motor, p, _Np))
    if p.motor_only:
        return lo, hi
    u_est = np.where(lo <= hi, np.clip(0.0, lo, hi), 0.0)
    u_est = np.where(np.isfinite(u_est), u_est, 0.0)
    return _interval_np(_constraints(cols, x, u_est, ground, motor, p, _Np))


def _u_interval_one(row, x, ground, motor, p) -> tuple[float, float]:
    lo, hi = _interval_py(_constraints(row, x, 0.0, ground, motor, p, _Py))
    if p.motor_only:
        return lo, hi
    u_est = min(max(0.0, lo), hi) if lo <= hi else 0.0
    if not math.isfinite(u_est):
        u_est = 0.0
    return _interval_py(_constraints(row, x, u_est, ground, motor, p, _Py))


@dataclass(frozen=True)
class SpeedPlan:
    """A planned speed profile on a uniform grid of ``ds`` [m] (``s_k = k ds``).

    ``v_limit`` [m/s]: the speed the robot may have at s (max-velocity curve and braking);
    ``v_plan`` [m/s]: the time-optimal profile (also accelerating from rest on open paths
    and from the slowest point around on closed ones); ``accel`` [m/s^2]: its path
    acceleration ``v dv/ds`` (on the interval starting at each grid point). ``kappa``
    [1/m]: the curvature the planner used (jumps spread over the transition length).
    """

    ds: float
    length: float
    closed: bool
    v_limit: NDArray
    v_plan: NDArray
    accel: NDArray
    kappa: NDArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "_vl", self.v_plan.tolist())
        object.__setattr__(self, "_al", self.accel.tolist())
        object.__setattr__(self, "_n", len(self._vl))
        object.__setattr__(self, "_inv_ds", 1.0 / self.ds)

    @property
    def s(self) -> NDArray:
        return np.arange(len(self.v_limit)) * self.ds

    @property
    def lap_time(self) -> float:
        """Time [s] to drive ``v_plan`` from s = 0 to the end (a flying lap when closed)."""
        v = self.v_plan
        vm = 0.5 * (v[1:] + v[:-1])
        with np.errstate(divide="ignore"):
            dt = np.where(vm > 0.0, self.ds / np.maximum(vm, 1e-300), np.inf)
        # from rest (open paths) the first interval has vm > 0 after one step; a true
        # zero speed only appears at the ends of an open path
        return float(np.sum(dt[np.isfinite(dt)]))

    def lookup(self, s: float) -> tuple[float, float]:
        """``(v_plan, accel)`` at path distance ``s`` [m] (wrapped on closed paths,
        clamped on open ones): linear interpolation on the grid, O(1)."""
        n = self._n
        q = s * self._inv_ds
        if self.closed:
            q %= n - 1
        elif q < 0.0:
            q = 0.0
        elif q > n - 1:
            q = n - 1.0
        k = int(q)
        if k >= n - 1:
            k = n - 2
        w = q - k
        vl, al = self._vl, self._al
        return vl[k] + w * (vl[k + 1] - vl[k]), al[k] + w * (al[k + 1] - al[k])


def _smoothed_curvature(
    path: BezierPath, n: int, ds: float, transition: float
) -> tuple[NDArray, NDArray]:
    """kappa and kappa' on the grid: the path's own, except around each joint where the
    curvature jumps, where kappa ramps linearly over ``transition`` metres."""
    s = np.arange(n) * ds
    length = path.length
    pts = [path.at(min(si, length)) for si in s]
    kap = np.array([q.c for q in pts])
    dk = np.array([q.dc for q in pts])
    if transition <= 0.0:
        return kap, dk
    t = path.table
    # joints: the s that appears twice in the table (one row per side)
    same = np.flatnonzero(np.diff(t[:, 0]) == 0.0)
    jumps = [(float(t[i, 0]), float(t[i, 8]), float(t[i + 1, 8])) for i in same]
    if path.closed:
        jumps.append((0.0, float(t[-1, 8]), float(t[0, 8])))
    scale = max(1.0, float(np.max(np.abs(t[:, 8]))))
    half = 0.5 * transition
    for s_j, c_in, c_out in jumps:
        if abs(c_out - c_in) <= 1e-6 * scale:
            continue
        lo, hi = s_j - half, s_j + half
        if not path.closed:
            lo, hi = max(lo, 0.0), min(hi, length)
        k_lo, k_hi = path.at(lo).c, path.at(hi).c
        slope = (k_hi - k_lo) / (hi - lo)
        d = s - s_j
        if path.closed:
            d = (d + 0.5 * length) % length - 0.5 * length
        sel = np.abs(d) <= half if path.closed else (s >= lo) & (s <= hi)
        pos = (s_j + d[sel]) - lo
        kap[sel] = k_lo + slope * pos
        dk[sel] = slope
    return kap, dk


def plan_for_follower(
    path: BezierPath, params: FollowerParams, inertia: Inertia, motor: MotorLimits
) -> SpeedPlan:
    """The plan a :class:`controller.follower.PathFollower` with ``params`` should track:
    ``params.ground`` and ``params.plan``, the wheel positions of ``params``, and (when
    ``params.plan.accel_cap`` is 0) 90 % of eq. (14)'s ``a_max`` as acceleration cap,
    since the follower cannot command more than ``a_max``. ``inertia`` is the physical
    robot's (the follower's ``load_inertia``)."""
    plan = params.plan
    if plan.accel_cap == 0.0:
        plan = replace(plan, accel_cap=0.9 * params.a_max)
    return plan_speed(path, inertia, params.ground, motor, plan, params.y_left, params.y_right)


def plan_speed(
    path: BezierPath,
    inertia: Inertia,
    ground: GroundParams,
    motor: MotorLimits,
    params: PlanParams | None = None,
    y_left: float = 0.3,
    y_right: float = -0.3,
) -> SpeedPlan:
    """The time-optimal speed profile along ``path`` (module docstring)."""
    p = params if params is not None else PlanParams()
    n_iv = max(2, int(math.ceil(path.length / p.ds)))
    ds = path.length / n_iv
    n = n_iv + 1
    kap, dk = _smoothed_curvature(path, n, ds, p.transition)
    table = path_constraints(kap, dk, inertia, ground, y_left, y_right)
    rows = [tuple(r) for r in table.tolist()]

    # 1. maximum-velocity curve: bisection on x over the whole grid at once
    x_top = (2.0 * motor.no_load_speed) ** 2
    if p.v_cap > 0.0:
        x_top = min(x_top, p.v_cap**2)
    x_ok = np.zeros(n)
    lo0, hi0 = u_interval(table, x_ok, ground, motor, p)
    if np.any(lo0 > hi0):
        k = int(np.argmax(lo0 > hi0))
        raise ValueError(
            f"the robot cannot even stand still at s = {k * ds:.3f} m "
            "(check mass, COM, caster_x, min_wheel_load)"
        )
    x_bad = np.full(n, x_top)
    lo1, hi1 = u_interval(table, x_bad, ground, motor, p)
    x_ok[(lo1 <= hi1) & (hi1 >= 0.0)] = x_top
    for _ in range(60):
        mid = 0.5 * (x_ok + x_bad)
        lo_m, hi_m = u_interval(table, mid, ground, motor, p)
        good = (lo_m <= hi_m) & (hi_m >= 0.0)
        x_ok = np.where(good, mid, x_ok)
        x_bad = np.where(good, x_bad, mid)
        if np.all(x_bad - x_ok <= 1e-9 * x_top):
            break
    mvc = x_ok.tolist()
    m_unique = n - 1

    def nxt(k: int) -> int:
        return (k + 1) % m_unique if path.closed else k + 1

    def prv(k: int) -> int:
        return (k - 1) % m_unique if path.closed else k - 1

    def integrate(start: int, x0: float, steps: int, backward: bool = False) -> list[float]:
        """x = ṡ² from ``start``: forward at u_hi of the current point or, backward (then
        reversed into path order), braking at u_lo; kept on or below the MVC."""
        out = [x0]
        x, k = x0, start
        for _ in range(steps):
            lo, hi = _u_interval_one(rows[k], x, ground, motor, p)
            k = prv(k) if backward else nxt(k)
            u = -lo if backward else hi
            if lo <= hi and math.isfinite(u):
                x += 2.0 * ds * u
            x = min(mvc[k], x)
            out.append(max(x, 0.0))
        if backward:
            out.reverse()
        return out

    mvc_a = np.asarray(mvc)
    if path.closed:
        m = n - 1
        k0 = int(np.argmin(mvc_a[:-1]))
        fw = np.asarray(integrate(k0, mvc[k0], 2 * m)[m:])  # second lap, k0 .. k0 + m
        bw = np.asarray(
            integrate(k0, mvc[k0], 2 * m, backward=True)[: m + 1]
        )  # first lap of the two
        idx = (k0 + np.arange(m + 1)) % m
        x_fw = np.empty(m)
        x_bw = np.empty(m)
        x_fw[idx[:-1]] = fw[:-1]
        x_bw[idx[:-1]] = bw[:-1]
        x_fw = np.append(x_fw, x_fw[0])
        x_bw = np.append(x_bw, x_bw[0])
    else:
        x_bw = np.asarray(integrate(n - 1, 0.0, n - 1, backward=True))
        x_fw = np.asarray(integrate(0, 0.0, n - 1))
    x_lim = np.minimum(mvc_a, x_bw)
    x_plan = np.minimum(x_lim, x_fw)
    v_lim = np.sqrt(np.maximum(x_lim, 0.0))
    v_plan = np.sqrt(np.maximum(x_plan, 0.0))
    # path acceleration of the time-optimal profile, d(v^2/2)/ds, per grid interval
    dx = np.diff(x_plan) / (2.0 * ds)
    if path.closed:
        acc = np.append(dx, dx[0])
    else:
        acc = np.append(dx, 0.0)
    return SpeedPlan(
        ds=ds,
        length=path.length,
        closed=path.closed,
        v_limit=v_lim,
        v_plan=v_plan,
        accel=acc,
        kappa=kap,
    )
