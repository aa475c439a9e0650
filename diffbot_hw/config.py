"""The daemon's TOML config: sections, defaults and validation.

A config file has the sections below; every key is optional except where marked, and every
bad key or value is reported with its dotted name, the value and what is allowed
(:class:`diffbot_hw.settings.ConfigError`). ``config/robot.toml`` is the paper's robot on
``can0``; ``config/sim.toml`` the same robot against the simulated plant.

``[bus]``        python-can: interface, channel, bitrate, ``[bus.kwargs]``.
``[robot]``      the controller's estimate of the robot: mass, inertia, COM, wheel track,
                 COM height and caster position (wheel loads).
``[ground]``     tyre friction, gravity and the speed planner's margins (what the ground
                 allows): :class:`controller.params.GroundParams` itself.
``[axes.left]`` / ``[axes.right]``  one drive each: node id, direction, gearing, motor curve.
``[path]``       control-point file (relative to the config file) or the built-in figure-eight,
                 number of laps of a closed path.
``[controller]`` ``kind`` ("pitkanen", the paper's follower, or "pure_pursuit", the
                 baseline) and any field of that kind's parameter dataclass
                 (:class:`controller.params.FollowerParams`; ``[controller.speed]`` for
                 v_B,cl(t)).
``[loop]``       rate, sync mode, timeouts, real-time settings.
``[pose]``       pose source: wheel odometry or an external source.
``[telemetry]``  CSV path, optional raw CAN log, MCAP file and live Foxglove port.
``[imu]``        optional: the J1939 IMU node (source address, mounting, timeout,
                 ``required``) and ``[imu.odometry]``, the gyro odometry's options. Without
                 it the pose is wheel odometry alone.

The sections that configure runtime objects are those objects' own classes, declared once
with their schema where they are used: ``[bus]`` is :class:`diffbot_hw.bus.BusConfig`,
``[axes.*]`` :class:`diffbot_hw.drive.WheelDrive`, ``[loop]``
:class:`diffbot_hw.loop.LoopOptions`, ``[imu]`` :class:`diffbot_hw.imu.ImuParams`
(``BusSection``, ``AxisSection``, ``LoopSection``, ``ImuSection`` are the same classes
under their section names).
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from controller.params import FollowerParams, GroundParams
from diffbot_hw.bus import BusConfig
from diffbot_hw.canlog import check_log_path
from diffbot_hw.drive import WheelDrive
from diffbot_hw.imu import ImuParams
from diffbot_hw.loop import LoopOptions
from diffbot_hw.settings import ConfigError, field_value, from_table, spec

__all__ = [
    "AxisSection",
    "BusSection",
    "ConfigError",
    "DaemonConfig",
    "GroundSection",
    "ImuSection",
    "LoopSection",
    "PathSection",
    "PoseSection",
    "RobotSection",
    "TelemetrySection",
    "load_config",
    "parse_config",
]

# The sections that configure runtime objects are those objects' classes (declared once,
# with their schema, where they are used): no mirrored section/options pairs.
BusSection = BusConfig
AxisSection = WheelDrive
LoopSection = LoopOptions
ImuSection = ImuParams
GroundSection = GroundParams

#: Fields of :class:`GroundParams` that describe the robot's body, not the floor: they are
#: written in ``[robot]`` (beside the rest of its mass properties), never in ``[ground]``.
ROBOT_GROUND_KEYS = ("com_height", "caster_x")


@dataclasses.dataclass(frozen=True)
class RobotSection:
    """The controller's inertia estimate (Table I) and the wheel geometry. ``[robot]`` also
    takes ``com_height`` and ``caster_x`` (:data:`ROBOT_GROUND_KEYS`), declared once in
    :class:`controller.params.GroundParams` and handed to it."""

    mass: float = spec(70.0, gt=0.0, doc="m [kg]")
    inertia: float = spec(21.0, gt=0.0, doc="I_o about the COM [kg m^2]")
    com_x: float = spec(-0.17, doc="x_o of the COM in {B} [m]")
    com_y: float = spec(0.10, doc="y_o of the COM in {B} [m]")
    track: float = spec(0.6, gt=0.0, doc="wheel separation [m]; wheels at y = +-track/2")
    inertia_schedule: str = spec(
        "fixed",
        choices=("fixed", "paper"),
        doc="'paper': corrupt the estimate per lap as in IV.A (experiments)",
    )


@dataclasses.dataclass(frozen=True)
class PathSection:
    file: str = spec(
        "", doc="control points (JSON/TOML), relative to the config; '' = figure-eight"
    )
    laps: int = spec(2, min=1, doc="laps of a closed path before stopping")
    stop_decel: float = spec(0.5, gt=0.0, doc="deceleration at the end of the run [m/s^2]")


@dataclasses.dataclass(frozen=True)
class PoseSection:
    source: str = spec(
        "odometry",
        choices=("odometry", "external"),
        doc="'external': a pose source given by the embedding program (the plant's truth); "
        "refused (exit 2) where there is none, as in a standalone diffbotd",
    )
    x: float | None = spec(None, doc="initial x [m]; default: the path's start")
    y: float | None = spec(None, doc="initial y [m]; default: the path's start")
    heading: float | None = spec(None, doc="initial heading [rad]; default: the path's start")


@dataclasses.dataclass(frozen=True)
class TelemetrySection:
    csv: str = spec("", doc="per-cycle CSV (relative to the working directory); '' = none")
    can_log: str = spec(
        "",
        doc="raw CAN log, format by suffix: any python-can writes (.log .asc .blf ...); '' = none",
    )
    mcap: str = spec("", doc="MCAP file for Foxglove (pose, scene, record, raw CAN); '' = none")
    foxglove: int = spec(
        -1, min=-1, max=65535, doc="live Foxglove WebSocket port on 127.0.0.1; -1 = off, 0 = any"
    )
    time_base: str = spec(
        "wall",
        choices=("wall", "sim"),
        doc="MCAP/live and CAN log stamps: 'wall' clock, or 'sim' = control time "
        "(simulated in lockstep)",
    )
    writer: str = spec(
        "process",
        choices=("process", "thread"),
        doc="MCAP/live messages built in a 'process' of their own (off the control "
        "process's GIL) or a 'thread' of the daemon (diffbot_hw.mcap_process)",
    )

    def __post_init__(self) -> None:
        check_log_path(self.can_log, key="telemetry.can_log")


@dataclasses.dataclass(frozen=True)
class DaemonConfig:
    bus: BusConfig
    robot: RobotSection
    ground: GroundParams  # [ground] with robot.com_height and robot.caster_x
    left: WheelDrive
    right: WheelDrive
    path: PathSection
    controller_kind: str
    controller: Any  # FollowerParams, or the baseline's parameters (controller_params_class)
    loop: LoopOptions
    pose: PoseSection
    telemetry: TelemetrySection
    base_dir: Path
    imu: ImuParams | None = None  # None: no [imu] section, wheel odometry alone

    def path_file(self) -> Path | None:
        return (self.base_dir / self.path.file) if self.path.file else None


CONTROLLER_KINDS = ("pitkanen", "pure_pursuit")


def controller_params_class(kind: str) -> type:
    """The parameter dataclass of a controller kind (imported only when used)."""
    if kind == "pure_pursuit":
        from controller.pure_pursuit import PurePursuitParams

        return PurePursuitParams
    return FollowerParams


_SECTIONS = (
    "bus", "robot", "ground", "axes", "path", "controller", "loop", "pose", "telemetry", "imu"
)  # fmt: skip


def parse_config(doc: Mapping[str, Any], base_dir: Path | str = ".") -> DaemonConfig:
    """Validate a parsed TOML document."""
    unknown = sorted(set(doc) - set(_SECTIONS))
    if unknown:
        raise ConfigError(
            f"unknown config section(s) {', '.join(unknown)}; allowed: {', '.join(_SECTIONS)}"
        )
    axes = doc.get("axes", {})
    if not isinstance(axes, Mapping):
        raise ConfigError(f"config section 'axes' must be a table, got {axes!r}")
    extra_axes = sorted(set(axes) - {"left", "right"})
    if extra_axes:
        raise ConfigError(f"config section 'axes': unknown axis {', '.join(extra_axes)}")
    for side in ("left", "right"):
        if side not in axes:
            raise ConfigError(f"config section 'axes.{side}' is required")
    left = from_table(WheelDrive, axes["left"], "axes.left")
    right = from_table(WheelDrive, axes["right"], "axes.right")
    if left.node_id == right.node_id:
        raise ConfigError(
            f"config keys 'axes.left.node_id' and 'axes.right.node_id' are both "
            f"{left.node_id}: each drive needs its own node id"
        )
    robot, ground = _robot_and_ground(doc.get("robot"), doc.get("ground"))
    ctrl_table = dict(doc.get("controller", {}) or {})
    kind = ctrl_table.pop("kind", "pitkanen")
    if kind not in CONTROLLER_KINDS:
        raise ConfigError(
            f"config key 'controller.kind' = {kind!r}: must be one of "
            + ", ".join(repr(k) for k in CONTROLLER_KINDS)
        )
    for key in ("y_left", "y_right"):
        if key in ctrl_table:
            raise ConfigError(
                f"config key 'controller.{key}' is derived from 'robot.track'; set that instead"
            )
    ctrl_table["y_left"] = robot.track / 2
    ctrl_table["y_right"] = -robot.track / 2
    if kind == "pitkanen":
        if "ground" in ctrl_table:
            raise ConfigError(
                "config key 'controller.ground' is derived from '[ground]' and "
                "'robot.com_height'/'robot.caster_x'; set those instead"
            )
        ctrl_table["ground"] = ground
    controller = from_table(controller_params_class(kind), ctrl_table, "controller")
    imu = None
    if "imu" in doc:
        imu_table = doc["imu"]
        if not isinstance(imu_table, Mapping):
            raise ConfigError(f"config section 'imu' must be a table, got {imu_table!r}")
        odo = imu_table.get("odometry", {})
        if not isinstance(odo, Mapping):
            raise ConfigError(f"config section 'imu.odometry' must be a table, got {odo!r}")
        if "track" in odo:
            raise ConfigError(
                "config key 'imu.odometry.track' is derived from 'robot.track'; set that instead"
            )
        imu = from_table(ImuParams, {**imu_table, "odometry": {**odo, "track": robot.track}}, "imu")
    return DaemonConfig(
        bus=from_table(BusConfig, doc.get("bus"), "bus"),
        robot=robot,
        ground=ground,
        left=left,
        right=right,
        path=from_table(PathSection, doc.get("path"), "path"),
        controller_kind=kind,
        controller=controller,
        loop=from_table(LoopOptions, doc.get("loop"), "loop"),
        pose=from_table(PoseSection, doc.get("pose"), "pose"),
        telemetry=from_table(TelemetrySection, doc.get("telemetry"), "telemetry"),
        base_dir=Path(base_dir),
        imu=imu,
    )


def _robot_and_ground(robot: Any, ground: Any) -> tuple[RobotSection, GroundParams]:
    """``[robot]`` and ``[ground]``: the body's :data:`ROBOT_GROUND_KEYS` move from the
    first into :class:`GroundParams`, each checked under its own key."""
    for name, table in (("robot", robot), ("ground", ground)):
        if table is not None and not isinstance(table, Mapping):
            raise ConfigError(f"config section '{name}' must be a table, got {table!r}")
    robot_table = dict(robot or {})
    ground_table = dict(ground or {})
    for key in ROBOT_GROUND_KEYS:
        if key in ground_table:
            raise ConfigError(
                f"config key 'ground.{key}' describes the robot: set 'robot.{key}' instead"
            )
        if key in robot_table:
            ground_table[key] = field_value(GroundParams, key, robot_table.pop(key), f"robot.{key}")
    robot_section = from_table(RobotSection, robot_table, "robot", ROBOT_GROUND_KEYS)
    try:
        return robot_section, from_table(GroundParams, ground_table, "ground")
    except ConfigError as exc:
        # GroundParams' own checks (e.g. caster_x != 0) name the field: name its key
        for key in ROBOT_GROUND_KEYS:
            if f"GroundParams.{key}" in str(exc):
                raise ConfigError(
                    f"config key 'robot.{key}' = {ground_table[key]!r}: {exc.__cause__}"
                ) from exc
        raise


def load_config(path: str | Path, overrides: Mapping[str, Any] | None = None) -> DaemonConfig:
    """Read and validate a TOML config file; ``overrides`` are merged per section first."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"config file {path} not found") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {path} is not valid TOML: {exc}") from exc
    if overrides:
        doc = merge(doc, overrides)
    return parse_config(doc, base_dir=path.parent)


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Recursive merge of two TOML documents (``over`` wins)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out
