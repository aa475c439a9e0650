"""The baseline as people run it: wheel speeds to the drives' velocity mode (issue 13.3).

The conversion m/s -> rev/s against a hand computation; arming in VELOCITY_CONTROL and the
disarm sequence (Set_Input_Vel 0, then IDLE) on every way out, judged on the emulated
drives' own state and the frames they received (bench rig, and the full daemon on the
lockstep plant: a controller exception, feedback loss); a lap of the figure-eight at
setup A with the velocity-mode baseline, its true cross-track error against a dense
polyline of the path's control points.
"""

from __future__ import annotations

import math

import can
import daemon_fixtures
import numpy as np
import pytest
from conftest import CODEC, fresh_channel, polyline_distance, wait_for
from daemon_fixtures import CLOSED_LOOP, IDLE, run_in_process
from drive_peer import bench_axes

from controller.pure_pursuit import PurePursuitFollower
from diffbot_hw.arming import Armed, ArmingError
from diffbot_hw.bus import DriveBus
from diffbot_hw.config import ConfigError, parse_config
from diffbot_hw.drive import WheelDrive
from diffbot_hw.loop import StopKind
from diffbot_hw.motor import Axis, AxisConfig
from diffbot_hw.protocol import codec as C
from diffbot_hw.protocol.codec import Cmd
from diffbot_hw.protocol.enums import AxisState, ControlMode, InputMode
from tools.experiments.metrics import read_telemetry
from tools.experiments.scenarios import FIGURE_EIGHT, SCENARIOS, run_scenario

# ---- conversion ---------------------------------------------------------------------------


def test_speed_to_vel_by_hand():
    # gear 20, r = 0.2 m: one motor turn moves the wheel 2 pi 0.2 / 20 = 0.0628319 m, so
    # 1 m/s is 15.915494 rev/s; direction -1 flips it.
    fwd = WheelDrive(node_id=0)
    rev = WheelDrive(node_id=1, direction=-1)
    assert fwd.speed_to_vel(1.0) == pytest.approx(15.915494309189533, rel=1e-12)
    assert rev.speed_to_vel(1.0) == pytest.approx(-15.915494309189533, rel=1e-12)
    odd = WheelDrive(node_id=2, gear_ratio=7.5, wheel_radius=0.08)
    assert odd.speed_to_vel(-0.3) == pytest.approx(-0.3 * 7.5 / (2 * math.pi * 0.08), rel=1e-12)
    # bounded by the no-load speed (5 m/s: 79.577 rev/s)
    assert fwd.speed_to_vel(9.0) == pytest.approx(5.0 * 20 / (2 * math.pi * 0.2))
    assert rev.speed_to_vel(-9.0) == pytest.approx(5.0 * 20 / (2 * math.pi * 0.2))
    with pytest.raises(ValueError, match="finite"):
        fwd.speed_to_vel(math.nan)


def test_write_velocity_sends_one_set_input_vel():
    channel = fresh_channel("vel")
    listener = can.Bus(interface="virtual", channel=channel)
    bus = DriveBus(can.Bus(interface="virtual", channel=channel), CODEC).start()
    try:
        axis = Axis(bus, AxisConfig(node_id=3, direction=-1))
        sample = axis.read()._replace(torque_window=(-1.0, 1.0))
        cmd = axis.write_velocity(0.5, sample, torque_ff=20.0)
        frame = listener.recv(1.0)
        d = CODEC.decode(frame)
        assert d.node_id == 3 and d.cmd == Cmd.SET_INPUT_VEL
        # -0.5 * 15.9155 rev/s; 20 N * 0.2 m / 20 * (-1) = -0.2 Nm
        assert d.msg.vel == pytest.approx(-7.957747, rel=1e-6)
        assert d.msg.torque_ff == pytest.approx(-0.2, rel=1e-6)
        assert cmd.sent and cmd.speed == pytest.approx(0.5, rel=1e-6)
        # no encoder yet: the sample's own window is (0, 0), so no feed-forward at all
        axis.write_velocity(0.5, axis.read(), torque_ff=20.0)
        assert CODEC.decode(listener.recv(1.0)).msg.torque_ff == 0.0
        with pytest.raises(ValueError):
            axis.write_velocity(math.inf, sample)
        assert listener.recv(0.05) is None  # nothing sent for a bad request
    finally:
        bus.close()
        listener.shutdown()


# ---- arming and disarming on the bench ------------------------------------------------------


@pytest.fixture
def drives(request):
    with bench_axes(request.param, "velarm") as (peer, axes):
        yield peer, axes


def _ends_in_zero_velocity_then_idle(seq: list, node: int) -> None:
    idles = [i for i, m in enumerate(seq) if m == C.SetAxisState(AxisState.IDLE)]
    assert idles, f"node {node}: no IDLE request"
    before = [m for m in seq[: idles[-1]] if isinstance(m, C.SetInputVel)]
    assert before and before[-1] == C.SetInputVel(0.0, 0.0), seq[-6:]
    after = [m for m in seq[idles[-1] :] if isinstance(m, C.SetInputVel | C.SetInputTorque)]
    assert all(m in (C.SetInputVel(0.0, 0.0), C.SetInputTorque(0.0)) for m in after), after


@pytest.mark.parametrize("drives", [[(1,), (2,)]], indirect=True)
def test_velocity_arming_sets_gains_mode_and_disarms_on_an_exception(drives):
    peer, axes = drives
    with pytest.raises(RuntimeError, match="boom"):  # noqa: PT012
        with Armed(axes, control_mode=ControlMode.VELOCITY_CONTROL) as armed:
            assert armed.armed
            for n in (1, 2):
                drive = peer.by_node[n]
                assert drive.state == AxisState.CLOSED_LOOP_CONTROL
                assert drive.control_mode == ControlMode.VELOCITY_CONTROL
            axes[0].write_velocity(0.4, axes[0].read())
            assert wait_for(lambda: peer.by_node[1].ctrl.input_vel != 0.0)
            raise RuntimeError("boom")
    assert wait_for(lambda: all(peer.by_node[n].state == AxisState.IDLE for n in (1, 2)))
    for node in (1, 2):
        seq = peer.commands(node)
        # the drive's velocity loop has the configured gains before it closes the loop
        closed = seq.index(C.SetAxisState(AxisState.CLOSED_LOOP_CONTROL))
        assert C.SetVelGains(1.0, 5.0) in seq[:closed]
        assert (
            C.SetControllerMode(ControlMode.VELOCITY_CONTROL, InputMode.PASSTHROUGH) in seq[:closed]
        )
        _ends_in_zero_velocity_then_idle(seq, node)
        assert peer.by_node[node].ctrl.input_vel == 0.0


@pytest.mark.parametrize("drives", [[(1,), (2, "refuse")]], indirect=True)
def test_velocity_arming_failure_ends_both_in_zero_velocity_and_idle(drives):
    peer, axes = drives
    with pytest.raises(ArmingError, match="node 2"):
        with Armed(axes, state_timeout=0.2, control_mode=ControlMode.VELOCITY_CONTROL):
            pytest.fail("the body must not run")
    assert wait_for(lambda: peer.by_node[1].state == AxisState.IDLE)
    for node in (1, 2):
        _ends_in_zero_velocity_then_idle(peer.commands(node), node)


@pytest.mark.parametrize("drives", [[(1,), (2,)]], indirect=True)
def test_velocity_disarm_with_a_drive_gone_silent(drives):
    # Feedback lost: node 2 still hears commands but sends nothing. The stop reaches it
    # all the same (its own state says IDLE), unconfirmed by any heartbeat.
    peer, axes = drives
    with Armed(axes, confirm_timeout=0.1, control_mode=ControlMode.VELOCITY_CONTROL) as armed:
        axes[1].write_velocity(0.3, axes[1].read())
        assert wait_for(lambda: peer.by_node[2].ctrl.input_vel != 0.0)
        peer.by_node[2].silent = True
    assert wait_for(lambda: all(peer.by_node[n].state == AxisState.IDLE for n in (1, 2)))
    assert armed.unconfirmed == [2] and armed.idle_confirmed == [1]
    for node in (1, 2):
        _ends_in_zero_velocity_then_idle(peer.commands(node), node)


def test_armed_refuses_a_mode_it_does_not_run():
    with pytest.raises(ValueError, match="not supported"):
        Armed([], control_mode=ControlMode.POSITION_CONTROL)


# ---- the daemon on the lockstep plant --------------------------------------------------------


@pytest.fixture
def velocity_daemon(tmp_path, monkeypatch):
    """daemon_fixtures' run against robot-sim.toml with the baseline in velocity mode."""
    text = daemon_fixtures.ROBOT_SIM_TOML.read_text()
    head, rest = text.split("[controller]\n", 1)
    rest = rest.split("[controller.speed]", 1)[1]
    cfg = tmp_path / "robot-sim-pp.toml"
    cfg.write_text(head + '[controller]\nkind = "pure_pursuit"\n\n[controller.speed]' + rest)
    monkeypatch.setattr(daemon_fixtures, "ROBOT_SIM_TOML", cfg)

    def run(**kwargs):
        return run_in_process(
            tmp_path,
            sections={"loop": {"max_duration": 6.0}, "path": {"file": str(FIGURE_EIGHT)}},
            run_timeout=30.0,
            **kwargs,
        )

    return run


def _daemon_stop_is_zero_velocity_then_idle(out, node: int) -> None:
    seq = [f.decoded.msg for f in out.trace.tx(node)]
    _ends_in_zero_velocity_then_idle(seq, node)
    # it drove with speeds, never a non-zero torque
    assert any(isinstance(m, C.SetInputVel) and m.vel != 0.0 for m in seq)
    assert not any(isinstance(m, C.SetInputTorque) and m.torque != 0.0 for m in seq)


def test_daemon_velocity_mode_controller_exception_ends_idle(velocity_daemon, monkeypatch):
    calls = [0]
    step = PurePursuitFollower.step

    def failing(self, state, limits, dt):
        calls[0] += 1
        if calls[0] == 120:
            raise RuntimeError("injected controller fault")
        return step(self, state, limits, dt)

    monkeypatch.setattr(PurePursuitFollower, "step", failing)
    out = velocity_daemon()
    assert out.result.reason.kind is StopKind.CONTROLLER_ERROR
    assert out.drive_states_after == (IDLE, IDLE)
    for node in (0, 1):
        _daemon_stop_is_zero_velocity_then_idle(out, node)
    speeds = out.column("speed_left")
    assert len(speeds) >= 100 and all(math.isfinite(v) for v in speeds)


def test_daemon_velocity_mode_feedback_loss_ends_idle(velocity_daemon):
    # when_driving waits for a torque command, which velocity mode never sends: count from
    # the first cycle both drives are in closed loop instead, past the [imu] settle (the
    # daemon holds still that long before it drives)
    from diffbot_hw.config import load_config

    imu = load_config(daemon_fixtures.ROBOT_SIM_TOML).imu
    settle = imu.settle if imu is not None else 0.0
    armed: list[float] = []

    def cut(plant, gt):
        if not armed and gt.axis_state == (CLOSED_LOOP, CLOSED_LOOP):
            armed.append(gt.t)
        if len(armed) == 1 and gt.t >= armed[0] + settle + 1.2:
            armed.append(gt.t)
            plant.bus.cut(1, gt.t)

    out = velocity_daemon(plant_hook=cut)
    assert len(armed) == 2  # the cut happened
    assert out.result.reason.kind is StopKind.FEEDBACK_LOST
    assert out.drive_states_after == (IDLE, IDLE)
    for node in (0, 1):
        _daemon_stop_is_zero_velocity_then_idle(out, node)


# ---- a lap ----------------------------------------------------------------------------------


@pytest.mark.simulated_time  # sim.link: the plant steps in the daemon's threads
def test_velocity_mode_baseline_completes_a_lap_at_setup_a(tmp_path):
    sc = SCENARIOS["pp_A"]
    assert sc.controller_label == "pure pursuit (vel)"
    res = run_scenario(sc, tmp_path, laps=1, duration=60.0)
    assert res.exit_code == 0 and res.reason.startswith("finished"), res.reason
    tel = read_telemetry(res.csv)
    # speeds were the commands, the forces only the (zero) feed-forward
    assert np.all(np.isfinite(tel["speed_left"])) and np.all(np.isfinite(tel["speed_right"]))
    assert np.all(tel["f_left"] == 0.0) and np.all(tel["f_right"] == 0.0)
    assert np.max(np.abs(tel["speed_left"])) > 0.5
    # a lap at setup A's pace (v = 1 + 0.5 cos t, ~29 s nominal); measured 31.1 s
    assert 25.0 < tel["t"][-1] < 40.0
    step = 10  # every 10th row: 0.1 s apart
    cte = polyline_distance(tel["true_x"][::step], tel["true_y"][::step])
    assert np.max(cte) < 0.15  # measured 0.049 m


def test_config_keys_of_the_velocity_path():
    doc = {
        "axes": {"left": {"node_id": 0, "vel_gain": 0.5}, "right": {"node_id": 1}},
        "path": {"file": str(FIGURE_EIGHT)},
        "controller": {"kind": "pure_pursuit"},
    }
    cfg = parse_config(doc)
    assert cfg.controller.drive_velocity is True  # the default: as people run it
    assert (cfg.left.vel_gain, cfg.left.vel_integrator_gain) == (0.5, 5.0)
    assert (cfg.right.vel_gain, cfg.right.vel_integrator_gain) == (1.0, 5.0)
    doc["controller"]["drive_velocity"] = "yes"
    with pytest.raises(ConfigError, match="controller.drive_velocity"):
        parse_config(doc)
    doc["controller"]["drive_velocity"] = False
    doc["axes"]["right"]["vel_integrator_gain"] = -1.0
    with pytest.raises(ConfigError, match="axes.right.vel_integrator_gain"):
        parse_config(doc)
