"""diffbot-can send through the entry point, against sim's plant (and one broken drive).

What the tool put on the bus is checked by an independent listener on the same virtual
channel; the plant's ground truth says what the drives did.
"""

from __future__ import annotations

import _thread
import math
import os
import re
import signal
import threading
import time

import can
import pytest
from conftest import wait_for
from test_can_peer import fresh_channel, plant, scripted_drives  # noqa: F401  (fixture)

import tools.candiag.send as send_tool
from diffbot_hw.protocol.codec import (
    CanSimpleCodec,
    ClearErrors,
    Estop,
    SetAxisState,
    SetControllerMode,
    SetInputTorque,
)
from diffbot_hw.protocol.enums import AxisError, AxisState
from tools.can_cli import main

CODEC = CanSimpleCodec()

#: s: how long the tool listens for another host in the tests where none can exist. Those
#: test what the tool does, not the listen itself; the tests of the refusal ask for
#: `real_window` and run at send.OTHER_HOST_WINDOW.
NO_OTHER_HOST_WINDOW = 0.05


@pytest.fixture
def real_window():
    """The tool listens its real OTHER_HOST_WINDOW before acting (tests of the refusal)."""
    return send_tool.OTHER_HOST_WINDOW


@pytest.fixture(autouse=True)
def _short_listen(request, monkeypatch):
    """No other host on the channel: listen NO_OTHER_HOST_WINDOW s, unless the test asks
    for `real_window`."""
    if "real_window" not in request.fixturenames:
        monkeypatch.setattr(send_tool, "OTHER_HOST_WINDOW", NO_OTHER_HOST_WINDOW)


class Listener:
    """Collects the host commands seen on a channel while the test runs."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            f = self.bus.recv(0.01)
            if f is not None:
                self.frames.append(f)

    def __enter__(self) -> Listener:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        # A virtual bus's send queues the frame for every other bus on the channel before
        # it returns: what the tool sent is all in this queue by now.
        while (f := self.bus.recv(0.0)) is not None:
            self.frames.append(f)
        self.bus.shutdown()

    def send(self, node: int, msg) -> None:
        self.bus.send(CODEC.encode(node, msg))

    def sent_torque(self, node: int):
        """Predicate: a non-zero torque command to `node` has been seen (a hold is on)."""

        checked = 0

        def predicate() -> bool:
            nonlocal checked
            new = self.frames[checked:]
            checked += len(new)
            for f in new:
                d = CODEC.decode(f)
                if d.node_id == node and isinstance(d.msg, SetInputTorque) and d.msg.torque != 0.0:
                    return True
            return False

        return predicate

    def commands(self, node: int) -> list:
        out = []
        for f in list(self.frames):
            d = CODEC.decode(f)
            if d.node_id == node and isinstance(
                d.msg, SetInputTorque | SetAxisState | SetControllerMode | Estop | ClearErrors
            ):
                out.append(d.msg)
        return out


def bus_args(channel: str) -> list[str]:
    return ["-i", "virtual", "-c", channel]


def send_torque(channel: str, *options: str) -> int:
    """``diffbot-can send torque --yes`` on ``channel`` with ``options``; its exit status."""
    return main(["send", "torque", "--yes", *bus_args(channel), *options])


def send_torque_heard(channel: str, *options: str) -> tuple[int, Listener]:
    """:func:`send_torque` while a :class:`Listener` records the channel: the exit status
    and the listener, whose frames hold every command the tool sent."""
    with Listener(channel) as listener:
        status = send_torque(channel, *options)
    return status, listener


def assert_ends_idle(cmds: list) -> None:
    """After the last non-zero torque or closed-loop request: zero torque, then IDLE."""
    last_active = max(
        (
            i
            for i, m in enumerate(cmds)
            if (isinstance(m, SetInputTorque) and m.torque != 0.0)
            or (isinstance(m, SetAxisState) and m.requested_state == AxisState.CLOSED_LOOP_CONTROL)
        ),
        default=-1,
    )
    tail = cmds[last_active + 1 :]
    zero = next(i for i, m in enumerate(tail) if isinstance(m, SetInputTorque))
    assert tail[zero].torque == 0.0
    assert any(
        isinstance(m, SetAxisState) and m.requested_state == AxisState.IDLE for m in tail[zero:]
    )


def wait_idle(plant_obj, timeout: float = 1.0) -> tuple[int, int]:
    end = time.monotonic() + timeout
    while time.monotonic() < end and plant_obj.truth.axis_state != (1, 1):
        time.sleep(0.01)
    return plant_obj.truth.axis_state


def clear_all(channel: str, sim) -> None:
    """Clear both drives' errors and wait until the plant's emulators have."""
    with can.Bus(interface="virtual", channel=channel) as bus:
        for node in (0, 1):
            bus.send(CODEC.encode(node, ClearErrors()))
    assert wait_for(lambda: all(a.active_errors == 0 for a in sim.axes))


def when(predicate, action, delay: float = 0.0, timeout: float = 10.0) -> threading.Thread:
    """Run `action` `delay` s after `predicate()` first holds (in a thread)."""

    def target():
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                return
            time.sleep(0.005)
        time.sleep(delay)
        action()

    t = threading.Thread(target=target, daemon=True)
    t.start()
    return t


def closed_loop(sim, index: int):
    return lambda: sim.truth.axis_state[index] == AxisState.CLOSED_LOOP_CONTROL


def test_torque_for_a_bounded_time_then_idle(plant, capsys):  # noqa: F811
    channel, sim = plant
    status, listener = send_torque_heard(
        channel, "-n", "0", "-n", "1", "--torque", "0.3", "--duration", "0.5"
    )
    assert status == 0
    out = capsys.readouterr().out
    assert wait_idle(sim) == (1, 1)
    for node in (0, 1):
        cmds = listener.commands(node)
        assert cmds[0] == SetControllerMode(1, 1)
        torques = [m.torque for m in cmds if isinstance(m, SetInputTorque)]
        assert all(math.isfinite(t) and abs(t) <= 0.3 + 1e-6 for t in torques)
        # 0.5 s at 100 Hz: at most 51 commands of 0.3 Nm (fewer if the host is slow).
        assert 5 <= sum(1 for t in torques if t > 0.29) <= 51
        assert_ends_idle(cmds)
        assert f"node {node}: zero torque, IDLE confirmed" in out
    # Node 0's motor turns forward under a positive torque; the robot moved.
    moved = float(
        re.search(
            r"node 0: applied \+0\.3000 Nm \(requested \+0\.3000 Nm\) for 0\.5 s; "
            r"moved ([-+\d.]+) rev",
            out,
        )[1]
    )
    assert moved > 0.05


def test_torque_is_clamped_to_the_limit(plant, capsys):  # noqa: F811
    channel, sim = plant
    status, listener = send_torque_heard(
        channel, "-n", "1", "--torque", "-5", "--duration", "0.2", "--torque-limit", "0.2"
    )
    assert status == 0
    torques = [m.torque for m in listener.commands(1) if isinstance(m, SetInputTorque)]
    assert min(torques) == pytest.approx(-0.2, abs=1e-6)
    assert all(abs(t) <= 0.2 + 1e-6 for t in torques)
    assert wait_idle(sim) == (1, 1)
    # What was applied is reported, not what was asked for.
    out = capsys.readouterr().out
    assert "node 1: --torque -5 Nm is beyond the torque limit 0.2 Nm: at most -0.2 Nm" in out
    sent = sum(1 for t in torques if t != 0.0)
    assert f"node 1: applied -0.2000 Nm (requested -5.0000 Nm, clamped in {sent} of {sent} " in out
    assert "-5.0000 Nm for" not in out


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--torque", "0.1", "--duration", "11"], "--duration must be in"),
        (["--torque", "0.1", "--duration", "0"], "--duration must be in"),
        (["--torque", "nan", "--duration", "1"], "--torque must be finite"),
    ],
)
def test_unbounded_or_bad_torque_is_refused_before_anything_is_sent(
    plant,  # noqa: F811
    capsys,
    extra,
    message,
):
    channel, _ = plant
    status, listener = send_torque_heard(channel, "-n", "0", *extra)
    assert status == 2
    assert message in capsys.readouterr().err
    assert listener.commands(0) == []


def test_torque_needs_a_duration(plant):  # noqa: F811
    channel, _ = plant
    with pytest.raises(SystemExit) as exc:
        send_torque(channel, "-n", "0", "--torque", "0.1")
    assert exc.value.code == 2


def test_ctrl_c_during_torque_idles_the_drive(plant, capsys):  # noqa: F811
    channel, sim = plant
    with Listener(channel) as listener:
        # Once the tool holds the torque (it sent one), not at a guess after arming.
        t = when(listener.sent_torque(0), _thread.interrupt_main)
        status = send_torque(channel, "-n", "0", "--torque", "0.2", "--duration", "5")
        t.join()
    assert status == 130
    assert "interrupted" in capsys.readouterr().err
    assert wait_idle(sim) == (1, 1)
    assert_ends_idle(listener.commands(0))


def test_sigterm_during_hold_idles_the_drive(plant, capsys):  # noqa: F811
    channel, sim = plant
    previous = signal.getsignal(signal.SIGTERM)
    with Listener(channel) as listener:
        t = when(closed_loop(sim, 1), lambda: os.kill(os.getpid(), signal.SIGTERM), delay=0.1)
        status = main(
            ["send", "state", "--yes", *bus_args(channel), "-n", "1", "closed_loop", "--hold", "5"]
        )
        t.join()
    assert status == 130
    assert signal.getsignal(signal.SIGTERM) is previous
    assert wait_idle(sim) == (1, 1)
    assert_ends_idle(listener.commands(1))


def test_drive_that_disarms_during_torque_fails_the_command_and_is_idled(
    plant,  # noqa: F811
    capsys,
):
    """The drive itself disarms with an error (a DRV_FAULT in the plant's emulator; an
    Estop frame would be another host's command, which stops the hold by itself)."""
    channel, sim = plant

    def drive_fault():
        sim.axes[0].disarm(AxisError.DRV_FAULT, sim.truth.t)

    try:
        with Listener(channel) as listener:
            t = when(listener.sent_torque(0), drive_fault)
            status = send_torque(channel, "-n", "0", "--torque", "0.2", "--duration", "3")
            t.join()
        err = capsys.readouterr().err
        assert status == 1
        assert "node 0 left closed loop" in err and "DRV_FAULT" in err
        assert_ends_idle(listener.commands(0))
    finally:
        clear_all(channel, sim)


def test_closed_loop_state_needs_a_hold_and_ends_idle(plant, capsys):  # noqa: F811
    channel, sim = plant
    with Listener(channel) as listener:
        assert (
            main(["send", "state", "--yes", *bus_args(channel), "-n", "0", "closed_loop_control"])
            == 2
        )
    assert "--hold" in capsys.readouterr().err
    assert listener.commands(0) == []
    with Listener(channel) as listener:
        status = main(
            [
                "send",
                "state",
                "--yes",
                *bus_args(channel),
                "-n",
                "0",
                "closed_loop",
                "--hold",
                "0.3",
            ]
        )
    assert status == 0
    cmds = listener.commands(0)
    assert SetAxisState(int(AxisState.CLOSED_LOOP_CONTROL)) in cmds
    assert all(m.torque == 0.0 for m in cmds if isinstance(m, SetInputTorque))
    assert_ends_idle(cmds)
    assert wait_idle(sim) == (1, 1)


def test_calibration_state_reports_its_result(plant, capsys):  # noqa: F811
    channel, _ = plant
    status = main(["send", "state", "--yes", *bus_args(channel), "-n", "1", "motor_calibration"])
    out = capsys.readouterr().out
    assert status == 0
    assert "MOTOR_CALIBRATION finished; now state IDLE" in out and "SUCCESS" in out


@pytest.mark.parametrize(
    "what, pattern",
    [
        ("bus_voltage", r"Get_Bus_Voltage_Current: Bus_Voltage=24 V  Bus_Current=\S+ A"),
        ("error", r"Get_Error: Active_Errors=none  Disarm_Reason=\S+"),
        ("torques", r"Get_Torques: Torque_Target=0 Nm  Torque_Estimate=0 Nm"),
        ("encoder", r"Get_Encoder_Estimates: Pos_Estimate=\S+ rev  Vel_Estimate=\S+ rev/s"),
        ("heartbeat", r"Heartbeat: Axis_Error=none  Axis_State=IDLE"),
    ],
)
def test_get_reads_a_message_by_rtr(plant, capsys, what, pattern):  # noqa: F811
    channel, _ = plant
    assert main(["send", "get", *bus_args(channel), "-n", "1", what]) == 0
    assert re.search(r"node 1 " + pattern, capsys.readouterr().out)


def test_estop_then_clear(plant, capsys):  # noqa: F811
    channel, _ = plant
    try:
        assert main(["send", "estop", *bus_args(channel), "-n", "0"]) == 0
        assert "errors ESTOP_REQUESTED" in capsys.readouterr().out
    finally:
        assert main(["send", "clear", *bus_args(channel), "-n", "0"]) == 0
    assert "errors cleared; now state IDLE, errors none" in capsys.readouterr().out


def test_idle(plant, capsys):  # noqa: F811
    channel, _ = plant
    assert main(["send", "idle", *bus_args(channel), "-n", "0", "-n", "1"]) == 0
    out = capsys.readouterr().out
    assert out.count("state IDLE") == 2


def test_absent_node_fails_without_commanding(plant, capsys):  # noqa: F811
    channel, _ = plant
    status, listener = send_torque_heard(
        channel, "-n", "5", "--torque", "0.1", "--duration", "1", "--timeout", "0.3"
    )
    assert status == 1
    err = capsys.readouterr().err
    assert "no heartbeat from node 5" in err and err.count("\n") == 1
    assert listener.commands(5) == []


def test_a_drive_that_will_not_idle_is_reported_loudly(capsys):
    """An emulated drive stuck in closed loop (ignores IDLE): the tool must say so."""
    channel = fresh_channel()
    with scripted_drives(channel, nodes=(0,), behaviour="stuck_closed") as rig:
        (drive,) = rig.axes
        status = send_torque(
            channel, "-n", "0", "--torque", "0.1", "--duration", "0.2", "--timeout", "0.3"
        )
        assert drive.state == AxisState.CLOSED_LOOP_CONTROL
        idles = [
            m
            for m in rig.commands(0)
            if isinstance(m, SetAxisState) and m.requested_state == AxisState.IDLE
        ]
    assert status == 1
    assert "could not confirm IDLE on node 0" in capsys.readouterr().err
    assert len(idles) >= 3  # retried


def test_lost_feedback_stops_the_torque_and_says_why(capsys):
    """An emulated drive that goes silent mid-run (it still hears commands): the tool stops
    within the feedback timeout, sends zero torque and IDLE, and reports both the cause
    and that IDLE could not be confirmed."""
    channel = fresh_channel()
    with scripted_drives(channel, nodes=(0,)) as rig:
        (drive,) = rig.axes

        def cut_when_running():
            end = time.monotonic() + 10
            while drive.state != AxisState.CLOSED_LOOP_CONTROL and time.monotonic() < end:
                time.sleep(0.005)
            time.sleep(0.2)
            drive.silent = True

        threading.Thread(target=cut_when_running, daemon=True).start()
        status = send_torque(
            channel,
            "-n",
            "0",
            "--torque",
            "0.1",
            "--duration",
            "5",
            "--feedback-timeout",
            "0.25",
            "--timeout",
            "0.3",
        )
        cmds = rig.commands(0)
    err = capsys.readouterr().err
    assert status == 1
    assert err.count("\n") == 1
    assert "stopped: node 0:" in err and "ms old (timeout 250 ms)" in err
    assert "could not confirm IDLE on node 0" in err
    assert_ends_idle(cmds)


def test_torque_on_a_drive_in_error_is_refused_by_the_drive(plant, capsys):  # noqa: F811
    """An estopped axis does not enter closed loop; the tool says why and idles it."""
    channel, sim = plant
    try:
        with Listener(channel) as listener:
            listener.send(0, Estop())
            assert wait_for(lambda: sim.axes[0].active_errors != 0)
            status = send_torque(channel, "-n", "0", "--torque", "0.2", "--duration", "1")
        err = capsys.readouterr().err
        assert status == 1
        assert "requested CLOSED_LOOP_CONTROL" in err and "ESTOP_REQUESTED" in err
        torques = [m.torque for m in listener.commands(0) if isinstance(m, SetInputTorque)]
        assert all(t == 0.0 for t in torques)
        assert_ends_idle(listener.commands(0))
        assert wait_idle(sim) == (1, 1)
    finally:
        clear_all(channel, sim)


def write_config(tmp_path, channel: str, left_limit: float = 0.15) -> str:
    path = tmp_path / "robot.toml"
    path.write_text(
        f'[bus]\ninterface = "virtual"\nchannel = "{channel}"\n\n'
        f"[axes.left]\nnode_id = 0\ntorque_limit = {left_limit}\n\n"
        "[axes.right]\nnode_id = 1\ndirection = -1\n"
    )
    return str(path)


def test_config_gives_bus_and_axis_limits(plant, tmp_path, capsys):  # noqa: F811
    """The daemon's config: bus from [bus], node 0's torque limit 0.15 Nm from
    [axes.left]; --torque-limit may lower it, never raise it."""
    channel, sim = plant
    config = write_config(tmp_path, channel)
    with Listener(channel) as listener:
        status = main(
            ["send", "torque", "--yes", "--config", config, "-n", "0", "--torque", "1.0"]
            + ["--duration", "0.2", "--torque-limit", "5"]
        )
    assert status == 0
    torques = [m.torque for m in listener.commands(0) if isinstance(m, SetInputTorque)]
    assert max(torques) == pytest.approx(0.15, abs=1e-6)
    assert wait_idle(sim) == (1, 1)
    assert "node 0: applied +0.1500 Nm (requested +1.0000 Nm, clamped in" in capsys.readouterr().out
    assert main(["scan", "--config", config]) == 0
    assert f"2 drive(s) on virtual:{channel}" in capsys.readouterr().out


def test_command_line_bus_beats_the_config(plant, tmp_path, capsys):  # noqa: F811
    channel, _ = plant
    config = write_config(tmp_path, "nobody-here")
    assert main(["scan", "--config", config, "--timeout", "0.2"]) == 1
    assert main(["scan", "--config", config, "-c", channel]) == 0


def test_bad_config_is_a_usage_error(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[axes.left]\nnode_id = 70\n[axes.right]\nnode_id = 1\n")
    assert main(["scan", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "axes.left.node_id" in err


def test_axis_armed_first_is_fed_while_the_other_is_confirmed(capsys):
    """Node 1 confirms slowly (heartbeat every 0.4 s); node 0 has a 0.15 s watchdog. Zero
    torque keeps node 0 armed while node 1's closed loop is being confirmed."""
    channel = fresh_channel()
    with (
        scripted_drives(channel, nodes=(0,), watchdog_timeout=0.15) as fast,
        scripted_drives(channel, nodes=(1,), heartbeat_period=0.4, watchdog_timeout=1.0) as slow,
    ):
        time.sleep(0.05)
        status = send_torque(
            channel,
            "-n",
            "0",
            "-n",
            "1",
            "--torque",
            "0.1",
            "--duration",
            "0.3",
            "--timeout",
            "1.5",
            "--feedback-timeout",
            "1.0",
        )
    assert status == 0, capsys.readouterr().err
    assert fast.axes[0].active_errors == 0 and slow.axes[0].active_errors == 0


class OtherHost:
    """Another host (a running diffbotd, as far as the drive can tell): clears `node`'s
    errors and arms it, as diffbotd's start-up does, then feeds it zero torque every 10 ms
    until stopped.

    The start-up frames leave before __enter__ returns (before a Listener entered after
    it starts): a watchdog expiry latched in an earlier test, when a loaded machine
    starved the feeding thread past the drive's 0.2 s, must not keep every later test's
    drive out of closed loop."""

    def __init__(self, channel: str, node: int = 0) -> None:
        self.channel = channel
        self.node = node
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._bus: can.BusABC | None = None

    def _run(self) -> None:
        bus = self._bus
        while not self._stop.wait(0.01):
            bus.send(CODEC.encode(self.node, SetInputTorque(0.0)))
        bus.send(CODEC.encode(self.node, SetAxisState(int(AxisState.IDLE))))

    def __enter__(self) -> OtherHost:
        self._bus = bus = can.Bus(interface="virtual", channel=self.channel)
        bus.send(CODEC.encode(self.node, ClearErrors()))
        bus.send(CODEC.encode(self.node, SetControllerMode(1, 1)))
        bus.send(CODEC.encode(self.node, SetAxisState(int(AxisState.CLOSED_LOOP_CONTROL))))
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self._bus.shutdown()


def wait_closed_loop(sim, index: int, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while not closed_loop(sim, index)() and time.monotonic() < end:
        time.sleep(0.01)
    return closed_loop(sim, index)()


def tool_commands(listener: Listener, node: int) -> list:
    """What the tool sent to `node` while OtherHost fed it zero torque: anything that is not
    the other host's own SetInputTorque(0.0) / its arming (the other host never sends IDLE
    before it is stopped, nor a non-zero torque)."""
    return [
        m
        for m in listener.commands(node)
        if not (isinstance(m, SetInputTorque) and m.torque == 0.0)
        and m not in (SetControllerMode(1, 1), SetAxisState(int(AxisState.CLOSED_LOOP_CONTROL)))
    ]


def test_get_leaves_a_drive_another_host_armed_alone(plant, capsys):  # noqa: F811
    """Another host arms node 0 and keeps feeding zero torque; `send get` reads the
    encoder and the torques and leaves the drive in closed loop: a read never changes an
    axis."""
    channel, sim = plant
    with OtherHost(channel), Listener(channel) as listener:
        assert wait_closed_loop(sim, 0)
        assert main(["send", "get", *bus_args(channel), "-n", "0", "encoder"]) == 0
        assert main(["send", "get", *bus_args(channel), "-n", "0", "torques"]) == 0
        time.sleep(0.1)
        assert sim.truth.axis_state[0] == AxisState.CLOSED_LOOP_CONTROL
        assert tool_commands(listener, 0) == []
    out = capsys.readouterr().out
    assert "Get_Encoder_Estimates" in out and "Get_Torques" in out
    assert "IDLE" not in out


@pytest.mark.parametrize(
    "argv",
    [
        ["torque", "--yes", "--torque", "0.2", "--duration", "0.3"],
        ["state", "--yes", "closed_loop", "--hold", "0.3"],
        ["state", "--yes", "motor_calibration"],
        ["state", "idle"],
        ["idle"],
        ["clear"],
    ],
    ids=lambda a: "-".join(a[:3:2]),
)
def test_a_drive_another_host_commands_is_refused(plant, capsys, argv, real_window):  # noqa: F811
    channel, sim = plant
    with OtherHost(channel), Listener(channel) as listener:
        assert wait_closed_loop(sim, 0)
        status = main(["send", argv[0], *bus_args(channel), "-n", "0", *argv[1:]])
        time.sleep(0.1)
        assert sim.truth.axis_state[0] == AxisState.CLOSED_LOOP_CONTROL
    err = capsys.readouterr().err
    assert status == 1
    assert "another host is commanding node 0" in err and "--force" in err
    assert "Set_Input_Torque" in err
    assert tool_commands(listener, 0) == []


def test_force_acts_on_a_drive_another_host_commands(plant, capsys, real_window):  # noqa: F811
    channel, sim = plant
    with OtherHost(channel), Listener(channel) as listener:
        assert wait_closed_loop(sim, 0)
        status = main(["send", "idle", *bus_args(channel), "-n", "0", "--force"])
        cmds = tool_commands(listener, 0)
    assert status == 0
    assert "--force: acting although another host is commanding node 0" in capsys.readouterr().out
    assert SetAxisState(int(AxisState.IDLE)) in cmds


def test_estop_is_never_refused(plant, capsys):  # noqa: F811
    channel, sim = plant
    try:
        with OtherHost(channel):
            assert wait_closed_loop(sim, 0)
            assert main(["send", "estop", *bus_args(channel), "-n", "0"]) == 0
            assert "errors ESTOP_REQUESTED" in capsys.readouterr().out
    finally:
        clear_all(channel, sim)


def test_another_host_appearing_during_a_hold_stops_it(plant, capsys, real_window):  # noqa: F811
    """The tool holds node 0 at torque; another host starts commanding it: the tool stops,
    says why, and idles the axis it armed."""
    channel, sim = plant

    def intrude():
        with can.Bus(interface="virtual", channel=channel) as bus:
            bus.send(CODEC.encode(0, SetInputTorque(0.0)))

    with Listener(channel) as listener:
        # During the hold (the tool sent its torque), not during the arming before it.
        t = when(listener.sent_torque(0), intrude)
        status = send_torque(channel, "-n", "0", "--torque", "0.1", "--duration", "3")
        t.join()
    err = capsys.readouterr().err
    assert status == 1
    assert "stopped: another host sent node 0 Set_Input_Torque" in err
    assert_ends_idle(listener.commands(0))
    assert wait_idle(sim) == (1, 1)


@pytest.mark.parametrize(
    "argv",
    [
        ["torque", "--torque", "0.2", "--duration", "0.3"],
        ["state", "closed_loop", "--hold", "0.3"],
        ["state", "full_calibration_sequence"],
        ["state", "motor_calibration"],
        ["state", "encoder_offset_calibration"],
        ["state", "homing"],
    ],
    ids=lambda a: "-".join(a[:2]),
)
def test_motion_and_calibration_need_yes(plant, capsys, argv):  # noqa: F811
    channel, sim = plant
    with Listener(channel) as listener:
        status = main(["send", argv[0], *bus_args(channel), "-n", "0", *argv[1:]])
    assert status == 2
    assert "--yes" in capsys.readouterr().err
    assert listener.commands(0) == []
    assert sim.truth.axis_state[0] == AxisState.IDLE


def test_idle_state_needs_no_yes(plant, capsys):  # noqa: F811
    channel, _ = plant
    assert main(["send", "state", *bus_args(channel), "-n", "0", "idle"]) == 0
    assert "node 0: state IDLE" in capsys.readouterr().out
