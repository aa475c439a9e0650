"""Issue 10's experiment metrics: the plant's tyre record (tools.experiments.contact), the
planner's bound in the summary, the curvature-jump path files, and the targets' verdicts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_speed_plan import hook, stadium

from diffbot_hw.pathfile import ControlPoints, load_path, read_path
from sim.robot import RobotParams
from tools.experiments.contact import LIFT_LOAD, SLIP_SPEED, lap_contact, read_contact
from tools.experiments.report import targets
from tools.experiments.scenarios import PATHS, SCENARIOS, run_scenario

G = 9.81


@pytest.mark.parametrize(("file", "make"), [("stadium.json", stadium), ("hook.json", hook)])
def test_curvature_jump_files_are_the_tested_paths(file, make) -> None:
    assert read_path(PATHS / file) == ControlPoints.of(make())


@pytest.fixture(scope="module")
def short_b_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("b")
    run = run_scenario(SCENARIOS["B"], out, laps=1, duration=3.0)
    assert run.exit_code == 0, run.reason
    return run


@pytest.fixture(scope="module")
def short_b(short_b_run):
    return short_b_run.out


def test_plant_loads_carry_the_weight_and_the_tyres_roll(short_b) -> None:
    """Statics: the floor carries the whole robot (mean over the run; the chassis barely
    moves vertically), every contact pushes; setup B with the planner neither lifts a
    wheel nor slips in its first 3 s, and rolling tyres creep far below the threshold."""
    c = read_contact(short_b / "plant.csv")
    total = c["load_left"] + c["load_right"] + c["load_caster"]
    assert len(total) >= 300
    weight = RobotParams().total_mass * G
    assert np.mean(total[20:]) == pytest.approx(weight, rel=0.02)
    assert np.all(c["load_left"] > LIFT_LOAD) and np.all(c["load_right"] > LIFT_LOAD)
    for k in ("slip_left", "slip_right", "lateral"):
        assert np.max(np.abs(c[k])) < 0.5 * SLIP_SPEED, k
    m = lap_contact(c, -math.inf, math.inf)
    assert m["lift_share"] == 0.0 and m["slip_share"] == 0.0
    assert m["min_wheel_load"] == pytest.approx(min(c["load_left"].min(), c["load_right"].min()))


def test_summary_holds_the_plan_bound_and_the_tyres(short_b_run) -> None:
    from tools.experiments.report import summarize

    s = summarize(SCENARIOS["B"], short_b_run, 1, 3.0)
    # the figure-eight at 150 N: a flying lap well under the request's 22 s, and no
    # faster than its length at the 5 m/s no-load speed
    assert load_path(PATHS / "figure_eight.json").length / 5.0 < s["plan_lap_time"] < 20.0
    lap = s["laps"][0]
    assert lap["plan_lap_time"] == s["plan_lap_time"]
    for k in ("min_wheel_load", "lift_share", "slip_share", "max_slip"):
        assert math.isfinite(lap[k]), k


def test_the_whole_run_tyre_figures_end_at_the_daemons_last_cycle(short_b_run, tmp_path) -> None:
    """plant.csv goes on while the daemon shuts down, for a wall-clock-dependent number
    of steps: rows after the last telemetry row must not enter the run's figures."""
    import csv
    import dataclasses
    import shutil

    from tools.experiments.report import summarize

    out = tmp_path / "run"
    shutil.copytree(short_b_run.out, out)
    before = summarize(SCENARIOS["B"], dataclasses.replace(short_b_run, out=out), 1, 3.0)
    with open(out / "plant.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    header, last = rows[0], rows[-1]
    t_last = float(last[0])
    tail = []
    for k in range(1, 200):  # a shutdown tail: the robot on its side, wheels spinning
        row = dict(zip(header, last, strict=True))
        row.update(t=f"{t_last + 0.01 * k:.2f}", load_left="0.0", slip_left="5.0")
        tail.append([row[h] for h in header])
    with open(out / "plant.csv", "a", newline="", encoding="utf-8") as fh:
        csv.writer(fh).writerows(tail)
    after = summarize(SCENARIOS["B"], dataclasses.replace(short_b_run, out=out), 1, 3.0)
    for k in ("min_wheel_load", "lift_share", "slip_share", "max_slip"):
        assert after["overall"][k] == before["overall"][k], k


def test_lap_contact_windows_and_thresholds() -> None:
    t = np.arange(10) * 0.01
    c = {
        "t": t,
        "load_left": np.array([100, 90, 0.5, 80, 70, 60, 50, 40, 30, 20], float),
        "load_right": np.full(10, 150.0),
        "load_caster": np.full(10, 100.0),
        "slip_left": np.array([0, 0, 0.2, 0, 0, 0, 0, 0, 0, 0], float),
        "slip_right": np.array([0, 0, 0, -0.06, 0, 0, 0, 0, 0, 0], float),
        "lateral": np.array([0, 0, 0, 0, 0.04, 0, 0, 0, 0, 0], float),
    }
    first = lap_contact(c, 0.0, 0.045)  # rows 0-4
    assert first["min_wheel_load"] == 0.5
    assert first["lift_share"] == pytest.approx(1 / 5)
    assert first["slip_share"] == pytest.approx(2 / 5)  # 0.2 and 0.06; 0.04 is below
    assert first["max_slip"] == pytest.approx(0.2)
    rest = lap_contact(c, 0.05, 1.0)
    assert rest["min_wheel_load"] == 20.0 and rest["slip_share"] == 0.0
    assert math.isnan(lap_contact(c, 5.0, 6.0)["min_wheel_load"])


def _sum(laps, bound=None, load=100.0, lift=0.0):
    rows = [{"lap": i + 1, "complete": True, "lap_time": t, "rms_cte": r, "max_cte": m}
            for i, (t, r, m) in enumerate(laps)]  # fmt: skip
    return {"laps": rows, "plan_lap_time": bound, "reason": "finished: x",
            "overall": {"min_wheel_load": load, "lift_share": lift}}  # fmt: skip


def test_target_verdicts() -> None:
    good_b = _sum([(22.5, 0.004, 0.012), (22.4, 0.009, 0.029)])
    bad_b = _sum([(22.5, 0.004, 0.012), (22.4, 0.009, 0.031)])
    lifted = _sum([(22.5, 0.004, 0.012)], load=0.0, lift=0.01)
    for sums, met in ((good_b, True), (bad_b, False), (lifted, False)):
        line = targets({"B": sums})[0]
        assert ("**met**" in line) == met, line
    # neither the standing start nor the last lap (ending at rest) count for the lap
    # time, every lap counts for the error
    fast = _sum([(15.3, 0.003, 0.005), (13.9, 0.003, 0.005), (17.0, 0.003, 0.005)], 13.2)
    slow = _sum([(13.0, 0.003, 0.005), (14.1, 0.003, 0.005), (13.0, 0.003, 0.005)], 13.2)
    wild = _sum([(15.3, 0.003, 0.11), (13.9, 0.003, 0.005), (17.0, 0.003, 0.005)], 13.2)
    assert targets({"fastest": fast})[0].count("**met**") == 2
    assert "≤ 14 s: **not met**" in targets({"fastest": slow})[0]
    assert targets({"fastest": wild})[0].count("**not met**") == 1
    assert "**not met**" in targets({"A": _sum([(31.0, 0.004, 0.01), (30.0, 0.006, 0.01)])})[0]
    assert "**met**" in targets({"A_stadium": _sum([(20.0, 0.007, 0.02)])})[0]


# Measured (PyBullet, true pose, setup A with the planner): hook to its end RMS 9 mm, max
# 36 mm; stadium laps RMS 5.7 / 7.1 mm, max 19 / 20 mm (issue 10: <= 1.5 cm, <= 5 cm).
@pytest.mark.parametrize(("name", "laps"), [("A_hook", 1), ("A_stadium", 1)])
def test_curvature_jumps_on_the_plant(tmp_path, name, laps) -> None:
    from tools.experiments.metrics import lap_metrics, read_telemetry

    sc = SCENARIOS[name]
    run = run_scenario(sc, tmp_path, laps=laps)
    assert run.reason.startswith("finished"), run.reason
    per_lap, cte, _ = lap_metrics(read_telemetry(run.csv), load_path(sc.path_file), True, laps)
    assert len(per_lap) == laps and all(lap["complete"] for lap in per_lap)
    c = read_contact(tmp_path / "plant.csv")
    assert lap_contact(c, -math.inf, math.inf)["slip_share"] == 0.0
    e = cte[np.isfinite(cte)]
    assert np.sqrt(np.mean(e**2)) <= 0.015 and e.max() <= 0.05, (np.sqrt(np.mean(e**2)), e.max())


# Measured (PyBullet, 8 s, no IMU so no slip flag intervenes): with the loads from the
# delivered acceleration the robot crosses the first 5 cm cuboid (s = 2.1 m) and is at
# s = 8.1 m, {B} lifted 0.06 m, max cross-track 50 mm; with the differenced speeds a wheel's
# window collapses at the edge and the robot rolls over at t = 4.82 s.
@pytest.mark.parametrize("source", ["delivered", "measured"])
def test_a_wheel_meeting_a_step_keeps_its_traction_window(tmp_path, source) -> None:
    from dataclasses import replace

    from tools.experiments.metrics import read_telemetry

    sc = replace(SCENARIOS["obstacles_5cm"], imu=None)
    run = run_scenario(
        sc, tmp_path, laps=1, duration=8.0, overrides={"controller": {"load_acceleration": source}}
    )
    tel = read_telemetry(run.csv)
    if source == "measured":
        assert run.tipped, run.z_range
        return
    assert not run.tipped and run.reason.startswith("duration"), run.reason
    assert tel["target_s"][-1] > 6.0  # past the first cuboid and on along the path
    assert np.nanmax(tel["cross_track_error"]) < 0.1
