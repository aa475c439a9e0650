"""PathFollower (steps 1-9), its parts (III.B-E) and closed loops on the rigid-body plant.

Closed-loop bounds were measured first (see the module constants) and then set with the
margin given next to each; the plant is the independent ``sim.rigid_body`` model with the
true Table I inertia and a small rolling resistance the controller does not know about.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.accelerations import (
    forward_accel_command,
    orientation_spring,
    orientation_target,
    orientation_target_rate,
    wrap_angle,
)
from controller.feasibility import FeasibilityCase
from controller.follower import Command, PathFollower, RobotState, WheelLimits
from controller.params import SETUP_A_SPEED, SETUP_B_SPEED, FollowerParams, SpeedProfile
from controller.path import figure_eight
from controller.spatial import TABLE_I_INERTIA, Inertia, corrupted
from controller.target import hx_c, target_speed
from sim.rigid_body import PlantParams, RigidBodyPlant

DT = 0.01


@pytest.fixture(scope="module")
def path():
    return figure_eight()


# ---------------------------------------------------------------- parts (III.B-E)


def test_hx_c_geometry():
    # Robot 0.3 m ahead of the target on a straight path along x, same heading.
    assert hx_c(0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5) == pytest.approx(0.3)
    # Robot beside the target, facing along the path: no longitudinal offset.
    assert hx_c(0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.5) == pytest.approx(0.0)
    # Robot at the target but facing backwards: {C} is 2L behind {H}.
    assert hx_c(0.0, 0.0, math.pi, 0.0, 0.0, 0.0, 0.5) == pytest.approx(-1.0)


def test_target_speed_cases_eq9():
    assert target_speed(1.0, 0.2, 1.0) == pytest.approx(1.2)
    assert target_speed(1.0, -0.5, 1.0) == pytest.approx(0.5)
    assert target_speed(1.0, -1.5, 1.0) == 0.0  # waits
    assert target_speed(-0.1, 0.5, 1.0) == 0.0  # robot reversing
    assert target_speed(2.0, -1.0, 1.0) == 0.0


@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.1, 5), st.floats(0.1, 5))
def test_forward_command_is_the_papers_sigmoid(v_cl, v, a_max, k):
    z = -k * (v_cl - v)
    literal = 2 * a_max * (-0.5 + 1.0 / (1.0 + math.exp(z))) if z < 700 else -a_max
    assert forward_accel_command(v_cl, v, a_max, k) == pytest.approx(literal, abs=1e-9)
    assert abs(forward_accel_command(v_cl, v, a_max, k)) <= a_max


@given(st.floats(-10, 10), st.floats(-10, 10))
def test_orientation_target_is_eq18_with_atan2(dx, dy):
    if abs(dx) < 1e-6:
        return
    literal = math.atan(dy / dx) + math.pi / 2 - math.pi / 2 * dx / abs(dx)
    got = orientation_target(0.0, 0.0, dx, dy)
    assert wrap_angle(got - literal) == pytest.approx(0.0, abs=1e-9)


def test_orientation_target_rate_matches_finite_difference():
    """Eq. (19)-(21) against d/dt of eq. (18): {T} runs on a circle at v_T, {B} moves
    straight at v_B along its (fixed) heading."""
    L, v_t, v_b, c_t, ab = 0.5, 1.3, 0.9, 0.4, 0.25

    def poses(t):
        th = c_t * v_t * t  # target heading on a circle of radius 1/c_t
        xt, yt = math.sin(th) / c_t, (1 - math.cos(th)) / c_t
        xb, yb = 0.3 + v_b * math.cos(ab) * t, -0.4 + v_b * math.sin(ab) * t
        return xt, yt, th, xb, yb

    def target(t):
        xt, yt, th, xb, yb = poses(t)
        return orientation_target(xb, yb, xt + L * math.cos(th), yt + L * math.sin(th))

    t, h = 0.7, 1e-6
    fd = wrap_angle(target(t + h) - target(t - h)) / (2 * h)
    xt, yt, th, xb, yb = poses(t)
    rate = orientation_target_rate(
        xb, yb, ab, v_b, xt + L * math.cos(th), yt + L * math.sin(th),
        math.cos(th), math.sin(th), c_t, th, v_t, L,
    )  # fmt: skip
    assert abs(fd) > 0.1
    assert rate == pytest.approx(fd, rel=1e-6)


def test_orientation_spring_is_critically_damped():
    """alpha_dd = spring(alpha, omega): no overshoot from rest, settles."""
    p = FollowerParams()
    a, w = 1.0, 0.0
    trace = []
    for _ in range(4000):
        add = orientation_spring(a, w, 0.0, 0.0, p.K_c, p.K_K, p.K_M)
        w += 0.001 * add
        a += 0.001 * w
        trace.append(a)
    assert min(trace) > -1e-3  # no overshoot through zero
    assert abs(trace[-1]) < 1e-3
    # Angle error is wrapped: a target just across +-pi turns the short way (through pi).
    assert orientation_spring(3.1, 0.0, -3.1, 0.0, p.K_c, p.K_K, p.K_M) > 0.0
    assert orientation_spring(-3.1, 0.0, 3.1, 0.0, p.K_c, p.K_K, p.K_M) < 0.0


def test_wrap_angle():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


# ---------------------------------------------------------------- parameters


def test_params_defaults_are_table_i():
    p = FollowerParams()
    assert (p.L, p.k_tv, p.k_bv, p.K_c, p.K_M, p.K_K) == (0.5, 1.0, 2.0, 1.2, 0.25, 1.44)
    assert (p.mnc, p.pnc, p.p_init) == (0.5, 100.0, 50.0)
    assert (p.ukf_alpha, p.ukf_beta, p.ukf_kappa) == (0.1, 2.0, 0.0)
    assert p.a_max == 2.0 and (p.y_left, p.y_right) == (0.3, -0.3)
    assert SETUP_A_SPEED(0.0) == 1.5 and SETUP_B_SPEED(math.pi) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"K_c": 1.0}, "critically damped"),
        ({"L": 0.0}, "L"),
        ({"a_max": math.nan}, "a_max"),
        ({"feasibility_rule": "corner"}, "feasibility_rule"),
        ({"ukf_model": "linear"}, "ukf_model"),
        ({"y_left": -0.3, "y_right": 0.3}, "left wheel"),
        ({"ukf_alpha": 0.0}, "ukf_alpha"),
        ({"accel_filter_tau": -1.0}, "accel_filter_tau"),
    ],
)
def test_params_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FollowerParams(**kwargs)


def test_wheel_limits_validation():
    with pytest.raises(ValueError, match="lo <= hi"):
        WheelLimits(10.0, -10.0, -1.0, 1.0)
    with pytest.raises(ValueError, match="lo <= hi"):
        WheelLimits(-1.0, 1.0, 2.0, 1.0)
    good = (-1.0, 1.0, -2.0, 2.0)
    for k in range(4):
        for bad in (math.nan, math.inf, -math.inf):
            vals = list(good)
            vals[k] = bad
            with pytest.raises(ValueError, match="finite"):
                WheelLimits(*vals)
    assert WheelLimits(*good) == WheelLimits(*good)


# ---------------------------------------------------------------- one cycle


lim = st.floats(-400.0, 400.0)


@given(
    x=st.floats(-8, 8),
    y=st.floats(-5, 5),
    h=st.floats(-4, 4),
    v=st.floats(-3, 3),
    w=st.floats(-3, 3),
    a=lim,
    b=lim,
    c=lim,
    d=lim,
    rule=st.sampled_from(["robust", "paper"]),
    feas=st.booleans(),
)
def test_command_always_finite_and_inside_limits(path, x, y, h, v, w, a, b, c, d, rule, feas):
    lo1, hi1 = sorted((a, b))
    lo2, hi2 = sorted((c, d))
    limits = WheelLimits(lo1, hi1, lo2, hi2)
    f = PathFollower(
        path,
        FollowerParams(feasibility_rule=rule, feasibility=feas),
        corrupted(4),
        load_inertia=TABLE_I_INERTIA,
    )
    for k in range(3):
        cmd = f.step(RobotState(k * DT, x, y, h, v + 0.3 * k, w - 0.2 * k), limits, DT)
        assert math.isfinite(cmd.f_left) and math.isfinite(cmd.f_right)
        assert lo1 <= cmd.f_left <= hi1 and lo2 <= cmd.f_right <= hi2


def test_non_finite_state_gives_safe_command(path):
    f = PathFollower(path)
    limits = WheelLimits(10.0, 50.0, -50.0, -5.0)  # zero is outside the right window
    cmd = f.step(RobotState(0.0, math.nan, 0.0, 0.0, 0.0, 0.0), limits, DT)
    assert (cmd.f_left, cmd.f_right) == (10.0, -5.0)
    cmd = f.step(RobotState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), limits, -1.0)
    assert limits.left_lo <= cmd.f_left <= limits.left_hi


@pytest.mark.parametrize("plan", [False, True])
def test_command_fields_hold_what_they_name(path, plan):
    """Each field of the step's Command (built positionally) against what it names."""
    params = FollowerParams()
    sp = None
    if plan:
        from controller.speed_plan import MotorLimits, PlanParams, plan_speed

        sp = plan_speed(path, TABLE_I_INERTIA, params.ground, MotorLimits(300.0, 2.5), PlanParams())
    f = PathFollower(path, params, corrupted(0), speed_plan=sp, load_inertia=TABLE_I_INERTIA)
    plant = RigidBodyPlant(PlantParams(), heading=math.pi / 4)
    st_ = plant.state
    s_prev = v_t_prev = None
    for k in range(60):
        (l1, h1), (l2, h2) = plant.motor_limits()
        state = RobotState(st_.t, st_.x, st_.y, st_.heading, st_.v, st_.omega)
        cmd = f.step(state, WheelLimits(l1, h1, l2, h2), DT)
        pt = path.at(cmd.s)
        assert (cmd.target_x, cmd.target_y, cmd.target_heading) == (pt.x, pt.y, pt.alpha)
        if s_prev is not None:
            assert cmd.s == pytest.approx(path.wrap(s_prev + v_t_prev * DT), abs=1e-12)
        hxc = hx_c(state.x, state.y, state.heading, pt.x, pt.y, pt.alpha, params.L)
        assert cmd.v_t == pytest.approx(target_speed(state.v, hxc, params.k_tv), abs=1e-12)
        assert cmd.position_error == math.hypot(state.x - pt.x, state.y - pt.y)
        assert cmd.heading_error == wrap_angle(state.heading - pt.alpha)
        if plan:
            assert math.isfinite(cmd.v_limit) and cmd.v_cmd <= params.speed(state.t)
        else:
            assert math.isnan(cmd.v_limit) and cmd.v_cmd == params.speed(state.t)
        assert (cmd.tau_env, cmd.fx_env) == f.environment_estimate
        assert cmd.laps == f.laps == 0
        assert isinstance(cmd.case, FeasibilityCase) and isinstance(cmd.scale, float)
        lo1, hi1, lo2, hi2 = cmd.wheel_window
        assert l1 <= lo1 <= cmd.f_left <= hi1 <= h1 and l2 <= lo2 <= cmd.f_right <= hi2 <= h2
        assert -cmd.traction_left <= lo1 and hi1 <= cmd.traction_left
        assert -cmd.traction_right <= lo2 and hi2 <= cmd.traction_right
        assert cmd.load_left > 0.0 and cmd.load_right > 0.0
        # one friction-circle factor for both wheels (controller.ground)
        assert cmd.traction_left / cmd.load_left == pytest.approx(
            cmd.traction_right / cmd.load_right
        )
        if k == 0:  # at rest: the COM (y_o = 0.1 m) loads the left wheel more
            assert cmd.load_left > cmd.load_right
        # the shifted window moves both bounds of a wheel by the same high-priority force
        w = cmd.window
        assert w.hi1 - w.lo1 == pytest.approx(hi1 - lo1) and w.hi2 - w.lo2 == pytest.approx(
            hi2 - lo2
        )
        assert math.isnan(cmd.speed_left) and math.isnan(cmd.speed_right)
        s_prev, v_t_prev = cmd.s, cmd.v_t
        st_ = plant.step(cmd.f_left, cmd.f_right, DT)


def test_a_reused_state_object_steps_as_fresh_ones(path):
    """RobotState is not frozen: the follower keeps the values it needs, not the object."""
    limits = WheelLimits(-300.0, 300.0, -300.0, 300.0)
    fresh, reused = PathFollower(path), PathFollower(path)
    state = RobotState(0.0, 0.0, 0.0, math.pi / 4, 0.0, 0.0)
    for k in range(20):
        vals = (k * DT, 0.01 * k, 0.01 * k, math.pi / 4, 0.1 * k, 0.05 * k, k == 12)
        a = fresh.step(RobotState(*vals), limits, DT)
        state.t, state.x, state.y, state.heading, state.v, state.omega, state.slip = vals
        b = reused.step(state, limits, DT)
        assert a == b


def test_first_cycle_from_rest_drives_forward(path):
    f = PathFollower(path)
    limits = WheelLimits(-300.0, 300.0, -300.0, 300.0)
    cmd = f.step(RobotState(0.0, 0.0, 0.0, math.pi / 4, 0.0, 0.0), limits, DT)
    assert isinstance(cmd, Command)
    assert cmd.case is FeasibilityCase.INSIDE and cmd.s == pytest.approx(0.0, abs=1e-6)
    assert cmd.f_left + cmd.f_right > 50.0
    assert cmd.v_cmd == pytest.approx(1.5)
    assert cmd.position_error == pytest.approx(0.0, abs=1e-6)


def test_start_s_and_lap_counting(path):
    f = PathFollower(path, start_s=path.length - 0.05)
    limits = WheelLimits(-300.0, 300.0, -300.0, 300.0)
    pt = path.at(path.length - 0.05)
    cmd = f.step(RobotState(0.0, pt.x, pt.y, pt.alpha, 1.0, 0.0), limits, DT)
    assert cmd.s == pytest.approx(path.length - 0.05) and cmd.laps == 0
    assert cmd.v_t == pytest.approx(1.0, rel=1e-3)  # on the target: v_T = v_B
    cmd = f.step(RobotState(0.1, pt.x, pt.y, pt.alpha, 1.0, 0.0), limits, 0.1)
    assert cmd.laps == 1 and cmd.s == pytest.approx(0.05, abs=1e-3)
    f.reset()
    assert f.laps == 0
    with pytest.raises(ValueError):
        PathFollower(path, start_s=math.nan)


def test_set_inertia_changes_the_forces(path):
    limits = WheelLimits(-300.0, 300.0, -300.0, 300.0)
    state = RobotState(0.0, 0.0, 0.0, math.pi / 4, 0.0, 0.0)
    a = PathFollower(path, inertia=TABLE_I_INERTIA).step(state, limits, DT)
    f = PathFollower(path, inertia=TABLE_I_INERTIA)
    f.set_inertia(Inertia(140.0, 42.0, -0.17, 0.1))
    b = f.step(state, limits, DT)
    assert b.f_left + b.f_right == pytest.approx(2.0 * (a.f_left + a.f_right))
    with pytest.raises(TypeError):
        f.set_inertia((70.0, 21.0))


# ---------------------------------------------------------------- closed loop


@dataclass
class Lap:
    time: float
    rms: float
    max: float
    saturated: float  # share of cycles with a wheel at its limit


@dataclass
class Run:
    laps: list[Lap] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    err: list[float] = field(default_factory=list)
    env: list[tuple[float, float]] = field(default_factory=list)


def test_traction_window_needs_the_physical_robot(path):
    """A corrupted estimate without load_inertia is refused, not silently used for the
    wheel loads: IV.A's first estimate (a quarter of the mass) gives a quarter of the loads
    and so a quarter of the traction window."""
    with pytest.raises(ValueError, match="load_inertia"):
        PathFollower(path, FollowerParams(), corrupted(0))
    # the paper's motor-only window needs no loads
    PathFollower(path, FollowerParams(wheel_window="motor"), corrupted(0))
    limits = WheelLimits(-300.0, 300.0, -300.0, 300.0)
    state = RobotState(0.0, 0.0, 0.0, math.pi / 4, 0.0, 0.0)
    # the estimate does not move the loads: statics of the Table I robot at rest
    cmds = [
        PathFollower(path, FollowerParams(), est, load_inertia=TABLE_I_INERTIA).step(
            state, limits, DT
        )
        for est in (corrupted(0), corrupted(4))
    ] + [PathFollower(path).step(state, limits, DT)]
    for c in cmds:
        total = c.load_left + c.load_right
        assert total == pytest.approx(cmds[0].load_left + cmds[0].load_right)
        assert c.load_left == pytest.approx(cmds[0].load_left)
    # statics: the caster (x_c = -0.70 m) carries m g x_o / x_c of the 70 kg robot's weight
    m, g, xo, xc = 70.0, 9.81, -0.17, -0.70
    assert cmds[0].load_left + cmds[0].load_right == pytest.approx(m * g * (1 - xo / xc))


@pytest.mark.parametrize("source", ["delivered", "measured"])
def test_an_encoder_spike_at_a_step_does_not_empty_a_wheel_window(path, source):
    """A wheel meeting a 5 cm step turned the encoders' yaw rate from -0.1 to 1.6 rad/s in
    one cycle (PyBullet, ``obstacles_5cm``). The differenced 170 rad/s^2 is not what the
    floor's forces did; loads from the forces the wheels were commanded keep both windows
    open (the wheel forces of a robot cruising at 1.45 m/s are far below its tyres'
    limits), loads from the differenced speeds empty the right wheel's."""
    follower = PathFollower(path, FollowerParams(load_acceleration=source))
    limits = WheelLimits(-300.0, 300.0, -300.0, 300.0)
    s0 = 2.0
    for k in range(6):
        pt = path.at(s0 + 1.45 * k * DT)
        w = -0.1 if k < 5 else 1.6  # the spike in the last cycle
        cmd = follower.step(RobotState(k * DT, pt.x, pt.y, pt.alpha, 1.45, w), limits, DT)
    if source == "delivered":
        assert min(cmd.load_left, cmd.load_right) > 50.0, (cmd.load_left, cmd.load_right)
        assert min(cmd.traction_left, cmd.traction_right) > 100.0
    else:
        assert cmd.load_right < 0.0 and cmd.traction_right == 0.0


@pytest.mark.parametrize("rewind", [0.1, 0.0])
def test_a_slip_holds_the_estimate_from_before_what_raised_it(path, rewind):
    """Three cycles of an impact (-10 m/s^2, not yet flagged) pull the UKF; when the slip
    flag rises, the estimate held through the slip is the one of ``slip_rewind`` before
    (0: where the flag found it)."""
    follower = PathFollower(path, FollowerParams(slip_rewind=rewind))
    limits = WheelLimits(-300.0, 300.0, -300.0, 300.0)
    est, v = [], 1.0
    for k in range(40):
        if 30 <= k < 33:
            v -= 0.1
        pt = path.at(2.0 + 0.01 * k)
        follower.step(RobotState(k * DT, pt.x, pt.y, pt.alpha, v, 0.0, slip=k >= 33), limits, DT)
        est.append(follower.environment_estimate)
    # the last update before the flag was at k = 32; 0.1 s before it, k = 22
    before, pulled = est[22], est[32]
    assert abs(pulled[1] - before[1]) > 20.0  # the impact moved f_x,env
    held = est[33:]
    assert all(h == held[0] for h in held)  # nothing learnt while slipping
    if rewind > 0.0:
        assert held[0] == pytest.approx(before, abs=1e-9)
    else:
        assert held[0] == pytest.approx(pulled, abs=1e-9)


def closed_loop(
    path,
    stall: float,
    speed: SpeedProfile,
    *,
    laps: int = 5,
    t_end: float = 200.0,
    schedule: bool = True,
    inertia: Inertia = TABLE_I_INERTIA,
    plant_kw: dict | None = None,
    **params_kw,
) -> Run:
    """Follower on the rigid-body plant at 100 Hz; cross-track error every cycle."""
    plant_kw = {"rolling_coeff": 0.01, **(plant_kw or {})}
    # The rigid-body plant's tyres never slip: the paper's motor-only window describes it.
    params_kw.setdefault("wheel_window", "motor")
    plant = RigidBodyPlant(PlantParams(f_stall=stall, **plant_kw), heading=math.pi / 4)
    follower = PathFollower(
        path,
        FollowerParams(speed=speed, **params_kw),
        corrupted(0) if schedule else inertia,
        load_inertia=inertia,  # the traction window's loads: the real robot, not the estimate
    )
    run = Run()
    s = plant.state
    lap_start, lap_err, lap_sat, done = 0.0, [], 0, 0
    while s.t < t_end and done < laps:
        (l1, h1), (l2, h2) = plant.motor_limits()
        cmd = follower.step(RobotState(s.t, s.x, s.y, s.heading, s.v, s.omega),
                            WheelLimits(l1, h1, l2, h2), DT)  # fmt: skip
        if cmd.laps != done:
            e = np.array(lap_err)
            run.laps.append(
                Lap(s.t - lap_start, float(np.sqrt(np.mean(e**2))), float(e.max()),
                    lap_sat / len(e))
            )  # fmt: skip
            done, lap_start, lap_err, lap_sat = cmd.laps, s.t, [], 0
            if schedule:
                follower.set_inertia(corrupted(done))
        tol = 1e-9
        if min(abs(cmd.f_left - l1), abs(cmd.f_left - h1), abs(cmd.f_right - l2),
               abs(cmd.f_right - h2)) < tol:  # fmt: skip
            lap_sat += 1
        s = plant.step(cmd.f_left, cmd.f_right, DT)
        d = path.nearest(s.x, s.y)[1]
        lap_err.append(d)
        run.t.append(s.t)
        run.err.append(d)
        run.env.append((cmd.tau_env, cmd.fx_env))
    return run


# Measured (rolling_coeff 0.01, corrupted inertia, robust rule):
#   A: lap times 31.4 30.7 30.4 29.9 30.3 s; max 3.1 1.7 0.9 1.6 7.9 mm; rms <= 2.1 mm;
#      no cycle saturated.
#   B: lap times 21.2 21.3 20.5 20.3 20.8 s; max 59 100 54 94 57 mm; rms 12-21 mm;
#      5-10 % of cycles saturated.
# Bounds: lap times within 15 % of the paper's 29 s / 22 s (the criterion);
# errors 2.5x (A, mm-level so a small absolute margin) and 1.5x (B) the worst lap.


#: setup: stall force [N], speed profile, the paper's lap time [s], bounds on a lap's max
#: and RMS cross-track error [m], and the range of its share of saturated cycles (setup A
#: has force to spare, paper IV.B; B saturates).
SETUPS = {
    "A": (300.0, SETUP_A_SPEED, 29.0, 0.02, 0.005, (0.0, 0.01)),
    "B": (150.0, SETUP_B_SPEED, 22.0, 0.15, 0.035, (0.02, math.inf)),
}


@pytest.mark.slow
@pytest.mark.parametrize("setup", SETUPS)
def test_five_laps_with_corrupted_inertia(path, setup):
    stall, speed, lap_time, max_error, rms_error, (sat_lo, sat_hi) = SETUPS[setup]
    run = closed_loop(path, stall, speed)
    assert len(run.laps) == 5
    for lap in run.laps:
        assert abs(lap.time - lap_time) <= 0.15 * lap_time, lap
        assert lap.max <= max_error, lap
        assert lap.rms <= rms_error, lap
        assert sat_lo <= lap.saturated < sat_hi, lap


def test_paper_rule_spins_out_where_robust_rule_holds(path):
    """Setup B, first lap (inertia 0.25x, COM 3x): the paper's literal no-intersection
    rule (nearest corner, sign changes allowed) leaves the path by more than half a metre
    within 15 s (measured: 0.9 m at 10 s, then circles 1-1.4 m off); the robust rule stays
    within 6 cm (measured) over the same time."""
    paper = closed_loop(path, 150.0, SETUP_B_SPEED, t_end=15.0, feasibility_rule="paper")
    robust = closed_loop(path, 150.0, SETUP_B_SPEED, t_end=15.0)
    assert max(paper.err) > 0.5
    assert max(robust.err) < 0.1


def test_environment_estimate_converges_and_reduces_error(path):
    """Constant unknown wrench (15 Nm, -60 N) at {B}, true inertia, setup A, 20 s.

    Measured: estimate within 0.5 Nm / 1 N of the truth after 0.25 s and exact to 1e-4
    after 10 s; RMS cross-track over 10-20 s 0.2 mm with the estimate, 18 mm without.
    Bounds: estimate within 0.05 Nm / 0.1 N over 10-20 s; RMS with < 2 mm, and at least
    5x smaller than without.
    """
    env = (15.0, -60.0)
    kw = dict(laps=1, t_end=20.0, schedule=False, plant_kw={"env_body": env, "rolling_coeff": 0})
    on = closed_loop(path, 300.0, SETUP_A_SPEED, **kw)
    off = closed_loop(path, 300.0, SETUP_A_SPEED, estimate_environment=False, **kw)
    t = np.array(on.t)
    late = t > 10.0
    est = np.array(on.env)[late]
    np.testing.assert_allclose(est.mean(axis=0), env, atol=0.05)
    assert np.abs(est - env).max(axis=0).tolist() < [0.05, 0.1]
    rms_on = float(np.sqrt(np.mean(np.array(on.err)[late] ** 2)))
    rms_off = float(np.sqrt(np.mean(np.array(off.err)[np.array(off.t) > 10.0] ** 2)))
    assert rms_on < 0.002
    assert rms_off > 5.0 * rms_on


def test_matched_filter_cuts_estimate_noise_without_bias(path):
    """Noisy speed measurements (sigma 0.01 m/s, 0.02 rad/s, white, 100 Hz), constant
    wrench (15 Nm, -60 N), true inertia, 15 s. Differencing makes the raw acceleration
    noisy; ``accel_filter_tau`` filters it and the model input alike.

    Measured (7-15 s): unfiltered estimate std 24 Nm / 13 N; with tau = 0.05 s 4 Nm / 3 N,
    mean within 0.03 of the truth both times. Bounds: std at least 3x smaller with the
    filter, mean within 1.5 Nm / 1.5 N (about 3 standard errors of the unfiltered mean).
    """
    env = (15.0, -60.0)
    stats = {}
    for tau in (0.0, 0.05):
        rng = np.random.default_rng(3)
        plant = RigidBodyPlant(PlantParams(env_body=env), heading=math.pi / 4)
        f = PathFollower(path, FollowerParams(accel_filter_tau=tau), TABLE_I_INERTIA)
        s, est = plant.state, []
        while s.t < 15.0:
            (l1, h1), (l2, h2) = plant.motor_limits()
            nv, nw = rng.normal(0.0, (0.01, 0.02))
            meas = RobotState(s.t, s.x, s.y, s.heading, s.v + nv, s.omega + nw)
            cmd = f.step(meas, WheelLimits(l1, h1, l2, h2), DT)
            s = plant.step(cmd.f_left, cmd.f_right, DT)
            if s.t > 7.0:
                est.append((cmd.tau_env, cmd.fx_env))
        e = np.array(est)
        stats[tau] = (e.mean(axis=0), e.std(axis=0))
        np.testing.assert_allclose(e.mean(axis=0), env, atol=1.5)
    assert np.all(stats[0.05][1] * 3.0 < stats[0.0][1])


def test_feasibility_switch_saturates_per_wheel(path):
    """Tight limits: with feasibility the low-priority part is fitted into the window;
    without it the total is clipped per wheel (Fig. 8 right) and flagged SATURATED."""
    state = RobotState(0.0, 0.0, 0.0, math.pi / 4, 0.0, 0.3)
    limits = WheelLimits(-5.0, 5.0, -5.0, 5.0)
    on = PathFollower(path, FollowerParams()).step(state, limits, DT)
    off = PathFollower(path, FollowerParams(feasibility=False)).step(state, limits, DT)
    assert on.case in (FeasibilityCase.SCALED, FeasibilityCase.NO_INTERSECTION)
    assert off.case is FeasibilityCase.SATURATED
    for c in (on, off):
        assert -5.0 <= c.f_left <= 5.0 and -5.0 <= c.f_right <= 5.0
