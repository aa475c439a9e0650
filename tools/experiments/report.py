"""summary.json of a run and docs/results.md of the whole set.

``summarize(scenario, run_output, laps, duration)`` turns a run's telemetry into its
summary (metrics of :mod:`tools.experiments.metrics`); ``write_results(...)`` renders the
table (scenario x controller x metric), per-lap tables, the paper's expectations checked
against the numbers, and the figures, stating machine and commit.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

from diffbot_hw.pathfile import load_path
from tools.experiments.contact import lap_contact, read_contact
from tools.experiments.metrics import lap_metrics, overall, read_telemetry
from tools.experiments.scenarios import ROOT, RunOutput, Scenario, paper_lap

#: Scenarios of the report in table order.
REPORT_SET = (
    "A",
    "pp_A",
    "pp_A_pi",
    "B",
    "pp_B",
    "pp_B_pi",
    "pp_B_soft",
    "obstacles",
    "pp_obstacles",
    "obstacles_5cm",
    "pp_obstacles_5cm",
    "no_env",
    "B_lap2",
    "no_feasibility",
    "ukf_paper",
    "payload_shift",
    "pp_payload_shift",
    "A_odometry",
    "A_odometry_no_imu",
    "B_odometry",
    "B_odometry_no_imu",
    "B_paper",
    "fastest",
    "fastest_slippery",
    "A_stadium",
    "A_hook",
)

#: Scenarios with a per-lap table, in page order.
PER_LAP = ("B", "B_paper", "fastest", "fastest_slippery", "A", "A_stadium", "A_hook", "pp_A",
           "pp_A_pi", "pp_B", "pp_B_pi", "pp_B_soft", "obstacles_5cm", "pp_obstacles_5cm",
           "payload_shift", "pp_payload_shift")  # fmt: skip


def summarize(sc: Scenario, run: RunOutput, laps: int, duration: float) -> dict[str, Any]:
    """summary.json content of one run (also written to ``run.out / 'summary.json'``)."""
    path = load_path(sc.path_file)
    tel = read_telemetry(run.csv)
    finished = run.reason.startswith("finished")
    per_lap, cte, head = lap_metrics(tel, path, finished, laps, run.plan_lap_time)
    contact_file = run.out / "plant.csv"
    contact = read_contact(contact_file) if contact_file.exists() else None
    bound = run.plan_lap_time
    for lap in per_lap:
        if contact is not None:
            lap.update(lap_contact(contact, lap["t_start"], lap["t_end"]))
    whole = overall(tel, cte, head)
    if contact is not None:
        # Up to the daemon's last cycle: the plant keeps stepping while the daemon shuts
        # down (seconds of standstill, or of a robot lying on its side), and how many of
        # those steps it takes depends on the wall clock, not on the run.
        t_end = float(tel["t"][-1]) if len(tel["t"]) else -math.inf
        whole.update(lap_contact(contact, -math.inf, t_end))
    summary = {
        "scenario": sc.name,
        "title": sc.title,
        "controller": sc.controller_label,
        "kind": sc.kind,
        "setup": sc.setup,
        "laps_requested": laps,
        "duration_limit": duration,
        "exit_code": run.exit_code,
        "reason": run.reason,
        "cycles": run.cycles,
        "wall_s": run.wall,
        "paper_lap_time": paper_lap(sc),
        "plant_events": run.plant_events,
        "z_range": list(run.z_range),
        "tipped_over": run.tipped,
        "plan_lap_time": bound,
        "laps": per_lap,
        "overall": whole,
    }
    (run.out / "summary.json").write_text(json.dumps(_finite(summary), indent=2))
    return summary


def _finite(obj: Any) -> Any:
    """JSON has no NaN: write None for non-finite floats."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def git_commit() -> str:
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
            check=True,
        ).stdout.strip()  # fmt: skip
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "controller", "diffbot_hw", "sim", "tools"],
            cwd=ROOT, capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
        return rev + (" (with uncommitted changes in the source tree)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _f(v: Any, fmt: str = ".3f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, fmt)


def _complete(s: dict) -> list[dict]:
    return [lap for lap in s["laps"] if lap["complete"]] or s["laps"]


def _mean(values: list[float]) -> float:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    return sum(vals) / len(vals) if vals else math.nan


def row_metrics(s: dict) -> dict[str, float]:
    """The table's numbers of one run: means over its complete laps, worst lap, overall."""
    laps = _complete(s)
    done = [lap for lap in s["laps"] if lap["complete"]]
    return {
        "laps": len(done),
        "lap_time": _mean([lap["lap_time"] for lap in done]),
        "rms_cte": s["overall"]["rms_cte"],
        "worst_lap_rms": max((lap["rms_cte"] for lap in laps), default=math.nan),
        "max_cte": s["overall"]["max_cte"],
        "rms_cte_daemon": s["overall"]["rms_cte_daemon"],
        "rms_heading": s["overall"]["rms_heading"],
        "saturation": s["overall"]["saturation"],
    }


def _end(s: dict) -> str:
    end = s["reason"].split(":")[0] or "?"
    return end + (", tipped over" if s.get("tipped_over") else "")


def _pct(v: Any) -> str:
    return "–" if v is None else _f(100 * v, ".1f")


def _lap_table(s: dict) -> list[str]:
    paper = s.get("paper_lap_time")
    lines = [
        "| lap | time [s] | paper [s] | plan bound [s] | RMS CTE [m] | max CTE [m] "
        "| RMS CTE daemon [m] | RMS heading [rad] | saturation [%] | min wheel load [N] "
        "| lift-off [%] | slip [%] | max slip [m/s] |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for lap in s["laps"]:
        mark = "" if lap["complete"] else " (incomplete)"
        lines.append(
            f"| {lap['lap']}{mark} | {_f(lap['lap_time'], '.2f')} | {_f(paper, '.0f')} "
            f"| {_f(lap.get('plan_lap_time'), '.2f')} | {_f(lap['rms_cte'])} "
            f"| {_f(lap['max_cte'])} | {_f(lap['rms_cte_daemon'])} | {_f(lap['rms_heading'])} "
            f"| {_pct(lap['saturation'])} | {_f(lap.get('min_wheel_load'), '.0f')} "
            f"| {_pct(lap.get('lift_share'))} | {_pct(lap.get('slip_share'))} "
            f"| {_f(lap.get('max_slip'), '.2f')} |"
        )
    return lines


def _laps_of(s: dict, flying: bool = False) -> list[dict]:
    """Complete laps; with ``flying`` those between the standing start and the last lap,
    which ends at rest (the lap time includes the braking)."""
    laps = [lap for lap in s["laps"] if lap["complete"]]
    return laps[1:-1] if flying else laps


def targets(sums: dict[str, dict]) -> list[str]:
    """Issue 10's targets checked against the numbers (true pose, every complete lap)."""
    out: list[str] = []

    def ok(flag: bool) -> str:
        return "**met**" if flag else "**not met**"

    def errors(name: str, rms: float, mx: float | None) -> tuple[bool, str]:
        laps = _laps_of(sums[name]) or sums[name]["laps"]
        r = [lap["rms_cte"] for lap in laps]
        m = [lap["max_cte"] for lap in laps]
        good = bool(laps) and max(r) <= rms and (mx is None or max(m) <= mx)
        text = f"lap RMS {_f(min(r))}-{_f(max(r))} m (≤ {rms:g})"
        if mx is not None:
            text += f", lap max {_f(min(m))}-{_f(max(m))} m (≤ {mx:g})"
        return good, text

    def lift(name: str) -> tuple[bool, str]:
        ov = sums[name]["overall"]
        if ov.get("min_wheel_load") is None:
            return False, "wheel loads not recorded"
        good = (ov.get("lift_share") or 0.0) == 0.0
        return good, (
            f"min wheel load {_f(ov['min_wheel_load'], '.0f')} N, lift-off in "
            f"{_pct(ov.get('lift_share'))} % of cycles"
        )

    if "B" in sums:
        good, text = errors("B", 0.01, 0.03)
        lgood, ltext = lift("B")
        times = ", ".join(_f(lap["lap_time"], ".1f") for lap in _laps_of(sums["B"]))
        out.append(
            f"- `B`: every lap RMS ≤ 1 cm, max ≤ 3 cm, no lift-off: {ok(good and lgood)} "
            f"({text}; {ltext}); lap times {times} s beside the paper's 22 s."
        )
    for name, limit in (("fastest", 14.0), ("fastest_slippery", 15.0)):
        if name in sums:
            fly = _laps_of(sums[name], flying=True)
            times = [lap["lap_time"] for lap in fly]
            tgood = bool(fly) and max(times) <= limit
            good, text = errors(name, 0.03, 0.10)
            tt = ", ".join(_f(v, ".2f") for v in times) or "none"
            bound = sums[name].get("plan_lap_time")
            out.append(
                f"- `{name}`: flying laps (between the standing start and the last lap) "
                f"≤ {limit:g} s: {ok(tgood)} ({tt} s; the plan's "
                f"bound {_f(bound, '.2f')} s); every lap RMS ≤ 3 cm, max ≤ 10 cm: "
                f"{ok(good)} ({text})."
            )
    if "A" in sums:
        good, text = errors("A", 0.005, None)
        out.append(f"- `A`: every lap RMS ≤ 5 mm: {ok(good)} ({text}).")
    for name in ("A_stadium", "A_hook"):
        if name in sums:
            good, text = errors(name, 0.015, 0.05)
            out.append(
                f"- `{name}` (curvature jumps, setup A): RMS ≤ 1.5 cm, max ≤ 5 cm: "
                f"{ok(good)} ({text}; end: {_end(sums[name])})."
            )
    return out


def expectations(sums: dict[str, dict]) -> list[str]:
    """The paper's claims (issue 7, Section IV.B) checked against the numbers."""
    out: list[str] = []

    def ok(flag: bool) -> str:
        return "**yes**" if flag else "**no**"

    m = {k: row_metrics(v) for k, v in sums.items()}
    for setup, paper in (("A", 29.0), ("B", 22.0)):
        if setup in m:
            lt = m[setup]["lap_time"]
            out.append(
                f"- Setup {setup} lap time {_f(lt, '.1f')} s against the paper's ≈ {paper:.0f} s: "
                f"within 10 %: {ok(abs(lt - paper) <= 0.1 * paper)}."
            )
    if "A" in sums:
        laps = _complete(sums["A"])
        early = [lap["rms_cte"] for lap in laps[:3]]
        late = [lap["rms_cte"] for lap in laps[3:5]]
        if early and late:
            out.append(
                f"- Setup A: RMS cross-track laps 1-3 {', '.join(_f(v) for v in early)} m, "
                f"laps 4-5 {', '.join(_f(v) for v in late)} m; error larger in the corrupted "
                f"laps 4-5 than in laps 1-3: {ok(min(late) > max(early))}."
            )
        out.append(
            f"- Setup A saturation {_f(100 * m['A']['saturation'], '.1f')} % of cycles "
            f"(paper: no saturation): below 1 %: {ok(m['A']['saturation'] < 0.01)}."
        )
    if "B" in m:
        out.append(
            f"- Setup B saturates ({_f(100 * m['B']['saturation'], '.1f')} % of cycles) yet stays "
            f"on the path (max cross-track {_f(m['B']['max_cte'])} m): saturation > 5 % and "
            f"max below 0.5 m: {ok(m['B']['saturation'] > 0.05 and m['B']['max_cte'] < 0.5)}."
        )
    for abl, ref in (("no_env", "B_lap2"), ("no_feasibility", "B"), ("ukf_paper", "B")):
        if abl in m and ref in m:
            a, r = m[abl], m[ref]
            # Fewer complete laps (tipped over, stuck) is worse whatever the error over the
            # part that was driven.
            worse = a["laps"] < r["laps"] or a["rms_cte"] > r["rms_cte"]
            out.append(
                f"- Ablation `{abl}` against `{ref}`: complete laps {a['laps']} vs {r['laps']}, "
                f"RMS cross-track {_f(a['rms_cte'])} vs "
                f"{_f(r['rms_cte'])} m, max {_f(a['max_cte'])} vs {_f(r['max_cte'])} m; "
                f"worse than the full controller: {ok(worse)}."
            )
    pairs = [(n, f"pp_{n}") for n in ("A", "B", "obstacles", "obstacles_5cm", "payload_shift")]
    pairs[1:1] = [("A", "pp_A_pi")]
    pairs[3:3] = [("B", "pp_B_pi"), ("B", "pp_B_soft")]
    for n, pp in pairs:
        if n in m and pp in m:
            a, b = m[n], m[pp]
            ends = f" (ends: {_end(sums[n])} / {_end(sums[pp])})"
            out.append(
                f"- `{n}` vs `{pp}`: Pitkänen RMS / max cross-track {_f(a['rms_cte'])} / "
                f"{_f(a['max_cte'])} m "
                f"in {_f(a['lap_time'], '.1f')} s laps; {sums[pp]['controller']} "
                f"{_f(b['rms_cte'])} / "
                f"{_f(b['max_cte'])} m in {_f(b['lap_time'], '.1f')} s laps; Pitkänen lower RMS: "
                f"{ok(a['rms_cte'] < b['rms_cte'])}{ends}."
            )
    return out


#: Everything after this line of docs/results.md is kept when the report is rewritten.
PRESERVED_MARKER = "<!-- sections below are not generated by `diffbot-experiment report` -->"


def write_results(
    sums: dict[str, dict],
    figures: list[Path],
    file: Path,
    laps: int,
    quick: bool,
    wall: float,
) -> Path:
    """Render docs/results.md."""
    file.parent.mkdir(parents=True, exist_ok=True)
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Results: the paper's experiments over the bus",
        "",
        f"Generated by `diffbot-experiment report --laps {laps}{' --quick' if quick else ''}` "
        f"on {now}.",
        "",
        f"- Machine: {platform.platform()}, {platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}.",
        f"- Commit: {git_commit()}.",
        f"- Wall time of the runs: {sum(v.get('wall_s') or 0.0 for v in sums.values()):.0f} s "
        f"(this page and its figures: {wall:.0f} s).",
        "- Every run: the unchanged daemon (`diffbotd`'s `Daemon`) and the PyBullet plant in "
        "lockstep in one process (sim.link.PlantLink), 100 Hz; the daemon's pose is the "
        "plant's ground truth (ideal localisation, as in the paper's V-REP runs), except in "
        "the `*_odometry` rows: there it is the daemon's own odometry, with the gyro "
        "(`[imu]`) or, in `*_odometry_no_imu`, from the wheels alone (issue 11).",
        "- Cross-track error (CTE) is the distance of the plant's true pose to the nearest "
        "path point; *daemon* is the same from the pose the daemon used. Heading error is "
        "against the tangent at that nearest point. Saturation: share of cycles with a wheel "
        "force at its limit. Lap time: mean over complete laps (– when none completed; the "
        "other columns then cover the part that was driven).",
        "",
        "## Table",
        "",
        "| scenario | controller | laps | lap time [s] | plan bound [s] | RMS CTE [m] "
        "| worst-lap RMS [m] | max CTE [m] | RMS CTE daemon [m] | RMS heading [rad] "
        "| saturation [%] | min wheel load [N] | slip [%] | end |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for name, s in sums.items():
        m = row_metrics(s)
        ov = s["overall"]
        lines.append(
            f"| `{name}` | {s['controller']} | {m['laps']} | {_f(m['lap_time'], '.1f')} "
            f"| {_f(s.get('plan_lap_time'), '.1f')} "
            f"| {_f(m['rms_cte'])} | {_f(m['worst_lap_rms'])} | {_f(m['max_cte'])} "
            f"| {_f(m['rms_cte_daemon'])} | {_f(m['rms_heading'])} "
            f"| {_pct(m['saturation'])} | {_f(ov.get('min_wheel_load'), '.0f')} "
            f"| {_pct(ov.get('slip_share'))} | {_end(s)} |"
        )
    lines += ["", "Scenarios:", ""]
    lines += [f"- `{name}`: {s['title']}." for name, s in sums.items()]
    lines += [
        "",
        "## Set-up notes",
        "",
        "- Runs start at the figure-eight's crossing heading +45 degrees, as in the paper; "
        "the daemon picks the branch the robot is heading along (`start_on_path`).",
        "- The plant is PyBullet (issue 5): 0.2 m wheels with their rotating mass, a free "
        "caster, tyre mu 2.5, obstacle edges mu 0.9; the paper used V-REP/Vortex. The "
        "paper's Table I gains and UKF settings are used unchanged, with the matched "
        "acceleration low-pass at its default `accel_filter_tau = 0.01` s (chosen from "
        "the measurements in the section *Re-tune: accel_filter_tau* below).",
        "- Every Pitkänen row uses the traction window (`wheel_window = 'ground'`, the "
        "default) except `B_paper`, `no_env` and `B_lap2` (the paper's motor window: the "
        "latter two hold a corrupted estimate, the only robot description the daemon gets, "
        "so the window's loads would be a 35 kg robot's). The speed planner "
        "(`speed_planner = true`) runs in `B`, `no_feasibility`, `ukf_paper`, `fastest`, "
        "`fastest_slippery`, `A_stadium` and `A_hook`; the setup-A rows `A`, "
        "`obstacles*` and `payload_shift` run the paper's request unplanned.",
        "- A 10 cm step is half the wheel radius: statically a wheel needs tan 60° = 1.73 "
        "times its load to climb it, and the edge impact keeps only (r - h)/r = 1/2 of the "
        "speed, so 1.5 m/s gives ~18 J of the ~69 J the climb needs. `obstacles_5cm` is the "
        "same run with 5 cm cuboids. A run is cut at twice its nominal time plus 20 s "
        "(end = `duration`); *tipped over*: {B} left its ride height by > 0.15 m.",
        "- Runs are deterministic: the daemon and the plant step in lockstep in one "
        "process on the plant's simulated clock (sim.link), so a run repeats bit for bit "
        "whatever the machine's load (the same scenario's first laps agree to the last "
        "digit between a 2-lap and a 5-lap run).",
        "- The baseline's gains: `controller/pure_pursuit.py` docstring and "
        "`tools/experiments/tune_pure_pursuit.py`. `pp_*` rows send wheel speeds to the "
        "drives' velocity mode (vel_gain 1.0 Nm/(rev/s), vel_integrator_gain 5.0 Nm/rev, "
        "set at arming from `[axes.*]`), as diff_drive_controller with odrive_ros2_control "
        "does; `pp_*_pi` rows run the per-wheel PI in the daemon and send forces.",
    ]
    lines += ["", "## The paper's expectations, checked", ""]
    lines += expectations(sums)
    lines += ["", "## Targets (issue 10), checked", ""]
    lines += targets(sums)
    lines += ["", "## Per lap", ""]
    lines += [
        "Per lap: the lap time beside the paper's (setups A and B on the figure-eight) and "
        "the speed planner's flying-lap bound (`SpeedPlan.lap_time`, where a plan is used; "
        "it bounds laps after the standing start); true cross-track error; saturation; "
        "from the plant (`plant.csv`, `tools/experiments/contact.py`): the smaller drive "
        "wheel's normal load from PyBullet's contacts (min over the lap), the share of "
        "cycles with a drive wheel below 1 N (lift-off), the share of cycles slipping (a "
        "tyre's slip speed or {B}'s sideways speed above 0.05 m/s) and the largest slip "
        "speed.",
        "",
    ]
    for name in PER_LAP:
        if name in sums:
            lines += [f"### `{name}` ({sums[name]['controller']})", ""]
            lines += _lap_table(sums[name]) + [""]
    lines += ["## Figures", ""]
    for fig in figures:
        rel = os.path.relpath(fig, file.parent)
        lines += [f"![{fig.stem}]({rel})", ""]
    # Sections written by other tools (the sweeps) after this marker survive a new report.
    tail = ""
    if file.exists():
        old = file.read_text()
        at = old.find(PRESERVED_MARKER)
        if at >= 0:
            tail = "\n" + old[at:]
    file.write_text("\n".join(lines) + "\n" + tail)
    return file
