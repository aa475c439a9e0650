"""diffbotd's MCAP log and live Foxglove view in a short lockstep run against the plant.

The file is read back with the `mcap` reader and held against what the same run put
elsewhere: one /cycle message per control cycle with the CSV row's values, one /tf per
cycle with the row's pose, one /can/rx and /can/tx message per frame the bus trace saw,
simulated time (the record's t) on every message, monotonic per channel. A protocol-level
WebSocket client on 127.0.0.1 subscribes to the live server during the run and must get
pose and force messages.
"""

from __future__ import annotations

import collections
import json
import math
import socket
import struct
import threading
import uuid

import pytest
from conftest import free_port
from daemon_fixtures import ROBOT_SIM_TOML, daemon_config, run_in_process
from foxglove_client import FoxgloveClient
from test_mcap_log import read_back, tf_pose

from diffbot_hw import mcap_log
from diffbot_hw.config import load_config
from diffbot_hw.daemon import Daemon

DURATION = 1.5  # [s] of simulated time


@pytest.fixture(scope="module")
def mcap_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mcap_run")
    path = tmp / "run.mcap"
    out = run_in_process(
        tmp,
        sections={
            "telemetry": {"mcap": str(path), "time_base": "sim"},
            # simulated ages (the file's lockstep setting): what is judged here is the
            # file's content, not a reaction in wall time; on a wall clock, a loaded
            # machine's slow lockstep cycles ended the run (heartbeats come every 10)
            "loop": {"max_duration": DURATION, "clock": "feedback"},
        },
    )
    return out, path


def test_mcap_holds_one_message_per_cycle_and_per_frame(mcap_run) -> None:
    out, path = mcap_run
    assert out.result.exit_code == 0, out.result
    channels, messages = read_back(path)
    assert set(channels) == set(mcap_log.TOPICS)
    cycles = out.result.cycles
    assert cycles == len(out.rows) > 100
    counts = {t: len(m) for t, m in messages.items()}
    assert counts[mcap_log.CYCLE] == cycles
    assert counts[mcap_log.TF] == cycles
    assert counts[mcap_log.TRUTH] == cycles  # in process the plant's truth is known
    assert counts[mcap_log.SCENE] == cycles + 1  # path and footprint once
    # Every frame the daemon sent, in order; every frame received until the file was
    # closed at the end of the run (the trace on the same bus goes on a little longer,
    # but only past the daemon's last frame, its IDLE request).
    sent = [(f.arbitration_id, f.data) for f in out.trace.tx()]
    assert [(m["id"], bytes(m["data"])) for m in _frames(messages[mcap_log.CAN_TX])] == sent
    rx = out.trace.rx()
    logged = [(m["id"], bytes(m["data"])) for m in _frames(messages[mcap_log.CAN_RX])]
    assert logged == [(f.arbitration_id, f.data) for f in rx[: len(logged)]]
    assert all(f.seq > out.trace.tx()[-1].seq for f in rx[len(logged) :])
    assert len(logged) > 2 * cycles  # two encoder frames a cycle and the heartbeats
    assert counts[mcap_log.LOG] >= 2  # at least "running" and "stopped"
    for topic, msgs in messages.items():
        times = [m.log_time for m in msgs]
        assert all(b >= a for a, b in zip(times, times[1:], strict=False)), topic


def _frames(msgs) -> list[dict]:
    return [json.loads(m.data) for m in msgs]


def test_mcap_records_are_the_csv_rows_at_simulated_time(mcap_run) -> None:
    out, path = mcap_run
    _, messages = read_back(path)
    for msg, tf, row in zip(messages[mcap_log.CYCLE], messages[mcap_log.TF], out.rows, strict=True):
        rec = json.loads(msg.data)
        t = float(row["t"])
        # the run's time base: the [imu] settle's simulated time, then the control time
        assert msg.log_time == round((out.lead + t) * 1e9) == tf.log_time
        for name in ("x", "y", "f_left", "f_right", "f_left_lo", "f_right_hi", "v_cmd"):
            assert rec[name] == pytest.approx(float(row[name]), rel=1e-12, abs=1e-12), name
        assert rec["cross_track_error"] == pytest.approx(float(row["cross_track_error"]))
        assert rec["feasibility"] == row["feasibility"]
        _, _, x, y, yaw = tf_pose(tf.data)
        assert (x, y) == pytest.approx((rec["x"], rec["y"]))
        assert math.cos(yaw - rec["heading"]) == pytest.approx(1.0)
    # Frames carry the simulated time they belong to: the cycle's while the loop runs, and
    # after its last cycle (the shutdown: zero torque, IDLE, its confirmation, still in
    # lockstep) the time follows the drives' feedback, one period per encoder estimate,
    # the same time base as the daemon's CAN log.
    last = messages[mcap_log.CYCLE][-1].log_time
    period_ns = round(out.period * 1e9)
    encoder = [m.log_time for m in messages[mcap_log.CAN_RX] if json.loads(m.data)["id"] == 0x009]
    assert encoder[0] == 0 and encoder[-1] > last
    assert all(b - a == period_ns for a, b in zip(encoder, encoder[1:], strict=False))
    assert messages[mcap_log.CAN_TX][-1].log_time <= encoder[-1] + period_ns


def test_frames_carry_the_simulated_time_of_their_cycle(mcap_run) -> None:
    """In lockstep the drives answer cycle k's torques with the encoder pair that triggers
    cycle k+1; that pair must be stamped t_(k+1) and cycle k's torques t_k, whatever the
    threads' timing. Checked by content: the record of cycle k holds v_B computed from the
    encoder pair stamped t_k (motor rev/s -> m/s by the axes' gearing, radius, direction)."""
    out, path = mcap_run
    cfg = load_config(ROBOT_SIM_TOML)
    metres = {
        a.node_id: a.direction * 2 * math.pi * a.wheel_radius / a.gear_ratio
        for a in (cfg.left, cfg.right)
    }
    _, messages = read_back(path)
    encoder: dict[int, dict[int, float]] = collections.defaultdict(dict)
    for m in messages[mcap_log.CAN_RX]:
        f = json.loads(m.data)
        if f["id"] & 0x1F == 0x09:
            node = f["id"] >> 5
            encoder[m.log_time][node] = struct.unpack("<ff", bytes(f["data"]))[1] * metres[node]
    torque = collections.Counter(
        m.log_time for m in messages[mcap_log.CAN_TX] if json.loads(m.data)["id"] & 0x1F == 0x0E
    )
    records = [(m.log_time, json.loads(m.data)) for m in messages[mcap_log.CYCLE]]
    # (t = 0 also holds the start-up: zero torques answering encoder pairs until armed.)
    for t, rec in records[1:]:
        pair = encoder[t]
        assert set(pair) == {cfg.left.node_id, cfg.right.node_id}, (t, pair)
        v = 0.5 * (pair[cfg.left.node_id] + pair[cfg.right.node_id])
        assert rec["v"] == pytest.approx(v, rel=1e-6, abs=1e-9), t
        assert torque[t] == 2, (t, torque[t])


def test_live_view_serves_pose_and_forces_during_a_lockstep_run(tmp_path) -> None:
    port = free_port()
    subscribed = threading.Event()
    box: dict = {}

    def viewer() -> None:
        try:
            client = FoxgloveClient(port, timeout=20.0)
            box["client"] = client
            client.wait_for_channels([mcap_log.TF, mcap_log.CYCLE, mcap_log.SCENE])
            client.subscribe([mcap_log.TF, mcap_log.CYCLE, mcap_log.SCENE])
            client.start()
        except Exception as exc:  # noqa: BLE001 - reported by the test below
            box["error"] = exc
        finally:
            subscribed.set()

    thread = threading.Thread(target=viewer, daemon=True)
    thread.start()

    def hold_until_subscribed(_plant, _truth) -> None:
        # The plant waits (its first cycles) until the viewer is in: no race with a run
        # that is over before a client could connect.
        subscribed.wait(20.0)

    out = run_in_process(
        tmp_path,
        sections={
            "telemetry": {"foxglove": port, "time_base": "sim"},
            # the plant holds (its hook) until the viewer is in: simulated ages, and a
            # liveness limit as long as that wait (a wall clock judged the hold a fault)
            "loop": {
                "max_duration": 1.0,
                "startup_timeout": 30.0,
                "state_timeout": 30.0,
                "clock": "feedback",
                "liveness_timeout": 30.0,
            },
        },
        plant_hook=hold_until_subscribed,
    )
    thread.join(5.0)
    assert "error" not in box, box.get("error")
    client: FoxgloveClient = box["client"]
    try:
        assert out.result.exit_code == 0, out.result
        channels = client.channels
        assert channels[mcap_log.TF]["schemaName"] == "foxglove.FrameTransform"
        assert channels[mcap_log.CYCLE]["schemaName"] == "diffbot.Cycle"
        poses = client.received(mcap_log.TF)
        records = [json.loads(d) for _, d in client.received(mcap_log.CYCLE)]
        assert len(poses) > 50 and len(records) > 50
        assert all(math.isfinite(r["f_left"]) and math.isfinite(r["f_right"]) for r in records)
        assert any(abs(r["f_left"]) > 1.0 for r in records)  # the robot was being driven
        by_time = {round((out.lead + r["t"]) * 1e9): r for r in records}
        matched = 0
        for t_ns, data in poses:
            rec = by_time.get(t_ns)
            if rec is not None:
                _, _, x, y, _ = tf_pose(data)
                assert (x, y) == pytest.approx((rec["x"], rec["y"]))
                matched += 1
        assert matched > 50
        assert client.received(mcap_log.SCENE)  # the path and the target
    finally:
        client.close()


def test_a_busy_live_port_is_a_config_error_naming_the_key(tmp_path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        cfg = daemon_config(
            f"busy-{uuid.uuid4().hex[:8]}", tmp_path / "t.csv", telemetry={"foxglove": port}
        )
        result = Daemon(cfg).run()
    assert result.exit_code == 2
    assert "telemetry.foxglove" in result.messages[0] and "port" in result.messages[0].lower()
