"""The emulated drives over a python-can virtual bus: state machine, watchdog, cyclic
feedback, RTR answers, robustness, the true motor's limits, lockstep determinism.

Most tests drive the plant from the test's own thread: frames are queued on the virtual
bus first, then `cycle_lockstep()` acts on them (lockstep_timeout = 0, so a cycle never
waits). The determinism test runs the plant in its thread against a responder that
answers feedback, as the daemon will.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import replace

import can
import pytest

from diffbot_hw.protocol.codec import (
    CanSimpleCodec,
    ClearErrors,
    Cmd,
    EncoderEstimates,
    Estop,
    FrameKind,
    Heartbeat,
    Reboot,
    SetAxisState,
    SetControllerMode,
    SetInputTorque,
    SetInputVel,
    SetLimits,
)
from diffbot_hw.protocol.enums import AxisError, AxisState, ControlMode, InputMode
from sim.drive import DriveAxis, DriveParams
from sim.host_thread import run_against_host
from sim.plant import Plant
from sim.scenario import SimConfig

CODEC = CanSimpleCodec()
_channels = itertools.count()
CLOSED = AxisState.CLOSED_LOOP_CONTROL


class Host:
    """The daemon's side of the bus, for tests: send typed messages, collect frames."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.log: list[can.Message] = []

    def send(self, node: int, msg) -> None:
        self.bus.send(CODEC.encode(node, msg))

    def request(self, node: int, cmd: Cmd) -> None:
        self.bus.send(CODEC.request(node, cmd))

    def drain(self) -> list:
        """Decoded frames received since the last drain (also kept raw in .log)."""
        out = []
        while (frame := self.bus.recv(0)) is not None:
            self.log.append(frame)
            out.append(CODEC.decode(frame))
        return out

    def close(self) -> None:
        self.bus.shutdown()


def _open(config: SimConfig | None = None):
    channel = f"test-sim-{next(_channels)}"
    cfg = replace(config or SimConfig(), lockstep_timeout=0.0)
    plant_bus = can.Bus(interface="virtual", channel=channel)
    return Plant(cfg, plant_bus), Host(channel), plant_bus


@pytest.fixture
def rig():
    plant, host, plant_bus = _open()
    yield plant, host
    plant.close()
    host.close()
    plant_bus.shutdown()


def _cycles(plant: Plant, host: Host, n: int, torques=None) -> list:
    """n lockstep cycles, sending `torques` (motor N m per node) before each; the
    frames the host received."""
    seen = []
    for _ in range(n):
        if torques is not None:
            for node, tau in enumerate(torques):
                if tau is not None:
                    host.send(node, SetInputTorque(tau))
        plant.cycle_lockstep()
        seen.extend(host.drain())
    return seen


def _last(frames, node: int, cls):
    found = [d.msg for d in frames if d.node_id == node and isinstance(d.msg, cls)]
    assert found, f"no {cls.__name__} from node {node}"
    return found[-1]


def test_boot_state_and_cyclic_feedback_periods(rig):
    plant, host = rig
    frames = _cycles(plant, host, 30, torques=(0.0, 0.0))
    for node in (0, 1):
        enc = [d for d in frames if d.node_id == node and d.cmd == Cmd.GET_ENCODER_ESTIMATES]
        hb = [d for d in frames if d.node_id == node and d.cmd == Cmd.HEARTBEAT]
        assert len(enc) == 30  # every 10 ms of simulated time
        assert len(hb) == 3  # every 100 ms: t = 0, 0.1, 0.2
        assert hb[0].msg == Heartbeat(0, AxisState.IDLE, 0, True)


def test_torque_only_in_closed_loop_with_mirrored_directions(rig):
    plant, host = rig
    _cycles(plant, host, 10, torques=(1.0, -1.0))
    assert plant.truth.wheel_force == (0.0, 0.0)
    assert abs(plant.truth.v) < 1e-3
    for node in (0, 1):
        host.send(node, SetAxisState(CLOSED))
    frames = _cycles(plant, host, 29, torques=(1.0, -1.0))
    before_last = plant.truth  # what the next cycle's feedback reports
    frames += _cycles(plant, host, 1, torques=(1.0, -1.0))
    hb = _last(frames, 0, Heartbeat)
    assert hb.axis_state == CLOSED
    # +1 N m on the left (direction +1) and -1 N m on the right (direction -1) are both
    # forward: 1 * 20 / 0.2 = 100 N per wheel.
    assert plant.truth.wheel_force == pytest.approx((100.0, 100.0), rel=0.05)
    assert plant.truth.v > 0.5
    enc0 = _last(frames, 0, EncoderEstimates)
    enc1 = _last(frames, 1, EncoderEstimates)
    assert enc0.vel > 0 > enc1.vel
    # Encoder velocity is motor turns/s: wheel speed * N / 2 pi.
    expected = before_last.wheel_speed[0] * 20 / (2 * math.pi)
    assert enc0.vel == pytest.approx(expected, rel=1e-6)  # float32 on the wire


def test_estop_errors_clear_and_rearm(rig):
    plant, host = rig
    host.send(0, SetAxisState(CLOSED))
    _cycles(plant, host, 2, torques=(0.5, 0.0))
    host.send(0, Estop())
    frames = _cycles(plant, host, 11, torques=(0.5, 0.0))
    hb = _last(frames, 0, Heartbeat)
    assert hb.axis_state == AxisState.IDLE
    assert hb.axis_error & AxisError.ESTOP_REQUESTED
    assert plant.truth.wheel_force[0] == 0.0
    # Re-arming is refused while the error is active...
    host.send(0, SetAxisState(CLOSED))
    frames = _cycles(plant, host, 11, torques=(0.5, 0.0))
    assert _last(frames, 0, Heartbeat).axis_state == AxisState.IDLE
    # ...and accepted after Clear_Errors.
    host.send(0, ClearErrors())
    host.send(0, SetAxisState(CLOSED))
    frames = _cycles(plant, host, 11, torques=(0.5, 0.0))
    hb = _last(frames, 0, Heartbeat)
    assert hb.axis_state == CLOSED and hb.axis_error == 0
    assert plant.truth.wheel_force[0] > 0
    # The other axis was never touched.
    assert _last(frames, 1, Heartbeat).axis_state == AxisState.IDLE


def test_watchdog_disarms_when_torque_commands_stop(rig):
    plant, host = rig
    for node in (0, 1):
        host.send(node, SetAxisState(CLOSED))
    _cycles(plant, host, 5, torques=(0.3, -0.3))
    # Node 0 keeps getting commands, node 1 does not (0.2 s watchdog).
    frames = _cycles(plant, host, 15, torques=(0.3,))
    assert _last(frames, 1, Heartbeat).axis_state == CLOSED  # 0.15 s < 0.2 s
    frames = _cycles(plant, host, 15, torques=(0.3,))
    hb1 = _last(frames, 1, Heartbeat)
    assert hb1.axis_state == AxisState.IDLE
    assert hb1.axis_error & AxisError.WATCHDOG_TIMER_EXPIRED
    assert _last(frames, 0, Heartbeat).axis_state == CLOSED
    host.request(1, Cmd.GET_ERROR)
    frames = _cycles(plant, host, 1, torques=(0.3,))
    err = [d.msg for d in frames if d.node_id == 1 and d.cmd == Cmd.GET_ERROR][0]
    assert err.disarm_reason == AxisError.WATCHDOG_TIMER_EXPIRED


def test_rtr_answers(rig):
    plant, host = rig
    host.send(0, SetAxisState(CLOSED))
    _cycles(plant, host, 20, torques=(0.8, 0.0))
    for cmd in (
        Cmd.GET_ERROR,
        Cmd.GET_ENCODER_ESTIMATES,
        Cmd.GET_BUS_VOLTAGE_CURRENT,
        Cmd.GET_TORQUES,
    ):
        host.request(0, cmd)
    frames = _cycles(plant, host, 1, torques=(0.8, 0.0))
    got = {d.cmd: d.msg for d in frames if d.node_id == 0 and d.kind == FrameKind.OK}
    assert got[Cmd.GET_ERROR].active_errors == 0
    assert got[Cmd.GET_TORQUES].target == pytest.approx(0.8)
    assert 0 < got[Cmd.GET_TORQUES].estimate <= 0.8 + 1e-6
    bus = got[Cmd.GET_BUS_VOLTAGE_CURRENT]
    assert bus.voltage == pytest.approx(24.0) and bus.current > 0  # motoring draws current
    assert got[Cmd.GET_ENCODER_ESTIMATES].vel > 0


def test_foreign_and_malformed_frames_never_crash(rig):
    plant, host = rig
    host.send(0, SetAxisState(CLOSED))
    _cycles(plant, host, 2, torques=(0.5, 0.0))
    bad = [
        can.Message(arbitration_id=(0 << 5) | 0x0E, data=b"\x01", is_extended_id=False),  # DLC
        can.Message(arbitration_id=0x1234567, data=b"\x00" * 8, is_extended_id=True),
        can.Message(arbitration_id=(0 << 5) | 0x1E, data=b"\x00" * 8, is_extended_id=False),
        can.Message(arbitration_id=(5 << 5) | 0x0E, data=b"\x00\x00\x80\x3f", is_extended_id=False),
        can.Message(is_error_frame=True),
        CODEC.encode(0, SetInputTorque(float("nan"))),
        CODEC.encode(0, SetInputTorque(float("inf"))),
        CODEC.encode(0, Heartbeat(0, 8, 0, True)),  # a drive's message echoed by someone
        can.Message(
            arbitration_id=(0 << 5) | 0x03, is_remote_frame=True, dlc=0, is_extended_id=False
        ),
        can.Message(arbitration_id=(0 << 5) | 0x07, data=b"\xff\xff\xff\xff", is_extended_id=False),
    ]
    for frame in bad:
        host.bus.send(frame)
    _cycles(plant, host, 3)
    assert plant.axes[0].input_torque == pytest.approx(0.5)  # NaN/inf were not taken
    assert math.isfinite(plant.truth.wheel_force[0])
    assert plant.stats.foreign >= 3
    frames = _cycles(plant, host, 10, torques=(0.5, 0.0))
    assert _last(frames, 0, Heartbeat).axis_state == CLOSED  # still working


def test_current_limit_from_set_limits(rig):
    plant, host = rig
    host.send(0, SetAxisState(CLOSED))
    host.send(0, SetLimits(100.0, 20.0))  # 20 A * 0.05 N m/A = 1 N m -> 100 N
    _cycles(plant, host, 10, torques=(3.0, 0.0))
    assert plant.truth.wheel_force[0] == pytest.approx(100.0)


@pytest.mark.parametrize(
    ("control", "inp"),
    [
        (ControlMode.POSITION_CONTROL, InputMode.PASSTHROUGH),
        (ControlMode.VOLTAGE_CONTROL, InputMode.PASSTHROUGH),
        (ControlMode.VELOCITY_CONTROL, InputMode.TRAP_TRAJ),
    ],
)
def test_modes_not_emulated_are_refused_with_bad_config(rig, control, inp):
    plant, host = rig
    host.send(0, SetAxisState(CLOSED))
    _cycles(plant, host, 3, torques=(1.0, 0.0))
    assert plant.truth.wheel_force[0] > 0
    host.send(0, SetControllerMode(control, inp))
    frames = _cycles(plant, host, 11, torques=(1.0, 0.0))
    hb = _last(frames, 0, Heartbeat)
    assert hb.axis_state == AxisState.IDLE and hb.axis_error & AxisError.BAD_CONFIG
    assert plant.truth.wheel_force[0] == 0.0
    # Set in IDLE, the mode is stored; the closed-loop request is then refused.
    host.send(0, ClearErrors())
    host.send(0, SetAxisState(CLOSED))
    frames = _cycles(plant, host, 11, torques=(1.0, 0.0))
    hb = _last(frames, 0, Heartbeat)
    assert hb.axis_state == AxisState.IDLE and hb.axis_error == AxisError.BAD_CONFIG


def test_reboot_goes_silent_then_boots_idle_with_errors_cleared(rig):
    plant, host = rig
    reboot_time = plant.axes[0].params.reboot_time
    host.send(0, SetAxisState(CLOSED))
    host.send(0, SetControllerMode(ControlMode.VELOCITY_CONTROL, InputMode.PASSTHROUGH))
    before = []
    for _ in range(20):  # Set_Input_Vel alone feeds the watchdog (0.2 s < 20 cycles)
        host.send(0, SetInputVel(20.0))
        before += _cycles(plant, host, 1, torques=(None, 0.0))
    assert _last(before, 0, Heartbeat).axis_state == CLOSED
    host.send(0, Estop())  # an error for the reboot to clear
    host.send(0, Reboot())
    t_reboot = plant.time
    silent = _cycles(plant, host, round(reboot_time / plant.config.cycle) - 1)
    assert [d for d in silent if d.node_id == 0] == []
    assert [d for d in silent if d.node_id == 1 and d.cmd == Cmd.HEARTBEAT]  # node 1 talks
    host.request(0, Cmd.GET_ERROR)  # nobody answers while booting
    host.send(0, SetAxisState(CLOSED))  # nor takes commands
    after = _cycles(plant, host, 12)
    hb = _last(after, 0, Heartbeat)
    assert hb == Heartbeat(0, AxisState.IDLE, 0, True)
    assert not [d for d in after if d.node_id == 0 and d.cmd == Cmd.GET_ERROR]
    enc_before = [d.msg for d in before if d.node_id == 0 and d.cmd == Cmd.GET_ENCODER_ESTIMATES]
    enc = [d.msg for d in after if d.node_id == 0 and d.cmd == Cmd.GET_ENCODER_ESTIMATES]
    # Boot: the position restarts at 0 and the boot control mode (torque) is back.
    assert abs(enc_before[-1].pos) > 0.1
    assert abs(enc[0].pos) < abs(enc_before[-1].pos) / 4
    assert plant.axes[0].control_mode == ControlMode.TORQUE_CONTROL
    assert plant.axes[0].counters.reboots == 1
    assert plant.time - t_reboot >= reboot_time


def _axis(**kw) -> DriveAxis:
    axis = DriveAxis(
        DriveParams(node_id=0, direction=kw.pop("direction", 1), **kw), 0.2, 20.0, CODEC
    )
    axis.request_state(CLOSED, 0.0)
    return axis


@pytest.mark.parametrize("direction", [1, -1])
def test_true_motor_curve_reaches_the_wheel(direction):
    """Eq. 33 with the drive's own (true) numbers, by hand: f_s = 300 N, v_max = 5 m/s."""
    axis = _axis(direction=direction, stall_force=300.0, no_load_speed=5.0)
    big = 10.0 * direction  # 10 N m at the motor would be 1000 N
    cases = [  # wheel surface speed [m/s], command sign, expected force [N]
        (0.0, +1, 300.0),
        (2.5, +1, 150.0),  # 300 (1 - 2.5/5)
        (4.0, +1, 60.0),
        (2.5, -1, -300.0),  # braking while moving forward: full stall force
        (-2.5, -1, -150.0),
        (6.0, +1, -60.0),  # beyond no-load: the window is below zero (generating)
    ]
    for v, sign, expected in cases:
        axis.observe(0.0, v / 0.2)
        axis.input_torque = sign * big
        wheel = axis.wheel_torque(0.005)
        assert axis.applied_force == pytest.approx(expected), (v, sign)
        assert wheel == pytest.approx(expected * 0.2)
        # Torque estimate at the motor in the drive's own sign convention.
        assert axis.torque_estimate == pytest.approx(expected * 0.2 / 20 * direction)


def test_current_limit_caps_below_the_curve():
    axis = _axis(stall_force=300.0, current_limit=30.0, torque_constant=0.05)
    axis.observe(0.0, 0.0)
    axis.input_torque = 5.0
    axis.wheel_torque(0.005)
    assert axis.applied_force == pytest.approx(0.05 * 30.0 * 20 / 0.2)  # 150 N


def _closed_loop_run(seconds: float, channel: str):
    """Plant thread in lockstep + a responder computing torques from the encoder
    feedback (a speed loop), as the daemon does; returns truth trace and host frames."""
    cfg = replace(SimConfig(), lockstep_timeout=2.0)
    trace = []
    received = []

    def responder(host_bus, done):
        for node in (0, 1):
            host_bus.send(CODEC.encode(node, SetAxisState(CLOSED)))
        latest = {}
        k = 0
        while not done.is_set():
            frame = host_bus.recv(0.5)
            if frame is None:
                continue
            received.append((frame.arbitration_id, bytes(frame.data)))
            d = CODEC.decode(frame)
            if d.cmd == Cmd.GET_ENCODER_ESTIMATES and d.kind == FrameKind.OK:
                latest[d.node_id] = d.msg
                if len(latest) == 2:
                    t = k * 0.01
                    v0 = 0.8 + 0.4 * math.sin(2 * t)  # wheel speeds, motor rev/s scale
                    ref = (v0 * 16, -(v0 + 0.3) * 16)
                    taus = [0.05 * (ref[n] - latest[n].vel) for n in (0, 1)]
                    for node in (0, 1):
                        host_bus.send(CODEC.encode(node, SetInputTorque(taus[node])))
                    latest = {}
                    k += 1

    timeouts = run_against_host(cfg, seconds, responder, channel=channel, on_cycle=trace.append)
    return trace, received, timeouts


def test_lockstep_is_deterministic():
    a, frames_a, timeouts_a = _closed_loop_run(2.0, "det-a")
    b, frames_b, timeouts_b = _closed_loop_run(2.0, "det-b")
    assert timeouts_a == timeouts_b == 0
    assert len(a) == len(b) == 200
    assert a == b  # every field of every cycle, bit for bit
    assert frames_a == frames_b
    assert a[-1].v > 0.2 and abs(a[-1].omega) > 0.1  # it did move and turn


def test_realtime_mode_holds_commands_and_publishes_on_schedule():
    """Real time: the plant paces itself; a command is held (zero-order hold) until the
    next one, and the watchdog still works on simulated time. Nothing here asserts wall
    time: only what arrived, in which order, and what the plant did with it."""
    channel = f"test-sim-rt-{next(_channels)}"
    plant_bus = can.Bus(interface="virtual", channel=channel)
    host = Host(channel)
    plant = Plant(SimConfig(mode="realtime"), plant_bus)
    try:
        plant.start()
        for node in (0, 1):
            host.send(node, SetAxisState(CLOSED))
        for _ in range(30):
            host.send(0, SetInputTorque(1.0))
            host.send(1, SetInputTorque(-1.0))
            time.sleep(0.01)
        held = plant.truth
        time.sleep(0.5)  # no more commands: the 0.2 s watchdog must fire
        frames = host.drain()
        plant.stop()
        assert plant.error is None
        assert held.axis_state == (CLOSED, CLOSED)
        assert held.wheel_force == pytest.approx((100.0, 100.0), rel=0.05)
        enc = [d.msg for d in frames if d.node_id == 0 and d.cmd == Cmd.GET_ENCODER_ESTIMATES]
        assert len(enc) > 20 and enc[-1].pos > enc[0].pos
        hb = [d.msg for d in frames if d.node_id == 1 and d.cmd == Cmd.HEARTBEAT]
        assert hb[-1].axis_state == AxisState.IDLE
        assert any(m.axis_error & AxisError.WATCHDOG_TIMER_EXPIRED for m in hb)
        # Feedback follows simulated time: ~10 encoder frames per heartbeat.
        hb0 = [d for d in frames if d.node_id == 0 and d.cmd == Cmd.HEARTBEAT]
        assert 7 <= len(enc) / max(len(hb0), 1) <= 13
    finally:
        plant.close()
        host.close()
        plant_bus.shutdown()


def _feed(axis: DriveAxis, frame: can.Message, now: float) -> None:
    axis.handle(CODEC.decode(frame), now)
    axis.update(now)


@pytest.mark.parametrize(
    "command",
    [
        SetLimits(100.0, 80.0),
        SetInputVel(0.0),
        SetControllerMode(ControlMode.TORQUE_CONTROL, InputMode.PASSTHROUGH),
        SetInputTorque(0.0),
    ],
    ids=lambda m: type(m).__name__,
)
def test_every_command_feeds_the_watchdog_and_requests_do_not(command):
    """Firmware 0.6: any command frame to the axis feeds it (0.2 s here); RTR requests
    (reads) do not, so a reading tool never keeps a drive armed."""
    axis = _axis()
    for k in range(1, 11):  # 1 s of a command every 0.1 s: still armed
        _feed(axis, CODEC.encode(0, command), 0.1 * k)
    assert axis.state == CLOSED
    for k in range(1, 6):  # then reads only, every 0.05 s
        _feed(axis, CODEC.request(0, Cmd.GET_ENCODER_ESTIMATES), 1.0 + 0.05 * k)
    assert axis.state == AxisState.IDLE
    assert axis.disarm_reason == AxisError.WATCHDOG_TIMER_EXPIRED
    # A command for another node feeds nobody here.
    other = _axis()
    _feed(other, CODEC.encode(1, command), 0.15)
    _feed(other, CODEC.encode(1, command), 0.3)
    assert other.state == AxisState.IDLE


def test_cyclic_rates_from_the_sim_toml(tmp_path):
    """[drive] *_period keys make any Get_ message cyclic, at its own period."""
    from sim.scenario import load_config

    toml = tmp_path / "sim.toml"
    toml.write_text(
        "[drive]\niq_period = 0.02\ntorques_period = 0.05\nheartbeat_period = 0.2\n"
        "[drive.right]\nencoder_period = 0.0\n"
    )
    cfg = replace(load_config(toml), lockstep_timeout=0.0)
    plant, host, plant_bus = _open(cfg)
    try:
        frames = _cycles(plant, host, 100, torques=(0.0, 0.0))  # 1 s
    finally:
        plant.close()
        host.close()
        plant_bus.shutdown()
    count = {}
    for d in frames:
        count[d.node_id, d.cmd] = count.get((d.node_id, d.cmd), 0) + 1
    for node in (0, 1):
        assert count[node, Cmd.GET_IQ] == 50
        assert count[node, Cmd.GET_TORQUES] == 20
        assert count[node, Cmd.HEARTBEAT] == 5
        assert (node, Cmd.GET_POWERS) not in count  # not configured: RTR only
    assert count[0, Cmd.GET_ENCODER_ESTIMATES] == 100
    assert (1, Cmd.GET_ENCODER_ESTIMATES) not in count


def test_bad_cyclic_period_names_the_key():
    with pytest.raises(ValueError, match="iq_period"):
        DriveParams(node_id=0, direction=1, iq_period=-0.01)
