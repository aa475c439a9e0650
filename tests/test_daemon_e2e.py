"""diffbotd end to end against the simulated plant, setup A (300 N, v = 1 + 0.5 cos t).

(a) In process, lockstep over the virtual bus: config/robot-sim.toml for two laps of the
    figure-eight. Lap time = the time the target needs for one path length (the control
    time at which the telemetry's target wraps past the path length; lap 2 ends with the
    final stop). The paper's Fig. 3 run gives ~29 s a lap; we require 15 %.
(b) Across processes over python-can-remote: `diffbot-sim --interface remote --lockstep`
    and `diffbotd --config config/robot-sim.toml` as two processes, for one full lap
    without the final stop (--laps 2 --duration 33.5: 33.5 s is just past the 15 % bound,
    so a lap that takes longer shows up as a missing wrap). A one-lap run that ends in
    the stop takes 33.42 s (15.2 % over 29 s): the stop's deceleration costs 2 s.
(c) SIGINT / SIGTERM to a diffbotd process mid-run (plant in this process behind a
    python-can-remote server, so the drives' states can be read from the plant).
(d) Start-up failures: exit 4 naming the drive(s), 3 for a bus that cannot be opened, 2
    for a bad config naming the key.

Cross-track error bounds (measured on this plant, two laps, 2026-12-14): the odometry-
based column (what the controller tracks) RMS 0.4 mm, max 2.6 mm; the true one (plant
ground truth against the path, same nearest-point search) lap 1 RMS 56 mm, max 118 mm;
both laps RMS 75 mm, max 167 mm. The true error is the odometry's drift (tyre slip and
compliance in the plant), which the controller cannot see. Bounds: about 3-4x the
odometry figures (a controller regression moves them by decimetres, not by millimetres)
and about 2x the true ones (drift grows with distance; a broken odometry or controller
gives metres).
"""

from __future__ import annotations

import math
import re
import signal
import subprocess
import textwrap
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import free_port, fresh_channel, plant_command, spawn
from daemon_fixtures import (
    DIRECTION,
    FIGURE_EIGHT,
    IDLE,
    REPO,
    ROBOT_SIM_TOML,
    Outcome,
    Sniffer,
    assert_torques_inside_window,
    read_rows,
    run_in_process,
    script,
)
from drive_peer import DriveRig, bench_drive

from controller.feasibility import FeasibilityCase
from diffbot_hw.bus import serve_remote
from diffbot_hw.daemon import main
from diffbot_hw.pathfile import load_path
from diffbot_hw.protocol.codec import Cmd
from diffbot_hw.protocol.enums import AxisError
from sim.plant import GroundTruth, Plant
from sim.scenario import SimConfig

PATH = load_path(FIGURE_EIGHT)
PAPER_LAP = 29.0  # s, setup A (paper, Section IV)
PERIOD = 0.01

#: The telemetry columns issue 5 asks for.
ISSUE_COLUMNS = (
    "t x y heading v omega target_x target_y target_heading v_cmd cross_track_error "
    "heading_error f_left f_right f_left_lo f_left_hi f_right_lo f_right_hi tau_env fx_env "
    "feasibility sat_left sat_right lap period latency true_x true_y true_heading"
).split()
TEXT_COLUMNS = {"feasibility"}
#: The record's planner column (issue 10): NaN where the controller ran without a plan.
PLAN_COLUMNS = {"v_limit"}
# commanded wheel speeds: NaN for a controller that sends forces (this file's Pitkänen)
SPEED_COLUMNS = {"speed_left", "speed_right"}


def floats(rows: list[dict[str, str]], name: str) -> np.ndarray:
    return np.array([float(r[name]) for r in rows])


def lap_crossings(rows: list[dict[str, str]]) -> list[float]:
    """Control times at which the target's lap count went up."""
    lap = floats(rows, "lap")
    t = floats(rows, "t")
    return [float(t[i]) for i in range(1, len(lap)) if lap[i] > lap[i - 1]]


def true_cross_track(rows: list[dict[str, str]]) -> np.ndarray:
    """Distance of the plant's true {B} to the path, searched on the target's branch the
    way the telemetry's own column is (window 1 m around target_s)."""
    return np.array(
        [
            PATH.nearest(float(r["true_x"]), float(r["true_y"]), float(r["target_s"]), 1.0)[1]
            for r in rows
        ]
    )


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def assert_telemetry_rows(
    rows: list[dict[str, str]], cycles: int, truth: bool, plan: bool = False
) -> None:
    """Header with the issue's columns, one row per cycle at one period of control time
    each, every value finite (the first row's period has no previous cycle)."""
    assert rows, "no telemetry rows"
    missing = [c for c in ISSUE_COLUMNS if c not in rows[0]]
    assert not missing, missing
    assert len(rows) == cycles
    t = floats(rows, "t")
    assert t[0] == 0.0
    assert np.allclose(np.diff(t), PERIOD, atol=1e-6), "a cycle is missing or doubled"
    cases = {c.name for c in FeasibilityCase}
    for i, row in enumerate(rows):
        assert row["feasibility"] in cases, row["feasibility"]
        assert row["sat_left"] in ("0", "1") and row["sat_right"] in ("0", "1")
        for name, text in row.items():
            if name in TEXT_COLUMNS or (name == "period" and i == 0):
                continue
            if name.startswith("true_") and not truth:
                assert math.isnan(float(text)), (i, name, text)
                continue
            if name in PLAN_COLUMNS and not plan:
                assert math.isnan(float(text)), (i, name, text)
                continue
            if name in SPEED_COLUMNS:
                assert math.isnan(float(text)), (i, name, text)
                continue
            assert math.isfinite(float(text)), (i, name, text)
        f_l, f_r = float(row["f_left"]), float(row["f_right"])
        assert float(row["f_left_lo"]) - 1e-6 <= f_l <= float(row["f_left_hi"]) + 1e-6
        assert float(row["f_right_lo"]) - 1e-6 <= f_r <= float(row["f_right_hi"]) + 1e-6
        for side, f in (("left", f_l), ("right", f_r)):
            # the effective window is the motor window narrowed by the traction window
            # [-t, t] (or the motor's bound nearest zero where they do not overlap), and
            # the command lies in it
            lo, hi = float(row[f"f_{side}_lo"]), float(row[f"f_{side}_hi"])
            e_lo, e_hi = float(row[f"f_{side}_eff_lo"]), float(row[f"f_{side}_eff_hi"])
            t_w = float(row[f"traction_{side}"])
            assert lo - 1e-9 <= e_lo <= e_hi <= hi + 1e-9, (i, side, lo, e_lo, e_hi, hi)
            assert e_lo - 1e-6 <= f <= e_hi + 1e-6, (i, side, e_lo, f, e_hi)
            assert t_w >= 0.0 and float(row[f"load_{side}"]) >= 0.0
            if lo <= t_w and hi >= -t_w:
                assert e_lo >= -t_w - 1e-9 and e_hi <= t_w + 1e-9, (i, side, e_lo, e_hi, t_w)


# ---- (a) two laps in process, lockstep over the virtual bus ------------------------------------


@pytest.fixture(scope="module")
def two_laps(tmp_path_factory) -> Outcome:
    # Simulated ages (the file's lockstep setting): these tests judge the path following
    # and the boundary, not a reaction in wall time (tests/test_daemon_safety.py does);
    # on the wall clock a loaded machine's slow lockstep cycles ended the run.
    return run_in_process(
        tmp_path_factory.mktemp("two_laps"),
        sections={"path": {"laps": 2}, "loop": {"clock": "feedback"}},
        run_timeout=120.0,
    )


@pytest.mark.simulated_time
def test_two_laps_finish_with_exit_0_at_rest_and_idle(two_laps):
    res = two_laps.result
    assert res.exit_code == 0, (res.reason, res.messages)
    assert res.reason is not None and res.reason.kind.value == "finished", res.reason
    end = two_laps.truth_after
    assert abs(end.v) < 0.05 and abs(end.omega) < 0.05, "not at rest after the stop"
    # A closed path's end is its start: (0, 0), within the final stop's accuracy.
    assert math.hypot(end.x, end.y) < 0.1, (end.x, end.y)
    assert two_laps.drive_states_after == (IDLE, IDLE)
    assert not any(e & AxisError.WATCHDOG_TIMER_EXPIRED for e in two_laps.drive_errors_after)
    for node in (0, 1):
        two_laps.trace.stop_sequence(node)  # zero torque, then IDLE, nothing after


@pytest.mark.simulated_time
def test_each_torque_sent_is_the_cycles_force_clamped_to_that_cycles_window(two_laps):
    """The boundary: the torque a cycle writes is its own force, clamped against the window
    of the very sample it computed its limits from (the telemetry's window columns), not
    against a window from some later encoder frame."""
    rows = two_laps.rows
    trace = two_laps.trace
    for node, side in ((0, "left"), (1, "right")):
        k = 0.2 / 20 * DIRECTION[node]  # N m at the motor per N at the wheel
        idle = trace.idle_frames(node)[0]
        sent = [
            f.decoded.msg.torque
            for f in trace.tx(node, Cmd.SET_INPUT_TORQUE)
            if f.seq < idle.seq  # the order they went out in (alike stamps of a cycle)
        ]
        # Armed's disarm: one zero torque, then idle()'s zero and the IDLE request.
        assert sent[-2:] == [0.0, 0.0]
        loop = sent[-(len(rows) + 2) : -2]
        assert len(loop) == len(rows)
        for row, tau in zip(rows, loop, strict=True):
            force = float(row[f"f_{side}"])
            lo, hi = sorted((float(row[f"f_{side}_lo"]) * k, float(row[f"f_{side}_hi"]) * k))
            expected = min(max(force * k, lo), hi)
            assert lo - 1e-6 <= tau <= hi + 1e-6, (row["t"], tau, lo, hi)
            assert tau == pytest.approx(expected, rel=2e-7, abs=1e-9), (row["t"], tau, expected)


@pytest.mark.simulated_time
def test_lap_times_within_15_percent_of_the_paper(two_laps):
    rows = two_laps.rows
    crossings = lap_crossings(rows)
    assert len(crossings) == 1, crossings  # the second wrap is the finish, 5 cm short
    lap1 = crossings[0]
    lap2 = float(rows[-1]["t"]) - lap1  # includes the final stop
    assert abs(lap1 - PAPER_LAP) <= 0.15 * PAPER_LAP, lap1
    assert abs(lap2 - PAPER_LAP) <= 0.15 * PAPER_LAP, lap2
    # The target covers the path length in the wrap cycle (independent of the lap column).
    s = floats(rows, "target_s")
    i = int(np.argmin(np.abs(floats(rows, "t") - lap1)))
    assert s[i - 1] > PATH.length - 0.05 and s[i] < 0.05


@pytest.mark.simulated_time
def test_cross_track_error_bounds(two_laps):
    rows = two_laps.rows
    lap = floats(rows, "lap")
    odo = floats(rows, "cross_track_error")
    true = true_cross_track(rows)
    first = lap == 0
    assert rms(odo) <= 0.002 and np.max(odo) <= 0.01, (rms(odo), np.max(odo))
    assert rms(true[first]) <= 0.10 and np.max(true[first]) <= 0.20
    assert rms(true) <= 0.15 and np.max(true) <= 0.30, (rms(true), np.max(true))
    # Distance to a set is 1-Lipschitz: the two columns differ by at most the odometry's
    # position error (an independent check of the writer-computed column).
    drift = np.hypot(
        floats(rows, "x") - floats(rows, "true_x"), floats(rows, "y") - floats(rows, "true_y")
    )
    assert np.all(np.abs(true - odo) <= drift + 1e-6)


@pytest.mark.simulated_time
def test_telemetry_has_one_finite_row_per_cycle(two_laps):
    assert_telemetry_rows(two_laps.rows, two_laps.result.cycles, truth=True)
    # The true pose columns are the plant's: the first row is the start pose.
    first = two_laps.rows[0]
    assert abs(float(first["true_heading"]) - math.pi / 4) < 0.01


@pytest.mark.simulated_time
def test_every_torque_finite_inside_window_and_limit(two_laps):
    assert assert_torques_inside_window(two_laps.trace) >= two_laps.result.cycles


# ---- (b) across processes over python-can-remote -----------------------------------------------


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            return proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
            raise
    return proc.returncode


@pytest.mark.simulated_time
def test_one_lap_across_processes_over_remote(tmp_path):
    port = free_port()
    sim, lines = spawn(
        [*plant_command(), "--interface", "remote", "--port", str(port), "--lockstep"]
        + ["--setup", "A"]
    )
    try:
        ready = lines.get(timeout=30)
        assert ready.startswith(f"diffbot-sim ready remote ws://127.0.0.1:{port}/"), ready
        csv_path = tmp_path / "remote.csv"
        daemon = subprocess.run(
            [
                str(script("diffbotd")),
                "--config",
                str(ROBOT_SIM_TOML),
                "--channel",
                f"ws://127.0.0.1:{port}/",
                "--laps",
                "2",
                "--duration",
                "33.5",
                "--csv",
                str(csv_path),
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        sim_status = _stop(sim)
    assert daemon.returncode == 0, daemon.stderr[-3000:]
    assert "stopped at t=33.50 s: duration" in daemon.stderr
    assert "IDLE not confirmed" not in daemon.stderr
    assert sim_status == 0, sim.stderr.read()[-2000:] if sim.stderr else ""
    rows = read_rows(csv_path)
    cycles = int(re.search(r"late cycles: \d+ of (\d+)", daemon.stderr).group(1))
    assert_telemetry_rows(rows, cycles, truth=False)
    crossings = lap_crossings(rows)
    assert len(crossings) == 1, f"no lap within {rows[-1]['t']} s"
    assert abs(crossings[0] - PAPER_LAP) <= 0.15 * PAPER_LAP, crossings
    first = floats(rows, "lap") == 0
    odo = floats(rows, "cross_track_error")[first]
    # Across processes the start-up timing decides how many plant cycles pass before the
    # loop starts, so the trajectory differs run to run (in process it does not): over
    # twelve runs the lap-1 maximum was 0.5-10.4 mm and the RMS up to 2.9 mm (in process:
    # 2.6 mm and 0.5 mm every time). Bounds: about twice the worst seen.
    assert rms(odo) <= 0.006 and np.max(odo) <= 0.02, (rms(odo), np.max(odo))


# ---- (c) SIGINT / SIGTERM ----------------------------------------------------------------------


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_mid_run_stops_cleanly(sig, tmp_path):
    """Exit 0, telemetry flushed up to the stop, zero torque then IDLE to both drives."""
    channel = f"daemon-signal-{uuid.uuid4().hex[:10]}"
    plant_bus = can.Bus(interface="virtual", channel=channel)
    driving: list[float] = []  # plant times of cycles with a non-zero torque held

    def on_cycle(gt: GroundTruth) -> None:
        if any(tau != 0.0 for tau in gt.torque_command):
            driving.append(gt.t)

    plant = Plant(SimConfig(), plant_bus, on_cycle=on_cycle)
    server = serve_remote(channel)
    sniffer = Sniffer(channel)
    csv_path = tmp_path / "signal.csv"
    proc = None
    try:
        plant.start()
        proc = subprocess.Popen(
            [
                str(script("diffbotd")),
                "--config",
                str(ROBOT_SIM_TOML),
                "--channel",
                server.url,
                "--laps",
                "1",
                "--csv",
                str(csv_path),
            ],
            cwd=REPO,
            stderr=subprocess.PIPE,
            text=True,
        )
        deadline = time.monotonic() + 60
        while (not driving or driving[-1] - driving[0] < 1.5) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.01)
        assert driving and driving[-1] - driving[0] >= 1.5, "the daemon never drove"
        driven = driving[-1] - driving[0]
        proc.send_signal(sig)
        status = proc.wait(30)
        stderr = proc.stderr.read()
        # The drives as the plant has them once the daemon's last frames were acted on.
        deadline = time.monotonic() + 3
        while plant.truth.axis_state != (IDLE, IDLE) and time.monotonic() < deadline:
            time.sleep(0.01)
        states = plant.truth.axis_state
        errors = [int(a.active_errors) for a in plant.axes]
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(5)
        sniffer.close()
        plant.stop()
        plant.close()
        server.stop()
        plant_bus.shutdown()
    assert status == 0, stderr[-3000:]
    name = signal.Signals(sig).name
    stopped = re.search(rf"stopped at t=([\d.]+) s: requested: {name} received", stderr)
    assert stopped, stderr[-3000:]
    t_stop = float(stopped.group(1))
    # Telemetry flushed: every cycle up to the stop is in the file, and the stop came
    # after the control time the plant had seen driven when the signal was sent.
    rows = read_rows(csv_path)
    cycles = int(re.search(r"late cycles: \d+ of (\d+)", stderr).group(1))
    assert_telemetry_rows(rows, cycles, truth=False)
    assert abs(float(rows[-1]["t"]) - t_stop) < 0.006
    assert t_stop >= driven - 0.05, (t_stop, driven)
    # Zero torque, then IDLE, to both drives, as they received it; nothing after.
    for node in (0, 1):
        sniffer.trace.stop_sequence(node)
    assert states == (IDLE, IDLE)
    assert not any(e & AxisError.WATCHDOG_TIMER_EXPIRED for e in errors), errors
    assert "IDLE not confirmed" not in stderr


# ---- (d) start-up failures ---------------------------------------------------------------------


def _config(tmp_path: Path, channel: str, extra: str = "", interface: str = "virtual") -> Path:
    path = tmp_path / "diffbotd.toml"
    path.write_text(
        textwrap.dedent(
            f"""\
            [bus]
            interface = "{interface}"
            channel = "{channel}"
            [axes.left]
            node_id = 0
            [axes.right]
            node_id = 1
            direction = -1
            [path]
            file = "{FIGURE_EIGHT}"
            [loop]
            startup_timeout = 0.3
            state_timeout = 0.3
            """
        )
        + textwrap.dedent(extra)
    )
    return path


def test_no_drive_on_the_bus_exits_4_naming_both_nodes(tmp_path, capsys):
    channel = f"empty-{uuid.uuid4().hex[:10]}"
    assert main(["--config", str(_config(tmp_path, channel))]) == 4
    err = capsys.readouterr().err
    assert re.search(r"no heartbeat from node\(s\) 0, 1 within 0.3 s", err), err


def _against_bench_drives(tmp_path, name: str, *specs) -> tuple[int, DriveRig]:
    """diffbotd on a fresh virtual channel served by ``bench_drive(*spec)`` for each spec:
    its exit status and the rig (the drives' states after it)."""
    channel = fresh_channel(name)
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        with DriveRig(bus, [bench_drive(*spec) for spec in specs]) as peer:
            status = main(["--config", str(_config(tmp_path, channel))])
    finally:
        bus.shutdown()
    return status, peer


def test_one_drive_missing_exits_4_naming_it(tmp_path, capsys):
    status, _ = _against_bench_drives(tmp_path, "half", (0,), (1, "silent"))
    assert status == 4
    err = capsys.readouterr().err
    assert re.search(r"no heartbeat from node\(s\) 1 within", err), err


def test_drive_refusing_closed_loop_exits_4_naming_node_and_state(tmp_path, capsys):
    status, peer = _against_bench_drives(tmp_path, "refuse", (0,), (1, "refuse"))
    assert status == 4
    err = capsys.readouterr().err
    assert re.search(r"node 1: requested CLOSED_LOOP_CONTROL: axis stayed in IDLE", err), err
    # Whatever came up is put back to IDLE.
    assert peer.by_node[0].state == IDLE


def test_bus_that_cannot_be_opened_exits_3(tmp_path, capsys):
    url = f"ws://127.0.0.1:{free_port()}/"  # nothing listens there
    cfg = _config(tmp_path, url, interface="remote")
    assert main(["--config", str(cfg)]) == 3
    err = capsys.readouterr().err
    assert "cannot open CAN bus" in err and url in err, err


@pytest.mark.parametrize(
    ("extra", "key"),
    [
        ("[loop]\nrate_hz = -5.0\n", "loop.rate_hz"),
        ("[telemetry]\ncsvv = 'x.csv'\n", "csvv"),
        ("[axes.left]\ndirection = 2\n", "axes.left.direction"),
    ],
    ids=["bad_value", "unknown_key", "bad_axis"],
)
def test_bad_config_exits_2_naming_the_key(tmp_path, capsys, extra, key):
    path = _config(tmp_path, "unused")
    text = path.read_text()
    # Merge the extra key into its table (TOML forbids defining a table twice).
    table, line = extra.strip().split("\n")
    text = text.replace(table + "\n", table + "\n" + line + "\n") if table in text else text + extra
    path.write_text(text)
    assert main(["--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert key in err, err


def test_bad_config_exit_status_of_the_process(tmp_path):
    """The console script passes main's status on (one process, no bus opened)."""
    path = _config(tmp_path, "unused", "[pose]\nsource = 'gps'\n")
    proc = subprocess.run(
        [str(script("diffbotd")), "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "pose.source" in proc.stderr
