"""`diffbot-can send get` while diffbotd drives the lockstep plant (in process on one
virtual channel, and as three processes over python-can-remote on 127.0.0.1): the read is
answered mid-run and the daemon runs on to its max_duration and exits 0. Before issue 13,
the tool idled node 0 on the way out and the daemon stopped with "axis in IDLE" (exit 1)."""

from __future__ import annotations

import io
import queue
import re
import subprocess
import threading
from contextlib import redirect_stdout

from conftest import free_port
from daemon_fixtures import REPO, ROBOT_SIM_TOML, run_in_process, script, when_driving

from diffbot_hw.config import load_config
from diffbot_hw.loop import StopKind
from diffbot_hw.protocol.codec import Cmd
from tools.can_cli import main


def test_send_get_mid_run_leaves_the_daemon_running(tmp_path):
    done = threading.Event()
    box: dict[str, object] = {}

    def read_torques(plant, _gt) -> None:
        channel = plant.bus.bus.channel_id

        def target() -> None:
            out = io.StringIO()
            try:
                with redirect_stdout(out):
                    box["status"] = main(
                        ["send", "get", "-i", "virtual", "-c", channel, "-n", "0", "torques"]
                    )
            finally:
                box["out"] = out.getvalue()
                done.set()

        # Not on the plant's thread: the plant must go on answering and stepping.
        threading.Thread(target=target, daemon=True).start()

    sections = {"loop": {"max_duration": 6.0}}
    hook = when_driving(0.3, read_torques)
    outcome = run_in_process(tmp_path, sections=sections, plant_hook=hook)
    assert done.wait(10.0), "send get did not return"
    assert box["status"] == 0, box
    # Answered while the daemon drove: the drive's torque target is the daemon's command.
    target = re.search(r"node 0 Get_Torques: Torque_Target=(\S+) Nm", box["out"])
    assert target is not None, box["out"]
    assert float(target[1]) != 0.0
    assert "IDLE" not in box["out"]
    # The daemon ran to its end, and nobody but the daemon changed node 0's state.
    result = outcome.result
    assert result.exit_code == 0, result
    assert result.reason.kind == StopKind.DURATION
    assert outcome.trace.rx(0, Cmd.SET_AXIS_STATE) == []
    assert outcome.trace.rx(0, Cmd.SET_INPUT_TORQUE) == []
    assert outcome.drive_states_after == (1, 1)


def _lines(stream) -> queue.Queue[str]:
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in stream], daemon=True).start()
    return lines


def _wait_for(lines: queue.Queue[str], text: str, timeout: float = 60.0) -> list[str]:
    seen = []
    while True:
        line = lines.get(timeout=timeout)
        seen.append(line)
        if text in line:
            return seen


def test_send_get_mid_run_over_remote_leaves_the_daemon_running():
    """The issue's case as an operator meets it: diffbot-sim, diffbotd and diffbot-can as
    three processes on a python-can-remote bridge on 127.0.0.1."""
    port = free_port()
    url = f"ws://127.0.0.1:{port}/"
    sim = subprocess.Popen(
        [str(script("diffbot-sim")), "--interface", "remote", "--port", str(port), "--lockstep"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    daemon = None
    try:
        ready = _lines(sim.stdout).get(timeout=60)
        assert ready.startswith(f"diffbot-sim ready remote {url}"), ready
        daemon = subprocess.Popen(
            [str(script("diffbotd")), "--config", str(ROBOT_SIM_TOML), "--channel", url]
            + ["--duration", "20"],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        log = _lines(daemon.stderr)
        seen = _wait_for(log, "running:")
        if load_config(ROBOT_SIM_TOML).imu is not None:
            # the [imu] settle holds the robot still at zero torque first
            seen += _wait_for(log, "IMU settle:")
        get = subprocess.run(
            [str(script("diffbot-can")), "send", "get", "-i", "remote", "-c", url]
            + ["-n", "0", "torques"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
        status = daemon.wait(120)
        while not log.empty():
            seen.append(log.get())
    finally:
        for proc in (daemon, sim):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                proc.wait(10)
    err = "".join(seen)
    assert get.returncode == 0, get.stderr
    target = re.search(r"node 0 Get_Torques: Torque_Target=(\S+) Nm", get.stdout)
    assert target is not None and float(target[1]) != 0.0, get.stdout
    assert "IDLE" not in get.stdout
    assert status == 0, err[-3000:]
    assert "stopped at t=20.00 s: duration" in err
    assert "axis_fault" not in err and "IDLE not confirmed" not in err
