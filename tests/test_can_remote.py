"""diffbot-can across processes: the plant's virtual bus bridged by python-can-remote on
127.0.0.1, the tool run as the installed console script in a child process."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time

import pytest
from test_can_peer import plant  # noqa: F401  (fixture)

from diffbot_hw.bus import remote_server
from tools.can_cli import main

# python-can-remote's server thread for a client that has exited (the child process)
# dies on a broken pipe; that is the library's way to notice, not a failure of ours.
pytestmark = pytest.mark.filterwarnings(
    r"ignore:Exception in thread .*\(_send_to_client\):pytest.PytestUnhandledThreadExceptionWarning"
)

SCRIPT = os.path.join(os.path.dirname(sys.executable), "diffbot-can")


@pytest.fixture(scope="module")
def remote(plant):  # noqa: F811
    channel, sim = plant
    with remote_server(channel) as server:
        yield server.url, sim


def run_script(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [SCRIPT, *argv], capture_output=True, text=True, timeout=60, cwd=os.path.dirname(SCRIPT)
    )


def test_scan_over_remote_in_process(remote, capsys):
    url, _ = remote
    assert main(["scan", "-i", "remote", "-c", url]) == 0
    assert "2 drive(s) on remote:" in capsys.readouterr().out


def test_console_script_torque_over_remote_leaves_drive_idle(remote):
    url, sim = remote
    result = run_script(
        "send", "torque", "-i", "remote", "-c", url, "-n", "0", "--torque", "0.2", "--duration",
        "0.4", "--yes",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "node 0: zero torque, IDLE confirmed" in result.stdout
    end = time.monotonic() + 1.0
    while sim.truth.axis_state != (1, 1) and time.monotonic() < end:
        time.sleep(0.01)
    assert sim.truth.axis_state == (1, 1)


def test_console_script_dump_over_remote(remote):
    url, _ = remote
    result = run_script("dump", "-i", "remote", "-c", url, "--count", "30", "--duration", "5")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert len(lines) == 30
    # The plant's two drives and its J1939 IMU (source address 128), all decoded.
    assert all(re.search(r"node [01] |imu 128 (ARI|ACCS) ", ln) for ln in lines)
    assert any("node" in ln for ln in lines) and any("imu 128" in ln for ln in lines)


def test_console_script_reports_a_dead_remote_in_one_line():
    result = run_script("scan", "-i", "remote", "-c", "ws://127.0.0.1:9/")
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and "cannot open" in result.stderr


def test_latency_sees_a_host_sending_torque(remote, capsys):
    """`send torque` in one process (the host), `latency` in this one: the host's
    reaction (encoder -> torque command) and the drive side (command -> encoder)."""
    url, sim = remote
    host = threading.Thread(
        target=run_script,
        args=("send", "torque", "-i", "remote", "-c", url, "-n", "1", "--torque", "0.1")
        + ("--duration", "1.2", "--yes"),
    )
    host.start()
    try:
        end = time.monotonic() + 20
        while sim.truth.axis_state[1] != 8 and time.monotonic() < end:
            time.sleep(0.01)  # until the host's closed loop is up
        status = main(["latency", "-i", "remote", "-c", url, "--duration", "0.6", "-n", "1"])
    finally:
        host.join()
    out = capsys.readouterr().out
    assert status == 0
    for label in ("feedback -> command", "command -> feedback"):
        m = re.search(rf"^\s+1\s+{re.escape(label)}\s+(\d+)\s+(\S+)", out, re.M)
        assert m, out
        assert int(m.group(1)) >= 10
        assert float(m.group(2)) >= 0.0
