"""The daemon with an IMU ([imu]) against the lockstep plant's emulated IMU.

Runs go through tools.experiments.scenarios.run_scenario with the default transport
(sim.link.PlantLink): the daemon's bus clock is the plant's simulated time, so the IMU's
timeout, the faults' start times and the daemon's reaction are all in simulated time and
a loaded machine changes none of them. Each fault of sim/imu.py (silence, stuck values, a
bias step) and an implausible frame (a rate beyond imu.max_rate) is run twice: with
``required = true`` the daemon must stop with a typed fault (exit 1), otherwise it must
fall back to the encoders with one warning (and say once when the gyro is back).
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np
import pytest

from sim.imu import ImuBiasStep, ImuConfig, ImuSilence, ImuStuck
from tools.experiments.metrics import read_telemetry
from tools.experiments.scenarios import IMU, SCENARIOS, run_scenario, sim_config

SETTLE = 0.5  # s: shorter than the shipped 2 s; these runs judge faults, not accuracy
DRIVE = 4.0  # s of driving after the settle
FAULT_AT = 2.0  # s of simulated time (1.5 s into the driving)


def _run(tmp_path, imu_fault: dict, required: bool, caplog, **imu_keys):
    sc = SCENARIOS["A"]
    plant = sim_config(sc)
    plant = replace(plant, imu=replace(ImuConfig(), **imu_fault))
    imu = {**IMU, "settle": SETTLE, "required": required, **imu_keys}
    sc = replace(sc, imu=imu)
    with caplog.at_level(logging.INFO, logger="diffbot_hw"):
        out = run_scenario(sc, tmp_path, laps=1, duration=DRIVE, plant=plant)
    tel = read_telemetry(out.csv)
    # The control time starts after the settle; the faults are at the plant's time.
    tel["t"] = tel["t"] + SETTLE
    return out, tel


def _warnings(caplog, text: str) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.levelno == logging.WARNING and text in r.getMessage()
    ]


def _infos(caplog, text: str) -> list[str]:
    return [r.getMessage() for r in caplog.records if text in r.getMessage()]


# ---- silence ------------------------------------------------------------------------------


def test_silence_with_required_imu_stops_like_lost_feedback(tmp_path, caplog):
    out, tel = _run(tmp_path, {"silence": (ImuSilence(FAULT_AT),)}, True, caplog)
    assert out.exit_code == 1, out.reason
    assert out.reason.startswith("feedback_lost"), out.reason
    assert "IMU 0x80" in out.reason and "old" in out.reason
    assert _infos(caplog, "zero torque, IDLE"), "no safe stop of the axes logged"
    # The last cycle is within the timeout (0.2 s) and a couple of cycles of the silence.
    assert FAULT_AT < tel["t"][-1] <= FAULT_AT + 0.2 + 0.03
    # Driving until then, with the gyro in use.
    assert np.isfinite(tel["gyro_yaw_rate"][tel["t"] < FAULT_AT - 0.05]).all()


def test_silence_without_required_falls_back_with_one_warning_and_returns(tmp_path, caplog):
    silence = ImuSilence(FAULT_AT, 1.0)
    out, tel = _run(tmp_path, {"silence": (silence,)}, False, caplog)
    assert out.exit_code == 0, out.reason
    assert out.reason.startswith("duration")
    assert len(_warnings(caplog, "IMU lost")) == 1
    assert len(_infos(caplog, "IMU back")) == 1
    t, gyro = tel["t"], tel["gyro_yaw_rate"]
    during = (t > FAULT_AT + 0.2 + 0.02) & (t < FAULT_AT + 1.0)
    after = t > FAULT_AT + 1.0 + 0.02
    assert during.any() and after.any()
    assert np.isnan(gyro[during]).all()  # the encoders' yaw rate: omega from the wheels
    assert np.isfinite(gyro[after]).all()
    assert np.isfinite(tel["omega"]).all()


# ---- stuck --------------------------------------------------------------------------------


def test_stuck_values_with_required_imu_stop_as_a_sensor_fault(tmp_path, caplog):
    out, tel = _run(tmp_path, {"stuck": (ImuStuck(FAULT_AT),)}, True, caplog)
    assert out.exit_code == 1, out.reason
    assert out.reason.startswith("sensor_fault"), out.reason
    assert "unchanged" in out.reason
    assert _infos(caplog, "zero torque, IDLE"), "no safe stop of the axes logged"
    # stuck_frames = 50 frames at 100 Hz: half a second, and a cycle or two.
    assert FAULT_AT + 0.45 <= tel["t"][-1] <= FAULT_AT + 0.55


def test_stuck_values_without_required_fall_back_with_one_warning(tmp_path, caplog):
    out, tel = _run(tmp_path, {"stuck": (ImuStuck(FAULT_AT),)}, False, caplog)
    assert out.exit_code == 0, out.reason
    assert len(_warnings(caplog, "IMU lost")) == 1
    assert not _infos(caplog, "IMU back")
    late = tel["t"] > FAULT_AT + 0.6
    assert late.any() and np.isnan(tel["gyro_yaw_rate"][late]).all()


# ---- implausible frames --------------------------------------------------------------------


def test_implausible_rate_with_required_imu_stops_at_the_first_frame(tmp_path, caplog):
    step = ImuBiasStep(FAULT_AT, gyro=(0.0, 0.0, 6.0))  # beyond max_rate 4 rad/s
    out, tel = _run(tmp_path, {"bias_step": (step,)}, True, caplog)
    assert out.exit_code == 1, out.reason
    assert out.reason.startswith("sensor_fault"), out.reason
    assert "implausible" in out.reason and "beyond 4" in out.reason
    # The first implausible frame comes just before cycle FAULT_AT's encoder pair: that
    # cycle stops (and writes no row), the last row is the cycle before.
    assert FAULT_AT - 0.015 <= tel["t"][-1] <= FAULT_AT + 0.02


def test_implausible_rate_without_required_falls_back_with_one_warning(tmp_path, caplog):
    step = ImuBiasStep(FAULT_AT, gyro=(0.0, 0.0, 6.0))
    out, tel = _run(tmp_path, {"bias_step": (step,)}, False, caplog)
    assert out.exit_code == 0, out.reason
    assert len(_warnings(caplog, "IMU lost")) == 1
    late = tel["t"] > FAULT_AT + 0.02
    assert np.isnan(tel["gyro_yaw_rate"][late]).all()
    assert np.isfinite(tel["omega"][late]).all()


# ---- bias step (plausible values, wrong) ----------------------------------------------------


def test_bias_step_disagreeing_with_the_wheels_stops_a_required_imu(tmp_path, caplog):
    step = ImuBiasStep(FAULT_AT, gyro=(0.0, 0.0, 0.5))  # plausible, but no wheel says so
    out, tel = _run(tmp_path, {"bias_step": (step,)}, True, caplog, max_slip_time=1.0)
    assert out.exit_code == 1, out.reason
    assert out.reason.startswith("sensor_fault") and "disagrees" in out.reason
    # (the stopping cycle writes no row: the last is the one before)
    assert FAULT_AT + 1.0 - 0.015 <= tel["t"][-1] <= FAULT_AT + 1.1
    # Until then the disagreement was taken for slip: marked, and the UKF held.
    slip = tel["slip"] > 0
    assert slip[tel["t"] > FAULT_AT + 0.1].all()


def test_bias_step_without_required_drops_the_gyro_with_one_warning(tmp_path, caplog):
    step = ImuBiasStep(FAULT_AT, gyro=(0.0, 0.0, 0.5))
    out, tel = _run(tmp_path, {"bias_step": (step,)}, False, caplog, max_slip_time=1.0)
    assert out.exit_code == 0, out.reason
    warned = _warnings(caplog, "disagrees")
    assert len(warned) == 1
    # after the drop (~1.05 s) the slip flag still holds for slip_hold (0.3 s)
    late = tel["t"] > FAULT_AT + 1.1 + 0.3
    assert late.any()
    assert not (tel["slip"][late] > 0).any()
    assert np.isnan(tel["gyro_yaw_rate"][late]).all()


def test_small_bias_step_keeps_the_run_going_on_the_gyro(tmp_path, caplog):
    """A step far below the slip threshold cannot be told from the truth: the daemon keeps
    the gyro (no warning, no stop) and the true pose stays near the path."""
    step = ImuBiasStep(FAULT_AT, gyro=(0.0, 0.0, 0.005))
    out, tel = _run(tmp_path, {"bias_step": (step,)}, True, caplog)
    assert out.exit_code == 0, out.reason
    assert not _warnings(caplog, "IMU")
    assert np.isfinite(tel["gyro_yaw_rate"]).all()


def _run_long(tmp_path, step, threshold=None):
    sc = SCENARIOS["A"]
    plant = replace(sim_config(sc), imu=replace(ImuConfig(), bias_step=(step,)))
    odo = dict(IMU["odometry"])
    if threshold is not None:
        odo["step_threshold"] = threshold
    sc = replace(sc, imu={**IMU, "settle": SETTLE, "odometry": odo}, pose="odometry")
    out = run_scenario(sc, tmp_path, laps=1, duration=10.0, plant=plant, pose="odometry")
    tel = read_telemetry(out.csv)
    return out, tel


def test_bias_step_below_slip_is_found_and_the_gyro_kept(tmp_path, caplog):
    """0.05 rad/s (2.5 x step_threshold, a third of slip_rate) at t = 3 s on the plant:
    found against the wheels within the 5 s window, the bias takes it and the heading
    since its onset is corrected: the daemon's heading stays near the plant's true one.
    Without the detector the gyro's heading runs off by 0.05 rad/s (~0.4 rad at the end)."""
    step = ImuBiasStep(3.0, gyro=(0.0, 0.0, 0.05))
    with caplog.at_level(logging.INFO, logger="diffbot_hw"):
        out, tel = _run_long(tmp_path / "on", step)
    assert out.exit_code == 0, out.reason
    found = _infos(caplog, "gyro bias step")
    assert len(found) == 1, found
    assert not _warnings(caplog, "IMU")
    assert np.isfinite(tel["gyro_yaw_rate"]).all()
    err = np.abs(np.remainder(tel["heading"] - tel["true_heading"] + np.pi, 2 * np.pi) - np.pi)
    assert err[-1] < 0.02, err[-1]

    _, off = _run_long(tmp_path / "off", step, threshold=0.0)
    err_off = np.remainder(off["heading"] - off["true_heading"] + np.pi, 2 * np.pi) - np.pi
    assert abs(err_off[-1]) > 0.25, err_off[-1]


# ---- slip ------------------------------------------------------------------------------------


def test_slippery_run_marks_slip_and_holds_the_ukf(tmp_path):
    """The planner told mu 0.8 on a floor of mu 0.3: the wheels spin in every push."""
    sc = replace(SCENARIOS["fastest_slippery"], imu={**IMU, "settle": SETTLE})
    plant = sim_config(replace(sc, tyre_mu=0.3))
    out = run_scenario(sc, tmp_path, laps=1, duration=6.0, plant=plant)
    assert out.exit_code == 0, out.reason
    tel = read_telemetry(out.csv)
    slip = tel["slip"] > 0
    assert slip.any(), "no slip marked on a floor of mu 0.3"
    assert not slip.all()
    # While a wheel slips the UKF takes no measurement: its estimate stays put from one
    # slipping cycle to the next (the row after a slipping row's predecessor).
    tau, fx = tel["tau_env"], tel["fx_env"]
    both = slip[1:] & slip[:-1]
    assert both.any()
    assert np.array_equal(tau[1:][both], tau[:-1][both])
    assert np.array_equal(fx[1:][both], fx[:-1][both])
    # Outside slip it does move.
    free = ~slip[1:] & ~slip[:-1]
    assert (tau[1:][free] != tau[:-1][free]).mean() > 0.5
    assert math.isfinite(float(np.nanmax(np.abs(tel["gyro_yaw_rate"]))))


@pytest.mark.parametrize("required", [True, False])
def test_no_fault_no_warning(tmp_path, caplog, required):
    out, tel = _run(tmp_path, {}, required, caplog)
    assert out.exit_code == 0, out.reason
    assert not _warnings(caplog, "IMU")
    assert np.isfinite(tel["gyro_yaw_rate"]).all()
    assert tel["t"][0] == pytest.approx(SETTLE, abs=0.011)  # the settle is not recorded


def test_no_imu_on_the_bus_warns_once_or_stops_when_required(tmp_path, caplog):
    """[imu] configured, the plant without one (diffbot-sim --no-imu)."""
    sc = SCENARIOS["A"]
    plant = replace(sim_config(sc), imu=replace(ImuConfig(), enabled=False))
    for required in (False, True):
        caplog.clear()
        imu = {**IMU, "settle": SETTLE, "required": required}
        with caplog.at_level(logging.INFO, logger="diffbot_hw"):
            out = run_scenario(
                replace(sc, imu=imu), tmp_path / str(required), laps=1, duration=1.0,
                plant=plant,
            )  # fmt: skip
        if required:
            assert out.exit_code == 1 and out.reason.startswith("feedback_lost"), out.reason
            assert "no good rate frame yet" in out.reason
        else:
            assert out.exit_code == 0, out.reason
            assert len(_warnings(caplog, "IMU lost")) == 1
