"""Round trip across processes over python-can-remote on 127.0.0.1.

The fixture starts tests/drive_peer.py in a subprocess: a loopback python-can-remote server
with sim's emulated drives (a bench rig) on its virtual channel. This process drives them
as the daemon would, through DriveBus/Axis on the "remote" interface.
"""

from __future__ import annotations

import functools
import os
import select
import subprocess
import sys
from pathlib import Path

import conftest
import pytest

from diffbot_hw.bus import BusConfig, BusEventKind, DriveBus
from diffbot_hw.motor import Axis, AxisConfig, AxisStateTimeout
from diffbot_hw.protocol import codec as C
from diffbot_hw.protocol.enums import AxisState

PEER = Path(__file__).with_name("drive_peer.py")


wait_for = functools.partial(conftest.wait_for, timeout=3.0)


@pytest.fixture
def remote_plant():
    proc = subprocess.Popen(
        [sys.executable, str(PEER), f"remote-{os.getpid()}", "1", "2:refuse"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 20.0)
        if not ready:
            raise RuntimeError("drive peer subprocess did not report its URL in 20 s")
        url = proc.stdout.readline().strip()
        if not url.startswith("ws://127.0.0.1:"):
            raise RuntimeError(f"drive peer failed: {url!r} {proc.stderr.read()}")
        yield proc, url
    finally:
        if proc.stdin:
            proc.stdin.close()  # the peer serves until its stdin closes
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


def test_axis_round_trip_across_processes(remote_plant):
    proc, url = remote_plant
    with DriveBus.open(BusConfig("remote", url)) as drive_bus:
        left = Axis(drive_bus, AxisConfig(node_id=1))
        right = Axis(drive_bus, AxisConfig(node_id=2, direction=-1))
        # Cyclic feedback arrives from the other process: the free wheels turn at
        # 1 rev/s (20 motor rev/s), the position advancing with them.
        assert wait_for(lambda: left.encoder is not None and right.heartbeat is not None)
        first = left.encoder.value
        assert first.vel == pytest.approx(20.0, rel=1e-6)
        assert left.wheel_speed() == pytest.approx(2 * 3.141592653589793 * 0.2, rel=1e-6)
        assert wait_for(lambda: left.encoder.value.pos > first.pos + 1.0)
        assert left.set_controller_mode()
        hb = left.request_state(AxisState.CLOSED_LOOP_CONTROL, timeout=2.0)
        assert hb.axis_state == AxisState.CLOSED_LOOP_CONTROL
        cmd = left.write(50.0, left.read())
        assert cmd.sent and cmd.torque == pytest.approx(0.5)
        assert wait_for(
            lambda: (
                (t := left.fetch(C.Cmd.GET_TORQUES, timeout=0.5)) is not None
                and t.value.target == pytest.approx(0.5)
            )
        )
        with pytest.raises(AxisStateTimeout) as info:
            right.request_state(AxisState.CLOSED_LOOP_CONTROL, timeout=0.3)
        assert "node 2" in str(info.value) and "IDLE" in str(info.value)
        assert left.idle(timeout=2.0)
        assert drive_bus.counters()["tx_failed"] == 0


def test_plant_process_going_away_is_reported(remote_plant):
    proc, url = remote_plant
    events = []
    with DriveBus.open(BusConfig("remote", url), on_event=events.append) as drive_bus:
        axis = Axis(drive_bus, AxisConfig(node_id=1))
        assert wait_for(lambda: axis.encoder is not None)
        proc.kill()
        proc.wait(5.0)
        assert wait_for(lambda: any(e.kind is BusEventKind.RECEIVE_FAILED for e in events))
        assert wait_for(lambda: not axis.set_torque(0.0).sent)
        assert drive_bus.counters()["send_failed"] >= 1
