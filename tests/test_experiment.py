"""diffbot-experiment: short versions of every scenario over the bus, metrics, figures, report.

One module fixture runs ``diffbot-experiment report`` on every scenario cut to 2 s of
simulated time after a 0.3 s [imu] settle (daemon + PyBullet plant in lockstep on a
virtual bus); the tests then check the outputs and recompute metrics from the telemetry
independently (a dense polyline of the path for the true cross-track error instead of
``BezierPath.nearest``).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import polyline_distance
from mcap.reader import make_reader

from diffbot_hw.pathfile import load_path
from sim.faults import PayloadShift
from tools import experiment
from tools.experiments.metrics import lap_metrics, read_telemetry
from tools.experiments.report import REPORT_SET
from tools.experiments.scenarios import FIGURE_EIGHT, SCENARIOS, run_scenario

DURATION = 2.0
SETTLE = 0.3  # [s] of [imu] standstill (the scenarios' own 3 s measure the gyro bias)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    work, figs, results = root / "runs", root / "figures", root / "results.md"
    code = experiment.main(
        ["report", "--duration", str(DURATION), "--settle", str(SETTLE), "--work", str(work),
         "--figures", str(figs), "--results", str(results), "--no-progress"]
    )  # fmt: skip
    assert code == 0
    return work, figs, results


@pytest.mark.parametrize("name", REPORT_SET)
def test_each_scenario_writes_outputs_with_finite_metrics(report, name):
    work, _, _ = report
    run = work / name
    for f in ("telemetry.csv", "summary.json", "config.json"):
        assert (run / f).exists(), f
    s = json.loads((run / "summary.json").read_text())
    assert s["exit_code"] == 0, s["reason"]
    assert s["reason"].startswith("duration")
    assert s["cycles"] >= DURATION / 0.01
    assert s["laps"], "no lap rows"
    for lap in s["laps"]:
        for key in (
            "lap_time",
            "rms_cte",
            "max_cte",
            "rms_cte_daemon",
            "rms_heading",
            "saturation",
        ):
            assert lap[key] is not None and math.isfinite(lap[key]), key
        assert 0.0 <= lap["saturation"] <= 1.0
        assert lap["rms_cte"] <= lap["max_cte"] + 1e-12
    # The robot moved along the path and stayed near it in the first 2 s.
    tel = read_telemetry(run / "telemetry.csv")
    assert tel["target_s"][-1] - tel["target_s"][0] > 0.5
    assert s["overall"]["max_cte"] < 0.5


@pytest.mark.parametrize("name", ["A", "pp_B", "obstacles", "no_feasibility"])
def test_metrics_agree_with_an_independent_recomputation(report, name):
    work, _, _ = report
    s = json.loads((work / name / "summary.json").read_text())
    with open(work / name / "telemetry.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t"]) for r in rows])
    lap = s["laps"][0]
    assert lap["lap_time"] == pytest.approx(t[-1] - t[0])
    daemon = np.array([float(r["cross_track_error"]) for r in rows])
    assert lap["rms_cte_daemon"] == pytest.approx(np.sqrt(np.mean(daemon**2)), rel=1e-9)
    sat = np.mean([r["sat_left"] == "1" or r["sat_right"] == "1" for r in rows])
    assert lap["saturation"] == pytest.approx(sat)
    # True cross-track error against a dense polyline of the control points (400 chords
    # a segment: chord sagitta < 1e-6 m), not the controller's path code.
    x = np.array([float(r["true_x"]) for r in rows])
    y = np.array([float(r["true_y"]) for r in rows])
    ref = polyline_distance(x, y)
    assert lap["rms_cte"] == pytest.approx(np.sqrt(np.mean(ref**2)), abs=2e-4)
    assert lap["max_cte"] == pytest.approx(np.max(ref), abs=2e-4)


@pytest.mark.parametrize("name", ["A", "B", "B_lap2"])
def test_wheel_load_and_plan_lap_time_per_lap(report, name):
    work, _, _ = report
    s = json.loads((work / name / "summary.json").read_text())
    with open(work / name / "telemetry.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    loads = [float(r[c]) for r in rows for c in ("load_left", "load_right")]
    lap = s["laps"][0]
    if SCENARIOS[name].controller.get("wheel_window") == "motor":
        assert lap["min_predicted_load"] is None  # NaN in the JSON: no loads predicted
    else:
        assert lap["min_predicted_load"] == pytest.approx(min(loads))
        # statics bound: two wheels and a caster share the weight, so the least wheel load
        # at this pace lies between 0 and the whole weight (m = 35 kg in setups A and B)
        assert 0.0 < lap["min_predicted_load"] < 35.0 * 9.81
    if SCENARIOS[name].controller.get("speed_planner"):
        # a lap can be no faster than the whole path at the wheels' no-load speed (5 m/s)
        length = load_path(FIGURE_EIGHT).length
        assert length / 5.0 < lap["plan_lap_time"] < 120.0
        assert all(math.isfinite(float(r["v_limit"])) for r in rows)
    else:
        assert lap["plan_lap_time"] is None
        assert all(math.isnan(float(r["v_limit"])) for r in rows)


def test_scenarios_differ_where_they_should(report):
    work, _, _ = report
    cfg = {n: json.loads((work / n / "config.json").read_text()) for n in REPORT_SET}
    assert cfg["B"]["daemon"]["axes"]["left"]["stall_force"] == 150.0
    assert cfg["B"]["plant"]["stall_force"] == 150.0
    assert cfg["A"]["plant"]["stall_force"] == 300.0
    assert cfg["pp_A"]["daemon"]["controller"]["kind"] == "pure_pursuit"
    assert cfg["no_env"]["daemon"]["controller"]["estimate_environment"] is False
    assert cfg["no_env"]["daemon"]["robot"]["mass"] == pytest.approx(35.0)  # corrupted(1)
    assert cfg["no_feasibility"]["daemon"]["controller"]["feasibility"] is False
    assert cfg["ukf_paper"]["daemon"]["controller"]["ukf_model"] == "paper"
    assert len(cfg["obstacles"]["plant"]["obstacles"]) >= 1
    assert cfg["obstacles"]["daemon"]["controller"]["speed"] == {"base": 1.5, "amplitude": 0.0}
    # The environment estimate is zero exactly where it is switched off (and for the baseline).
    for name, zero in (("no_env", True), ("pp_B", True), ("B", False)):
        tel = read_telemetry(work / name / "telemetry.csv")
        assert bool(np.all(tel["fx_env"] == 0.0) and np.all(tel["tau_env"] == 0.0)) == zero


def test_report_page_and_figures(report):
    _, figs, results = report
    text = results.read_text()
    for name in REPORT_SET:
        assert f"`{name}`" in text
    assert "CPUs" in text and "Commit:" in text
    names = ("fig3_path", "fig4_pose_error", "fig5_wheel_forces", "fig6_velocities",
             "fig7_env_force", "fig8_ablations", "fig9_baseline",
             "fig10_payload_shift")  # fmt: skip
    for f in names:
        png = figs / f"{f}.png"
        assert png.exists() and png.stat().st_size > 5000, f
        assert f"{f}.png" in text


def test_run_command_progress_and_run_figures(tmp_path, capsys):
    out = tmp_path / "run"
    code = experiment.main(["run", "pp_A", "--out", str(out), "--duration", "1.0"])
    assert code == 0
    captured = capsys.readouterr()
    assert "[" in captured.err and "%" in captured.err  # the progress bar
    assert json.loads(captured.out)["overall"]["rms_cte"] >= 0.0
    # The Foxglove file beside the CSV: one record per CSV row, at simulated time.
    rows = (out / "telemetry.csv").read_text().splitlines()[1:]
    with (out / "run.mcap").open("rb") as fh:
        summary = make_reader(fh).get_summary()
    counts = summary.statistics.channel_message_counts
    by_topic = {c.topic: counts.get(i, 0) for i, c in summary.channels.items()}
    assert by_topic["/cycle"] == len(rows) > 50
    assert summary.statistics.message_end_time < 10e9  # seconds of simulated time
    assert experiment.main(["figures", str(out)]) == 0
    for f in ("path", "pose_error", "wheel_forces", "velocities", "env_force"):
        assert (out / f"{f}.png").stat().st_size > 5000


def test_run_imu_seed_reaches_the_plant(tmp_path, capsys):
    """--imu-seed seeds the plant's IMU: its noise (the gyro column) differs from the
    default seed's, and config.json records it."""
    gyro = {}
    for seed in (None, 3):
        out = tmp_path / f"seed{seed}"
        args = ["run", "A_odometry", "--out", str(out), "--duration", "0.5", "--no-mcap"]
        assert experiment.main(args + ([] if seed is None else ["--imu-seed", str(seed)])) == 0
        cfg = json.loads((out / "config.json").read_text())
        assert cfg["plant"]["imu_seed"] == (0 if seed is None else seed)
        gyro[seed] = read_telemetry(out / "telemetry.csv")["gyro_yaw_rate"]
    capsys.readouterr()
    n = min(len(gyro[None]), len(gyro[3]))
    assert n > 20 and not np.array_equal(gyro[None][:n], gyro[3][:n])


def test_payload_shift_reaches_the_plant(tmp_path):
    sc = replace(SCENARIOS["payload_shift"], payload_shift=(PayloadShift(0.5, 0.4, -0.4, 48.0),))
    res = run_scenario(sc, tmp_path, laps=1, duration=1.5)
    assert res.exit_code == 0
    assert any("PayloadShift" in e for e in res.plant_events)


def test_lap_metrics_on_synthetic_telemetry():
    # Two laps of known, constant offsets along the path normal: 2 cm, then 5 cm.
    path = load_path(FIGURE_EIGHT)
    n = 200
    s = np.concatenate([np.linspace(1.0, 29.0, n), np.linspace(1.0, 29.0, n)])
    off = np.concatenate([np.full(n, 0.02), np.full(n, -0.05)])
    pts = [path.at(float(v)) for v in s]
    tel = {
        "t": np.arange(2 * n) * 0.01,
        "lap": np.concatenate([np.zeros(n), np.ones(n)]),
        "target_s": s,
        "true_x": np.array([p.x - o * p.dy for p, o in zip(pts, off, strict=True)]),
        "true_y": np.array([p.y + o * p.dx for p, o in zip(pts, off, strict=True)]),
        "true_heading": np.array([p.alpha + 0.1 for p in pts]),
        "cross_track_error": np.abs(off),
        "heading_error": np.full(2 * n, 0.1),
        "sat_left": np.concatenate([np.ones(50), np.zeros(2 * n - 50)]),
        "sat_right": np.zeros(2 * n),
        "v": np.ones(2 * n),
    }
    laps, _, _ = lap_metrics(tel, path, finished=False)
    assert [lap["complete"] for lap in laps] == [True, False]
    # path.at() interpolates positions linearly between table rows (30 per metre): the
    # construction itself is off the exact curve by up to the chord sagitta, ~1.3e-4 m
    # at this path's tightest curvature, hence 3e-4.
    assert laps[0]["rms_cte"] == pytest.approx(0.02, abs=3e-4)
    assert laps[1]["max_cte"] == pytest.approx(0.05, abs=3e-4)
    assert laps[0]["rms_heading"] == pytest.approx(0.1, abs=1e-6)
    assert laps[0]["saturation"] == pytest.approx(50 / n)
    assert laps[1]["saturation"] == 0.0
    assert laps[0]["lap_time"] == pytest.approx(n * 0.01)
