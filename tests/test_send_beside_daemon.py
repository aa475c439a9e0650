"""`diffbot-can send get` while diffbotd drives the lockstep plant (in process, one
virtual channel): the read is answered mid-run and the daemon runs on to its
max_duration and exits 0. Before issue 13, the tool idled node 0 on the way out and the
daemon stopped with "axis in IDLE" (exit 1)."""

from __future__ import annotations

import io
import re
import threading
from contextlib import redirect_stdout

from daemon_fixtures import run_in_process, when_driving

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
