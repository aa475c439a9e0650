"""What the plant's tyres did in a run: wheel loads from PyBullet's contacts, and slip.

The daemon's telemetry holds what the controller knew; the questions of issue 10 ("did a
wheel lift off, did it slip?") are about the plant. :class:`ContactProbe` is handed the
plant's :class:`sim.plant.GroundTruth` once per control cycle (``Plant(on_cycle=...)``)
and records per cycle (``plant.csv`` beside the telemetry):

- ``load_left``, ``load_right``, ``load_caster`` [N]: normal forces of each wheel's
  contacts with the floor, summed over PyBullet's contact points of the cycle's last
  physics step (``getContactPoints``, the reference tests/test_ground.py checks the
  quasi-static model against); 0 where the wheel has no contact (lift-off);
- ``slip_left``, ``slip_right`` [m/s]: longitudinal slip speed of the tyre, the wheel's
  rim speed ``r omega_wheel`` minus the ground speed of its contact point
  ``v - omega_B y_wheel`` (the chassis' true velocity, y_wheel = +-track/2);
- ``lateral`` [m/s]: the true sideways speed of {B} (the axle's midpoint), which rolling
  tyres do not allow.

A cycle *slips* when either wheel's slip speed or the lateral speed exceeds
:data:`SLIP_SPEED`; :func:`lap_contact` gives per lap the minimum wheel load, the cycles
without contact and the slip share. The obstacle scenarios' contacts with the cuboids are
not counted as floor loads.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

#: Slip speed above which a cycle counts as slipping [m/s]: twice the largest steady
#: creep measured on setup A (the tyre's compliance), far below a skid.
SLIP_SPEED = 0.05

#: A wheel carrying less than this [N] has left the floor.
LIFT_LOAD = 1.0

COLUMNS = ("t", "load_left", "load_right", "load_caster", "slip_left", "slip_right", "lateral")


class ContactProbe:
    """Per-cycle wheel loads and slip of a :class:`sim.plant.Plant` (see module doc)."""

    def __init__(self, plant: Any) -> None:
        import pybullet as pb

        self._pb = pb
        self._cid = plant.client
        self._floor = plant.world.ground
        self._robot = plant.robot
        r = plant.robot
        self._links = {r.wheels[0]: 0, r.wheels[1]: 1, r.caster_wheel: 2}
        p = plant.config.robot
        self._r = p.wheel_radius
        self._y = p.track / 2.0
        self.rows: list[tuple[float, ...]] = []

    def __call__(self, g: Any) -> None:
        robot = self._robot
        # One query for all three links (each contact's link index is its field 3), the
        # loads summed in the order the per-link queries list them: the same sums.
        links = self._links
        loads = [0, 0, 0]
        for c in self._pb.getContactPoints(robot.body, self._floor, physicsClientId=self._cid):
            i = links.get(c[3])
            if i is not None:
                loads[i] += c[9]
        slip_l = self._r * g.wheel_speed[0] - (g.v - g.omega * self._y)
        slip_r = self._r * g.wheel_speed[1] - (g.v + g.omega * self._y)
        self.rows.append((g.t, *loads, slip_l, slip_r, g.lateral))

    def write(self, file: Path) -> Path:
        with open(file, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMNS)
            w.writerows(self.rows)
        return file


def read_contact(file: str | Path) -> dict[str, np.ndarray]:
    """plant.csv as one float array per column."""
    with open(file, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        data = np.array([[float(v) for v in r] for r in reader], dtype=float)
    data = data.reshape(-1, len(header))
    return {name: data[:, i] for i, name in enumerate(header)}


def lap_contact(contact: dict[str, np.ndarray], t0: float, t1: float) -> dict[str, float]:
    """Over plant cycles with ``t0 <= t <= t1`` [s]: ``min_wheel_load`` [N] (either drive
    wheel), ``lift_share`` (cycles with a drive wheel below :data:`LIFT_LOAD`),
    ``slip_share`` (cycles slipping, module doc) and ``max_slip`` [m/s]."""
    t = contact["t"]
    m = (t >= t0) & (t <= t1)
    if not m.any():
        nan = math.nan
        return {"min_wheel_load": nan, "lift_share": nan, "slip_share": nan, "max_slip": nan}
    load = np.minimum(contact["load_left"][m], contact["load_right"][m])
    slip = np.maximum.reduce(
        [np.abs(contact[k][m]) for k in ("slip_left", "slip_right", "lateral")]
    )
    return {
        "min_wheel_load": float(load.min()),
        "lift_share": float(np.mean(load < LIFT_LOAD)),
        "slip_share": float(np.mean(slip > SLIP_SPEED)),
        "max_slip": float(slip.max()),
    }
