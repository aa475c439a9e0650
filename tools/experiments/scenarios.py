"""The experiment scenarios of issue 7 and one lockstep run of each over the bus.

Every run is the unchanged daemon (:class:`diffbot_hw.daemon.Daemon`) against the PyBullet
plant (:class:`sim.plant.Plant`) on an in-process python-can ``virtual`` channel, the plant
stepping in lockstep with the daemon's torque commands. The daemon's pose comes from the
plant's ground truth by default (``pose = "truth"``, an ideal localisation as in the
paper's V-REP runs; wheel odometry drifts by ~0.02 rad per lap on this plant) or from its
own odometry (``pose = "odometry"``). The truth is always logged in the telemetry's
``true_*`` columns.

Scenarios (Section IV; "B" means stall force 150 N on the plant's true motors *and* in the
daemon's torque model, v_B,cl = 1.5 + 0.5 cos t):

===================  =========================================================================
``A``, ``B``         Table I setups, five laps, inertia estimate corrupted per lap (IV.A);
                     ``B`` with the speed planner and the traction window (issue 10)
``B_paper``          setup B with the paper-literal controller (motor-only window, no plan)
``fastest``          setup B's motors, true estimate, request 6 m/s: the planner decides
``fastest_slippery`` the same on a floor with tyre mu 0.8 (plant and controller told)
``obstacles``        setup A, v_B,cl = 1.5 constant, fixed 10 cm cuboids across the path
``obstacles_5cm``    the same with 5 cm cuboids (on this plant 10 cm stop both controllers)
``no_env``           setup B, ``estimate_environment = false``, the second lap's estimate
                     (``corrupted(1)``) held for every lap (Fig. 8 middle)
``B_lap2``           the control for ``no_env``: setup B with ``corrupted(1)`` held, full
                     controller
``no_feasibility``   setup B, ``feasibility = false`` (Fig. 8 right)
``ukf_paper``        setup B, the paper's literal UKF measurement model
``A_stadium``        setup A with the planner on a closed stadium (straights meeting arcs:
                     curvature jumps); ``A_hook`` the same on an open hook
``payload_shift``    setup A speed and motors, true inertia estimate, the 28 kg payload
                     moved by (+0.2, -0.2) m and made 38 kg at t = 12 s
``A_no_imu``,        the same without the daemon's [imu] (wheel odometry, encoder yaw rate;
``B_no_imu``         the plant still carries its IMU)
``*_odometry``       A or B on the daemon's own pose (odometry + gyro); ``*_odometry_no_imu``
                     on wheel odometry alone: the gain of the IMU (issue 11)
``pp_*``             the pure-pursuit baseline on the same plant and bus (A, B, obstacles,
                     obstacles_5cm, payload_shift) as people run it: wheel speeds to the
                     drives' velocity mode (their vel_gain 1.0, vel_integrator_gain 5.0
                     from ``[axes.*]``, set at arming)
``pp_A_pi``,         the same baseline with the per-wheel PI in the daemon sending forces
``pp_B_pi``          (``drive_velocity = false``, the comparison of issue 7)
``pp_B_soft``        ``pp_B_pi`` with the soft gains of the PyBullet search
===================  =========================================================================
"""

from __future__ import annotations

import json
import math
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can

from controller.spatial import TABLE_I_INERTIA, Inertia, corrupted
from diffbot_hw.config import parse_config
from diffbot_hw.daemon import Daemon
from sim.drive import DriveParams
from sim.faults import FaultConfig, PayloadShift
from sim.plant import Plant
from sim.robot import RobotParams
from sim.scenario import SimConfig
from sim.world import Obstacle, WorldParams, load_path_points, obstacles_on_path
from tools.experiments.contact import ContactProbe

ROOT = Path(__file__).resolve().parents[2]
PATHS = ROOT / "config" / "paths"
FIGURE_EIGHT = PATHS / "figure_eight.json"

#: Arc-length fractions of the figure-eight where the obstacles sit: on both diagonals,
#: about 2 m past the crossing, where the path is nearly straight.
OBSTACLE_FRACTIONS = (0.07, 0.57)

SETUPS: dict[str, tuple[float, tuple[float, float]]] = {
    # stall force [N], v_B,cl = base + amplitude cos t [m/s]
    "A": (300.0, (1.0, 0.5)),
    "B": (150.0, (1.5, 0.5)),
}

#: Where the runs start along the path [m]: the figure-eight's crossing, as in the paper.
#: The daemon resolves the crossing's two branches by heading (diffbotd's start_on_path).
START_S = 0.0

#: A rise of {B} above its lowest height [m] that means the robot rolled over (a 10 cm
#: obstacle lifts it by at most ~0.1 m); the run is stopped there.
TIP_HEIGHT = 0.15

#: Wall seconds the lockstep plant waits for both torque commands of a cycle.
LOCKSTEP_TIMEOUT = 0.5

#: Lap times the paper reports (Section IV.B) [s].
PAPER_LAP = {"A": 29.0, "B": 22.0}


@dataclass(frozen=True)
class Scenario:
    """One experiment: which setup, controller and changes to the nominal run.

    ``estimate``: ``None`` = the IV.A schedule (``inertia_schedule = "paper"``), else a
    fixed inertia estimate for the whole run. ``speed``: ``(base, amplitude)`` overriding
    the setup's profile. ``controller``: extra ``[controller]`` keys.
    """

    name: str
    title: str
    setup: str = "A"
    kind: str = "pitkanen"
    estimate: Inertia | None = None
    speed: tuple[float, float] | None = None
    controller: dict[str, Any] = field(default_factory=dict)
    obstacles: bool = False
    obstacle_height: float = 0.10
    tyre_mu: float | None = None  # tyre-floor friction of the plant (None: sim.robot's)
    payload_shift: tuple[PayloadShift, ...] = ()
    #: the daemon's [imu] section (the plant always carries its IMU); None: no [imu],
    #: wheel odometry and encoder yaw rate alone (the behaviour before issue 11)
    imu: dict[str, Any] | None = field(default_factory=lambda: dict(IMU))
    #: the daemon's pose source when the scenario fixes it ("odometry" for the rows that
    #: show what the IMU gains); None: the caller's (--pose, truth by default)
    pose: str | None = None
    path: str = "figure_eight.json"  # a file of config/paths/
    loop: dict[str, Any] = field(default_factory=dict)  # extra [loop] keys

    @property
    def path_file(self) -> Path:
        return PATHS / self.path

    @property
    def stall_force(self) -> float:
        return SETUPS[self.setup][0]

    @property
    def speed_profile(self) -> tuple[float, float]:
        return self.speed if self.speed is not None else SETUPS[self.setup][1]

    @property
    def controller_label(self) -> str:
        if self.kind != "pure_pursuit":
            return "Pitkänen"
        if self.controller.get("drive_velocity", True):
            return "pure pursuit (vel)"
        return "pure pursuit + PI"


#: The daemon's [imu] for the plant's default IMU (sim.imu.ImuConfig, source address 0x80), as
#: config/robot-sim.toml has it but for the settle (6 s here, 3 s there: the demo's plant creeps
#: ~0.2 mm/s at zero torque, which its start check bounds). Measured on setup A, 2 laps, --pose
#: odometry (true RMS cross-track per lap; without [imu] 7.3 / 8.8 cm): heading from the wheels
#: unless slipping 7.9 / 8.7 cm (the wheels' creep turns the pose as without the IMU); from the gyro
#: with its bias tracked while moving 14 / 32 cm (the wheels' yaw rate is off by ~1e-3 rad/s on
#: average, ten times the bias left after the settle). What is left on the gyro (issue 11, IMU seeds
#: 0-5, belief against truth over time): the gyro's 0.2 % scale error over the first loop, driven
#: before the scale is learnt (a heading offset of ~8 mrad that stayed: 2.2-2.9 cm RMS by itself),
#: the settle's bias estimate (a 1 s filter: up to 1.7e-4 rad/s off) and the bias's random walk
#: while driving (2e-5 rad/s/sqrt(s): ~1.5e-4 rad/s in a minute, which nothing on the robot observes
#: while it drives without stopping). Hence: the settle a plain mean (bias_tau_still = settle) of 6
#: s (7e-5 rad/s; the walk moves the bias by 5e-5 in a lap), the scale's corrections applied to the
#: path since the start (scale_retro), the scale learnt without forgetting a sensor constant
#: (scale_tau 600 s) and started from a calibration, the k that an earlier run learnt against the
#: wheels (scale = 1.0019: A_odometry, 2 laps, IMU seed 7, not one of the seeds measured) as a prior
#: worth a minute of turning (scale_prior: the first loop's own estimate, off by the tyres' creep,
#: would otherwise replace it at once and move the pose by cm). scale_min_rate 0.3 instead of 0.4
#: learns a wrong scale in the first turn (without the prior). Measured so (diffbot-experiment run
#: A_odometry --laps 2 --imu-seed N, true RMS / max per lap, cm): IMU seeds 0-6 and 8, lap 1 0.4-0.9
#: / 1.0-2.5, lap 2 0.6-2.0 / 1.3-4.7 (seed 5 2.04 / 4.70: the walk); before 2.6-4.9 / 6-12 but seed
#: 0. With a 3 s settle seed 6 missed lap 2 (2.7 / 6.4: its settle's bias 2.4e-4 rad/s off, a 2.4
#: sigma draw of the 3 s mean). B_odometry, seeds 0-5: 0.5-1.2 / 1.2-3.1 (before, seeds 0-2: 1.0-3.3
#: / 2.1-7.5). Laps 3-5 grow with the walk (seed 0: 2.6, 4.9, 8.0 cm RMS).
IMU: dict[str, Any] = {
    "settle": 6.0,  # 3 s: the settle's bias error, 1e-4 rad/s, costs lap 2 of 1 seed in 8
    "odometry": {
        "heading": "gyro",
        "bias_tau_still": 6.0,  # the settle is a plain mean of the gyro
        "bias_tau_moving": 1e9,  # never against the wheels: their creep would become bias
        "scale": 1.0019,  # calibration: learnt by an earlier run (see above)
        "scale_tau": 600.0,
        "scale_prior": 60.0,  # the calibration weighs as a minute of turning: no jump
        "scale_min_rate": 0.4,
    },
}

#: Moderate on purpose: 48 kg moved (+0.4, -0.4) m tips the robot over in the next turn.
_SHIFT = (PayloadShift(at=12.0, dx=0.2, dy=-0.2, mass=38.0),)


def _pp(s: Scenario) -> Scenario:
    # the baseline has neither the planner nor the traction window
    title = s.title.replace(", speed planner", "")
    return replace(s, name=f"pp_{s.name}", title=title, kind="pure_pursuit", controller={})


_BASE = [
    Scenario("A", "setup A (300 N, v = 1 + 0.5 cos t), IV.A corruption", "A"),
    Scenario(
        "B", "setup B (150 N, v = 1.5 + 0.5 cos t), IV.A corruption, speed planner", "B",
        controller={"speed_planner": True},
    ),
    Scenario(
        "obstacles", "setup A, v = 1.5, 10 cm cuboids, IV.A corruption", "A",
        speed=(1.5, 0.0), obstacles=True,
    ),
    Scenario(
        "obstacles_5cm", "setup A, v = 1.5, 5 cm cuboids, IV.A corruption", "A",
        speed=(1.5, 0.0), obstacles=True, obstacle_height=0.05,
    ),
    Scenario(
        "payload_shift",
        "setup A, true estimate, payload +10 kg and moved (+0.2, -0.2) m at t = 12 s", "A",
        estimate=TABLE_I_INERTIA, payload_shift=_SHIFT,
    ),
]  # fmt: skip

SCENARIOS: dict[str, Scenario] = {s.name: s for s in _BASE}
SCENARIOS.update(
    {
        "no_env": Scenario(
            "no_env",
            "setup B, no environmental force estimate, corrupted(1) estimate",
            "B",
            estimate=corrupted(1),
            # the held estimate is the only robot description the daemon gets, so the
            # traction window's loads would be a 35 kg robot's: the paper's motor window
            controller={"estimate_environment": False, "wheel_window": "motor"},
        ),
        "B_lap2": Scenario(
            "B_lap2", "setup B, corrupted(1) estimate held (control for no_env)", "B",
            estimate=corrupted(1), controller={"wheel_window": "motor"},
        ),
        "no_feasibility": Scenario(
            "no_feasibility", "setup B, no feasibility scaling (per-wheel clamp), speed planner",
            "B",
            controller={"feasibility": False, "speed_planner": True},
        ),
        "B_paper": Scenario(
            "B_paper", "setup B, IV.A corruption, the paper's controller (motor window only)",
            "B", controller={"wheel_window": "motor"},
        ),
        "fastest": Scenario(
            "fastest", "setup B's 150 N, true estimate, v_B,cl = 6 m/s, the planner decides",
            "B", estimate=TABLE_I_INERTIA, speed=(6.0, 0.0),
            controller={"speed_planner": True},
        ),
        "fastest_slippery": Scenario(
            "fastest_slippery", "as fastest on a floor with tyre mu 0.8", "B",
            estimate=TABLE_I_INERTIA, speed=(6.0, 0.0), tyre_mu=0.8,
            controller={"speed_planner": True},
        ),
        # curvature jumps (straights meeting arcs) at setup A, the planner slowing the
        # robot for them; the paths of tests/test_speed_plan.py
        "A_stadium": Scenario(
            "A_stadium", "setup A, IV.A corruption, speed planner, closed stadium "
            "(3 m straights, r = 1.5 m semicircles)", "A",
            controller={"speed_planner": True}, path="stadium.json",
        ),
        "A_hook": Scenario(
            "A_hook", "setup A, IV.A corruption, speed planner, open hook (3 m straight, "
            "r = 1.5 m quarter circle, 3 m straight) ending at rest", "A",
            controller={"speed_planner": True}, path="hook.json",
        ),
        "ukf_paper": Scenario(
            "ukf_paper",
            "setup B, the paper's literal UKF model (top 2 of Phi(f - b)), speed planner",
            "B",
            controller={"ukf_model": "paper", "speed_planner": True},
        ),
    }
)  # fmt: skip
for _s in _BASE:
    SCENARIOS[f"pp_{_s.name}"] = _pp(_s)
for _s in _BASE[:2]:
    # Issue 11: the same runs without the IMU, and both on the daemon's own odometry (the
    # pose a real robot has), side by side on the results page.
    SCENARIOS[f"{_s.name}_no_imu"] = replace(
        _s, name=f"{_s.name}_no_imu", title=_s.title + "; no IMU (wheel odometry)", imu=None
    )
    SCENARIOS[f"{_s.name}_odometry"] = replace(
        _s, name=f"{_s.name}_odometry", title=_s.title + "; pose: odometry + gyro",
        pose="odometry",
    )  # fmt: skip
    SCENARIOS[f"{_s.name}_odometry_no_imu"] = replace(
        _s, name=f"{_s.name}_odometry_no_imu",
        title=_s.title + "; pose: wheel odometry, no IMU", pose="odometry", imu=None,
    )  # fmt: skip
#: The daemon-side PI variant (forces; the gains of controller.pure_pursuit).
for _name in ("A", "B"):
    SCENARIOS[f"pp_{_name}_pi"] = replace(
        SCENARIOS[f"pp_{_name}"],
        name=f"pp_{_name}_pi",
        title=SCENARIOS[_name].title + "; PI in the daemon (forces)",
        controller={"drive_velocity": False},
    )
#: The PI variant with the least bad gains of the PyBullet search (tune_pure_pursuit.py).
SCENARIOS["pp_B_soft"] = replace(
    SCENARIOS["pp_B"],
    name="pp_B_soft",
    title=SCENARIOS["pp_B"].title
    + "; PI in the daemon, soft gains kp 300, ki 0, lookahead 1.5 s / max 1.5 m",
    controller={
        "drive_velocity": False, "kp": 300.0, "ki": 0.0, "lookahead_time": 1.5,
        "max_lookahead": 1.5,
    },
)  # fmt: skip


@dataclass
class RunOutput:
    """What :func:`run_scenario` produced."""

    out: Path
    csv: Path
    exit_code: int
    reason: str
    cycles: int
    wall: float
    plant_events: list[str]
    z_range: tuple[float, float] = (math.nan, math.nan)
    plan_lap_time: float = math.nan  # [s] the speed planner's own lap time; NaN without

    @property
    def tipped(self) -> bool:
        """{B} left its ride height by more than :data:`TIP_HEIGHT`: the robot rolled over."""
        lo, hi = self.z_range
        return hi - lo > TIP_HEIGHT


def daemon_doc(
    sc: Scenario,
    channel: str,
    csv: Path,
    laps: int,
    duration: float,
    pose: str,
) -> dict[str, Any]:
    """The daemon's config document (what a TOML file would hold) for a scenario."""
    start = start_pose(sc)
    base, amp = sc.speed_profile
    robot: dict[str, Any] = {"inertia_schedule": "paper" if sc.estimate is None else "fixed"}
    if sc.estimate is not None:
        robot.update(
            mass=sc.estimate.m, inertia=sc.estimate.I_o, com_x=sc.estimate.x_o,
            com_y=sc.estimate.y_o,
        )  # fmt: skip
    controller: dict[str, Any] = {"kind": sc.kind, "speed": {"base": base, "amplitude": amp}}
    controller.update(sc.controller)
    # one friction for both: the plant's floor (sim_config) and the controller's [ground]
    ground = {} if sc.tyre_mu is None else {"mu": sc.tyre_mu}
    axis = {"stall_force": sc.stall_force, "no_load_speed": 5.0}
    return {
        "bus": {"interface": "virtual", "channel": channel},
        "robot": robot,
        "ground": ground,
        "axes": {
            "left": {"node_id": 0, **axis},
            "right": {"node_id": 1, "direction": -1, **axis},
        },
        "path": {"file": str(sc.path_file), "laps": laps},
        "controller": controller,
        "loop": {
            "feedback_timeout": 0.5,
            "startup_timeout": 10.0,
            "state_timeout": 5.0,
            "max_duration": duration,
            "freeze_gc": False,
            **sc.loop,
        },
        "pose": {
            "source": "external" if pose == "truth" else "odometry",
            "x": start[0],
            "y": start[1],
            "heading": start[2],
        },
        "telemetry": {"csv": str(csv)},
        **({} if sc.imu is None else {"imu": sc.imu}),
    }


def sim_config(sc: Scenario) -> SimConfig:
    """The plant for a scenario: true motors, obstacles, payload shift."""
    world = WorldParams()
    if sc.tyre_mu is not None:
        # Bullet multiplies the two bodies' coefficients: the floor's factor sets the mu
        world = replace(world, ground_friction=sc.tyre_mu / RobotParams().wheel_friction)
    if sc.obstacles:
        points, _ = load_path_points(sc.path_file)
        world = replace(
            world,
            obstacles=obstacles_on_path(points, OBSTACLE_FRACTIONS, height=sc.obstacle_height),
        )
    motor = {"stall_force": sc.stall_force, "no_load_speed": 5.0}
    return SimConfig(
        left=DriveParams(node_id=0, direction=1, **motor),
        right=DriveParams(node_id=1, direction=-1, **motor),
        world=world,
        faults=FaultConfig(payload_shift=sc.payload_shift),
        # A loaded machine must not make the plant hold a command (determinism), yet the
        # cycles before the daemon answers and after it stops each wait this long.
        lockstep_timeout=LOCKSTEP_TIMEOUT,
        start=start_pose(sc),
    )


def start_pose(sc: Scenario | None = None) -> tuple[float, float, float]:
    """Pose of {B} at the start: on the scenario's path (default the figure-eight) at
    :data:`START_S`, along its tangent."""
    from diffbot_hw.pathfile import load_path

    pt = load_path(FIGURE_EIGHT if sc is None else sc.path_file).at(START_S)
    return pt.x, pt.y, pt.alpha


def run_scenario(
    sc: Scenario,
    out: Path,
    laps: int = 5,
    duration: float = 0.0,
    pose: str = "truth",
    on_cycle: Callable[[float, Any, float], None] | None = None,
    *,
    plant: SimConfig | None = None,
    overrides: dict[str, Any] | None = None,
    transport: str = "link",
    mcap: bool = False,
) -> RunOutput:
    """Run one scenario in lockstep; writes ``telemetry.csv``, ``plant.csv`` (the tyres'
    loads and slip, :mod:`tools.experiments.contact`) and ``config.json`` in ``out`` (and
    ``run.mcap``, simulated time, with ``mcap``).

    ``duration`` [s of simulated time] > 0 stops the run early (short test versions);
    otherwise a run stops after :func:`time_limit` (a robot stuck at an obstacle).
    ``plant`` replaces :func:`sim_config`'s plant and ``overrides`` is merged into the
    daemon's config document (the sweep's parameters: tyre, COM height, path, ...).

    ``transport``: ``"link"`` (default) connects the daemon to the plant through
    :class:`sim.link.PlantLink` (the daemon's frames drive the plant, no plant thread) and
    gives the daemon's bus the plant's simulated time as its clock, so that no feedback
    or heartbeat age is measured in wall time (a loaded machine cannot end a run);
    ``"virtual"``: a python-can virtual bus with the plant in its own thread, wall-clock
    ages (what diffbotd against diffbot-sim does). Both give the same trajectory.
    """
    if transport not in ("link", "virtual"):
        raise ValueError(f"transport must be 'link' or 'virtual', got {transport!r}")
    import time

    from diffbot_hw.config import merge

    out.mkdir(parents=True, exist_ok=True)
    csv = out / "telemetry.csv"
    channel = f"diffbot-experiment-{uuid.uuid4().hex}"
    if duration <= 0.0:
        duration = time_limit(sc, laps)
    doc = daemon_doc(sc, channel, csv, laps, duration, pose)
    if overrides:
        doc = merge(doc, overrides)
    if mcap:
        doc["telemetry"].update(mcap=str(out / "run.mcap"), time_base="sim")
    cfg = parse_config(doc)
    simcfg = plant if plant is not None else sim_config(sc)
    (out / "config.json").write_text(
        json.dumps(
            {
                "scenario": sc.name,
                "daemon": doc,
                "plant": {
                    "stall_force": sc.stall_force,
                    "obstacles": [_obstacle_json(o) for o in simcfg.world.obstacles],
                    "payload_shift": [p.__dict__ for p in sc.payload_shift],
                    "imu_seed": simcfg.imu.seed,
                },
            },
            indent=2,
        )
    )
    z = [math.inf, -math.inf]
    holder: list[Daemon] = []
    probe: list[ContactProbe] = []

    def watch(g: Any) -> None:
        if probe:
            probe[0](g)
        z[0] = min(z[0], g.z)
        z[1] = max(z[1], g.z)
        if z[1] - z[0] > TIP_HEIGHT and holder:
            # Rolled over: the rest of the run would be a robot driving on its back.
            holder[0].request_stop(f"robot tipped over at t = {g.t:.2f} s")

    wall = time.perf_counter()
    if transport == "link":
        from diffbot_hw.bus import DriveBus
        from sim.link import PlantLink

        sim = Plant(simcfg, None, on_cycle=watch)
        probe.append(ContactProbe(sim))
        link = PlantLink(sim, channel)
        drive_bus = DriveBus(link.host, name=channel, clock=lambda: sim.time)
        try:

            def truth() -> tuple[float, float, float]:
                g = sim.truth
                return g.x, g.y, g.heading

            def logged_truth() -> tuple[float, float, float]:
                # Read after the cycle's commands went out, i.e. after the plant stepped:
                # the state the cycle's feedback showed, not the one after it.
                g = sim.answered_truth
                return g.x, g.y, g.heading

            daemon = Daemon(
                cfg,
                pose_source=truth,
                truth_source=logged_truth,
                on_cycle=on_cycle,
                drive_bus=drive_bus,
            )
            holder.append(daemon)
            res = daemon.run()
        finally:
            link.close()
            drive_bus.close()
            events = list(sim.stats.events)
            sim.close()
        if link.error is not None:
            raise RuntimeError(f"plant failed: {link.error!r}") from link.error
    else:
        bus = can.Bus(interface="virtual", channel=channel)
        sim = Plant(simcfg, bus, on_cycle=watch)
        probe.append(ContactProbe(sim))
        try:
            sim.start()
            seen: list[tuple[float, float, float]] = []

            def truth() -> tuple[float, float, float]:
                g = sim.truth
                seen[:] = [(g.x, g.y, g.heading)]
                return seen[0]

            def logged_truth() -> tuple[float, float, float]:
                # The pose the cycle used (its pose source): the plant thread may already
                # have stepped on when the telemetry is written. With odometry as the pose
                # there is no such read, and the logged truth may be a cycle late.
                if seen and pose == "truth":
                    return seen[0]
                return truth()

            daemon = Daemon(cfg, pose_source=truth, truth_source=logged_truth, on_cycle=on_cycle)
            holder.append(daemon)
            res = daemon.run()
        finally:
            sim.stop()
            events = list(sim.stats.events)
            sim.close()
            bus.shutdown()
        if sim.error is not None:
            raise RuntimeError(f"plant failed: {sim.error!r}") from sim.error
    wall = time.perf_counter() - wall
    probe[0].write(out / "plant.csv")
    reason = "" if res.reason is None else f"{res.reason.kind.value}: {res.reason.detail}"
    if res.messages:
        reason = (reason + "; " if reason else "") + "; ".join(res.messages)
    plan = getattr(res.loop.follower, "speed_plan", None) if res.loop is not None else None
    plan_lap = plan.lap_time if plan is not None else math.nan
    return RunOutput(
        out, csv, res.exit_code, reason, res.cycles, wall, events, (z[0], z[1]), plan_lap
    )


def _obstacle_json(o: Obstacle) -> dict[str, float]:
    return {k: float(v) for k, v in o.__dict__.items()}


def paper_lap(sc: Scenario) -> float | None:
    """The paper's lap time for the scenario's setup when it reports one [s]."""
    if sc.obstacles or sc.speed is not None or sc.path_file != FIGURE_EIGHT:
        return None
    return PAPER_LAP.get(sc.setup)


def time_limit(sc: Scenario, laps: int) -> float:
    """Simulated time after which a run is cut [s]: twice the nominal lap time per lap plus
    20 s; a run cut this way ends with the reason "duration"."""
    from diffbot_hw.pathfile import load_path

    return 2.0 * laps * nominal_lap(load_path(sc.path_file).length, sc) + 20.0


#: The fastest mean speed [m/s] a run's time limit assumes: a planner scenario's request
#: (6 m/s in ``fastest``) is not what the robot drives (~2.1 m/s on the figure-eight).
MAX_NOMINAL_SPEED = 2.0


def nominal_lap(length: float, sc: Scenario) -> float:
    """Path length over the mean commanded speed, at most :data:`MAX_NOMINAL_SPEED` [s]."""
    base, _ = sc.speed_profile
    return length / min(base, MAX_NOMINAL_SPEED) if base > 0 else math.inf
