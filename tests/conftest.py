"""Shared pytest configuration, and helpers the bus-level tests share
(``from conftest import CODEC, fresh_channel, wait_for``) and the PyBullet-level tests
share (``pybullet_floor``)."""

import contextlib
import itertools
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from diffbot_hw.protocol.codec import CanSimpleCodec

# Two shared cores under CI: wall-clock deadlines would make property tests flaky, and
# timing is measured by bench/, never asserted here.
settings.register_profile(
    "diffbot",
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=bool(os.environ.get("CI")),
)
settings.load_profile("diffbot")

#: Modules that only compute: pure math, lockstep runs on a simulated clock (sim.link), and
#: worker processes that time nothing. Under pytest-xdist (``make test``: ``-n auto --dist
#: loadgroup``) each is one group (its module fixtures run once), spread over the workers.
#: Every other module runs threads or processes against the wall clock (drives' watchdogs,
#: feedback timeouts, real-time plants, reaction bounds): those form one group, run one
#: after another in one worker, never beside each other. A new module is wall-clock until
#: listed here.
COMPUTE_ONLY = frozenset(
    """allocation can_bits can_imu can_mcap codec codec_fast config daemon_imu daemon_start
    dbc_official drive_control experiment experiment_ground feasibility follower
    follower_plan follower_stop foxglove_layout ground gyro_odometry gyro_odometry_plant
    imu_estimation j1939_imu j1939_imu_fast lockstep_determinism mcap_run odometry path
    pathfile pure_pursuit rigid_body rigid_demo runs settings sim_config sim_faults
    sim_imu sim_robot spatial speed_plan sweep timing torque_model ukf""".split()
)


#: The compute groups that take longest (seconds each, quiet, 2026-12-15), longest first:
#: under xdist they are handed out first, right after the wall-clock group (the longest of
#: all), so that no long group is left to start last while the other worker idles. Only
#: the order of the work: a stale entry costs time, never a result.
LONG_GROUPS = (
    "sweep experiment daemon_e2e lockstep_determinism follower path daemon_imu "
    "experiment_ground".split()
)


def pytest_configure(config) -> None:
    # xdist's loadgroup hands groups out by their number of tests, largest first; the
    # order of the collection (below) is the better one here.
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items) -> None:
    """Each item's xdist group: its module's for a compute-only module, and for a test
    marked ``simulated_time`` in a wall-clock module (a lockstep run whose ages count in
    simulated time, which only computes however slow its cycles are: those of a module
    share one group, so that its module fixtures still run once); "wall_clock" else.
    In an xdist worker the items are then ordered group by group: the wall-clock group,
    LONG_GROUPS, the rest (each group's own order kept)."""
    groups = {}
    for item in items:
        module = item.path.stem.removeprefix("test_")
        compute = module in COMPUTE_ONLY or item.get_closest_marker("simulated_time")
        group = module if compute else "wall_clock"
        item.add_marker(pytest.mark.xdist_group(group))
        groups[item] = group
    if hasattr(config, "workerinput"):
        rank = {g: i for i, g in enumerate(["wall_clock", *LONG_GROUPS])}
        order = {item: i for i, item in enumerate(items)}
        items.sort(key=lambda it: (rank.get(groups[it], len(rank)), order[it]))


REPO = Path(__file__).resolve().parents[1]
CODEC = CanSimpleCodec()  # loading the DBC once keeps the property tests fast
_channels = itertools.count()


def wait_for(pred, timeout: float = 2.0, poll: float = 0.002) -> bool:
    """Poll ``pred`` until it is true or ``timeout`` s passed; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll)
    return bool(pred())


def free_port() -> int:
    """A TCP port on 127.0.0.1 the OS has just handed out (free for the test to bind)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def plant_command() -> list[str]:
    """How to start the plant: the venv's diffbot-sim, or its module where not installed."""
    script = Path(sys.executable).parent / "diffbot-sim"
    return [str(script)] if script.exists() else [sys.executable, "-m", "sim.cli"]


def spawn(argv: list[str]) -> tuple[subprocess.Popen, queue.Queue]:
    """A child process started in the repository root, and a queue of its stdout lines
    (read by a daemon thread, so a test can wait for "ready" with a timeout)."""
    proc = subprocess.Popen(
        argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()
    return proc, lines


def fresh_channel(prefix: str = "test") -> str:
    """A virtual channel name no other test in this process uses."""
    return f"{prefix}-{next(_channels)}-{time.monotonic_ns()}"


@contextlib.contextmanager
def pybullet_floor(gravity: float = 9.81):
    """A DIRECT PyBullet client with the engine settings the plant uses (SimConfig's
    physics step, solver iterations, friction cone), gravity [m/s²] along -z and a ground
    plane: yields ``(client, plane)``, disconnects on the way out."""
    import pybullet as pb

    from sim.scenario import SimConfig

    cfg = SimConfig()
    cid = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -gravity, physicsClientId=cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=cfg.physics_dt,
            numSolverIterations=cfg.solver_iterations,
            enableConeFriction=int(cfg.cone_friction),
            physicsClientId=cid,
        )
        shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)
        yield cid, pb.createMultiBody(0, shape, physicsClientId=cid)
    finally:
        pb.disconnect(cid)


def polyline_distance(x, y, path_file=None):
    """Distance of each point (x[i], y[i]) to a dense polyline of a path file (400 points
    a segment, exact point-to-segment distances): an independent reference for the
    cross-track error, not the controller's own nearest-point search."""
    import numpy as np

    from sim.world import load_path_points

    if path_file is None:
        path_file = REPO / "config" / "paths" / "figure_eight.json"
    pts, _ = load_path_points(path_file, per_segment=400)
    p = np.array(pts)
    a, ab = p[:-1], p[1:] - p[:-1]
    ab2 = np.sum(ab * ab, axis=1)
    out = np.empty(len(x))
    for i, (px, py) in enumerate(zip(x, y, strict=True)):
        ap = np.array([px, py]) - a
        u = np.clip(np.sum(ap * ab, axis=1) / ab2, 0.0, 1.0)
        d = ap - u[:, None] * ab
        out[i] = np.sqrt(np.min(np.sum(d * d, axis=1)))
    return out
