"""Wheel loads and traction window (controller.ground) against independent references:
3-D statics with d'Alembert's inertial force, and PyBullet's own contact forces on the
plant's robot at rest, accelerating, turning and braking (which also calibrates the
effective load-transfer height GroundParams.com_height)."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest
from conftest import pybullet_floor

from controller.ground import (
    com_acceleration,
    delivered_acceleration,
    traction_limits,
    wheel_loads,
)
from controller.params import GroundParams
from controller.spatial import TABLE_I_INERTIA, Inertia, inverse_dynamics
from sim.robot import RobotParams, SimRobot
from sim.scenario import SimConfig

G = 9.81


def _statics(ax: float, ay: float, inertia: Inertia, ground: GroundParams, w: float = 0.6):
    """Normal loads from 3-D force and moment balance about the world origin: weight and
    the d'Alembert force -m a at the COM (height h), normal forces at the contacts,
    horizontal ground forces at the contacts (they pass through z = 0 and have no
    moment about the horizontal axes there). Three unknowns, three equations."""
    m, h = inertia.m, ground.com_height
    com = np.array([inertia.x_o, inertia.y_o, h])
    contacts = [np.array([0.0, w / 2, 0.0]), np.array([0.0, -w / 2, 0.0])]
    contacts.append(np.array([ground.caster_x, 0.0, 0.0]))
    ext = np.array([-m * ax, -m * ay, -m * G])  # d'Alembert + weight
    # rows: sum F_z = 0, sum M_x = 0, sum M_y = 0
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for j, c in enumerate(contacts):
        moment = np.cross(c, [0.0, 0.0, 1.0])
        a[:, j] = [1.0, moment[0], moment[1]]
    # horizontal ground forces -(ext_x, ext_y) at z = 0: moment r x F has no x/y part
    # only through r_z = 0, so only the COM's forces contribute
    mc = np.cross(com, ext)
    b[:] = [-ext[2], -mc[0], -mc[1]]
    return np.linalg.solve(a, b)


@pytest.mark.parametrize("ax, ay", [(0.0, 0.0), (1.2, 0.0), (-1.5, 0.7), (0.4, -2.5), (0.0, 3.0)])
def test_loads_match_statics(ax: float, ay: float) -> None:
    g = GroundParams()
    got = wheel_loads(ax, ay, TABLE_I_INERTIA, g)
    assert np.allclose(got, _statics(ax, ay, TABLE_I_INERTIA, g), atol=1e-9)
    assert sum(got) == pytest.approx(TABLE_I_INERTIA.m * G)


def test_no_braking_credit_means_loads_of_zero_acceleration() -> None:
    g = GroundParams()
    assert wheel_loads(-2.0, 0.5, TABLE_I_INERTIA, g, braking_credit=False) == pytest.approx(
        wheel_loads(0.0, 0.5, TABLE_I_INERTIA, g)
    )
    # accelerating is never credited more than it costs
    acc = wheel_loads(2.0, 0.5, TABLE_I_INERTIA, g, braking_credit=False)
    assert acc == pytest.approx(wheel_loads(2.0, 0.5, TABLE_I_INERTIA, g))


def test_com_acceleration_matches_rigid_body_kinematics() -> None:
    """Second derivative of the COM's world position, rotated into {B}, for a robot
    driving with v(t), omega(t) and no lateral velocity."""
    inertia = TABLE_I_INERTIA
    v0, a, w0, wd = 1.3, 0.7, -0.6, 0.9
    dt = 1e-4
    n = 4001
    t = np.arange(n) * dt
    v = v0 + a * t
    w = w0 + wd * t
    head = w0 * t + 0.5 * wd * t * t
    x = np.concatenate(
        [[0.0], np.cumsum(0.5 * (v[1:] * np.cos(head[1:]) + v[:-1] * np.cos(head[:-1])) * dt)]
    )
    y = np.concatenate(
        [[0.0], np.cumsum(0.5 * (v[1:] * np.sin(head[1:]) + v[:-1] * np.sin(head[:-1])) * dt)]
    )
    cx = x + inertia.x_o * np.cos(head) - inertia.y_o * np.sin(head)
    cy = y + inertia.x_o * np.sin(head) + inertia.y_o * np.cos(head)
    k = n // 2
    acx = (cx[k + 1] - 2 * cx[k] + cx[k - 1]) / dt**2
    acy = (cy[k + 1] - 2 * cy[k] + cy[k - 1]) / dt**2
    c, s = math.cos(head[k]), math.sin(head[k])
    ref = (c * acx + s * acy, -s * acx + c * acy)
    got = com_acceleration(a, wd, v[k], w[k], inertia)
    assert got == pytest.approx(ref, abs=2e-3)


@pytest.mark.parametrize(
    "inertia", [TABLE_I_INERTIA, Inertia(40.0, 9.0, 0.12, -0.2)], ids=["table-I", "other"]
)
@pytest.mark.parametrize(
    "add, a, v, w",
    [(0.0, 0.0, 0.0, 0.0), (1.3, -0.7, 1.2, 0.8), (-4.0, 2.0, 3.1, -1.9), (0.5, 0.0, -0.4, 2.5)],
)
def test_delivered_acceleration_inverts_the_inverse_dynamics(inertia, add, a, v, w) -> None:
    """Forward dynamics of the wheels' resultant against eq. (24)'s inverse dynamics on the
    3x3 spatial inertia (controller.spatial), whose lateral row is the constraint force."""
    tau, fx, _ = inverse_dynamics(inertia, add, a, v, w)
    assert delivered_acceleration(tau, fx, v, w, inertia) == pytest.approx((add, a), abs=1e-9)


def test_traction_limits_are_the_friction_circle_with_load_shared_lateral_force() -> None:
    g = GroundParams(mu=1.1, traction_margin=0.9)
    mu = 0.99
    n1, n2, lat = 400.0, 120.0, 250.0
    t1, t2 = traction_limits(n1, n2, lat, g)
    for n, t in ((n1, t1), (n2, t2)):
        fy = lat * n / (n1 + n2)
        assert t**2 + fy**2 == pytest.approx((mu * n) ** 2)
    assert traction_limits(400.0, -5.0, 100.0, g)[1] == 0.0  # lifted
    assert traction_limits(100.0, 100.0, 500.0, g) == (0.0, 0.0)  # sliding sideways anyway


# --------------------------------------------------------------------------- PyBullet


@pytest.fixture(scope="module")
def plant():
    with pybullet_floor(G) as (cid, plane):
        yield cid, plane, SimConfig().physics_dt


def _drive(plant, phases):
    """Fresh robot; ``phases`` of (duration [s], v_ref [m/s], omega_ref [rad/s] or a
    (left, right) torque pair [Nm]); returns per step (v, omega, a, alpha_ddot, N_l, N_r,
    N_c) of the last phase, loads summed over PyBullet's contact points."""
    cid, plane, dt = plant
    for body in range(pb.getNumBodies(physicsClientId=cid) - 1, 0, -1):
        pb.removeBody(pb.getBodyUniqueId(body, physicsClientId=cid), physicsClientId=cid)
    p = RobotParams()
    robot = SimRobot(cid, p)
    r, y = p.wheel_radius, p.track / 2
    rec = []
    for duration, *ref in phases:
        rec = []
        for _ in range(int(round(duration / dt))):
            st = robot.state()
            if isinstance(ref[0], tuple):
                tl, tr = ref[0]
            else:
                v_ref, w_ref = ref
                tl = 40.0 * ((v_ref - w_ref * y) / r - st.wheel_speed[0])
                tr = 40.0 * ((v_ref + w_ref * y) / r - st.wheel_speed[1])
                tl, tr = max(-60.0, min(60.0, tl)), max(-60.0, min(60.0, tr))
            robot.apply_wheel_torques(tl, tr)
            pb.stepSimulation(physicsClientId=cid)
            st2 = robot.state()
            loads = [
                sum(c[9] for c in pb.getContactPoints(robot.body, plane, linkIndexA=link,
                                                      physicsClientId=cid))
                for link in (robot.wheels[0], robot.wheels[1], robot.caster_wheel)
            ]  # fmt: skip
            rec.append((st2.v, st2.omega, (st2.v - st.v) / dt, (st2.omega - st.omega) / dt,
                        *loads))  # fmt: skip
    return np.array(rec)


def _mean_state(rec):
    m = rec.mean(axis=0)
    v, w, a, add = m[:4]
    return com_acceleration(a, add, v, w, TABLE_I_INERTIA), m[4:]


def _check(rec, ground: GroundParams, tol: float):
    (ax, ay), measured = _mean_state(rec)
    model = wheel_loads(ax, ay, TABLE_I_INERTIA, ground)
    assert np.allclose(model, measured, atol=tol), (ax, ay, model, measured)
    return ax, ay, measured


def test_loads_at_rest_match_pybullet(plant) -> None:
    rec = _drive(plant, [(0.5, 0.0, 0.0)])
    _, _, n = _check(rec[-50:], GroundParams(), tol=1.0)
    assert n[1] == pytest.approx(146.0, abs=1.0)  # the figure for the right wheel


def test_loads_accelerating_and_braking_straight_match_pybullet(plant) -> None:
    g = GroundParams()
    acc = _drive(plant, [(0.4, 0.0, 0.0), (0.4, (30.0, 30.0))])
    ax, _, _ = _check(acc[-40:], g, tol=8.0)
    assert ax > 1.0
    # Braking moves less load onto the driven wheels than the quasi-static model says
    # (the caster keeps ~12 N more at -1.6 m/s^2: pitch transfers as if h were 0.33 m):
    # the measured wheel loads lie between the model without braking credit (what the
    # controller and planner use) and the model with it.
    brake = _drive(plant, [(2.0, 1.5, 0.0), (0.5, (-12.0, -12.0))])
    (ax, ay), n = _mean_state(brake[-50:])
    assert ax < -1.0
    no_credit = wheel_loads(ax, ay, TABLE_I_INERTIA, g, braking_credit=False)
    credit = wheel_loads(ax, ay, TABLE_I_INERTIA, g)
    driven = n[0] + n[1]
    assert no_credit[0] + no_credit[1] - 2.0 <= driven <= credit[0] + credit[1] + 2.0


@pytest.mark.parametrize("v, w", [(1.0, -0.5), (1.5, -1.0), (1.2, 0.9)])
def test_loads_turning_match_pybullet(plant, v: float, w: float) -> None:
    rec = _drive(plant, [(5.0, v, w)])
    _, ay, _ = _check(rec[-200:], GroundParams(), tol=6.0)
    assert abs(ay) > 0.4


def test_effective_com_height_calibrated_from_pybullet(plant) -> None:
    """The roll moment balance y_1 N_1 + y_2 N_2 = m (y_o g - h a_y), solved for h with
    PyBullet's loads in steady turns of |a_y| >= 1 m/s^2, gives the default
    GroundParams.com_height (the geometric COM is 0.34 m high). Slower turns carry too
    little load transfer to resolve h against the caster's swivel drag."""
    m, yo, y1, y2 = TABLE_I_INERTIA.m, TABLE_I_INERTIA.y_o, 0.3, -0.3
    hs = []
    for v, w in ((1.4, -1.0), (1.2, -0.9), (1.2, 0.9)):
        (_, ay), n = _mean_state(_drive(plant, [(5.0, v, w)])[-200:])
        assert abs(ay) >= 1.0
        hs.append((m * yo * G - (y1 * n[0] + y2 * n[1])) / (m * ay))
    h_fit = float(np.mean(hs))
    assert h_fit == pytest.approx(GroundParams().com_height, abs=0.015), hs
    assert max(hs) - min(hs) < 0.03, hs
    assert h_fit > 0.36  # more load transfer than the geometric 0.34 m suggests
