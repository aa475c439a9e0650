"""Everything a simulated run is made of, as one dataclass, and its TOML form.

`load_config(path)` reads a file laid out like config/sim.toml with the daemon's config
machinery (`diffbot_hw.settings.from_table`): any key it does not know, a wrong type or a
bad value is a ConfigError naming the key (a typo must not silently fall back to a
default). Sections:
  [robot] (+ [robot.caster])      RobotParams, CasterParams   (sim/robot.py)
  [motor]                         the true motor of both drives (DriveParams fields)
  [drive], [drive.left/right]     drive settings shared / per axis (DriveParams fields)
  [world], [[world.obstacles]]    WorldParams (slope in degrees as slope_deg), Obstacle
  [start]                         x, y [m], heading [rad] of {B}
  [stepping]                      physics_dt, cycle [s], lockstep_timeout [s wall],
                                  solver_iterations, cone_friction,
                                  mode ("lockstep" | "realtime")
  [faults] (+ [[faults.encoder_freeze]], [[faults.disarm]], [[faults.payload_shift]])
  [path]                          file: Bezier control-point file (.json or .toml) drawn
  [imu] (+ [[imu.silence]], [[imu.stuck]], [[imu.bias_step]])
                                  ImuConfig (sim/imu.py); enabled = false removes the IMU
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from diffbot_hw.settings import ConfigError, check_fields, field_value, from_table, spec
from sim.drive import DriveParams
from sim.faults import FaultConfig
from sim.imu import ImuConfig
from sim.robot import RobotParams
from sim.world import WorldParams

__all__ = ["ConfigError", "SimConfig", "config_from_dict", "load_config"]


def _default_left() -> DriveParams:
    return DriveParams(node_id=0, direction=1)


def _default_right() -> DriveParams:
    return DriveParams(node_id=1, direction=-1)


@dataclass(frozen=True)
class SimConfig:
    """A whole simulated run. physics_dt [s] is PyBullet's step (paper: 5 ms), cycle [s]
    the control period the lockstep loop advances per command (paper: 10 ms),
    lockstep_timeout [s of wall time] how long lockstep waits for both torque commands
    before holding the previous ones. cone_friction: Bullet's exact Coulomb cone (default).
    Off, Bullet limits two friction directions to mu N each, a pyramid that lets a
    sticking contact carry up to sqrt(2) mu N: 25 % cheaper per step and the same
    flat-floor trajectories to 1e-4, but a wheel pressed against an obstacle's edge then
    creeps over it, which the paper's obstacle test must not allow."""

    robot: RobotParams = field(default_factory=RobotParams)
    left: DriveParams = field(default_factory=_default_left)
    right: DriveParams = field(default_factory=_default_right)
    world: WorldParams = field(default_factory=WorldParams)
    faults: FaultConfig = field(default_factory=FaultConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    start: tuple[float, float, float] = (0.0, 0.0, math.pi / 4)  # figure-eight start
    physics_dt: float = spec(0.005, gt=0.0)
    cycle: float = spec(0.01, gt=0.0)
    lockstep_timeout: float = spec(0.05, min=0.0)
    solver_iterations: int = spec(50, min=1)
    cone_friction: bool = True
    mode: str = spec("lockstep", choices=("lockstep", "realtime"))
    path_file: str | None = None

    def __post_init__(self) -> None:
        check_fields(self)
        ratio = self.cycle / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"cycle {self.cycle} must be a whole number of physics steps {self.physics_dt}"
            )
        if self.left.node_id == self.right.node_id:
            raise ValueError("left and right drives need different node ids")

    @property
    def substeps(self) -> int:
        return round(self.cycle / self.physics_dt)


@dataclass(frozen=True)
class _Start:
    """[start]: the pose of {B}, x, y [m] and heading [rad]; a key left out is 0."""

    x: float = 0.0
    y: float = 0.0
    heading: float = 0.0


# [stepping] sets these top-level fields of SimConfig.
_STEPPING = (
    "physics_dt",
    "cycle",
    "lockstep_timeout",
    "solver_iterations",
    "cone_friction",
    "mode",
)


def _section(data: dict[str, Any], name: str) -> dict[str, Any]:
    table = data.get(name, {})
    if not isinstance(table, dict):
        raise ConfigError(f"config section '{name}' must be a table, got {table!r}")
    return dict(table)


def _degrees(table: dict[str, Any], name: str, key: str) -> None:
    """``name_deg`` in degrees (the file's unit) becomes ``name`` in radians."""
    if f"{name}_deg" in table:
        value = table.pop(f"{name}_deg")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"config key '{key}.{name}_deg' = {value!r}: must be a number")
        table[name] = math.radians(value)


def config_from_dict(data: dict[str, Any], base: SimConfig | None = None) -> SimConfig:
    """SimConfig from a parsed TOML document (sections as in the module docstring).

    Every section is built by :func:`diffbot_hw.settings.from_table`, the daemon's config
    machinery: unknown keys, wrong types and bad values raise :class:`ConfigError` (a
    ValueError) naming the key, e.g. ``config key 'drive.left.node_id' = 70: ...``."""
    cfg = base or SimConfig()
    known = {"robot", "motor", "drive", "world", "start", "stepping", "faults", "path", "imu"}
    unknown = set(data) - known
    if unknown:
        raise ConfigError(f"unknown sections {sorted(unknown)} (known: {sorted(known)})")
    changes: dict[str, Any] = {}
    for name, cls in (("robot", RobotParams), ("faults", FaultConfig), ("imu", ImuConfig)):
        if name in data:
            changes[name] = from_table(cls, data[name], name)
    if "world" in data:
        world = _section(data, "world")
        _degrees(world, "slope", "world")
        _degrees(world, "slope_azimuth", "world")
        changes["world"] = from_table(WorldParams, world, "world")
    # [motor] and [drive] hold what both drives share, [drive.left/right] each one's own.
    shared = {**_section(data, "motor"), **_section(data, "drive")}
    sides = {side: shared.pop(side, {}) for side in ("left", "right")}
    for side in sides:
        table = {**shared, **sides[side]}
        if table:
            own = getattr(cfg, side)
            base_vals = {"node_id": own.node_id, "direction": own.direction}
            changes[side] = from_table(DriveParams, {**base_vals, **table}, f"drive.{side}")
    if "start" in data:
        start = from_table(_Start, data["start"], "start")
        changes["start"] = (start.x, start.y, start.heading)
    stepping = _section(data, "stepping")
    for key, value in stepping.items():
        if key not in _STEPPING:
            raise ConfigError(
                f"config section 'stepping': unknown key(s) {key}; allowed: {', '.join(_STEPPING)}"
            )
        changes[key] = field_value(SimConfig, key, value, f"stepping.{key}")
    path = _section(data, "path")
    if set(path) - {"file"}:
        raise ConfigError(f"config section 'path': unknown key(s) {sorted(set(path) - {'file'})}")
    if "file" in path:
        changes["path_file"] = field_value(SimConfig, "path_file", path["file"], "path.file")
    try:
        return replace(cfg, **changes)
    except ValueError as exc:
        raise ConfigError(f"config: {exc}") from None


def load_config(path: str | Path, base: SimConfig | None = None) -> SimConfig:
    """SimConfig from a TOML file laid out like config/sim.toml."""
    with open(path, "rb") as f:
        return config_from_dict(tomllib.load(f), base)
