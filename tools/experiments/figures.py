"""Figures from telemetry: the paper's Figs. 3-8 and the baseline comparison.

``figures(run_dir)`` on one run (``telemetry.csv`` + ``config.json``) writes
``path.png`` (Fig. 3), ``pose_error.png`` (Fig. 4), ``wheel_forces.png`` (Fig. 5),
``velocities.png`` (Fig. 6) and ``env_force.png`` (Fig. 7). On a report directory (one
sub-directory per scenario) it writes the paper's set: ``fig3_path.png`` (A | B),
``fig4_pose_error.png`` (A over B), ``fig5_wheel_forces.png``, ``fig6_velocities.png``,
``fig7_env_force.png`` (B), ``fig8_ablations.png`` (10 cm | 5 cm obstacles | no
environment estimate | no feasibility scaling) and ``fig9_baseline.png`` (pose error,
Pitkänen against pure pursuit, A and B).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from controller.path import BezierPath  # noqa: E402
from diffbot_hw.pathfile import load_path  # noqa: E402
from tools.experiments.metrics import read_telemetry, true_errors  # noqa: E402
from tools.experiments.scenarios import FIGURE_EIGHT  # noqa: E402

Tel = dict[str, np.ndarray]


def _path_xy(path: BezierPath) -> tuple[np.ndarray, np.ndarray]:
    s = np.linspace(0.0, path.length, 600)
    pts = [path.at(float(v)) for v in s]
    return np.array([p.x for p in pts]), np.array([p.y for p in pts])


def _lap_lines(ax, tel: Tel) -> None:
    lap = tel["lap"]
    for i in np.nonzero(np.diff(lap) > 0)[0]:
        ax.axvline(tel["t"][i + 1], color="0.7", lw=0.6, ls="--")


def plot_path(ax, tel: Tel, path: BezierPath, title: str, obstacles=(), wheels=False) -> None:
    """Fig. 3: the path (orange) and the true trajectory of {B} (black)."""
    px, py = _path_xy(path)
    ax.plot(px, py, color="tab:orange", lw=2.0, label="path")
    x, y = tel["true_x"], tel["true_y"]
    ax.plot(x, y, color="k", lw=0.6, label="robot (truth)")
    if wheels:
        h = tel["true_heading"]
        for sign, name in ((1, "left wheel"), (-1, "right wheel")):
            ax.plot(x - sign * 0.3 * np.sin(h), y + sign * 0.3 * np.cos(h), lw=0.4,
                    color="tab:blue" if sign > 0 else "tab:green", label=name)  # fmt: skip
    for o in obstacles:
        c, s = math.cos(o["yaw"]), math.sin(o["yaw"])
        hl, hw = o["length"] / 2, o["width"] / 2
        corners = [(o["x"] + c * a - s * b, o["y"] + s * a + c * b)
                   for a, b in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]  # fmt: skip
        ax.add_patch(Polygon(corners, closed=True, color="tab:red", alpha=0.5))
    if x.size:
        ax.plot(x[0], y[0], "o", color="tab:green", ms=5, label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=6, loc="upper right")


def plot_pose_error(ax, tel: Tel, path: BezierPath, title: str, cte=None, head=None) -> None:
    """Fig. 4: cross-track error (truth and daemon) and heading error against time."""
    if cte is None or head is None:
        cte, head = true_errors(tel, path)
    t = tel["t"]
    ax.plot(t, cte, lw=0.7, color="k", label="cross-track, truth [m]")
    ax.plot(t, tel["cross_track_error"], lw=0.5, color="tab:blue", ls=":",
            label="cross-track, daemon pose [m]")  # fmt: skip
    ax.plot(t, np.abs(head), lw=0.6, color="tab:red", alpha=0.7, label="|heading error| [rad]")
    _lap_lines(ax, tel)
    ax.set_xlabel("t [s]")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=6, loc="upper left")
    ax.grid(alpha=0.3)


def plot_wheel_forces(axes, tel: Tel, title: str) -> None:
    """Fig. 5: commanded wheel force against the available window, left over right."""
    t = tel["t"]
    for ax, side in zip(axes, ("left", "right"), strict=True):
        ax.fill_between(t, tel[f"f_{side}_lo"], tel[f"f_{side}_hi"], color="0.9", label="window")
        ax.plot(t, tel[f"f_{side}_hi"], color="tab:red", lw=0.6, label="f_max")
        ax.plot(t, tel[f"f_{side}_lo"], color="tab:red", lw=0.6, ls="--", label="f_min")
        ax.plot(t, tel[f"f_{side}"], color="k", lw=0.5, label="f_cl")
        _lap_lines(ax, tel)
        ax.set_ylabel(f"{side} wheel [N]")
        ax.legend(fontsize=6, loc="upper right", ncol=4)
        ax.grid(alpha=0.3)
    axes[0].set_title(title, fontsize=9)
    axes[-1].set_xlabel("t [s]")


def plot_velocities(axes, tel: Tel, title: str) -> None:
    """Fig. 6: commanded v_B,cl, measured v_B, and the yaw rate."""
    t = tel["t"]
    axes[0].plot(t, tel["v_cmd"], color="tab:orange", lw=0.8, label="v_B,cl (commanded)")
    axes[0].plot(t, tel["v"], color="k", lw=0.6, label="v_B (measured)")
    axes[0].set_ylabel("[m/s]")
    axes[1].plot(t, tel["omega"], color="tab:blue", lw=0.6, label="omega_B")
    axes[1].set_ylabel("[rad/s]")
    for ax in axes:
        _lap_lines(ax, tel)
        ax.legend(fontsize=6, loc="upper right")
        ax.grid(alpha=0.3)
    axes[0].set_title(title, fontsize=9)
    axes[-1].set_xlabel("t [s]")


def plot_env_force(ax, tel: Tel, title: str) -> None:
    """Fig. 7: the UKF's environmental force estimate (eq. 32)."""
    t = tel["t"]
    ax.plot(t, tel["tau_env"], lw=0.6, label="tau_B,env [Nm]")
    ax.plot(t, tel["fx_env"], lw=0.6, label="f_Bx,env [N]")
    _lap_lines(ax, tel)
    ax.set_xlabel("t [s]")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=6, loc="upper right")
    ax.grid(alpha=0.3)


def _load(run: Path) -> tuple[Tel, dict]:
    tel = read_telemetry(run / "telemetry.csv")
    cfg_file = run / "config.json"
    cfg = json.loads(cfg_file.read_text()) if cfg_file.exists() else {}
    return tel, cfg


def _save(fig, file: Path) -> Path:
    fig.tight_layout()
    fig.savefig(file, dpi=110)
    plt.close(fig)
    return file


def run_figures(run: Path, path: BezierPath | None = None) -> list[Path]:
    """The per-run figures (Figs. 3-7 of one run) in ``run``."""
    path = path or load_path(FIGURE_EIGHT)
    tel, cfg = _load(run)
    name = cfg.get("scenario", run.name)
    obstacles = cfg.get("plant", {}).get("obstacles", [])
    cte, head = true_errors(tel, path)
    files = []
    fig, ax = plt.subplots(figsize=(7, 4))
    plot_path(ax, tel, path, f"{name}: path", obstacles, wheels=bool(obstacles))
    files.append(_save(fig, run / "path.png"))
    fig, ax = plt.subplots(figsize=(8, 3))
    plot_pose_error(ax, tel, path, f"{name}: pose error", cte, head)
    files.append(_save(fig, run / "pose_error.png"))
    fig, axes = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
    plot_wheel_forces(axes, tel, f"{name}: wheel forces and limits")
    files.append(_save(fig, run / "wheel_forces.png"))
    fig, axes = plt.subplots(2, 1, figsize=(8, 4), sharex=True)
    plot_velocities(axes, tel, f"{name}: velocities")
    files.append(_save(fig, run / "velocities.png"))
    fig, ax = plt.subplots(figsize=(8, 3))
    plot_env_force(ax, tel, f"{name}: estimated environmental force")
    files.append(_save(fig, run / "env_force.png"))
    return files


def report_figures(root: Path, out: Path, path: BezierPath | None = None) -> list[Path]:
    """The paper's Figs. 3-8 (+ the baseline comparison) from a report directory."""
    path = path or load_path(FIGURE_EIGHT)
    out.mkdir(parents=True, exist_ok=True)
    runs = {d.name: d for d in root.iterdir() if (d / "telemetry.csv").exists()}
    cache: dict[str, tuple[Tel, dict, np.ndarray, np.ndarray]] = {}

    def get(name: str):
        if name not in cache:
            tel, cfg = _load(runs[name])
            cte, head = true_errors(tel, path)
            cache[name] = (tel, cfg, cte, head)
        return cache[name]

    files = []
    pairs = [n for n in ("A", "B") if n in runs]
    if pairs:
        fig, axes = plt.subplots(1, len(pairs), figsize=(6 * len(pairs), 3.6), squeeze=False)
        for ax, n in zip(axes[0], pairs, strict=True):
            tel, _, _, _ = get(n)
            plot_path(ax, tel, path, f"Fig. 3: setup {n}")
        files.append(_save(fig, out / "fig3_path.png"))
        fig, axes = plt.subplots(len(pairs), 1, figsize=(9, 2.8 * len(pairs)), squeeze=False)
        for ax, n in zip(axes[:, 0], pairs, strict=True):
            tel, _, cte, head = get(n)
            plot_pose_error(ax, tel, path, f"Fig. 4: pose error, setup {n}", cte, head)
        files.append(_save(fig, out / "fig4_pose_error.png"))
    if "B" in runs:
        tel, _, _, _ = get("B")
        fig, axes = plt.subplots(2, 1, figsize=(9, 4.5), sharex=True)
        plot_wheel_forces(axes, tel, "Fig. 5: wheel forces and limits, setup B")
        files.append(_save(fig, out / "fig5_wheel_forces.png"))
        fig, axes = plt.subplots(2, 1, figsize=(9, 4), sharex=True)
        plot_velocities(axes, tel, "Fig. 6: velocities, setup B")
        files.append(_save(fig, out / "fig6_velocities.png"))
        fig, ax = plt.subplots(figsize=(9, 3))
        plot_env_force(ax, tel, "Fig. 7: estimated environmental force, setup B")
        files.append(_save(fig, out / "fig7_env_force.png"))
    abl = [n for n in ("obstacles", "obstacles_5cm", "no_env", "no_feasibility") if n in runs]
    if abl:
        titles = {
            "obstacles": "10 cm obstacles (setup A, v = 1.5)",
            "obstacles_5cm": "5 cm obstacles (setup A, v = 1.5)",
            "no_env": "no environmental force estimate (B)",
            "no_feasibility": "no feasibility estimation (B)",
        }
        fig, axes = plt.subplots(1, len(abl), figsize=(5 * len(abl), 3.2), squeeze=False)
        for ax, n in zip(axes[0], abl, strict=True):
            tel, cfg, _, _ = get(n)
            obstacles = cfg.get("plant", {}).get("obstacles", [])
            plot_path(ax, tel, path, f"Fig. 8: {titles[n]}", obstacles, wheels=bool(obstacles))
        files.append(_save(fig, out / "fig8_ablations.png"))
    cmp_ = [n for n in ("A", "B") if n in runs and f"pp_{n}" in runs]
    if cmp_:
        fig, axes = plt.subplots(len(cmp_), 1, figsize=(9, 2.8 * len(cmp_)), squeeze=False)
        for ax, n in zip(axes[:, 0], cmp_, strict=True):
            lines = ((n, "k", "Pitkänen"), (f"pp_{n}", "tab:purple", "pure pursuit (vel)"),
                     (f"pp_{n}_pi", "tab:orange", "pure pursuit + PI"))  # fmt: skip
            for name, color, label in lines:
                if name not in runs:
                    continue
                tel, _, cte, _ = get(name)
                ax.plot(tel["t"], cte, lw=0.7, color=color, label=f"{label}: cross-track [m]")
            ax.set_title(f"true cross-track error, setup {n}", fontsize=9)
            ax.set_xlabel("t [s]")
            ax.legend(fontsize=7, loc="upper left")
            ax.grid(alpha=0.3)
        files.append(_save(fig, out / "fig9_baseline.png"))
        fig, axes = plt.subplots(1, len(cmp_), figsize=(6 * len(cmp_), 3.6), squeeze=False)
        for ax, n in zip(axes[0], cmp_, strict=True):
            tel, _, _, _ = get(f"pp_{n}")
            plot_path(ax, tel, path, f"pure pursuit (drive velocity mode), setup {n}")
        files.append(_save(fig, out / "fig9_baseline_path.png"))
    if "payload_shift" in runs:
        tel, cfg, cte, _ = get("payload_shift")
        shifts = [p["at"] for p in cfg.get("plant", {}).get("payload_shift", [])]
        fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
        axes[0].plot(tel["t"], cte, lw=0.7, color="k", label="Pitkänen")
        if "pp_payload_shift" in runs:
            tel_pp, _, cte_pp, _ = get("pp_payload_shift")
            axes[0].plot(tel_pp["t"], cte_pp, lw=0.7, color="tab:purple", label="pure pursuit + PI")
        axes[0].set_ylabel("cross-track [m]")
        plot_env_force(axes[1], tel, "Pitkänen: estimated environmental force")
        for ax in axes:
            for at in shifts:
                ax.axvline(at, color="tab:red", lw=1.0, label="payload shift")
        axes[0].set_title("payload +10 kg and moved (+0.2, -0.2) m during the run", fontsize=9)
        axes[0].legend(fontsize=7, loc="upper right")
        axes[0].grid(alpha=0.3)
        files.append(_save(fig, out / "fig10_payload_shift.png"))
    return files
