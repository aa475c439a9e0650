"""DESIGN.md "Safety", promise by promise: diffbotd against the lockstep plant, fault injected.

Each case runs the daemon (config/robot-sim.toml on a virtual channel) against the plant,
lets it drive the figure-eight for about 1.2 s, then injects one fault (max_duration 6 s:
a fault the daemon misses ends the run with exit 0 and the tests fail).
The promise: both axes get zero torque, then IDLE, within three control periods of the
fault being detectable; the log says what happened; the exit status is 1.

"Detectable" per case (the first moment a receiver on the daemon's side of the bus could
know; times are the daemon's own monotonic receive/send stamps, see tests/daemon_fixtures):
  feedback_lost     node 1's transmitter dies (no frame of it reaches the bus): its last
                    frame's arrival + loop.feedback_timeout (the timeout's expiry);
                    feedback_lost_timer: the same with sync = "timer";
  axis_error        node 1 disarms with DRV_FAULT: arrival of its first heartbeat that
                    reports the error;
  drive_idle        node 0 drops to IDLE without an error: its first IDLE heartbeat;
  corrupt           the plant flips one payload bit in 2 % of its frames: arrival of the
                    first corrupted frame whose content no real drive can send (an error
                    or state other than CLOSED_LOOP_CONTROL in a heartbeat; a non-finite
                    encoder value, a wheel speed beyond 1.5x the 5 m/s no-load speed, or
                    a position step no such speed makes since the node's previous sample).
                    Flips that leave a plausible value are undetectable by any receiver;
  non_finite        a NaN encoder estimate for node 0 on the bus: its arrival;
  send_failed       the daemon's CAN write of a torque frame fails once: that write;
  controller_error  PathFollower.step raises: the cycle it raised in;
  controller_nan    PathFollower.step returns a NaN force: that cycle.
Reaction, for events inside the cycle stream: the number of control cycles whose torque
frames still went out after detectability, plus one (the cycle slot of the zero torque),
on the daemon's cycle timeline (one period of control time per lockstep cycle, so no
wall-clock speed enters). For feedback_lost no cycle runs at all (timer sync: none is
allowed to); there the bound is on the daemon's monotonic clock, from the timeout's
expiry to the zero-torque frames, the clock the timeout itself runs on.
A bus whose writes fail for good cannot carry the zero torque and IDLE either: there the
drives' own watchdogs stop them (test_send_failing_for_good_leaves_it_to_the_watchdog).
SIGINT/SIGTERM: tests/test_daemon_e2e.py.
"""

from __future__ import annotations

import dataclasses
import math
import re
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import pytest
from daemon_fixtures import (
    CLOSED_LOOP,
    CODEC,
    IDLE,
    WHEEL_M_PER_TURN,
    FailingSendBus,
    Outcome,
    PlantBusTap,
    assert_torques_inside_window,
    run_in_process,
    when_driving,
)

from controller.follower import PathFollower
from diffbot_hw.loop import StopKind
from diffbot_hw.protocol.codec import Cmd, FrameKind, Heartbeat
from diffbot_hw.protocol.enums import AxisError, AxisState
from sim.faults import BusFaults, Disarm, FaultConfig, TimedFaults
from sim.plant import GroundTruth, Plant

# When the fault strikes: this long after the loop began driving. The plant runs on during
# the daemon's start-up (how long depends on the host), so plant faults count from the
# first non-zero torque the plant holds; controller faults from the loop's control time.
FAULT_AFTER = 1.2  # s
FAULT_CYCLE = 120  # the same, in cycles (send failures)
SPEED_BOUND = 1.5 * 5.0  # m/s: 1.5 x the configured no-load speed (see "corrupt" above)


def run_case(tmp, loop: dict[str, Any] | None = None, **kwargs) -> Outcome:
    """One run; a fault the daemon misses ends it after max_duration (exit 0: the tests
    fail), a daemon that hangs fails after run_timeout."""
    sections = {"loop": {"max_duration": 6.0, **(loop or {})}}
    return run_in_process(tmp, sections=sections, run_timeout=30.0, **kwargs)


# ---- fault injectors ------------------------------------------------------------------------


class RecordingBusFaults(BusFaults):
    """The plant's bus faults, remembering each corrupted frame (original, as sent)."""

    def __init__(self, config: FaultConfig) -> None:
        super().__init__(config)
        self.flips: list[tuple[float, can.Message, can.Message]] = []

    def tx(self, frames: list[can.Message], now: float) -> list[can.Message]:
        out = []
        for frame in frames:  # one at a time: the same random draws, in the same order
            for sent in super().tx([frame], now):
                if bytes(sent.data) != bytes(frame.data):
                    self.flips.append((now, frame, sent))
                out.append(sent)
        return out


@dataclass
class Case:
    name: str
    kind: StopKind
    log: str  # regex an ERROR record must match
    node: int | None  # the node the log must name
    run: Callable[[Any], Outcome]
    detect: Callable[[Outcome], float]
    drive_error: int = 0  # AxisError bits the drive itself is expected to report after
    extra: dict[str, Any] = field(default_factory=dict)


def _armed_since(out: Outcome, node: int) -> float:
    """Arrival of the first heartbeat of ``node`` reporting CLOSED_LOOP_CONTROL."""
    for f in out.trace.rx(node, Cmd.HEARTBEAT):
        if f.decoded.kind is FrameKind.OK and f.decoded.msg.axis_state == CLOSED_LOOP:
            return f.t
    raise AssertionError(f"node {node} never reported CLOSED_LOOP_CONTROL")


def _first_heartbeat(out: Outcome, node: int, bad: Callable[[Heartbeat], bool]) -> float:
    armed = _armed_since(out, node)
    for f in out.trace.rx(node, Cmd.HEARTBEAT):
        if f.t > armed and f.decoded.kind is FrameKind.OK and bad(f.decoded.msg):
            return f.t
    raise AssertionError(f"node {node}: no heartbeat showing the fault arrived")


# feedback lost ----------------------------------------------------------------------------------


def _cut(plant: Plant, gt: GroundTruth) -> None:
    tap = plant.bus
    assert isinstance(tap, PlantBusTap)
    tap.cut(1, gt.t)


def run_feedback_lost(tmp):
    return run_case(tmp, plant_hook=when_driving(FAULT_AFTER, _cut))


def run_feedback_lost_timer(tmp):
    # sync = "timer": cycles go on without feedback, each checks its age.
    return run_case(tmp, loop={"sync": "timer"}, plant_hook=when_driving(FAULT_AFTER, _cut))


def detect_feedback_lost(out: Outcome) -> float:
    return out.trace.rx(1)[-1].t + out.feedback_timeout


# axis error / drive idle -------------------------------------------------------------------------


def run_axis_error(tmp):
    def disarm(plant: Plant, gt: GroundTruth) -> None:
        # The plant's own timed fault, due in its next cycle.
        plant.timed_faults = TimedFaults(FaultConfig(disarm=(Disarm(1, gt.t, "DRV_FAULT"),)))

    return run_case(tmp, plant_hook=when_driving(FAULT_AFTER + 0.03, disarm))


def detect_axis_error(out: Outcome) -> float:
    return _first_heartbeat(out, 1, lambda hb: hb.axis_error != 0)


def run_drive_idle(tmp):
    def to_idle(plant: Plant, gt: GroundTruth) -> None:
        plant.axes[0].request_state(AxisState.IDLE, gt.t)

    return run_case(tmp, plant_hook=when_driving(FAULT_AFTER + 0.05, to_idle))


def detect_drive_idle(out: Outcome) -> float:
    return _first_heartbeat(out, 0, lambda hb: hb.axis_state != CLOSED_LOOP)


# corrupted frames -------------------------------------------------------------------------------


def run_corrupt(tmp):
    faults = RecordingBusFaults(FaultConfig(corrupt_pct=2.0, seed=8))

    def corrupt_from_now(plant: Plant, _gt: GroundTruth) -> None:
        plant.bus_faults = faults  # the stepping thread reads it: swapped on that thread

    out = run_case(tmp, plant_hook=when_driving(FAULT_AFTER, corrupt_from_now))
    out.extra["flips"] = faults.flips
    return out


def classify_corrupt(out: Outcome) -> list[tuple[float, str, bool]]:
    """Every corrupted frame the daemon received: (arrival, what changed, detectable)."""
    flipped = {(g.arbitration_id, bytes(g.data)): f for _, f, g in out.extra["flips"]}
    prev: dict[int, tuple[float, float]] = {}  # node -> (arrival, position [m])
    found = []
    for fr in out.trace.rx():
        key = (fr.arbitration_id, fr.data)
        orig = flipped.get(key)
        if fr.cmd == Cmd.GET_ENCODER_ESTIMATES:
            pos, vel = struct.unpack("<ff", fr.data[:8])
            if orig is not None:
                o_pos, o_vel = struct.unpack("<ff", bytes(orig.data)[:8])
                what = (
                    f"node {fr.node} encoder ({o_pos:.6g}, {o_vel:.6g}) -> ({pos:.6g}, {vel:.6g})"
                )
                bad = not (math.isfinite(pos) and math.isfinite(vel))
                bad = bad or abs(vel * WHEEL_M_PER_TURN) > SPEED_BOUND
                if not bad and fr.node in prev:
                    t0, p0 = prev[fr.node]
                    span = max(out.period, fr.t - t0)
                    bad = abs(pos * WHEEL_M_PER_TURN - p0) > SPEED_BOUND * span
                found.append((fr.t, what, bad))
            if math.isfinite(pos):
                prev[fr.node] = (fr.t, pos * WHEEL_M_PER_TURN)
        elif fr.cmd == Cmd.HEARTBEAT and orig is not None:
            hb = CODEC.decode(orig).msg
            now = fr.decoded.msg
            what = f"node {fr.node} heartbeat {hb} -> {now}"
            bad = now is not None and (now.axis_error != 0 or now.axis_state != CLOSED_LOOP)
            found.append((fr.t, what, bad))
    return found


def detect_corrupt(out: Outcome) -> float:
    for t, _what, bad in classify_corrupt(out):
        if bad:
            return t
    raise AssertionError("no detectable corrupted frame reached the daemon")


# non-finite value ---------------------------------------------------------------------------------

NAN_FRAME = struct.pack("<ff", math.nan, 0.0)


def run_non_finite(tmp):
    def inject(plant: Plant, _gt: GroundTruth) -> None:
        # Another node on the bus (the plant's own bus object is just a way onto it).
        frame = can.Message(
            arbitration_id=(0 << 5) | Cmd.GET_ENCODER_ESTIMATES,
            data=NAN_FRAME,
            is_extended_id=False,
        )
        plant.bus.send(frame)

    return run_case(tmp, plant_hook=when_driving(FAULT_AFTER, inject))


def detect_non_finite(out: Outcome) -> float:
    hits = [f.t for f in out.trace.rx(0, Cmd.GET_ENCODER_ESTIMATES) if f.data == NAN_FRAME]
    assert len(hits) == 1, f"the NaN frame arrived {len(hits)} times"
    return hits[0]


# send failures ------------------------------------------------------------------------------------


def _send_failing(persistent: bool):
    def wrap(inner: can.BusABC, _plant: Plant) -> can.BusABC:
        driving = [0]

        def fail_when(msg: can.Message) -> bool:
            if msg.arbitration_id != (1 << 5) | Cmd.SET_INPUT_TORQUE:
                return False
            if struct.unpack("<f", bytes(msg.data[:4]))[0] != 0.0:  # the loop's, not start-up's
                driving[0] += 1
            return driving[0] >= FAULT_CYCLE

        bus = FailingSendBus(inner, fail_when, persistent=persistent)
        holder.append(bus)
        return bus

    holder: list[FailingSendBus] = []
    return wrap, holder


def run_send_failed(tmp):
    wrap, holder = _send_failing(persistent=False)
    out = run_case(tmp, daemon_bus=wrap)
    out.extra["failures"] = holder[0].failures
    return out


def detect_send_failed(out: Outcome) -> float:
    failures = out.extra["failures"]
    assert len(failures) == 1
    return failures[0][0]


# controller exceptions ---------------------------------------------------------------------------


def _patched_step(effect: str, record: list[float]):
    original = PathFollower.step

    def step(self, state, limits, dt):
        if not record and state.t >= FAULT_AFTER - 1e-9:
            record.append(time.monotonic())
            if effect == "raise":
                raise RuntimeError("injected controller fault")
            cmd = original(self, state, limits, dt)
            return dataclasses.replace(cmd, f_left=math.nan)
        return original(self, state, limits, dt)

    return step


def _run_controller(effect: str):
    def run(tmp):
        record: list[float] = []
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(PathFollower, "step", _patched_step(effect, record))
            out = run_case(tmp)
        out.extra["fault_time"] = record
        return out

    return run


def detect_controller(out: Outcome) -> float:
    assert len(out.extra["fault_time"]) == 1
    return out.extra["fault_time"][0]


CASES = {
    c.name: c
    for c in (
        Case(
            "feedback_lost",
            StopKind.FEEDBACK_LOST,
            r"node 1: encoder feedback \d+ ms old",
            1,
            run_feedback_lost,
            detect_feedback_lost,
        ),
        Case(
            "feedback_lost_timer",
            StopKind.FEEDBACK_LOST,
            r"node 1: encoder feedback \d+ ms old",
            1,
            run_feedback_lost_timer,
            detect_feedback_lost,
        ),
        Case(
            "axis_error",
            StopKind.AXIS_FAULT,
            r"node 1: axis error 0x[0-9a-f]+ \(.*DRV_FAULT",
            1,
            run_axis_error,
            detect_axis_error,
            drive_error=int(AxisError.DRV_FAULT),
        ),
        Case(
            "drive_idle",
            StopKind.AXIS_FAULT,
            r"node 0: axis in IDLE, expected CLOSED_LOOP_CONTROL",
            0,
            run_drive_idle,
            detect_drive_idle,
        ),
        Case(
            "corrupt",
            StopKind.AXIS_FAULT,
            r"node \d: (implausible encoder estimate|axis error|axis in)",
            None,
            run_corrupt,
            detect_corrupt,
        ),
        Case(
            "non_finite",
            StopKind.AXIS_FAULT,
            r"node 0: 1 corrupt frame\(s\), last non_finite",
            0,
            run_non_finite,
            detect_non_finite,
        ),
        Case(
            "send_failed",
            StopKind.SEND_FAILED,
            r"torque frame not sent to node 1",
            1,
            run_send_failed,
            detect_send_failed,
        ),
        Case(
            "controller_error",
            StopKind.CONTROLLER_ERROR,
            r"controller_error: RuntimeError: injected controller fault",
            None,
            _run_controller("raise"),
            detect_controller,
        ),
        Case(
            "controller_nan",
            StopKind.CONTROLLER_ERROR,
            r"controller_error: ValueError: controller returned non-finite forces",
            None,
            _run_controller("nan"),
            detect_controller,
        ),
    )
}


@pytest.fixture(scope="module", params=list(CASES))
def fault(request, tmp_path_factory):
    case = CASES[request.param]
    out = case.run(tmp_path_factory.mktemp(case.name))
    return case, out


# ---- the promises -------------------------------------------------------------------------


def test_exit_status_and_stop_reason(fault):
    case, out = fault
    res = out.result
    assert res.reason is not None, res.messages
    assert res.reason.kind is case.kind, res.reason
    assert res.exit_code == 1
    assert res.cycles > 50, "the fault must hit a robot that was driving"


def test_zero_torque_then_idle_within_three_periods(fault):
    case, out = fault
    t_detect = case.detect(out)
    reaction = out.trace.reaction(t_detect)
    for node in (0, 1):
        t_zero, t_idle = out.trace.stop_sequence(node)
        # A stop before detectability is a false alarm (in the corrupt case: the daemon
        # rejected a plausible frame, which no real drive's data can be told from).
        assert t_zero >= t_detect - 1e-9, "stopped before the fault was detectable"
        assert t_zero <= t_idle
    if case.name.startswith("feedback_lost"):
        # No cycle can run without node 1's feedback: the reaction is the timeout's expiry
        # to the zero torque, on the daemon's monotonic clock.
        assert reaction.cycles_after == 0
        assert 0.0 <= reaction.zero_delay <= 3 * out.period, reaction
    else:
        assert reaction.periods <= 3, reaction


@pytest.mark.parametrize(
    "fault",
    [
        "feedback_lost",
        "feedback_lost_timer",
        "non_finite",
        "send_failed",
        "controller_error",
        "controller_nan",
    ],
    indirect=True,
)
def test_no_cycle_ran_on_the_fault(fault):
    """Faults that exist before the cycle's update (a frame already received, the write or
    the step itself) must not let one more torque command out. (Heartbeat and encoder
    faults may arrive while a cycle runs: one more cycle is allowed for them.)"""
    case, out = fault
    reaction = out.trace.reaction(case.detect(out))
    assert reaction.cycles_after == 0, reaction


def test_every_started_cycle_is_in_the_timing_statistics(fault):
    """The loop takes a written cycle's timing after its write (nothing but the torque
    frames' own work before them); a cycle that stopped before its write (a fault found at
    the read, the controller failing) still counts its start, a latency only what was
    written."""
    case, out = fault
    loop = out.result.loop
    assert loop is not None
    stats = loop.stats
    assert stats.latency_summary().n == loop.cycles
    unwritten = stats.cycles - loop.cycles
    if case.name.startswith("controller"):
        assert unwritten == 1
    elif case.name == "send_failed":
        assert unwritten == 0  # its cycle wrote (and found the frame not sent)
    else:
        assert unwritten in (0, 1)  # a cycle's read found it, or the watching thread did


def test_log_says_what_happened(fault):
    case, out = fault
    errors = [line for line in out.logs.lines(40)]  # logging.ERROR
    assert any(re.search(case.log, line) for line in errors), "\n".join(errors)
    stopped = [line for line in errors if "stopped at t=" in line]
    assert len(stopped) == 1 and case.kind.value in stopped[0], errors
    assert any("zero torque, IDLE" in line for line in out.logs.lines(20)), "no final line"


def test_drives_idle_afterwards(fault):
    case, out = fault
    assert out.drive_states_after == (IDLE, IDLE)
    # IDLE because the daemon asked for it, not because a drive's watchdog expired.
    for err in out.drive_errors_after:
        assert not err & AxisError.WATCHDOG_TIMER_EXPIRED, hex(err)
    errs = out.drive_errors_after
    assert errs[0] | errs[1] == case.drive_error, [hex(e) for e in errs]


def test_every_torque_sent_is_finite_and_inside_the_window(fault):
    _case, out = fault
    assert assert_torques_inside_window(out.trace) > 50


def test_send_failing_for_good_leaves_it_to_the_watchdog(tmp_path):
    """Every write fails from some cycle on (a dead controller): the daemon cannot send
    zero torque or IDLE; it says so, exits 1, and the drives' watchdogs (0.2 s without a
    torque command) take both axes to IDLE."""
    wrap, holder = _send_failing(persistent=True)
    out = run_case(tmp_path, daemon_bus=wrap)
    assert out.result.exit_code == 1
    assert out.result.reason is not None and out.result.reason.kind is StopKind.SEND_FAILED
    t_fail = holder[0].failures[0][0]
    assert not [f for f in out.trace.tx() if f.t > t_fail], "a frame went out after all"
    lines = out.logs.lines(40)
    assert any("torque frame not sent to node 1" in line for line in lines), lines
    assert any("IDLE request could not be sent" in line for line in lines), lines
    assert out.drive_states_after == (IDLE, IDLE)
    for err in out.drive_errors_after:
        assert err & AxisError.WATCHDOG_TIMER_EXPIRED, hex(err)
