"""The paper's robot (section IV.A, Table I) as a generated URDF with explicit inertials.

Bodies: a 10 kg frame (chassis cuboid plus a free-swivelling rear caster), two 16 kg wheel
modules (a housing fixed to the frame, holding the motor and gearbox, and the rotating
wheel), and a 28 kg payload placed so that the whole robot has Table I's m = 70 kg,
centre of mass (x_o, y_o) = (-0.17, 0.10) m in {B} and I_o = 21 kg m^2 about the vertical
axis through that centre of mass. The payload's position and yaw inertia are *solved*
from those targets (`solve_payload`), not typed in.

{B} is the URDF root link's frame: below the middle of the wheel axle on the ground (the
planar pose is the axle middle's), x forward, y left, z up; heights are above the ground.

Wheel joints are "continuous" about +y, so that a positive joint angle is forward rolling
on both sides; motor direction signs live in the drive emulator (sim/drive.py).

Rotor inertia is neglected by default (`rotor_inertia = 0`), as the paper neglects the
wheels' own. Reflected through the gearbox it would add J_r N^2 to the wheel's spin
inertia only, and a single axisymmetric link can carry that only while it keeps the
triangle inequality (2 I_side >= I_spin); `RobotParams` refuses larger values rather
than silently distorting the wheel's yaw inertia.

Collision shapes: the driven wheels and the caster wheel (spheres, see `_wheel`) only.
The frame rides 0.31 m above the floor, clear of 10 cm obstacles even when a climb
pitches it by ~9 deg; housings, fork and payload are inside or above it. Leaving the frame
without a collision shape halves the cost of a physics step; a robot that tips over is
outside this plant's envelope (it would sink through the floor: watch GroundTruth.z).

Obstacle crossing (paper Fig. 8, 10 cm cuboids). A driven wheel of radius r touching a
step edge of height h < r pivots about the edge; the contact normal passes through the
axle at angle theta from vertical with sin(theta) = sqrt(2 r h - h^2) / r. Quasi-static
balance of the wheel (weight W on the axle, normal N and tangential traction F_t at the
edge, no horizontal push from the chassis because both driven wheels meet the step
together) gives F_t = N tan(theta), so climbing needs friction mu >= tan(theta). With
r = 0.2 m and h = 0.1 m, tan(theta) = 0.173 / 0.1 = 1.73, above the mu = 0.9 at the
obstacle's edge (the tyre's 2.5 times the cuboid's 0.36, WorldParams.obstacle_friction):
the driven wheels, which meet the step first, cannot creep over the
obstacle; they need kinetic energy (70 kg at 1.5 m/s carries 79 J against m g h = 69 J
for lifting the whole robot 10 cm). The caster (radius 0.15 m, undriven so its edge force
points through its axle) then needs a horizontal push W_c tan(theta_c) = 2.8 W_c, about
510 N at its static load.

Wheel friction. mu = 2.5 is far more grip than rubber on concrete (about 0.9): a
stand-in for a robot whose traction exceeds its motors, as the paper's torque-limited robot
is. With the COM 0.10 m left of centre the right wheel carries only 146 N at rest, and
less when the load shifts to the outer wheel in a turn (about 65 N at 1.4 m/s^2). At
mu = 0.9 it slipped above 131 N, far below setup A's 300 N stall, and a slipping wheel's
encoder feeds the UKF accelerations the rigid body never had: measured, the closed loop
then oscillates at the Nyquist rate and spins out on the first lobe. At mu = 1.7 about
one two-process run in three still slipped there (forces of 140-180 N with the load
transfer); at 2.5 the right wheel holds 200 N even in the turn and eleven runs in a row
stayed on the path.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field, replace

import numpy as np

__all__ = [
    "BodyState",
    "SimRobot",
    "state_fields",
    "state_from_raw",
    "CasterParams",
    "InertiaSummary",
    "PayloadSpec",
    "RobotParams",
    "aggregate_inertia",
    "build_urdf",
    "fixed_parts",
    "solve_payload",
    "write_urdf",
]


@dataclass(frozen=True)
class CasterParams:
    """Free-swivelling rear caster (part of the 10 kg frame).

    x: swivel axis position along {B}'s x [m]; trail: horizontal distance from the swivel
    axis back to the caster wheel axle [m]; radius/width of the caster wheel [m];
    fork_mass/wheel_mass [kg]; swivel_damping [N m s/rad] of the swivel bearing.
    """

    x: float = -0.65
    trail: float = 0.05
    radius: float = 0.15
    width: float = 0.05
    fork_mass: float = 0.4
    wheel_mass: float = 0.6
    swivel_damping: float = 0.0


@dataclass(frozen=True)
class PayloadSpec:
    """A rigid payload fixed to the frame: mass [kg], centre of mass (x, y, z) in {B} [m],
    principal inertia (ixx, iyy, izz) about that centre [kg m^2], and the box drawn for it."""

    mass: float
    position: tuple[float, float, float]
    inertia: tuple[float, float, float]
    size: tuple[float, float, float]

    def shifted(self, dx: float, dy: float) -> PayloadSpec:
        """The same payload moved by (dx, dy) in {B} (the paper's changing payload)."""
        x, y, z = self.position
        return replace(self, position=(x + dx, y + dy, z))


@dataclass(frozen=True)
class RobotParams:
    """Geometry and mass targets of the robot. Lengths in m, masses in kg.

    Defaults reproduce Table I; wheel radius 0.2 m and track 0.6 m are the project's
    shared facts (DESIGN.md). wheel_friction is the Coulomb coefficient wheel-ground
    (a high-grip tyre, see the module docstring), used for the driven wheels and the caster.
    """

    wheel_radius: float = 0.2
    track: float = 0.6
    gear_ratio: float = 20.0
    rotor_inertia: float = 0.0  # kg m^2 at the motor shaft, reflected as J N^2 (see module doc)
    total_mass: float = 70.0
    com_xy: tuple[float, float] = (-0.17, 0.10)
    inertia_com: float = 21.0  # I_o about the vertical axis through the COM
    wheel_module_mass: float = 16.0
    wheel_mass: float = 4.0  # rotating part of each module
    wheel_width: float = 0.08
    housing_y: float = 0.21  # |y| of each module housing's centre
    housing_size: tuple[float, float, float] = (0.16, 0.12, 0.16)
    frame_mass: float = 10.0  # chassis + caster
    frame_center: tuple[float, float, float] = (-0.30, 0.0, 0.35)
    frame_size: tuple[float, float, float] = (0.90, 0.40, 0.08)
    payload_mass: float = 28.0
    payload_z: float = 0.50
    payload_section: tuple[float, float] = (0.30, 0.10)  # width (y), height (z) of the load
    wheel_friction: float = 2.5
    caster: CasterParams = field(default_factory=CasterParams)

    def __post_init__(self) -> None:
        ixx, _, _ = _cyl_y_inertia(self.wheel_mass, self.wheel_radius, self.wheel_width)
        if 2.0 * ixx < self.wheel_spin_inertia:
            raise ValueError(
                f"rotor_inertia {self.rotor_inertia} makes the wheel's spin inertia "
                f"{self.wheel_spin_inertia:.4f} kg m^2 unphysical for one link (> 2 x {ixx:.4f})"
            )

    @property
    def chassis_mass(self) -> float:
        return self.frame_mass - self.caster.fork_mass - self.caster.wheel_mass

    @property
    def housing_mass(self) -> float:
        return self.wheel_module_mass - self.wheel_mass

    @property
    def wheel_spin_inertia(self) -> float:
        """Spin inertia of one driven wheel incl. reflected rotor [kg m^2]."""
        r = self.wheel_radius
        return 0.5 * self.wheel_mass * r * r + self.rotor_inertia * self.gear_ratio**2

    @property
    def caster_swivel_z(self) -> float:
        return self.frame_center[2] - 0.5 * self.frame_size[2]


def _box_inertia(m: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (m * (sy**2 + sz**2) / 12, m * (sx**2 + sz**2) / 12, m * (sx**2 + sy**2) / 12)


def _cyl_y_inertia(m: float, r: float, w: float) -> tuple[float, float, float]:
    """Solid cylinder with its axis along y."""
    side = m * (3 * r * r + w * w) / 12
    return (side, 0.5 * m * r * r, side)


@dataclass(frozen=True)
class _Part:
    name: str
    mass: float
    com: tuple[float, float, float]  # in {B}, nominal configuration (caster trailing)
    inertia: tuple[float, float, float]  # principal, axes parallel to {B}


def fixed_parts(p: RobotParams) -> list[_Part]:
    """Every mass of the robot except the payload, in the nominal configuration."""
    r = p.wheel_radius
    c = p.caster
    parts = [
        _Part(
            "chassis", p.chassis_mass, p.frame_center, _box_inertia(p.chassis_mass, *p.frame_size)
        ),
    ]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        parts.append(
            _Part(
                f"{side}_housing",
                p.housing_mass,
                (0.0, sign * p.housing_y, r),
                _box_inertia(p.housing_mass, *p.housing_size),
            )
        )
        ixx, _, izz = _cyl_y_inertia(p.wheel_mass, r, p.wheel_width)
        parts.append(
            _Part(
                f"{side}_wheel",
                p.wheel_mass,
                (0.0, sign * p.track / 2, r),
                (ixx, p.wheel_spin_inertia, izz),
            )
        )
    zs = p.caster_swivel_z
    fork_len = zs - c.radius
    parts.append(
        _Part(
            "caster_fork",
            c.fork_mass,
            (c.x - 0.5 * c.trail, 0.0, zs - 0.5 * fork_len),
            _box_inertia(c.fork_mass, c.trail + 0.04, c.width + 0.03, fork_len),
        )
    )
    parts.append(
        _Part(
            "caster_wheel",
            c.wheel_mass,
            (c.x - c.trail, 0.0, c.radius),
            _cyl_y_inertia(c.wheel_mass, c.radius, c.width),
        )
    )
    return parts


def solve_payload(p: RobotParams) -> PayloadSpec:
    """Payload position and inertia that make the whole robot match the Table I targets.

    Mass balance fixes the payload mass (m - sum of the others), the first moment fixes its
    (x, y), and the parallel-axis theorem fixes its own yaw inertia:
    I_p = I_o - sum_i (I_zz,i + m_i d_i^2) - m_p d_p^2. The load is drawn as a beam of the
    given section whose length L makes m_p (L^2 + b^2) / 12 = I_p.
    """
    parts = fixed_parts(p)
    m_rest = sum(q.mass for q in parts)
    m_p = p.total_mass - m_rest
    if abs(m_p - p.payload_mass) > 1e-9:
        raise ValueError(
            f"masses do not add up: payload would be {m_p:.3f} kg, not {p.payload_mass}"
        )
    cx, cy = p.com_xy
    px = (p.total_mass * cx - sum(q.mass * q.com[0] for q in parts)) / m_p
    py = (p.total_mass * cy - sum(q.mass * q.com[1] for q in parts)) / m_p
    i_rest = sum(
        q.inertia[2] + q.mass * ((q.com[0] - cx) ** 2 + (q.com[1] - cy) ** 2) for q in parts
    )
    i_p = p.inertia_com - i_rest - m_p * ((px - cx) ** 2 + (py - cy) ** 2)
    b, h = p.payload_section
    length_sq = 12.0 * i_p / m_p - b * b
    if length_sq <= 0:
        raise ValueError(
            f"I_o = {p.inertia_com} too small for these parts (payload I_zz {i_p:.3f})"
        )
    length = math.sqrt(length_sq)
    inertia = (m_p * (b * b + h * h) / 12, m_p * (length**2 + h * h) / 12, i_p)
    return PayloadSpec(m_p, (px, py, p.payload_z), inertia, (length, b, h))


def _inertial(
    mass: float, xyz: tuple[float, float, float], inertia: tuple[float, float, float]
) -> str:
    ixx, iyy, izz = inertia
    return (
        f'<inertial><origin xyz="{xyz[0]:.9g} {xyz[1]:.9g} {xyz[2]:.9g}" rpy="0 0 0"/>'
        f'<mass value="{mass:.9g}"/>'
        f'<inertia ixx="{ixx:.9g}" ixy="0" ixz="0" iyy="{iyy:.9g}" iyz="0" izz="{izz:.9g}"/>'
        "</inertial>"
    )


def _material(color: str) -> str:
    return f'<material name="{color}"><color rgba="{_COLORS[color]}"/></material>'


def _origin(xyz: tuple[float, float, float]) -> str:
    return f'<origin xyz="{xyz[0]:.9g} {xyz[1]:.9g} {xyz[2]:.9g}"/>'


def _box(
    xyz: tuple[float, float, float], size: tuple[float, float, float], color: str, collide: bool
) -> str:
    geom = f'<geometry><box size="{size[0]:.9g} {size[1]:.9g} {size[2]:.9g}"/></geometry>'
    org = f'<origin xyz="{xyz[0]:.9g} {xyz[1]:.9g} {xyz[2]:.9g}" rpy="0 0 0"/>'
    out = f"<visual>{org}{geom}{_material(color)}</visual>"
    if collide:
        out += f"<collision>{org}{geom}</collision>"
    return out


def _wheel(radius: float, width: float, color: str) -> str:
    """A wheel drawn as a cylinder that collides as a sphere of the same radius.

    Bullet's cylinder-plane manifold rocks between the rim's edge points, which shows up
    as spurious longitudinal slip; the sphere gives one contact at the tyre's centre line,
    and meets a cuboid's edge at the same point as the cylinder does when driving square
    onto it.
    """
    org = f'<origin xyz="0 0 0" rpy="{math.pi / 2:.9g} 0 0"/>'
    geom = f'<geometry><cylinder radius="{radius:.9g}" length="{width:.9g}"/></geometry>'
    ball = f'<geometry><sphere radius="{radius:.9g}"/></geometry>'
    return (
        f"<visual>{org}{geom}{_material(color)}</visual>"
        f'<collision><origin xyz="0 0 0"/>{ball}</collision>'
    )


_COLORS = {
    "frame": "0.55 0.6 0.65 1",
    "housing": "0.3 0.3 0.35 1",
    "tyre": "0.08 0.08 0.08 1",
    "payload": "0.85 0.55 0.15 1",
    "fork": "0.7 0.7 0.7 1",
}


def build_urdf(p: RobotParams, payload: PayloadSpec | None = None) -> str:
    """URDF text of the robot; the payload defaults to `solve_payload(p)`."""
    pl = payload or solve_payload(p)
    parts = {q.name: q for q in fixed_parts(p)}
    ch = parts["chassis"]
    links = [
        # The root link is {B}; the chassis's inertial sits at the frame's centre.
        '<link name="base">'
        + _inertial(ch.mass, ch.com, ch.inertia)
        + _box(p.frame_center, p.frame_size, "frame", collide=False)
        + "</link>"
    ]
    joints = []
    r = p.wheel_radius
    for side in ("left", "right"):
        hs = parts[f"{side}_housing"]
        wh = parts[f"{side}_wheel"]
        links.append(
            f'<link name="{side}_housing">'
            + _inertial(hs.mass, (0, 0, 0), hs.inertia)
            + _box((0, 0, 0), p.housing_size, "housing", collide=False)
            + "</link>"
        )
        joints.append(
            f'<joint name="{side}_housing_mount" type="fixed"><parent link="base"/>'
            f'<child link="{side}_housing"/>{_origin(hs.com)}'
            "</joint>"
        )
        links.append(
            f'<link name="{side}_wheel">'
            + _inertial(wh.mass, (0, 0, 0), wh.inertia)
            + _wheel(r, p.wheel_width, "tyre")
            + "</link>"
        )
        joints.append(
            f'<joint name="{side}_wheel_joint" type="continuous"><parent link="base"/>'
            f'<child link="{side}_wheel"/>{_origin(wh.com)}'
            '<axis xyz="0 1 0"/><dynamics damping="0" friction="0"/></joint>'
        )
    c = p.caster
    zs = p.caster_swivel_z
    fork = parts["caster_fork"]
    cw = parts["caster_wheel"]
    fork_size = (c.trail + 0.04, c.width + 0.03, zs - c.radius)
    fork_com = (fork.com[0] - c.x, 0.0, fork.com[2] - zs)
    links.append(
        '<link name="caster_fork">'
        + _inertial(fork.mass, fork_com, fork.inertia)
        + _box(fork_com, fork_size, "fork", collide=False)
        + "</link>"
    )
    joints.append(
        '<joint name="caster_swivel" type="continuous"><parent link="base"/>'
        f'<child link="caster_fork"/><origin xyz="{c.x:.9g} 0 {zs:.9g}"/><axis xyz="0 0 1"/>'
        f'<dynamics damping="{c.swivel_damping:.9g}" friction="0"/></joint>'
    )
    links.append(
        '<link name="caster_wheel">'
        + _inertial(cw.mass, (0, 0, 0), cw.inertia)
        + _wheel(c.radius, c.width, "tyre")
        + "</link>"
    )
    joints.append(
        '<joint name="caster_wheel_joint" type="continuous"><parent link="caster_fork"/>'
        f'<child link="caster_wheel"/><origin xyz="{-c.trail:.9g} 0 {c.radius - zs:.9g}"/>'
        '<axis xyz="0 1 0"/><dynamics damping="0" friction="0"/></joint>'
    )
    links.append(
        '<link name="payload">'
        + _inertial(pl.mass, (0, 0, 0), pl.inertia)
        + _box((0, 0, 0), pl.size, "payload", collide=False)
        + "</link>"
    )
    joints.append(
        '<joint name="payload_mount" type="fixed"><parent link="base"/><child link="payload"/>'
        f'<origin xyz="{pl.position[0]:.9g} {pl.position[1]:.9g} {pl.position[2]:.9g}"/></joint>'
    )
    return '<?xml version="1.0"?>\n<robot name="diffbot">' + "".join(links + joints) + "</robot>\n"


def write_urdf(
    p: RobotParams, payload: PayloadSpec | None = None, directory: str | None = None
) -> str:
    """Write the URDF to a fresh file (PyBullet loads URDFs from files) and return its path."""
    fd, path = tempfile.mkstemp(prefix="diffbot_", suffix=".urdf", dir=directory)
    with os.fdopen(fd, "w") as f:
        f.write(build_urdf(p, payload))
    return path


@dataclass(frozen=True)
class InertiaSummary:
    """Planar mass properties of a set of rigid links: total mass [kg], COM (x, y) [m] in
    the frame the links were given in, yaw inertia about the vertical through the COM."""

    mass: float
    com_xy: tuple[float, float]
    inertia_com: float


def aggregate_inertia(
    links: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]],
) -> InertiaSummary:
    """Combine links given as (mass, com position (3,), rotation of the inertial frame
    (3, 3), principal inertia (3,)) into one planar summary (parallel-axis theorem)."""
    m = sum(q[0] for q in links)
    com = sum(q[0] * q[1] for q in links) / m
    izz = 0.0
    for mass, pos, rot, diag in links:
        inertia = rot @ np.diag(diag) @ rot.T
        d = pos - com
        izz += inertia[2, 2] + mass * (d[0] ** 2 + d[1] ** 2)
    return InertiaSummary(float(m), (float(com[0]), float(com[1])), float(izz))


@dataclass(frozen=True)
class BodyState:
    """Ground truth of the robot, read from PyBullet without the bus.

    x, y [m], heading [rad] of {B} in the world; v [m/s] forward speed of {B} along its x;
    omega [rad/s] yaw rate; lateral [m/s] sideways speed of {B} (wheel slip, ideally 0);
    wheel_angle/wheel_speed (left, right) [rad], [rad/s], positive = forward rolling;
    caster_angle [rad] of the swivel (0 = trailing straight behind); z [m] of {B}.
    """

    x: float
    y: float
    heading: float
    v: float
    omega: float
    lateral: float
    wheel_angle: tuple[float, float]
    wheel_speed: tuple[float, float]
    caster_angle: float
    z: float


class SimRobot:
    """The robot loaded into one PyBullet client (ids, not a global connection).

    pose: (x, y, heading) of {B} on the ground at load time. The default joint motors
    of every joint are disabled (VELOCITY_CONTROL with zero force), so the wheels are
    driven only by `apply_wheel_torques` and the caster swivels and rolls freely.
    """

    def __init__(
        self,
        client: int,
        params: RobotParams,
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        payload: PayloadSpec | None = None,
        urdf_dir: str | None = None,
    ) -> None:
        import pybullet as pb

        self._pb = pb
        self.client = client
        self.params = params
        self.payload = payload or solve_payload(params)
        self._urdf_dir = urdf_dir
        x, y, heading = pose
        self.body = self._load((x, y, 0.0), pb.getQuaternionFromEuler((0, 0, heading)))

    def _load(self, pos: tuple[float, float, float], orn) -> int:
        pb = self._pb
        path = write_urdf(self.params, self.payload, self._urdf_dir)
        try:
            body = pb.loadURDF(
                path,
                basePosition=pos,
                baseOrientation=orn,
                flags=pb.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=self.client,
            )
        finally:
            os.unlink(path)
        names = {}
        for j in range(pb.getNumJoints(body, physicsClientId=self.client)):
            info = pb.getJointInfo(body, j, physicsClientId=self.client)
            names[info[1].decode()] = j
            names[info[12].decode()] = j  # link names map to the same index
        self.joint = names
        self.wheels = (names["left_wheel_joint"], names["right_wheel_joint"])
        self.swivel = names["caster_swivel"]
        self.caster_wheel = names["caster_wheel_joint"]
        free = [self.wheels[0], self.wheels[1], self.swivel, self.caster_wheel]
        pb.setJointMotorControlArray(
            body, free, pb.VELOCITY_CONTROL, forces=[0.0] * 4, physicsClientId=self.client
        )
        # PyBullet's default 0.04 linear/angular damping would be an unmodelled drag.
        for link in range(-1, pb.getNumJoints(body, physicsClientId=self.client)):
            pb.changeDynamics(
                body,
                link,
                linearDamping=0.0,
                angularDamping=0.0,
                jointDamping=0.0,
                physicsClientId=self.client,
            )
        mu = self.params.wheel_friction
        for link in (self.wheels[0], self.wheels[1], self.caster_wheel):
            pb.changeDynamics(
                body,
                link,
                lateralFriction=mu,
                rollingFriction=0.0,
                spinningFriction=0.0,
                physicsClientId=self.client,
            )
        self._base_offset = np.array(
            pb.getDynamicsInfo(body, -1, physicsClientId=self.client)[3], dtype=float
        )
        self._base_offset_t = tuple(float(c) for c in self._base_offset)
        self._read_joints = [self.wheels[0], self.wheels[1], self.swivel]
        return body

    def apply_wheel_torques(self, left: float, right: float) -> None:
        """Torques [N m] about the wheel axles, positive = forward; valid for one step."""
        self._pb.setJointMotorControlArray(
            self.body,
            self.wheels,
            self._pb.TORQUE_CONTROL,
            forces=[left, right],
            physicsClientId=self.client,
        )

    def joint_states(self) -> tuple:
        """PyBullet's states of the wheels and the swivel (raw_state's third part): one
        query serves a physics step's wheel read-out and the cycle's raw state."""
        return self._pb.getJointStates(self.body, self._read_joints, physicsClientId=self.client)

    def wheel_states(
        self, joints: tuple | None = None
    ) -> tuple[tuple[float, float], tuple[float, float]]:
        """((angle_l, angle_r) [rad], (speed_l, speed_r) [rad/s]), positive = forward; from
        `joints` (joint_states() taken since the last step) where given."""
        s = self.joint_states() if joints is None else joints
        return (s[0][0], s[1][0]), (s[0][1], s[1][1])

    def _frame_b(self) -> tuple[np.ndarray, np.ndarray]:
        pb = self._pb
        pos, orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        rot = np.array(pb.getMatrixFromQuaternion(orn), dtype=float).reshape(3, 3)
        return np.asarray(pos) - rot @ self._base_offset, rot

    def raw_state(self, joints: tuple | None = None) -> tuple:
        """What PyBullet reports, untouched: (base COM pose, base velocity, joint states of
        the wheels and swivel, the base's COM offset); `joints`: joint_states() taken since
        the last step, where the caller has it (a query less). Cheap to take every cycle;
        `state_from_raw` turns it into a BodyState later, on any thread."""
        pb = self._pb
        cid = self.client
        return (
            pb.getBasePositionAndOrientation(self.body, physicsClientId=cid),
            pb.getBaseVelocity(self.body, physicsClientId=cid),
            self.joint_states() if joints is None else joints,
            self._base_offset_t,
        )

    def state(self) -> BodyState:
        """Ground truth of {B} now (see BodyState)."""
        return state_from_raw(self.raw_state())

    def link_masses(self) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
        """(mass, COM world position, inertial-frame rotation, principal inertia) per link,
        as PyBullet reports them (getDynamicsInfo, getLinkState)."""
        pb = self._pb
        out = []
        for link in range(-1, pb.getNumJoints(self.body, physicsClientId=self.client)):
            info = pb.getDynamicsInfo(self.body, link, physicsClientId=self.client)
            if link == -1:
                pos, orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
            else:
                ls = pb.getLinkState(
                    self.body, link, computeForwardKinematics=True, physicsClientId=self.client
                )
                pos, orn = ls[0], ls[1]
            rot = np.array(pb.getMatrixFromQuaternion(orn), dtype=float).reshape(3, 3)
            out.append(
                (info[0], np.asarray(pos, dtype=float), rot, np.asarray(info[2], dtype=float))
            )
        return out

    def inertia_in_b(self) -> InertiaSummary:
        """Aggregate mass properties of all links, COM expressed in {B} (planar)."""
        pos_b, rot = self._frame_b()
        local = [
            (m, rot.T @ (pos - pos_b), rot.T @ r, diag) for m, pos, r, diag in self.link_masses()
        ]
        return aggregate_inertia(local)

    def set_payload(self, payload: PayloadSpec) -> None:
        """Replace the payload during a run: the body is re-created with the new fixed
        payload link, carrying over pose, velocities and joint states exactly."""
        pb = self._pb
        cid = self.client
        com_pos, orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        lin, ang = pb.getBaseVelocity(self.body, physicsClientId=cid)
        joints = list(
            self.joint[n]
            for n in (
                "left_wheel_joint",
                "right_wheel_joint",
                "caster_swivel",
                "caster_wheel_joint",
            )
        )
        js = pb.getJointStates(self.body, joints, physicsClientId=cid)
        pos_b, _ = self._frame_b()
        pb.removeBody(self.body, physicsClientId=cid)
        self.payload = payload
        self.body = self._load(tuple(pos_b), orn)
        pb.resetBasePositionAndOrientation(self.body, com_pos, orn, physicsClientId=cid)
        pb.resetBaseVelocity(self.body, lin, ang, physicsClientId=cid)
        for j, s in zip(joints, js, strict=True):
            pb.resetJointState(self.body, j, s[0], s[1], physicsClientId=cid)


def state_from_raw(raw: tuple) -> BodyState:
    """BodyState from `SimRobot.raw_state()`."""
    return BodyState(*state_fields(raw))


def state_fields(raw: tuple) -> tuple:
    """BodyState's fields, in its order, from `SimRobot.raw_state()`: the plant's truth
    snapshot takes them without building the BodyState. Plain float arithmetic: this runs
    every control cycle and numpy's per-call overhead would dominate it."""
    ((cx, cy, cz), (qx, qy, qz, qw)), ((vx, vy, vz), (wx, wy, wz)), js, offset = raw
    # Rotation matrix of the base from its quaternion (columns: body x, y, z in world).
    r00 = 1 - 2 * (qy * qy + qz * qz)
    r10 = 2 * (qx * qy + qz * qw)
    r20 = 2 * (qx * qz - qy * qw)
    r01 = 2 * (qx * qy - qz * qw)
    r11 = 1 - 2 * (qx * qx + qz * qz)
    r21 = 2 * (qy * qz + qx * qw)
    r02 = 2 * (qx * qz + qy * qw)
    r12 = 2 * (qy * qz - qx * qw)
    r22 = 1 - 2 * (qx * qx + qy * qy)
    ox, oy, oz = offset
    # {B} = COM - R * (COM offset in the base link frame).
    dx = -(r00 * ox + r01 * oy + r02 * oz)
    dy = -(r10 * ox + r11 * oy + r12 * oz)
    dz = -(r20 * ox + r21 * oy + r22 * oz)
    # v_B = v_COM + w x (p_B - p_COM).
    ux = vx + wy * dz - wz * dy
    uy = vy + wz * dx - wx * dz
    uz = vz + wx * dy - wy * dx
    swivel = js[2][0]
    return (
        cx + dx,  # x
        cy + dy,  # y
        math.atan2(r10, r00),  # heading
        r00 * ux + r10 * uy + r20 * uz,  # v
        r02 * wx + r12 * wy + r22 * wz,  # omega
        r01 * ux + r11 * uy + r21 * uz,  # lateral
        (js[0][0], js[1][0]),  # wheel_angle
        (js[0][1], js[1][1]),  # wheel_speed
        math.atan2(math.sin(swivel), math.cos(swivel)),  # caster_angle
        cz + dz,  # z
    )
