"""Reading a run back: per-lap summary and plots from the daemon's telemetry CSV.

The CSV is the one :class:`diffbot_hw.telemetry.TelemetryWriter` writes (columns
:data:`diffbot_hw.telemetry.COLUMNS`). A lap ends where the target's lap counter steps; the
last lap ends with the run. The cross-track error is the column the daemon wrote (distance
of its pose estimate to the nearest path point); where the plant's true pose is in the CSV,
the true cross-track error is computed here the same way, on the target's branch.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np

from controller.path import BezierPath


@dataclasses.dataclass(frozen=True)
class LapSummary:
    lap: int  # 1-based
    time: float  # [s]
    rms: float  # cross-track error of the daemon's pose [m]
    max: float
    true_rms: float  # of the plant's true pose [m], NaN without ground truth
    true_max: float
    heading_rms: float  # [rad]
    saturated: float  # share of cycles with at least one wheel at a window bound
    complete: bool  # the lap ran over the whole path (not cut by the end of the run)


def read_telemetry(csv_path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a telemetry CSV as float arrays (the feasibility case as strings)."""
    with Path(csv_path).open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{csv_path}: empty telemetry file")
    header, body = rows[0], rows[1:]
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        col = [r[j] for r in body]
        if name == "feasibility":
            out[name] = np.array(col, dtype=object)
        else:
            out[name] = np.array([float(v) if v != "" else math.nan for v in col])
    return out


def merge_truth(
    tel: dict[str, np.ndarray],
    truth_csv: str | Path,
    offset: float = 0.0,
    tolerance: float = 1e-4,
) -> int:
    """Fill the telemetry's ``true_x``, ``true_y``, ``true_heading`` from the plant's ground
    truth file (``diffbot-sim --truth``: ``t,x,y,heading`` at simulated time), matching rows
    by time: in lockstep the daemon's control time plus ``offset`` [s] (the IMU's settle
    before control time starts, :class:`diffbot_hw.imu.ImuParams`) is the plant's simulated
    time. A row without a truth row within ``tolerance`` [s] keeps NaN. Returns the rows
    matched."""
    truth = read_telemetry(truth_csv)
    tt = truth["t"]
    t = tel["t"] + offset
    n = t.size
    for name in ("true_x", "true_y", "true_heading"):
        tel[name] = np.full(n, math.nan)
    if tt.size == 0 or n == 0:
        return 0
    order = np.argsort(tt, kind="stable")
    tt = tt[order]
    j = np.clip(np.searchsorted(tt, t), 1, tt.size - 1) if tt.size > 1 else np.zeros(n, int)
    if tt.size > 1:
        j = np.where(np.abs(tt[j - 1] - t) <= np.abs(tt[j] - t), j - 1, j)
    ok = np.abs(tt[j] - t) <= tolerance
    for name, col in (("true_x", "x"), ("true_y", "y"), ("true_heading", "heading")):
        tel[name][ok] = truth[col][order][j[ok]]
    return int(ok.sum())


def true_cross_track(tel: dict[str, np.ndarray], path: BezierPath) -> np.ndarray:
    """Distance of the plant's true {B} to the path, searched near the target's s."""
    tx, ty, s = tel["true_x"], tel["true_y"], tel["target_s"]
    out = np.full(tx.shape, math.nan)
    for i in range(tx.size):
        if math.isfinite(tx[i]) and math.isfinite(ty[i]):
            out[i] = path.nearest(tx[i], ty[i], s_hint=s[i], window=2.0)[1]
    return out


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def _max(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else math.nan


def lap_summary(tel: dict[str, np.ndarray], path: BezierPath) -> list[LapSummary]:
    """Per-lap figures of a run (closed paths; an open path is one 'lap')."""
    t = tel["t"]
    if t.size == 0:
        return []
    lap = tel["lap"].astype(int)
    xte = tel["cross_track_error"]
    true_xte = true_cross_track(tel, path)
    herr = tel["heading_error"]
    sat = np.maximum(tel["sat_left"], tel["sat_right"])
    out = []
    for k in np.unique(lap):
        idx = np.nonzero(lap == k)[0]
        t0 = t[idx[0]]
        # The lap ends where the next starts (the first row of lap k+1), else at the end.
        end = idx[-1] + 1 if idx[-1] + 1 < t.size else idx[-1]
        complete = idx[-1] + 1 < t.size or tel["target_s"][idx[-1]] > path.length - 0.1
        out.append(
            LapSummary(
                lap=int(k) + 1,
                time=float(t[end] - t0),
                rms=_rms(xte[idx]),
                max=_max(xte[idx]),
                true_rms=_rms(true_xte[idx]),
                true_max=_max(true_xte[idx]),
                heading_rms=_rms(herr[idx]),
                saturated=float(np.mean(sat[idx])),
                complete=bool(complete),
            )
        )
    return out


def format_laps(laps: list[LapSummary]) -> str:
    """A table of the laps: the cross-track error of the daemon's own pose ("belief") and,
    where the run had ground truth, of the plant's true pose ("truth")."""
    truth = any(math.isfinite(lap.true_rms) for lap in laps)
    head0 = f"{'':>3} {'':>9} {'cross-track, belief':^19} "
    head1 = f"{'lap':>3} {'time [s]':>9} {'RMS [mm]':>9} {'max [mm]':>9} "
    head2 = f"{'':>3} {'':>9} {'':>9} {'':>9} "
    if truth:
        head0 += f"{'cross-track, truth':^19} "
        head1 += f"{'true RMS':>9} {'true max':>9} "
        head2 += f"{'[mm]':>9} {'[mm]':>9} "
    lines = [head0.rstrip()]
    lines += [head1 + f"{'heading':>9} {'saturated':>10}", head2 + f"{'RMS [deg]':>9}"]
    for lap in laps:
        row = f"{lap.lap:3d} {lap.time:9.2f} {1e3 * lap.rms:9.1f} {1e3 * lap.max:9.1f} "
        if truth:
            row += f"{1e3 * lap.true_rms:9.1f} {1e3 * lap.true_max:9.1f} "
        row += f"{math.degrees(lap.heading_rms):9.2f} {100 * lap.saturated:9.1f}%"
        lines.append(row + ("" if lap.complete else "  (partial)"))
    return "\n".join(lines)


def plot_run(tel: dict[str, np.ndarray], path: BezierPath, png: str | Path, title: str) -> Path:
    """Driven path against the reference, cross-track error, wheel forces vs limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = 800
    ref = [path.at(path.length * i / n) for i in range(n + 1)]
    fig, ax = plt.subplots(2, 2, figsize=(13, 8))
    a = ax[0, 0]
    a.plot([p.x for p in ref], [p.y for p in ref], color="tab:orange", lw=4, alpha=0.6,
           label="reference")  # fmt: skip
    a.plot(tel["x"], tel["y"], color="k", lw=0.8, label="driven (daemon's pose)")
    if np.isfinite(tel["true_x"]).any():
        a.plot(tel["true_x"], tel["true_y"], color="tab:blue", lw=0.8, ls="--",
               label="driven (plant's true pose)")  # fmt: skip
    a.set_aspect("equal")
    a.set_xlabel("x [m]")
    a.set_ylabel("y [m]")
    a.legend(loc="upper right", fontsize=8)
    a = ax[0, 1]
    a.plot(tel["t"], 1e3 * tel["cross_track_error"], lw=0.8, color="k", label="daemon's pose")
    true_xte = true_cross_track(tel, path)
    if np.isfinite(true_xte).any():
        a.plot(tel["t"], 1e3 * true_xte, lw=0.8, color="tab:blue", label="true pose")
    a.set_xlabel("t [s]")
    a.set_ylabel("cross-track error [mm]")
    a.legend(loc="upper right", fontsize=8)
    for a, side in ((ax[1, 0], "left"), (ax[1, 1], "right")):
        t = tel["t"]
        a.plot(t, tel[f"f_{side}_hi"], color="tab:red", lw=0.8, label="limits (eq. 33)")
        a.plot(t, tel[f"f_{side}_lo"], color="tab:red", lw=0.8)
        a.plot(t, tel[f"f_{side}"], color="tab:blue", lw=0.6, label="command")
        a.set_xlabel("t [s]")
        a.set_ylabel(f"{side} wheel force [N]")
        a.legend(loc="lower right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png
