"""Per-lap metrics of a run from its telemetry CSV (:data:`diffbot_hw.telemetry.COLUMNS`).

For each lap (the ``lap`` column: laps completed by the controller's progress):

- ``lap_time`` [s]: time span of the lap's cycles (the last lap includes the braking);
- ``rms_cte``/``max_cte`` [m]: true cross-track error, the distance of the plant's ground
  truth ``(true_x, true_y)`` to the nearest path point (searched within 2 m of the
  controller's progress ``target_s`` so that the figure-eight's crossing cannot switch
  branches); ``rms_cte_daemon``/``max_cte_daemon``: the same from the daemon's own pose
  (the ``cross_track_error`` column);
- ``rms_heading`` [rad]: true heading minus the tangent at that nearest point (the same
  definition for every controller); ``rms_heading_daemon``: the controller's own
  ``heading_error`` column (Pitkänen: against the target {T}, which may lead or lag);
- ``saturation`` [0..1]: share of cycles in which at least one wheel force was at its limit
  (``sat_left`` or ``sat_right``);
- ``mean_speed`` [m/s] and ``complete`` (False for a lap the run stopped in);
- ``min_predicted_load`` [N]: the least predicted normal load of either wheel in the lap (the
  ``load_left``/``load_right`` columns; NaN with the motor-only window or in telemetry
  written before those columns existed; the plant's measured loads are in
  :mod:`tools.experiments.contact`);
- ``plan_lap_time`` [s]: the speed planner's own lap-time bound (``SpeedPlan.lap_time``,
  passed in by the caller; NaN without a plan), the same for every lap;
- ``t_start``, ``t_end`` [s]: the lap's span (what ``lap_time`` measures), to match other
  per-cycle records of the run (the plant's, :mod:`tools.experiments.contact`, which also
  gives the slip share from PyBullet's contacts).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from controller.path import BezierPath

STRING_COLUMNS = ("feasibility",)


def read_telemetry(path: str | Path) -> dict[str, np.ndarray]:
    """The CSV as one array per column (floats; ``feasibility`` as strings)."""
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    cols: dict[str, np.ndarray] = {}
    for i, name in enumerate(header):
        values = [r[i] for r in rows]
        if name in STRING_COLUMNS:
            cols[name] = np.array(values, dtype=object)
        else:
            cols[name] = np.array([float(v) if v != "" else math.nan for v in values])
    return cols


def true_errors(tel: dict[str, np.ndarray], path: BezierPath) -> tuple[np.ndarray, np.ndarray]:
    """Per row: true cross-track error [m] and true heading error [rad] (see module doc)."""
    n = len(tel["t"])
    cte = np.full(n, math.nan)
    head = np.full(n, math.nan)
    for i in range(n):
        x, y, h, s = tel["true_x"][i], tel["true_y"][i], tel["true_heading"][i], tel["target_s"][i]
        if not (math.isfinite(x) and math.isfinite(y)):
            continue
        hint = s if math.isfinite(s) else None
        s_near, d = path.nearest(x, y, s_hint=hint, window=2.0 if hint is not None else None)
        cte[i] = d
        head[i] = math.remainder(h - path.at(s_near).alpha, 2.0 * math.pi)
    return cte, head


def _rms(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else math.nan


def _min(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.min(a)) if a.size else math.nan


def _max(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.max(np.abs(a))) if a.size else math.nan


def lap_metrics(
    tel: dict[str, np.ndarray],
    path: BezierPath,
    finished: bool,
    n_laps: int | None = None,
    plan_lap_time: float = math.nan,
) -> tuple[list[dict[str, Any]], np.ndarray, np.ndarray]:
    """Metrics per lap; ``finished``: the run ended at the end of its last lap;
    ``plan_lap_time`` [s]: the speed plan's lap time where the run had one.

    ``n_laps``: the laps the run was asked for; cycles counted beyond them (the target
    wraps at the stop point when the run starts a little past s = 0, and the robot brakes
    after it) belong to the last lap.
    """
    cte, head = true_errors(tel, path)
    laps = tel["lap"].astype(int)
    if n_laps is not None:
        laps = np.minimum(laps, n_laps - 1)
    t = tel["t"]
    sat = (tel["sat_left"] > 0) | (tel["sat_right"] > 0)
    nan_col = np.full(t.shape, math.nan)
    load = np.fmin(tel.get("load_left", nan_col), tel.get("load_right", nan_col))
    out = []
    last = int(laps.max()) if laps.size else -1
    for k in range(last + 1):
        m = laps == k
        if not m.any():
            continue
        tk = t[m]
        # A lap lasts from its first cycle to the next lap's first cycle.
        nxt = np.nonzero(laps > k)[0]
        end = t[nxt[0]] if nxt.size else tk[-1]
        dist = np.sum(np.abs(tel["v"][m])) * (np.median(np.diff(t)) if t.size > 1 else 0.0)
        duration = float(end - tk[0])
        out.append(
            {
                "lap": k + 1,
                "complete": bool(k < last or finished),
                "t_start": float(tk[0]),
                "t_end": float(end),
                "lap_time": duration,
                "rms_cte": _rms(cte[m]),
                "max_cte": _max(cte[m]),
                "rms_cte_daemon": _rms(tel["cross_track_error"][m]),
                "max_cte_daemon": _max(tel["cross_track_error"][m]),
                "rms_heading": _rms(head[m]),
                "rms_heading_daemon": _rms(tel["heading_error"][m]),
                "saturation": float(np.mean(sat[m])),
                "mean_speed": float(dist / duration) if duration > 0 else math.nan,
                "min_predicted_load": _min(load[m]),
                "plan_lap_time": float(plan_lap_time),
            }
        )
    return out, cte, head


def overall(tel: dict[str, np.ndarray], cte: np.ndarray, head: np.ndarray) -> dict[str, float]:
    """The whole run's metrics (same definitions as per lap)."""
    sat = (tel["sat_left"] > 0) | (tel["sat_right"] > 0)
    return {
        "duration": float(tel["t"][-1] - tel["t"][0]) if tel["t"].size else 0.0,
        "rms_cte": _rms(cte),
        "max_cte": _max(cte),
        "rms_cte_daemon": _rms(tel["cross_track_error"]),
        "max_cte_daemon": _max(tel["cross_track_error"]),
        "rms_heading": _rms(head),
        "saturation": float(np.mean(sat)) if sat.size else math.nan,
    }
