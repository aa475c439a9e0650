"""`diffbot-sim` as a process: remote interface on 127.0.0.1, clean exit on signals."""

from __future__ import annotations

import signal
import subprocess
import time

import can
import pytest
from conftest import REPO, free_port, plant_command, spawn

from diffbot_hw.protocol.codec import CanSimpleCodec, Cmd, SetAxisState, SetInputTorque
from diffbot_hw.protocol.enums import AxisState

CODEC = CanSimpleCodec()


def _run(*argv: str) -> subprocess.CompletedProcess:
    """The plant run to its end with these arguments, from the repository root."""
    return subprocess.run(
        [*plant_command(), *argv], cwd=REPO, capture_output=True, text=True, timeout=60
    )


def _heartbeats(bus: can.BusABC, seconds: float, send=None, until=None) -> list:
    """(node, axis state) of each heartbeat heard for ``seconds``, or until ``until``'s
    (node, state) was heard; ``send(node)`` after each encoder frame."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end and until not in out:
        try:
            frame = bus.recv(0.05)
        except Exception:  # the server closed the websocket: nothing more will come
            break
        if frame is None:
            continue
        d = CODEC.decode(frame)
        if d.cmd == Cmd.GET_ENCODER_ESTIMATES and send is not None:
            send(d.node_id)
        if d.cmd == Cmd.HEARTBEAT and d.msg is not None:
            out.append((d.node_id, d.msg.axis_state))
    return out


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_cli_remote_serves_and_stops_cleanly(signum):
    port = free_port()
    proc, lines = spawn(
        [*plant_command(), "--interface", "remote", "--port", str(port), "--lockstep"]
        + ["--lockstep-timeout", "0.02"]
    )
    bus = None
    try:
        ready = lines.get(timeout=30)
        assert ready.startswith("diffbot-sim ready remote ws://127.0.0.1:")
        bus = can.Bus(interface="remote", channel=f"ws://127.0.0.1:{port}/")
        bus.send(CODEC.encode(0, SetAxisState(AxisState.CLOSED_LOOP_CONTROL)))

        def feed(node: int) -> None:
            if node == 0:
                bus.send(CODEC.encode(0, SetInputTorque(0.2)))

        armed = _heartbeats(bus, 5.0, send=feed, until=(0, AxisState.CLOSED_LOOP_CONTROL))
        assert (0, AxisState.CLOSED_LOOP_CONTROL) in armed
        proc.send_signal(signum)
        after = _heartbeats(bus, 5.0, until=(0, AxisState.IDLE))
        assert proc.wait(timeout=15) == 0
        # The drives went to IDLE and said so before the server stopped.
        assert (0, AxisState.IDLE) in after
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if bus is not None:
            try:
                bus.shutdown()
            except OSError:
                # The server is gone and the client's close fails on the dead socket;
                # mark it shut down so its __del__ does not try again.
                bus._is_shutdown = True


def test_cli_rejects_bad_config(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot]\nwheel_radiuss = 0.2\n")
    res = _run("--config", str(bad), "--interface", "virtual", "--duration", "0.1")
    assert res.returncode == 2
    assert "wheel_radiuss" in res.stderr


def test_cli_virtual_runs_for_a_duration_and_exits():
    res = _run(
        *("--interface", "virtual", "--duration", "0.2", "--lockstep-timeout", "0"),
        *("--disarm", "0@0.1:DRV_FAULT", "--loss", "5"),
    )
    assert res.returncode == 0, res.stderr
    assert "ready virtual" in res.stdout


def test_cli_reads_toml_paths_with_the_robot_side_reader():
    # Obstacles on the path need the path's points: before the plant shared the daemon's
    # reader it could not read TOML paths and refused this with exit 2.
    res = _run(
        *("--interface", "virtual", "--duration", "0.1", "--lockstep-timeout", "0"),
        *("--path", "config/paths/example_open.toml", "--obstacles-on-path", "0.5"),
    )
    assert res.returncode == 0, res.stderr
    assert "not drawn" not in res.stderr and "ready virtual" in res.stdout
