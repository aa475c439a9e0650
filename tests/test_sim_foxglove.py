"""`diffbot-sim --foxglove=PORT`: the plant's truth and bus, live on 127.0.0.1.

A free-running lockstep plant (``--lockstep-timeout 0``: no start-up handshake, so it steps
with no daemon on the bus) publishes heartbeats and encoder estimates; a protocol-level
viewer must receive the true pose (/tf, /truth) and the frames the plant sent (/can/tx), at
simulated time.
"""

from __future__ import annotations

import json
import signal
import time

from conftest import free_port, plant_command, spawn
from foxglove_client import FoxgloveClient
from test_mcap_log import tf_pose

from diffbot_hw import mcap_log


def test_sim_serves_truth_and_its_frames_live():
    port, fox = free_port(), free_port()
    proc, lines = spawn(
        [*plant_command(), "--interface", "remote", "--port", str(port), "--lockstep"]
        + ["--lockstep-timeout", "0", "--foxglove", str(fox), "--start", "1.5,-0.5,0.3"]
    )
    client = None
    try:
        assert lines.get(timeout=30).startswith("diffbot-sim ready")
        client = FoxgloveClient(fox, timeout=10.0)
        topics = [mcap_log.TF, mcap_log.TRUTH, mcap_log.CAN_TX, mcap_log.SCENE]
        client.wait_for_channels(topics)
        client.subscribe(topics)
        client.start()
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and (
            len(client.received(mcap_log.TF)) < 20 or len(client.received(mcap_log.CAN_TX)) < 20
        ):
            time.sleep(0.05)
        poses = client.received(mcap_log.TF)
        frames = [json.loads(d) for _, d in client.received(mcap_log.CAN_TX)]
        assert len(poses) >= 20 and len(frames) >= 20
        _, _, x, y, yaw = tf_pose(poses[-1][1])
        assert abs(x - 1.5) < 0.05 and abs(y + 0.5) < 0.05 and abs(yaw - 0.3) < 0.05
        assert {f["id"] for f in frames} >= {0x009, 0x029}  # both drives' encoder estimates
        times = [t for t, _ in poses]
        assert times == sorted(times) and times[-1] < 600e9  # simulated time, not the epoch
        assert client.received(mcap_log.TRUTH)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=15) == 0
    finally:
        if client is not None:
            client.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
