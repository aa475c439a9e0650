"""Issue 11 phase 2, the pure parts: the follower's UKF and a slip flag, GyroOdometry's
bias fast start and scale estimation, and the truth-beside-belief merge of the demo."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controller.follower import PathFollower, RobotState, WheelLimits
from controller.path import figure_eight
from diffbot_hw.odometry import GyroOdometry, GyroOdometryParams, Pose
from tools.runs import LapSummary, format_laps, merge_truth, read_telemetry

LIMITS = WheelLimits(-300.0, 300.0, -300.0, 300.0)


def _states(n: int, slip_from: int = -1, slip_to: int = -1) -> list[RobotState]:
    """A robot on the figure-eight's start with speeds that no force explains (the UKF's
    measurement moves its estimate every cycle)."""
    out = []
    for k in range(n):
        t = 0.01 * k
        v = 0.3 + 0.5 * math.sin(3.0 * t)
        w = 0.4 * math.cos(2.0 * t)
        out.append(RobotState(t, 0.0, 0.0, math.pi / 4, v, w, slip_from <= k < slip_to))
    return out


def test_slip_holds_the_ukf_estimate_and_no_slip_moves_it():
    follower = PathFollower(figure_eight())
    env = [
        (c.tau_env, c.fx_env)
        for c in (follower.step(s, LIMITS, 0.01) for s in _states(120, 40, 80))
    ]
    held = env[40:81]  # the intervals ending or starting in a slipping state
    assert all(e == held[0] for e in held), "the estimate moved while a wheel slipped"
    before = np.diff(np.array(env[5:40]), axis=0)
    after = np.diff(np.array(env[82:120]), axis=0)
    assert (np.abs(before).sum(axis=1) > 0).all()
    assert (np.abs(after).sum(axis=1) > 0).all()


def test_without_slip_flag_the_estimate_equals_a_run_without_the_field():
    a = PathFollower(figure_eight())
    b = PathFollower(figure_eight())
    for s in _states(60):
        ca = a.step(s, LIMITS, 0.01)
        cb = b.step(RobotState(s.t, s.x, s.y, s.heading, s.v, s.omega), LIMITS, 0.01)
        assert (ca.tau_env, ca.fx_env, ca.f_left) == (cb.tau_env, cb.fx_env, cb.f_left)


def _drive(params: GyroOdometryParams, scale: float, bias: float, seconds: float, noise=1.7e-3):
    """Exact wheels on a path of varying curvature; a gyro reading scale·ω + bias + noise.
    2 s standstill first. Returns the odometry and the true heading (the exact integral)."""
    rng = np.random.default_rng(1)
    dt = 0.01
    odo = GyroOdometry(params, Pose())
    left = right = 0.0
    heading = 0.0
    w_half = 0.5 * params.track
    for k in range(int((seconds + 2.0) / dt)):
        t = k * dt - 2.0
        if t < 0.0:
            v = w = 0.0
        else:
            v = 1.0
            w = 0.8 * math.sin(0.5 * t)
        left += (v - w * w_half) * dt
        right += (v + w * w_half) * dt
        heading += w * dt
        gyro = scale * w + bias + rng.normal(0.0, noise)
        odo.update(left, right, dt, gyro)
    return odo, heading


def test_standstill_measures_the_bias_as_a_mean():
    p = GyroOdometryParams(bias_tau_moving=1e9)
    odo, _ = _drive(p, 1.0, 0.004, 0.0)
    # 170 still samples (2 s less still_time) of 1.7e-3 rad/s noise: sigma 1.3e-4 rad/s;
    # an exponential filter of tau 1 s would still miss 18 % (7e-4 rad/s) of the bias.
    assert odo.bias == pytest.approx(0.004, abs=4e-4)


def test_scale_is_learnt_against_the_wheels_and_keeps_the_heading():
    p = GyroOdometryParams(bias_tau_moving=1e9, scale_tau=60.0, scale_min_rate=0.4)
    odo, _ = _drive(p, 1.01, 0.004, 120.0)  # with the gyro's noise
    assert odo.scale == pytest.approx(1.01, abs=1e-3)

    # Without noise the standstill bias is exact: what remains is the scale's effect. Once
    # learnt, the heading error no longer changes with the heading turned (the error of
    # the first seconds stays); without learning it is 1 % of every turn.
    def err(params, seconds):
        odo, heading = _drive(params, 1.01, 0.004, seconds, noise=0.0)
        return math.remainder(odo.pose.heading - heading, 2 * math.pi), heading

    off = GyroOdometryParams(bias_tau_moving=1e9)
    (e30, h30), (e60, h60) = err(p, 30.0), err(p, 60.0)
    (o30, _), (o60, _) = err(off, 30.0), err(off, 60.0)
    assert abs(h60 - h30) > 1.0
    assert abs(o60 - o30) == pytest.approx(0.01 * abs(h60 - h30), rel=0.05)
    assert abs(e60 - e30) < 0.05 * abs(o60 - o30), (e30, e60, o30, o60)


def test_merge_truth_matches_by_simulated_time_with_the_settle_offset(tmp_path):
    truth = tmp_path / "truth.csv"
    rows = ["t,x,y,heading"] + [f"{0.01 * k:.6f},{k},{-k},{0.1 * k}" for k in range(400)]
    truth.write_text("\n".join(rows) + "\n")
    t = np.round(np.arange(0, 150) * 0.01, 6)
    tel = {"t": t, "true_x": np.zeros_like(t), "true_y": t, "true_heading": t}
    matched = merge_truth(tel, truth, offset=2.0)
    assert matched == 150
    k = np.arange(150) + 200  # the truth row 2 s later
    assert np.array_equal(tel["true_x"], k.astype(float))
    assert np.array_equal(tel["true_y"], -k.astype(float))
    # Rows past the end of the truth keep NaN.
    tel2 = {"t": np.array([0.0, 5.0])}
    assert merge_truth(tel2, truth, offset=0.0) == 1
    assert math.isnan(tel2["true_x"][1])


def test_lap_table_labels_belief_and_truth():
    laps = [LapSummary(1, 29.0, 0.003, 0.009, 0.021, 0.05, 0.01, 0.0, True)]
    text = format_laps(laps)
    assert "belief" in text and "truth" in text
    assert "3.0" in text and "21.0" in text  # mm
    no_truth = format_laps([LapSummary(1, 29.0, 0.003, 0.009, math.nan, math.nan, 0, 0, True)])
    assert "belief" in no_truth and "truth" not in no_truth


def test_demo_prints_belief_and_truth(tmp_path, capsys):
    from tools import demo

    code = demo.main(["--laps", "1", "--duration", "2", "--out", str(tmp_path), "--no-plot"])
    assert code == 0
    out = capsys.readouterr().out
    assert "belief" in out and "truth" in out
    tel = read_telemetry(tmp_path / "telemetry.csv")
    matched = merge_truth(tel, tmp_path / "truth.csv", demo.settle_offset())
    assert matched == tel["t"].size > 150
    assert f"{matched} of {tel['t'].size} cycles" in out
    # The truth is the plant's, not the daemon's belief: they differ, but by little.
    d = np.hypot(tel["true_x"] - tel["x"], tel["true_y"] - tel["y"])
    assert 0.0 < np.max(d) < 0.05
    # At the start both are the path's start (the merge is aligned, not a cycle off).
    assert d[0] < 1e-3


def _curvy(params, seconds, gyro, *, still=2.0, dt=0.01, wheels=None):
    """Exact wheels on v = 1 m/s, ω = 0.8 sin(0.5 t) after `still` s at rest; gyro(t, ω)
    is the gyro's reading. The truth (x, y, heading) is integrated independently on a
    grid ten times finer (midpoint rule). wheels(k, left, right) may alter what the
    odometry is told (timing faults). Returns the odometry, the states and the truth."""
    odo = GyroOdometry(params, Pose())
    w_half = 0.5 * params.track
    left = right = 0.0
    x = y = h = 0.0
    states = []
    for k in range(int((seconds + still) / dt)):
        t = k * dt - still
        for j in range(10):  # the truth, finely
            tj = t + (j + 0.5) * dt / 10
            wj = 0.8 * math.sin(0.5 * tj) if tj >= 0.0 else 0.0
            vj = 1.0 if tj >= 0.0 else 0.0
            hm = h + 0.5 * wj * dt / 10
            x += vj * math.cos(hm) * dt / 10
            y += vj * math.sin(hm) * dt / 10
            h += wj * dt / 10
        tm = t + 0.5 * dt  # the step's mean rate (the truth's midpoint rule)
        v, w = (1.0, 0.8 * math.sin(0.5 * tm)) if tm > 0.0 else (0.0, 0.0)
        left += (v - w * w_half) * dt
        right += (v + w * w_half) * dt
        speeds = (v - w * w_half, v + w * w_half)
        pos = (left, right)
        if wheels is not None:
            pos, dt_k = wheels(k, left, right)
        else:
            dt_k = dt
        states.append(odo.update(*pos, dt_k, gyro(t, w), None, None, speeds))
    return odo, states, (x, y, h)


def _pose_error(odo, truth):
    x, y, h = truth
    p = odo.pose
    return math.hypot(p.x - x, p.y - y), math.remainder(p.heading - h, 2 * math.pi)


def test_learnt_scale_corrects_the_path_driven_before_it_was_learnt():
    """scale_retro: the first turns, driven before k was known, get the learnt k too. The
    reference is the exact path (integrated apart from the odometry); the gyro is exact but
    for a 1 % scale error, so what is left is the first-order correction's remainder."""
    base = GyroOdometryParams(
        bias_tau_moving=1e9, scale_tau=1e6, scale_min_rate=0.4, step_threshold=0.0
    )

    def gyro(t, w):
        return 1.01 * w

    on, _, truth = _curvy(replace(base, scale_retro=60.0), 30.0, gyro)
    off, _, truth_off = _curvy(replace(base, scale_retro=0.0), 30.0, gyro)
    assert truth == truth_off
    assert on.scale == pytest.approx(1.01, abs=1e-6) and off.scale == on.scale
    d_on, h_on = _pose_error(on, truth)
    d_off, h_off = _pose_error(off, truth)
    # without: the turns before k was used keep their 1 % (tenths of a radian turned)
    assert abs(h_off) > 5e-3 and d_off > 0.02, (h_off, d_off)
    assert abs(h_on) < 1e-4 and d_on < 0.1 * d_off, (h_on, d_on, d_off)


def test_bias_step_while_driving_is_found_and_its_heading_corrected():
    """A gyro bias step of 0.05 rad/s (2.5 x step_threshold) 10 s into the drive, exact
    wheels: found within step_window · threshold / step (+ a block), the bias takes the
    step, and heading and position since the onset are corrected against the exact path.
    Without the detector (step_threshold = 0) the heading drifts 0.05 rad/s."""
    p = GyroOdometryParams(bias_tau_moving=1e9)  # step_threshold 0.02, window 5 s

    def gyro(t, w):
        return w + 0.004 + (0.05 if t >= 10.0 else 0.0)

    on, states, truth = _curvy(p, 25.0, gyro)
    off, _, _ = _curvy(replace(p, step_threshold=0.0), 25.0, gyro)
    found = [(k * 0.01 - 2.0, s.bias_step) for k, s in enumerate(states) if s.bias_step]
    assert len(found) == 1, found
    t_found, step = found[0]
    assert 10.0 < t_found <= 10.0 + 5.0 * 0.02 / 0.05 + 0.5, t_found
    assert step == pytest.approx(0.05, abs=2e-3)
    assert on.bias == pytest.approx(0.054, abs=2e-3)
    d_on, h_on = _pose_error(on, truth)
    d_off, h_off = _pose_error(off, truth)
    assert abs(h_off) == pytest.approx(0.05 * 15.0, rel=0.05)
    assert abs(h_on) < 0.01 and d_on < 0.05 * d_off, (h_on, d_on, d_off)


def test_steps_below_the_threshold_and_wheel_noise_are_not_steps():
    """0.01 rad/s (half the threshold) is not found, nor are the wheels' own errors."""
    p = GyroOdometryParams(bias_tau_moving=1e9)
    _, states, _ = _curvy(p, 25.0, lambda t, w: w + (0.01 if t >= 5.0 else 0.0))
    assert not any(s.bias_step for s in states)


def _timer_wheels(rng):
    """What a timer-synced loop hands the odometry: the latest encoder sample, which in
    some cycles is the previous one again (no frame came) and the next cycle two periods
    on; the measured period jitters by ±3 ms."""
    held = [0.0, 0.0]

    def wheels(k, left, right):
        if rng.random() < 0.1:  # no new encoder frame this cycle
            return tuple(held), 0.01 + rng.uniform(-0.003, 0.003)
        held[:] = [left, right]
        return (left, right), 0.01 + rng.uniform(-0.003, 0.003)

    return wheels


def test_timer_sync_jitter_is_neither_slip_nor_a_broken_gyro():
    """The false positive of a real-time timer-synced run (the gyro dropped 2.5 s in: "gyro
    disagrees with the wheels for 2.00 s"): cycles without a new encoder frame made a wheel
    speed of 0 then 2v from travel/dt, i.e. ±100 m/s² of wheel acceleration against the
    accelerometer. The drives' velocities (wheel_speeds) are states: no slip, no
    disagreement."""
    import random as _random

    p = GyroOdometryParams(bias_tau_moving=1e9)
    _, states, _ = _curvy(p, 20.0, lambda t, w: w + 0.004, wheels=_timer_wheels(_random.Random(5)))
    moving = states[300:]
    assert not any(s.slip for s in moving)
    assert max(s.disagree_for for s in moving) == 0.0
    assert not any(s.bias_step for s in moving)

    # The same inputs without the drives' velocities: travel/dt (the behaviour before)
    odo = GyroOdometry(p, Pose())
    rng = _random.Random(5)
    wheels = _timer_wheels(rng)
    left = right = 0.0
    slips = 0
    for k in range(2200):
        t = k * 0.01 - 2.0
        v, w = (1.0, 0.8 * math.sin(0.5 * (t + 0.01))) if t + 0.01 > 0.0 else (0.0, 0.0)
        left += (v - 0.3 * w) * 0.01
        right += (v + 0.3 * w) * 0.01
        pos, dt = wheels(k, left, right)
        slips += odo.update(*pos, dt, w + 0.004, 0.0 + 0.0).slip
    assert slips > 100


def test_a_wrong_gyro_is_still_found_through_the_jitter():
    """A bias step of 0.5 rad/s (beyond slip_rate: a broken gyro) with the same timing
    faults: disagree_for grows without a break from the step on."""
    import random as _random

    p = GyroOdometryParams(bias_tau_moving=1e9)
    _, states, _ = _curvy(
        p,
        8.0,
        lambda t, w: w + 0.004 + (0.5 if t >= 4.0 else 0.0),
        wheels=_timer_wheels(_random.Random(6)),
    )
    after = [s.disagree_for for s in states[200 + 400 + 10 :]]
    assert min(after) > 0.0
    assert max(after) > 3.5


def test_a_calibrated_scale_is_a_prior_that_k_moves_from_without_a_jump():
    """scale_prior: a calibration (1.008) against a true 1.01: k starts at it and moves
    toward the truth step by small steps; without the prior the first estimate replaces
    the calibration in one step once the turns suffice (scale_min_rate)."""
    base = GyroOdometryParams(
        bias_tau_moving=1e9, scale=1.008, scale_tau=1e6, scale_min_rate=0.4, step_threshold=0.0
    )

    def gyro(t, w):
        return 1.01 * w

    _, prior, _ = _curvy(replace(base, scale_prior=20.0), 60.0, gyro)
    _, plain, _ = _curvy(base, 60.0, gyro)
    k_prior = np.array([s.scale for s in prior])
    k_plain = np.array([s.scale for s in plain])
    assert k_prior[0] == k_plain[0] == 1.008
    assert np.max(np.abs(np.diff(k_prior))) < 2e-4
    assert np.max(np.abs(np.diff(k_plain))) > 1e-3
    assert abs(k_prior[-1] - 1.01) < 0.3 * 0.002  # most of the way from the calibration
