"""Everything a simulated run is made of, as one dataclass, and its TOML form.

`load_config(path)` reads a file laid out like config/sim.toml; any key it does not know
is an error (a typo must not silently fall back to a default). Sections:
  [robot] (+ [robot.caster])      RobotParams, CasterParams   (sim/robot.py)
  [motor]                         the true motor of both drives (DriveParams fields)
  [drive], [drive.left/right]     drive settings shared / per axis (DriveParams fields)
  [world], [[world.obstacles]]    WorldParams (slope in degrees as slope_deg), Obstacle
  [start]                         x, y [m], heading [rad] of {B}
  [stepping]                      physics_dt, cycle [s], lockstep_timeout [s wall],
                                  solver_iterations, cone_friction,
                                  mode ("lockstep" | "realtime")
  [faults] (+ [[faults.encoder_freeze]], [[faults.disarm]], [[faults.payload_shift]])
  [path]                          file: Bezier control-point JSON drawn on the floor
  [imu] (+ [[imu.silence]], [[imu.stuck]], [[imu.bias_step]])
                                  ImuConfig (sim/imu.py); enabled = false removes the IMU
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from sim.drive import DriveParams
from sim.faults import Disarm, EncoderFreeze, FaultConfig, PayloadShift
from sim.imu import ImuBiasStep, ImuConfig, ImuSilence, ImuStuck
from sim.robot import CasterParams, RobotParams
from sim.world import Obstacle, WorldParams

__all__ = ["SimConfig", "load_config", "config_from_dict"]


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
    physics_dt: float = 0.005
    cycle: float = 0.01
    lockstep_timeout: float = 0.05
    solver_iterations: int = 50
    cone_friction: bool = True
    mode: str = "lockstep"
    path_file: str | None = None

    def __post_init__(self) -> None:
        ratio = self.cycle / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"cycle {self.cycle} must be a whole number of physics steps {self.physics_dt}"
            )
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be lockstep or realtime, got {self.mode!r}")
        if self.left.node_id == self.right.node_id:
            raise ValueError("left and right drives need different node ids")

    @property
    def substeps(self) -> int:
        return round(self.cycle / self.physics_dt)


def _build(cls: type, table: dict[str, Any], where: str, **extra: Any) -> Any:
    names = {f.name for f in fields(cls)}
    unknown = set(table) - names
    if unknown:
        raise ValueError(f"[{where}]: unknown keys {sorted(unknown)} (known: {sorted(names)})")
    values = {k: (tuple(v) if isinstance(v, list) else v) for k, v in table.items()}
    values.update(extra)
    try:
        return cls(**values)
    except ValueError as exc:  # a value the dataclass refuses: name the table
        raise ValueError(f"[{where}]: {exc}") from None


def _split(table: dict[str, Any], *subtables: str) -> tuple[dict[str, Any], dict[str, Any]]:
    own = {k: v for k, v in table.items() if k not in subtables}
    subs = {k: table[k] for k in subtables if k in table}
    return own, subs


def config_from_dict(data: dict[str, Any], base: SimConfig | None = None) -> SimConfig:
    """SimConfig from a parsed TOML document (sections as in the module docstring)."""
    cfg = base or SimConfig()
    known = {"robot", "motor", "drive", "world", "start", "stepping", "faults", "path", "imu"}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"unknown sections {sorted(unknown)} (known: {sorted(known)})")
    changes: dict[str, Any] = {}
    if "robot" in data:
        own, subs = _split(data["robot"], "caster")
        caster = _build(CasterParams, subs.get("caster", {}), "robot.caster")
        changes["robot"] = _build(RobotParams, own, "robot", caster=caster)
    motor = data.get("motor", {})
    drive_own, drive_sides = _split(data.get("drive", {}), "left", "right")
    for side, default in (("left", cfg.left), ("right", cfg.right)):
        table = {**motor, **drive_own, **drive_sides.get(side, {})}
        if table:
            base_vals = {"node_id": default.node_id, "direction": default.direction}
            base_vals.update(table)
            changes[side] = _build(DriveParams, base_vals, f"drive.{side}")
    if "world" in data:
        own, subs = _split(data["world"], "obstacles")
        if "slope_deg" in own:
            own["slope"] = math.radians(own.pop("slope_deg"))
        if "slope_azimuth_deg" in own:
            own["slope_azimuth"] = math.radians(own.pop("slope_azimuth_deg"))
        obstacles = tuple(_build(Obstacle, o, "world.obstacles") for o in subs.get("obstacles", []))
        changes["world"] = _build(WorldParams, own, "world", obstacles=obstacles)
    if "start" in data:
        s = data["start"]
        extra = set(s) - {"x", "y", "heading"}
        if extra:
            raise ValueError(f"[start]: unknown keys {sorted(extra)}")
        changes["start"] = (
            float(s.get("x", 0.0)),
            float(s.get("y", 0.0)),
            float(s.get("heading", 0.0)),
        )
    if "stepping" in data:
        allowed = {
            "physics_dt",
            "cycle",
            "lockstep_timeout",
            "solver_iterations",
            "cone_friction",
            "mode",
        }
        extra = set(data["stepping"]) - allowed
        if extra:
            raise ValueError(f"[stepping]: unknown keys {sorted(extra)}")
        changes.update(data["stepping"])
    if "faults" in data:
        own, subs = _split(data["faults"], "encoder_freeze", "disarm", "payload_shift")
        changes["faults"] = _build(
            FaultConfig,
            own,
            "faults",
            encoder_freeze=tuple(
                _build(EncoderFreeze, e, "faults.encoder_freeze")
                for e in subs.get("encoder_freeze", [])
            ),
            disarm=tuple(_build(Disarm, e, "faults.disarm") for e in subs.get("disarm", [])),
            payload_shift=tuple(
                _build(PayloadShift, e, "faults.payload_shift")
                for e in subs.get("payload_shift", [])
            ),
        )
    if "imu" in data:
        own, subs = _split(data["imu"], "silence", "stuck", "bias_step")
        changes["imu"] = _build(
            ImuConfig,
            own,
            "imu",
            silence=tuple(_build(ImuSilence, e, "imu.silence") for e in subs.get("silence", [])),
            stuck=tuple(_build(ImuStuck, e, "imu.stuck") for e in subs.get("stuck", [])),
            bias_step=tuple(
                _build(ImuBiasStep, e, "imu.bias_step") for e in subs.get("bias_step", [])
            ),
        )
    if "path" in data:
        extra = set(data["path"]) - {"file"}
        if extra:
            raise ValueError(f"[path]: unknown keys {sorted(extra)}")
        changes["path_file"] = data["path"].get("file")
    return replace(cfg, **changes)


def load_config(path: str | Path, base: SimConfig | None = None) -> SimConfig:
    """SimConfig from a TOML file laid out like config/sim.toml."""
    with open(path, "rb") as f:
        return config_from_dict(tomllib.load(f), base)
