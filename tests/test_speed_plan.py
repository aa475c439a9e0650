"""The speed planner (controller.speed_plan) against analytic optima and against dense
inverse dynamics along the planned profile (Newton-Euler at the centre of mass, 3-D
statics for the wheel loads; tests/test_ground.py's reference)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq
from test_ground import _statics

from controller.params import GroundParams
from controller.path import BezierPath, figure_eight
from controller.spatial import TABLE_I_INERTIA, Inertia
from controller.speed_plan import MotorLimits, PlanParams, SpeedPlan, plan_speed

G = 9.81
CENTRED = Inertia(m=70.0, I_o=21.0, x_o=0.0, y_o=0.0)


def _line(p0, p1):
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    return [p0, p0 + (p1 - p0) / 3, p0 + 2 * (p1 - p0) / 3, p1]


def _arc(c, r, a0, a1, n):
    """n cubic segments approximating the arc of radius r about c from angle a0 to a1."""
    segs = []
    da = (a1 - a0) / n
    k = 4.0 / 3.0 * math.tan(abs(da) / 4.0) * r
    for i in range(n):
        t0, t1 = a0 + i * da, a0 + (i + 1) * da
        p0 = np.array([c[0] + r * math.cos(t0), c[1] + r * math.sin(t0)])
        p3 = np.array([c[0] + r * math.cos(t1), c[1] + r * math.sin(t1)])
        d0 = np.array([-math.sin(t0), math.cos(t0)]) * math.copysign(1.0, da)
        d1 = np.array([-math.sin(t1), math.cos(t1)]) * math.copysign(1.0, da)
        segs.append([p0, p0 + k * d0, p3 - k * d1, p3])
    return segs


def circle(r: float) -> BezierPath:
    return BezierPath(_arc((0.0, 0.0), r, -math.pi / 2, 1.5 * math.pi, 16), True)


def stadium(straight: float = 3.0, r: float = 1.5) -> BezierPath:
    """Closed: straights meeting semicircles (curvature jumps 0 <-> 1/r)."""
    segs = [_line((0.0, -r), (straight, -r))]
    segs += _arc((straight, 0.0), r, -math.pi / 2, math.pi / 2, 4)
    segs += [_line((straight, r), (0.0, r))]
    segs += _arc((0.0, 0.0), r, math.pi / 2, 1.5 * math.pi, 4)
    for a, b in zip(segs, segs[1:] + segs[:1], strict=True):
        b[0] = a[3] = np.array(b[0])  # close joints exactly
    return BezierPath(segs, True)


def hook(straight: float = 3.0, r: float = 1.5) -> BezierPath:
    """Open: a straight, a right-hand quarter circle, a straight."""
    segs = [_line((0.0, 0.0), (straight, 0.0))]
    segs += _arc((straight, -r), r, math.pi / 2, 0.0, 2)
    segs += [_line((straight + r, -r), (straight + r, -r - straight))]
    return BezierPath(segs, False)


# --------------------------------------------------------------------------- analytic


def test_straight_line_motor_bang_bang() -> None:
    """Eq. (33) from rest: m dv/dt = 2 f_s (1 - v/v_max), then full braking at 2 f_s."""
    length, fs, vmax, m = 10.0, 150.0, 5.0, CENTRED.m
    ground = GroundParams(motor_margin=1.0)
    plan = plan_speed(
        BezierPath([_line((0, 0), (length, 0))], False),
        CENTRED,
        ground,
        MotorLimits(fs, vmax),
        PlanParams(motor_only=True, ds=0.01),
    )
    acc, brake = 2 * fs / m, 2 * fs / m

    def s_acc(v):  # distance to reach v from rest
        return vmax / acc * (-v - vmax * math.log(1 - v / vmax))

    v_sw = brentq(lambda v: s_acc(v) + v * v / (2 * brake) - length, 1e-6, vmax * (1 - 1e-12))
    t = -vmax / acc * math.log(1 - v_sw / vmax) + v_sw / brake
    assert plan.lap_time == pytest.approx(t, rel=5e-3)
    assert plan.v_plan.max() == pytest.approx(v_sw, rel=5e-3)
    assert plan.v_plan[0] == 0.0 and plan.v_plan[-1] == 0.0


def test_straight_line_traction_bang_bang() -> None:
    """Strong motors, friction binds: accelerating unloads the wheels onto the caster,
    a = mu g / (1 + mu h / |x_c|); braking gets no load credit, b = mu g."""
    mu, length = 0.5, 8.0
    g = GroundParams(mu=mu, traction_margin=1.0, min_wheel_load=0.0)
    plan = plan_speed(
        BezierPath([_line((0, 0), (length, 0))], False),
        CENTRED,
        g,
        MotorLimits(5000.0, 100.0),
        PlanParams(ds=0.01),
    )
    a = mu * G / (1 + mu * g.com_height / abs(g.caster_x))
    b = mu * G
    v_sw = math.sqrt(2 * length * a * b / (a + b))
    assert plan.lap_time == pytest.approx(v_sw / a + v_sw / b, rel=5e-3)


@pytest.mark.parametrize(
    "what, ground, motor, motor_only, v_ref",
    [
        # friction circle: kappa v^2 = mu g (x_o = y_o = 0: no longitudinal force needed)
        ("traction", GroundParams(mu=0.5, traction_margin=1.0), (5000.0, 100.0), False,
         math.sqrt(0.5 * G * 2.0)),
        # lift-off: inner load m (g w/2 - h a_y)/w = N_min
        ("lift-off", GroundParams(mu=2.5, traction_margin=1.0, min_wheel_load=30.0),
         (5000.0, 100.0), False, math.sqrt((G * 0.3 - 30.0 * 0.6 / 70.0) / 0.4 * 2.0)),
        # motor: the outer wheel at its no-load speed, v (1 + w/(2R)) = v_max
        ("motor", GroundParams(motor_margin=0.9), (150.0, 3.0), True, 3.0 / 1.15),
    ],
)  # fmt: skip
def test_circle_steady_speed(what, ground, motor, motor_only, v_ref) -> None:
    plan = plan_speed(circle(2.0), CENTRED, ground, MotorLimits(*motor),
                      PlanParams(motor_only=motor_only))  # fmt: skip
    assert plan.v_limit == pytest.approx(np.full_like(plan.v_limit, v_ref), rel=3e-3), what
    assert plan.lap_time == pytest.approx(2 * math.pi * 2.0 / v_ref, rel=3e-3)


# --------------------------------------------------------------------------- inverse dynamics


def _dense_check(
    plan: SpeedPlan,
    path: BezierPath,
    inertia: Inertia,
    ground: GroundParams,
    motor: MotorLimits,
    use_plan_curvature: bool,
) -> dict[str, float]:
    """Worst utilisation of each limit along ``plan.v_plan`` (1 = at the physical limit,
    no margins): motor window (eq. 33), friction circle; and N_min / N (1 at the guard).
    Kinematics of the COM's world position along the path, differentiated numerically in
    s and chained with the profile; forces from Newton-Euler at the COM; loads from 3-D statics."""
    ds = 0.005
    s = np.arange(0.0, path.length, ds)
    x2 = np.interp(s, plan.s, plan.v_plan**2)
    v = np.sqrt(x2)
    u = np.gradient(x2, ds) / 2.0
    # Pose from integrating the curvature (the table's linear interpolation of x, y has
    # kinks that a second difference would see as spikes): the planner's curvature where
    # it spreads jumps, else the path's own.
    if use_plan_curvature:
        kap = np.interp(s, plan.s, plan.kappa)
    else:
        kap = np.array([path.at(si).c for si in s])
    alpha = path.at(0.0).alpha + _cumtrapz(kap, ds)
    px, py = _cumtrapz(np.cos(alpha), ds), _cumtrapz(np.sin(alpha), ds)
    xo, yo, m, io = inertia.x_o, inertia.y_o, inertia.m, inertia.I_o
    cx = px + xo * np.cos(alpha) - yo * np.sin(alpha)
    cy = py + xo * np.sin(alpha) + yo * np.cos(alpha)
    d1 = [np.gradient(q, ds) for q in (cx, cy, alpha)]
    d2 = [np.gradient(q, ds) for q in d1]
    acc = [dd * x2 + d * u for d, dd in zip(d1, d2, strict=True)]  # r'' v^2 + r' s_ddot
    w = d1[2] * v
    alpha_dd = acc[2]
    ca, sa = np.cos(alpha), np.sin(alpha)
    ax = ca * acc[0] + sa * acc[1]
    ay = -sa * acc[0] + ca * acc[1]
    y1, y2 = 0.3, -0.3
    worst = {"motor": 0.0, "friction": 0.0, "load": 0.0}
    inner = slice(5, len(s) - 5)  # np.gradient's one-sided ends
    for k in range(len(s))[inner]:
        a_mat = np.array([[1.0, 1.0], [y1 - yo, y2 - yo]])
        f = np.linalg.solve(a_mat, [m * ax[k], -xo * m * ay[k] - io * alpha_dd[k]])
        n = _statics(ax[k], ay[k], inertia, ground)
        lat = m * ay[k]
        for i, yi in enumerate((y1, y2)):
            vi = v[k] - w[k] * yi
            hi = min(motor.stall_force, motor.stall_force * (1 - vi / motor.no_load_speed))
            lo = max(-motor.stall_force, -motor.stall_force * (1 + vi / motor.no_load_speed))
            use = f[i] / hi if f[i] > 0 else f[i] / lo if f[i] < 0 else 0.0
            worst["motor"] = max(worst["motor"], use)
            fy = lat * n[i] / (n[0] + n[1])
            worst["friction"] = max(
                worst["friction"], math.hypot(f[i], fy) / (ground.mu * max(n[i], 1e-9))
            )
            worst["load"] = max(worst["load"], ground.min_wheel_load / max(n[i], 1e-9))
    return worst


def _cumtrapz(q, ds):
    return np.concatenate([[0.0], np.cumsum(0.5 * (q[1:] + q[:-1]) * ds)])


MOTOR_B = MotorLimits(150.0, 5.0)
# Motor and friction are checked against the physical limits (the plan's margins are the
# cushion). The lift-off guard N_min is itself a margin; the explicit integration steps
# (ds = 0.02 m) may eat up to 10 % of it, never the load itself.
GUARD = 1.0 / 0.9


def test_figure_eight_plan_keeps_every_wheel_inside_every_window() -> None:
    path = figure_eight()
    g = GroundParams()
    plan = plan_speed(path, TABLE_I_INERTIA, g, MOTOR_B)
    worst = _dense_check(plan, path, TABLE_I_INERTIA, g, MOTOR_B, use_plan_curvature=False)
    assert worst["motor"] <= 1.0 and worst["friction"] <= 1.0, worst
    assert worst["load"] <= GUARD, worst
    # ... and it uses what it was given: the margins bind somewhere
    assert (
        worst["motor"] >= 0.85 * g.motor_margin
        or worst["friction"] >= 0.85 * g.traction_margin
        or worst["load"] >= 0.95
    ), worst
    # the paper's motor-only view plans faster and asks the inner wheel for more than
    # the ground gives (or lifts it)
    motor_only = plan_speed(path, TABLE_I_INERTIA, g, MOTOR_B, PlanParams(motor_only=True))
    assert motor_only.lap_time < plan.lap_time
    bad = _dense_check(motor_only, path, TABLE_I_INERTIA, g, MOTOR_B, use_plan_curvature=False)
    assert bad["friction"] > 1.0 or bad["load"] > 1.0, bad


@pytest.mark.parametrize("make", [stadium, hook], ids=["stadium-closed", "hook-open"])
def test_curvature_jump_paths_plan_feasibly(make) -> None:
    path = make()
    g = GroundParams()
    plan = plan_speed(path, TABLE_I_INERTIA, g, MOTOR_B, PlanParams(transition=0.3))
    worst = _dense_check(plan, path, TABLE_I_INERTIA, g, MOTOR_B, use_plan_curvature=True)
    assert worst["motor"] <= 1.0 and worst["friction"] <= 1.0, worst
    assert worst["load"] <= GUARD, worst
    # the joins slow the robot: the plan is slower at a join than on the straight before
    # and on the arc after it
    k_join = int(round(3.0 / plan.ds))
    assert plan.v_limit[k_join] < plan.v_limit[k_join // 2]
    if path.closed:
        assert plan.v_limit[0] == pytest.approx(plan.v_limit[-1])
    else:
        assert plan.v_limit[-1] == 0.0 and plan.v_plan[0] == 0.0


def test_closed_plan_does_not_depend_on_where_the_path_starts() -> None:
    path = stadium()
    segs = path.segments.tolist()
    shifted = BezierPath(segs[3:] + segs[:3], True)
    g, shift = GroundParams(), sum(_seg_len(path, i) for i in range(3))
    a = plan_speed(path, TABLE_I_INERTIA, g, MOTOR_B)
    b = plan_speed(shifted, TABLE_I_INERTIA, g, MOTOR_B)
    assert a.lap_time == pytest.approx(b.lap_time, rel=5e-3)
    for s in np.linspace(0.0, path.length, 37):
        assert b.lookup(s - shift)[0] == pytest.approx(a.lookup(s)[0], abs=0.03)


def _seg_len(path: BezierPath, i: int) -> float:
    t = path.table
    rows = t[(t[:, 1] >= i) & (t[:, 1] <= i + 1)]
    return float(rows[-1, 0] - rows[0, 0])


def test_lookup_wraps_and_clamps() -> None:
    plan = plan_speed(circle(2.0), CENTRED, GroundParams(), MOTOR_B)
    assert plan.lookup(plan.length + 0.3) == pytest.approx(plan.lookup(0.3))
    assert plan.lookup(-0.3) == pytest.approx(plan.lookup(plan.length - 0.3))
    open_plan = plan_speed(hook(), CENTRED, GroundParams(), MOTOR_B)
    assert open_plan.lookup(1e9)[0] == 0.0
