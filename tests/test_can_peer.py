"""Drives for the diffbot-can tests, and checks of those drives themselves.

`scripted_drives` runs sim's emulated drives (sim/drive.py, misbehaving ones from
sim/faults.py) on a bench rig (sim/drive_rig.py): free wheels instead of the robot, real
time, a 100 ms heartbeat and a 0.3 s watchdog. It exists so the tools' tests do not
depend on PyBullet timing; `plant` is sim's PyBullet plant with the same drives on the
robot.
"""

from __future__ import annotations

import struct
import time
from contextlib import contextmanager

import can
import pytest
from conftest import fresh_channel
from drive_peer import bench_rig

from diffbot_hw.protocol.codec import CanSimpleCodec, Cmd, SetAxisState
from diffbot_hw.protocol.enums import AxisError, AxisState

__all__ = ["bad_dlc_frame", "fresh_channel", "plant", "plant_on_virtual_bus", "scripted_drives"]


@contextmanager
def plant_on_virtual_bus(config=None):
    """sim's PyBullet plant (realtime mode, or the SimConfig given) with its two emulated
    drives, nodes 0 and 1, on a fresh virtual channel; yields (channel, plant)."""
    from sim.plant import Plant
    from sim.scenario import SimConfig

    channel = fresh_channel("plant")
    bus = can.Bus(interface="virtual", channel=channel)
    plant = Plant(config or SimConfig(mode="realtime"), bus)
    plant.start()
    try:
        yield channel, plant
    finally:
        plant.stop()
        plant.close()
        bus.shutdown()
        if plant.error is not None:
            raise plant.error


@pytest.fixture(scope="module")
def plant():
    """Module-wide plant: (channel, plant). Tests leave its drives IDLE and error-free."""
    with plant_on_virtual_bus() as value:
        yield value


@contextmanager
def scripted_drives(channel: str, nodes=(0, 1), **drive_kw):
    """A running DriveRig on `channel` with one emulated drive per node (bench_drive
    keywords; here a 100 ms heartbeat and a 0.3 s watchdog unless given)."""
    drive_kw.setdefault("heartbeat_period", 0.1)
    drive_kw.setdefault("watchdog_timeout", 0.3)
    with bench_rig(channel, nodes, **drive_kw) as rig:
        yield rig


def test_peer_answers_rtr_and_sends_cyclic_frames():
    channel = fresh_channel()
    codec = CanSimpleCodec()
    with scripted_drives(channel, nodes=(3,)), can.Bus(interface="virtual", channel=channel) as bus:
        bus.send(codec.request(3, Cmd.GET_BUS_VOLTAGE_CURRENT))
        kinds = set()
        voltage = None
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            frame = bus.recv(0.05)
            if frame is None:
                continue
            d = codec.decode(frame)
            kinds.add(d.cmd)
            if d.cmd == Cmd.GET_BUS_VOLTAGE_CURRENT:
                voltage = d.msg.voltage
    assert {Cmd.HEARTBEAT, Cmd.GET_ENCODER_ESTIMATES} <= kinds
    assert voltage == 24.0


def test_peer_watchdog_disarms_without_commands():
    channel = fresh_channel()
    codec = CanSimpleCodec()
    with scripted_drives(channel, nodes=(0,), watchdog_timeout=0.1) as rig:
        (drive,) = rig.axes
        with can.Bus(interface="virtual", channel=channel) as bus:
            bus.send(codec.encode(0, SetAxisState(int(AxisState.CLOSED_LOOP_CONTROL))))
            time.sleep(0.02)
            assert drive.state == AxisState.CLOSED_LOOP_CONTROL
            time.sleep(0.3)
    assert drive.state == AxisState.IDLE
    assert drive.active_errors & AxisError.WATCHDOG_TIMER_EXPIRED


def bad_dlc_frame(node: int) -> can.Message:
    """An encoder frame cut to 4 bytes (the codec classifies it BAD_DLC)."""
    return can.Message(
        arbitration_id=(node << 5) | Cmd.GET_ENCODER_ESTIMATES,
        is_extended_id=False,
        data=struct.pack("<f", 1.0),
    )
