"""The world the robot drives in: ground, optional slope, 10 cm cuboid obstacles, the path.

The path is only drawn (the simulator never follows it): it comes in as points or as a
callable returning points, so sim/ needs nothing from controller/. `load_path_points` reads
the project's Bezier control-point files (config/paths/*.json, *.toml) with the robot side's
reader, `diffbot_hw.pathfile`, and samples them.

Slope: an infinite uniform incline is modelled by tilting gravity, g = -g0 (cos b z +
sin b u) with u the horizontal uphill direction; the contact geometry stays that of a
flat floor, which is exact for a uniform slope and keeps obstacles and path drawing flat.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from diffbot_hw.pathfile import read_path

__all__ = [
    "Obstacle",
    "World",
    "WorldParams",
    "bezier_points",
    "load_path_points",
    "obstacles_on_path",
]

Point = tuple[float, float]


@dataclass(frozen=True)
class Obstacle:
    """A fixed cuboid on the floor: centre (x, y) [m], yaw [rad] of its length axis,
    length [m] along that axis (the driving direction when crossed square), width [m]
    across it, height [m] (paper Fig. 8: 10 cm)."""

    x: float
    y: float
    yaw: float = 0.0
    length: float = 0.3
    width: float = 1.2
    height: float = 0.10


@dataclass(frozen=True)
class WorldParams:
    """gravity [m/s^2]; slope [rad] of the floor and slope_azimuth [rad], the world
    direction of the uphill; ground_friction is multiplied by the wheels' coefficient
    (Bullet combines friction as the product), so 1.0 keeps the wheels' mu.
    obstacle_friction likewise for the cuboids: 0.36 gives mu = 0.9 at their edges with
    the default tyre (painted wood or steel has less grip than the floor), below the
    tan(theta) = 1.73 a wheel needs to creep over a 10 cm step (sim/robot.py)."""

    gravity: float = 9.81
    slope: float = 0.0
    slope_azimuth: float = 0.0
    ground_friction: float = 1.0
    obstacle_friction: float = 0.36
    obstacles: tuple[Obstacle, ...] = field(default_factory=tuple)


def bezier_points(segments: Sequence[Sequence[Point]], per_segment: int = 40) -> list[Point]:
    """Points along a chain of cubic Bezier segments, each given by 4 control points."""
    out: list[Point] = []
    for k, seg in enumerate(segments):
        (x0, y0), (x1, y1), (x2, y2), (x3, y3) = seg
        start = 0 if k == 0 else 1
        for i in range(start, per_segment + 1):
            t = i / per_segment
            s = 1.0 - t
            b0, b1, b2, b3 = s * s * s, 3 * s * s * t, 3 * s * t * t, t * t * t
            out.append(
                (b0 * x0 + b1 * x1 + b2 * x2 + b3 * x3, b0 * y0 + b1 * y1 + b2 * y2 + b3 * y3)
            )
    return out


def obstacles_on_path(
    points: Sequence[Point],
    fractions: Sequence[float],
    length: float = 0.3,
    width: float = 1.2,
    height: float = 0.10,
) -> tuple[Obstacle, ...]:
    """Cuboids centred on the path at the given fractions of its arc length, their length
    axis along the local tangent, so the robot meets them square (paper Fig. 8)."""
    if len(points) < 2:
        raise ValueError("need at least two path points")
    cum = [0.0]
    for (x0, y0), (x1, y1) in zip(points, points[1:], strict=False):
        cum.append(cum[-1] + math.hypot(x1 - x0, y1 - y0))
    out = []
    for frac in fractions:
        target = (frac % 1.0) * cum[-1]
        i = next(k for k in range(1, len(cum)) if cum[k] >= target)
        (x0, y0), (x1, y1) = points[i - 1], points[i]
        seg = cum[i] - cum[i - 1]
        u = 0.0 if seg == 0 else (target - cum[i - 1]) / seg
        out.append(
            Obstacle(
                x0 + u * (x1 - x0),
                y0 + u * (y1 - y0),
                math.atan2(y1 - y0, x1 - x0),
                length,
                width,
                height,
            )
        )
    return tuple(out)


def load_path_points(path: str | Path, per_segment: int = 40) -> tuple[list[Point], bool]:
    """Sampled points and the closed flag of a path file (``diffbot_hw.pathfile``; a bad
    file raises its ``PathError``, a ValueError naming the file and the segment)."""
    cp = read_path(path)
    return bezier_points(cp.segments, per_segment), cp.closed


class World:
    """Ground, gravity, obstacles and the drawn path in one PyBullet client."""

    def __init__(
        self,
        client: int,
        params: WorldParams,
        path: Sequence[Point] | Callable[[], Sequence[Point]] | None = None,
        closed: bool = False,
        draw: bool = False,
    ) -> None:
        import pybullet as pb

        self.client = client
        self.params = params
        g = params.gravity
        b = params.slope
        az = params.slope_azimuth
        # Downhill pull: gravity tilted towards -u (u = uphill direction).
        pb.setGravity(
            -g * math.sin(b) * math.cos(az),
            -g * math.sin(b) * math.sin(az),
            -g * math.cos(b),
            physicsClientId=client,
        )
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client)
        self.ground = pb.createMultiBody(0, plane, physicsClientId=client)
        pb.changeDynamics(
            self.ground, -1, lateralFriction=params.ground_friction, physicsClientId=client
        )
        self.obstacles: list[int] = []
        for ob in params.obstacles:
            half = (ob.length / 2, ob.width / 2, ob.height / 2)
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client)
            vis = -1
            if draw:
                vis = pb.createVisualShape(
                    pb.GEOM_BOX,
                    halfExtents=half,
                    rgbaColor=(0.6, 0.2, 0.2, 1),
                    physicsClientId=client,
                )
            body = pb.createMultiBody(
                0,
                col,
                vis,
                basePosition=(ob.x, ob.y, ob.height / 2),
                baseOrientation=pb.getQuaternionFromEuler((0, 0, ob.yaw)),
                physicsClientId=client,
            )
            pb.changeDynamics(
                body, -1, lateralFriction=params.obstacle_friction, physicsClientId=client
            )
            self.obstacles.append(body)
        points = list(path() if callable(path) else (path or []))
        self.path: list[Point] = [(float(x), float(y)) for x, y in points]
        self.closed = closed
        if draw:
            self.draw_path()

    def draw_path(self, color: tuple[float, float, float] = (1.0, 0.5, 0.0)) -> None:
        """Draw the path on the floor as debug lines (visible in the GUI only)."""
        import pybullet as pb

        pts = self.path + (self.path[:1] if self.closed and self.path else [])
        for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
            pb.addUserDebugLine(
                (x0, y0, 0.005), (x1, y1, 0.005), color, lineWidth=3, physicsClientId=self.client
            )
