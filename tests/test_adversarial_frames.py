"""Adversarial frames: one impossible frame followed at once by a good one must still stop.

The daemon drives the figure-eight against the lockstep plant; once it is driving, one
impossible frame for a node goes onto the bus and, right behind it, a good frame of the
same kind (what the drive would have sent), so that a receiver keeping only the latest
frame would never see the bad one. The moment within the control cycle is drawn from a
seeded random generator (several timings, reproducible). Every frame is judged on
receipt (diffbot_hw.motor), so every timing must end the same way: the fault named,
zero torque then IDLE to both axes within three control periods of the bad frame's
arrival, exit status 1.
"""

from __future__ import annotations

import random
import threading
import time

import can
import pytest
from daemon_fixtures import CODEC, IDLE, run_in_process, when_driving

from diffbot_hw.fault import FaultKind
from diffbot_hw.loop import StopKind
from diffbot_hw.protocol.codec import Cmd, EncoderEstimates, Heartbeat
from diffbot_hw.protocol.enums import AxisError, AxisState
from sim.plant import GroundTruth, Plant

DRIVE_AFTER = 0.6  # s of simulated driving before the bad frame


def _bad_and_good(plant: Plant, node: int, what: str) -> tuple[can.Message, can.Message]:
    drive = plant.axes[node]
    if what.startswith("encoder"):
        good = drive.encoder()
        bad = (
            EncoderEstimates(1e30, good.vel)
            if what == "encoder_pos"
            else EncoderEstimates(good.pos, 1e6)  # rev/s
        )
    else:
        good = drive.heartbeat()
        if what == "heartbeat_idle":
            bad = Heartbeat(0, int(AxisState.IDLE), good.procedure_result, True)
        else:
            bad = Heartbeat(int(AxisError.DRV_FAULT), good.axis_state, good.procedure_result, True)
    return CODEC.encode(node, bad), CODEC.encode(node, good)


def _inject(what: str, node: int, seed: int):
    rng = random.Random(seed)
    delay = rng.uniform(0.0, 0.012)  # s of wall time into the cycle (period 10 ms)
    extra = rng.uniform(0.0, 0.2)  # s of simulated driving
    sent: list[can.Message] = []

    def inject(plant: Plant, _gt: GroundTruth) -> None:
        bad, good = _bad_and_good(plant, node, what)
        sent.extend((bad, good))

        def later() -> None:
            time.sleep(delay)
            plant.bus.send(bad)
            plant.bus.send(good)

        threading.Thread(target=later, daemon=True).start()

    hook = when_driving(DRIVE_AFTER + extra, inject)
    return hook, sent


CASES = [
    ("encoder_pos", 0, FaultKind.IMPLAUSIBLE),
    ("encoder_vel", 1, FaultKind.IMPLAUSIBLE),
    ("heartbeat_idle", 0, FaultKind.UNEXPECTED_STATE),
    ("heartbeat_error", 1, FaultKind.AXIS_ERROR),
]


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("what, node, kind", CASES)
def test_a_bad_frame_hidden_behind_a_good_one_still_stops_the_run(tmp_path, what, node, kind, seed):
    hook, sent = _inject(what, node, seed=1000 * seed + node)
    out = run_in_process(
        tmp_path,
        sections={"loop": {"max_duration": 3.0}},
        plant_hook=hook,
        run_timeout=30.0,
    )
    res = out.result
    assert sent, "the bad frame was never injected"
    assert res.exit_code == 1, (res.reason, res.messages)
    assert res.reason is not None and res.reason.kind is StopKind.AXIS_FAULT, res.reason
    fault = res.reason.fault
    assert fault is not None and fault.kind is kind and fault.node == node, fault
    cmd = Cmd.GET_ENCODER_ESTIMATES if what.startswith("encoder") else Cmd.HEARTBEAT
    # An IDLE heartbeat is also what the drive sends before arming and after the stop:
    # count only those between the drive's arming and the daemon's IDLE request.
    t_armed = min(
        f.t
        for f in out.trace.rx(node, Cmd.HEARTBEAT)
        if f.decoded.msg is not None and f.decoded.msg.axis_state == AxisState.CLOSED_LOOP_CONTROL
    )
    t_idle_request = out.trace.idle_requests(node)[0]
    arrivals = [
        f.t
        for f in out.trace.rx(node, cmd)
        if f.data == bytes(sent[0].data) and t_armed < f.t < t_idle_request
    ]
    assert len(arrivals) == 1, arrivals
    t_bad = arrivals[0]
    assert fault.time == pytest.approx(t_bad, abs=1e-3)  # latched on receipt
    reaction = out.trace.reaction(t_bad)
    for n in (0, 1):
        t_zero, t_idle = out.trace.stop_sequence(n)
        assert t_bad - 1e-9 <= t_zero <= t_idle
    assert reaction.periods <= 3, reaction
    assert out.drive_states_after == (IDLE, IDLE)
