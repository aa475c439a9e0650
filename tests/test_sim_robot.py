"""The PyBullet robot: mass properties as PyBullet reports them, dynamics against an
independent Newton-Euler reference, free caster, payload change, obstacle crossing."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pybullet as pb
import pytest
from conftest import pybullet_floor
from scipy.integrate import solve_ivp

from sim.plant import Plant
from sim.robot import PayloadSpec, RobotParams, SimRobot, build_urdf, state_from_raw
from sim.scenario import SimConfig
from sim.world import Obstacle, WorldParams

G = 9.81


@pytest.fixture(scope="module")
def client():
    with pybullet_floor(G) as (cid, _):
        yield cid


def _fresh_robot(cid: int, params: RobotParams, pose=(0.0, 0.0, 0.0)) -> SimRobot:
    for body in range(pb.getNumBodies(physicsClientId=cid) - 1, 0, -1):
        pb.removeBody(pb.getBodyUniqueId(body, physicsClientId=cid), physicsClientId=cid)
    return SimRobot(cid, params, pose)


def _planar_summary_from_pybullet(robot: SimRobot):
    """Total mass, COM in {B} and yaw inertia about the COM, from getDynamicsInfo and
    getLinkState of every link, with {B} located from the joint frames PyBullet reports.
    The inertia is the full 3x3 tensor about the COM (Steiner's theorem in tensor form,
    I + m (|d|^2 E - d d^T)), read at zz: an independent route to what the module's
    planar helper sums."""
    cid = robot.client
    links = robot.link_masses()
    m = sum(q[0] for q in links)
    com = sum(q[0] * q[1] for q in links) / m
    tensor = np.zeros((3, 3))
    for mass, pos, rot, diag in links:
        d = pos - com
        tensor += rot @ np.diag(diag) @ rot.T + mass * (d @ d * np.eye(3) - np.outer(d, d))
    izz = float(tensor[2, 2])
    # {B}: midway between the two wheel joint origins, on the ground.
    wl = np.array(pb.getLinkState(robot.body, robot.wheels[0], physicsClientId=cid)[4])
    wr = np.array(pb.getLinkState(robot.body, robot.wheels[1], physicsClientId=cid)[4])
    mid = 0.5 * (wl + wr)
    x_axis = np.cross(wl - wr, [0, 0, 1])
    x_axis /= np.linalg.norm(x_axis)
    y_axis = (wl - wr) / np.linalg.norm(wl - wr)
    d = com - mid
    return m, (float(d @ x_axis), float(d @ y_axis)), izz, float(np.linalg.norm(wl - wr))


def test_mass_properties_match_table_1_as_pybullet_reports_them(client):
    p = RobotParams()
    robot = _fresh_robot(client, p, pose=(1.0, -2.0, 0.7))
    m, (xo, yo), io, track = _planar_summary_from_pybullet(robot)
    assert m == pytest.approx(70.0, rel=0.01)
    assert xo == pytest.approx(-0.17, rel=0.01)
    assert yo == pytest.approx(0.10, rel=0.01)
    assert io == pytest.approx(21.0, rel=0.01)
    assert track == pytest.approx(0.6, rel=1e-6)
    # The parts the issue names: two 16 kg modules, a 10 kg frame, a 28 kg payload.
    by_name = {}
    for j in range(pb.getNumJoints(robot.body, physicsClientId=client)):
        name = pb.getJointInfo(robot.body, j, physicsClientId=client)[12].decode()
        by_name[name] = pb.getDynamicsInfo(robot.body, j, physicsClientId=client)[0]
    base = pb.getDynamicsInfo(robot.body, -1, physicsClientId=client)[0]
    for side in ("left", "right"):
        assert by_name[f"{side}_housing"] + by_name[f"{side}_wheel"] == pytest.approx(16.0)
    assert base + by_name["caster_fork"] + by_name["caster_wheel"] == pytest.approx(10.0)
    assert by_name["payload"] == pytest.approx(28.0)
    # The payload sits off-centre (that is what moves the COM off the axle's middle).
    assert abs(robot.payload.position[1]) > 0.1


def test_caster_is_two_free_joints_and_wheels_are_unmotored(client):
    robot = _fresh_robot(client, RobotParams())
    kinds = {}
    for j in range(pb.getNumJoints(robot.body, physicsClientId=client)):
        info = pb.getJointInfo(robot.body, j, physicsClientId=client)
        kinds[info[1].decode()] = (info[2], tuple(info[13]))
    assert kinds["caster_swivel"] == (pb.JOINT_REVOLUTE, (0.0, 0.0, 1.0))
    assert kinds["caster_wheel_joint"][0] == pb.JOINT_REVOLUTE
    # No torque and no motor: a wheel given a spin keeps it (in the air: lift the robot).
    pb.resetBasePositionAndOrientation(
        robot.body, (0, 0, 2.0), (0, 0, 0, 1), physicsClientId=client
    )
    pb.resetJointState(robot.body, robot.caster_wheel, 0.0, 5.0, physicsClientId=client)
    pb.resetJointState(robot.body, robot.wheels[0], 0.0, 3.0, physicsClientId=client)
    for _ in range(10):
        pb.stepSimulation(physicsClientId=client)
    assert pb.getJointState(robot.body, robot.caster_wheel, physicsClientId=client)[1] == (
        pytest.approx(5.0, rel=1e-3)
    )
    assert robot.wheel_states()[1][0] == pytest.approx(3.0, rel=1e-3)


def _ne_reference(m, xo, yo, io, iw, r, w, torque, t_end):
    """v(t), omega(t) of the planar robot from Newton-Euler at the COM with a lateral
    no-slip constraint force at {B} and spinning wheels (I_w phi'' = tau - f r)."""

    def rhs(_t, s):
        v, om = s
        # unknowns: v', om', lam, f1, f2
        a = np.zeros((5, 5))
        b = np.zeros(5)
        # m (v' - om' yo - om^2 xo) = f1 + f2
        a[0] = [m, -m * yo, 0, -1, -1]
        b[0] = m * om * om * xo
        # m (om' xo + om v - om^2 yo) = lam
        a[1] = [0, m * xo, -1, 0, 0]
        b[1] = -m * (om * v - om * om * yo)
        # io om' = -(y1 - yo) f1 - (y2 - yo) f2 - xo lam,  y1 = w/2, y2 = -w/2
        a[2] = [0, io, xo, (w / 2 - yo), (-w / 2 - yo)]
        # wheel i: (iw / r) (v' - om' y_i) = tau - f_i r
        a[3] = [iw / r, -iw / r * (w / 2), 0, r, 0]
        b[3] = torque
        a[4] = [iw / r, -iw / r * (-w / 2), 0, 0, r]
        b[4] = torque
        z = np.linalg.solve(a, b)
        return [z[0], z[1]]

    return solve_ivp(rhs, (0, t_end), [0.0, 0.0], rtol=1e-10, atol=1e-12, dense_output=True)


def _run_constant_torque(cid, robot, torque, steps):
    for _ in range(40):  # settle on the floor
        robot.apply_wheel_torques(0.0, 0.0)
        pb.stepSimulation(physicsClientId=cid)
    # Zero the settling drift so the reference starts from rest too.
    pos, orn = pb.getBasePositionAndOrientation(robot.body, physicsClientId=cid)
    pb.resetBaseVelocity(robot.body, (0, 0, 0), (0, 0, 0), physicsClientId=cid)
    for j in range(pb.getNumJoints(robot.body, physicsClientId=cid)):
        pb.resetJointState(
            robot.body,
            j,
            pb.getJointState(robot.body, j, physicsClientId=cid)[0],
            0.0,
            physicsClientId=cid,
        )
    out = []
    for k in range(steps):
        robot.apply_wheel_torques(torque, torque)
        pb.stepSimulation(physicsClientId=cid)
        s = robot.state()
        out.append(((k + 1) * 0.005, s.v, s.omega, s.lateral))
    return np.array(out)


def test_straight_line_acceleration_with_wheel_inertia(client):
    """COM on the x axis: equal wheel torques give pure forward acceleration.

    Power balance: 2 F v = d/dt [ (m v^2 + 2 I_w (v/r)^2) / 2 ]  =>  a = 2 F / (m + 2 I_w / r^2)
    with F = tau / r the drive force per wheel. Tolerance 1 %: the caster's own spin inertia
    (I_c / r_c^2 = 0.3 kg on 74 kg, 0.4 %) is left out of the formula, plus Bullet's contact
    compliance; the wheel inertia term itself is 5.4 % and would be caught.
    """
    p = RobotParams(com_xy=(-0.17, 0.0))
    robot = _fresh_robot(client, p)
    force = 60.0
    torque = force * p.wheel_radius
    res = _run_constant_torque(client, robot, torque, 100)
    iw = pb.getDynamicsInfo(robot.body, robot.wheels[0], physicsClientId=client)[2][1]
    m = sum(q[0] for q in robot.link_masses())
    a_expected = 2 * force / (m + 2 * iw / p.wheel_radius**2)
    t, v = res[:, 0], res[:, 1]
    a_measured = np.polyfit(t, v, 1)[0]
    assert a_measured == pytest.approx(a_expected, rel=0.01)
    # Without the wheel inertia term the prediction would be off by more than 5 %.
    assert abs(a_measured - 2 * force / m) / a_measured > 0.04
    assert np.max(np.abs(res[:, 2])) < 1e-3  # no yaw


def test_offset_com_constant_torque_matches_newton_euler(client):
    """Table I robot (y_o = 0.1): equal torques also yaw it; v(t), omega(t) over 1 s agree
    with the Newton-Euler reference within 2 % of the final values (caster spin and
    swivel inertia, 0.4 %, and the caster's lateral scrub while it swivels, are what
    the reference leaves out)."""
    p = RobotParams()
    robot = _fresh_robot(client, p)
    torque = 50.0 * p.wheel_radius
    res = _run_constant_torque(client, robot, torque, 200)
    iw = pb.getDynamicsInfo(robot.body, robot.wheels[0], physicsClientId=client)[2][1]
    m, (xo, yo), io, w = _planar_summary_from_pybullet(robot)
    ref = _ne_reference(m, xo, yo, io, iw, p.wheel_radius, w, torque, 1.0)
    v_ref, om_ref = ref.sol(res[:, 0])
    assert np.max(np.abs(res[:, 1] - v_ref)) < 0.02 * v_ref[-1]
    assert np.max(np.abs(res[:, 2] - om_ref)) < 0.02 * om_ref[-1]
    assert om_ref[-1] > 0.3  # the coupling is real, not a rounding


def test_payload_shift_moves_com_and_keeps_motion(client):
    p = RobotParams()
    robot = _fresh_robot(client, p)
    for _ in range(40):
        robot.apply_wheel_torques(8.0, 12.0)
        pb.stepSimulation(physicsClientId=client)
    before = robot.state()
    com_before = robot.inertia_in_b().com_xy  # with the caster where it swivelled to
    old = robot.payload
    robot.set_payload(old.shifted(-0.2, -0.1))
    after = robot.state()
    for name in ("x", "y", "heading", "v", "omega", "wheel_speed", "caster_angle"):
        assert getattr(after, name) == pytest.approx(getattr(before, name), abs=1e-9)
    summary = robot.inertia_in_b()
    # First moments: the 28 kg payload moved by (-0.2, -0.1) -> COM by that * 28 / 70.
    assert summary.com_xy[0] - com_before[0] == pytest.approx(-0.2 * 28 / 70, abs=1e-7)
    assert summary.com_xy[1] - com_before[1] == pytest.approx(-0.1 * 28 / 70, abs=1e-7)
    heavier = PayloadSpec(40.0, old.position, tuple(i * 40 / 28 for i in old.inertia), old.size)
    robot.set_payload(heavier)
    assert robot.inertia_in_b().mass == pytest.approx(82.0)


def test_unphysical_rotor_inertia_is_refused():
    with pytest.raises(ValueError):
        RobotParams(rotor_inertia=1e-4)  # 0.04 kg m^2 at the wheel breaks 2 I_side >= I_spin
    assert "<sphere" in build_urdf(RobotParams())


def _drive_at(speed: float, seconds: float, gain: float, max_force: float = 300.0):
    """Speed-controlled straight run at a 10 cm obstacle (no bus: drive state set
    directly), returning (final x, max height of {B})."""
    cfg = SimConfig(world=WorldParams(obstacles=(Obstacle(2.0, 0.0),)), start=(0, 0, 0))
    plant = Plant(cfg, None)
    try:
        for a in plant.axes:
            a.request_state(8, 0.0)
        zmax = 0.0
        for _ in range(int(seconds / cfg.cycle)):
            s = plant.truth
            f_total = max(-2 * max_force, min(2 * max_force, gain * (speed - s.v)))
            turn = 300.0 * (-2.0 * s.heading - s.omega)
            fl, fr = f_total / 2 - turn / 0.6, f_total / 2 + turn / 0.6
            for axis, f in zip(plant.axes, (fl, fr), strict=True):
                axis.input_torque = f * 0.2 / 20 * axis.params.direction
                axis.last_command_time = plant.time
            plant.cycle_lockstep()  # no bus: feedback dropped, no waiting
            zmax = max(zmax, plant.truth.z)
        return plant.truth.x, zmax
    finally:
        plant.close()


def test_obstacle_needs_momentum():
    """Creeping at 0.3 m/s and then pushing with full stall force, the wheels spin at the
    edge (mu = 2.5 x 0.36 = 0.9 at the obstacle < tan(theta) = 1.73); arriving at 1.5 m/s
    (the paper's v_cl for Fig. 8) the robot gets over, caster included.

    Crossing with momentum is marginal by design (the wheel keeps only ~1/4 of its kinetic
    energy in the impact on the edge, the rest must come from traction while it climbs),
    so whether a given speed crosses depends on how the controller pushes after impact:
    this is one deterministic run of a stiff speed loop, not a claim for every gain.
    """
    x_slow, z_slow = _drive_at(0.3, 9.0, gain=3000.0)
    # Wheel resting on the edge: centre sqrt(r^2 - (r - h)^2) = 0.173 m before the face.
    assert x_slow < 2.0 - 0.15 - math.sqrt(0.2**2 - 0.1**2) + 0.005
    assert z_slow < 0.01
    x_fast, z_fast = _drive_at(1.5, 4.0, gain=600.0)
    assert x_fast > 2.0 + 0.15 + 0.65 + 0.15  # caster behind the obstacle too
    assert z_fast > 0.08


def test_slope_pulls_the_idle_robot_downhill():
    cfg = SimConfig(world=WorldParams(slope=math.radians(5.0)))
    plant = Plant(replace(cfg), None)
    try:
        for _ in range(100):
            plant.step_physics()
        s = plant.robot.state()
        # Free-rolling downhill (-x): a = g sin(b) m / (m + 2 I_w/r^2 + ...) > 0.
        assert s.v < -0.5 * 9.81 * math.sin(math.radians(5.0)) * 0.5
    finally:
        plant.close()


def test_static_wheel_loads_match_statics(client):
    """Contact normal forces at rest against the three-point statics of the Table I COM:
    caster N_c = W x_o / x_c, wheels N_l + N_r = W - N_c, (N_l - N_r) w/2 = W y_o.
    (These are also the traction limits mu N: the right wheel carries only ~146 N.)"""
    p = RobotParams()
    robot = _fresh_robot(client, p)
    for _ in range(200):
        pb.stepSimulation(physicsClientId=client)
    loads = []
    for link in (robot.wheels[0], robot.wheels[1], robot.caster_wheel):
        cps = pb.getContactPoints(robot.body, linkIndexA=link, physicsClientId=client)
        loads.append(sum(c[9] for c in cps))
    w = 70.0 * G
    x_contact = p.caster.x - p.caster.trail
    n_c = w * -0.17 / x_contact
    diff = w * 0.10 / (p.track / 2)
    n_l = (w - n_c + diff) / 2
    n_r = (w - n_c - diff) / 2
    assert loads == pytest.approx([n_l, n_r, n_c], rel=0.01)


def test_free_caster_swings_round_to_trail_its_swivel():
    plant = Plant(SimConfig(), None)
    try:
        pb.resetJointState(
            plant.robot.body, plant.robot.swivel, math.pi / 2, 0.0, physicsClientId=plant.client
        )
        for a in plant.axes:
            a.request_state(8, 0.0)
        plant.axes[0].input_torque = 0.5  # 50 N forward on each wheel
        plant.axes[1].input_torque = -0.5
        assert abs(plant.robot.state().caster_angle - math.pi / 2) < 1e-9
        for _ in range(300):
            for a in plant.axes:
                a.last_command_time = plant.time
            plant.step_physics()
        s = plant.robot.state()
        # The (offset-COM) robot is turning; a free caster trails its swivel point, whose
        # velocity in {B} is (v, omega x_swivel).
        swivel_x = plant.config.robot.caster.x
        assert abs(s.omega) > 0.3
        assert s.caster_angle == pytest.approx(math.atan2(s.omega * swivel_x, s.v), abs=0.05)
    finally:
        plant.close()


def test_plant_truth_matches_the_body_state_of_its_capture():
    # The truth snapshot takes state_fields without a BodyState (a cycle's hot path): it
    # must agree field by field with the general state_from_raw of the same raw state.
    from diffbot_hw.protocol.enums import AxisState

    with Plant(SimConfig(), None) as plant:
        for axis, torque in zip(plant.axes, (0.4, -0.1), strict=True):
            axis.request_state(AxisState.CLOSED_LOOP_CONTROL, 0.0)
            axis.input_torque = torque
        for _ in range(30):
            plant.cycle_lockstep()
        truth = plant.truth
        body = state_from_raw(plant._truth_cache[0][1])
    assert truth.omega != 0.0 and truth.v != 0.0  # moving and turning: nothing trivially 0
    for name in ("x", "y", "heading", "v", "omega", "lateral", "wheel_speed", "caster_angle", "z"):
        assert getattr(truth, name) == getattr(body, name), name
