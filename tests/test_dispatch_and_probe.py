"""The hot path's shortcuts keep what the general path did: DriveBus.dispatch's drive and
J1939 frames (counted every time, an event once), ContactProbe's one contact query a cycle
(PyBullet's own per-link queries are the reference)."""

from __future__ import annotations

import can
import pybullet as pb
from conftest import CODEC

from diffbot_hw.bus import BusEventKind, DriveBus
from diffbot_hw.protocol import codec as C
from diffbot_hw.protocol.enums import AxisState
from sim.plant import Plant
from sim.scenario import SimConfig
from tools.experiments.contact import ContactProbe


class _NoBus(can.BusABC):
    """Nothing to receive: dispatch() is called directly."""

    def __init__(self) -> None:
        super().__init__(channel="none")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None):
        return None, False


def test_dispatch_counts_every_extended_frame_and_reports_it_once():
    events: list = []
    bus = DriveBus(_NoBus(), CODEC, on_event=events.append)
    got: list = []
    bus.register(1, lambda d, t: got.append((d.kind, d.node_id, t)))
    imu = can.Message(arbitration_id=0x0CF02A80, is_extended_id=True, data=bytes(8))
    enc = CODEC.encode(1, C.EncoderEstimates(2.0, 1.0))
    foreign = CODEC.encode(2, C.EncoderEstimates(2.0, 1.0))
    for i in range(3):
        bus.dispatch(imu, rx_time=float(i))
        bus.dispatch(enc, rx_time=float(i))
        bus.dispatch(foreign, rx_time=float(i))
    counts = bus.counters()
    assert counts["frames"] == 9
    assert counts["extended_id"] == 3
    assert counts["routed"] == 3 and got == [(C.FrameKind.OK, 1, float(i)) for i in range(3)]
    assert counts["foreign_node"] == 3
    kinds = [e.kind for e in events]
    assert kinds.count(BusEventKind.EXTENDED_ID) == 1
    assert kinds.count(BusEventKind.FOREIGN_NODE) == 1
    bus.close()


def test_contact_probe_loads_are_the_per_link_sums():
    plant = Plant(SimConfig(), None)
    try:
        probe = ContactProbe(plant)
        for axis in plant.axes:
            axis.request_state(AxisState.CLOSED_LOOP_CONTROL, 0.0)
        robot, cid = plant.robot, plant.client
        links = (robot.wheels[0], robot.wheels[1], robot.caster_wheel)
        for k in range(40):
            for axis, r in zip(plant.axes, (10.0, -12.0), strict=True):
                axis.input_torque = 0.05 * (r - axis.encoder().vel)
                axis.last_command_time = plant.time
            plant.cycle_lockstep()
            probe(plant.truth)
            reference = [
                sum(
                    c[9]
                    for c in pb.getContactPoints(
                        robot.body, plant.world.ground, linkIndexA=link, physicsClientId=cid
                    )
                )
                for link in links
            ]
            assert list(probe.rows[-1][1:4]) == reference, f"cycle {k}"
        assert all(row[1] > 0.0 and row[2] > 0.0 for row in probe.rows[-10:])  # standing
    finally:
        plant.close()
