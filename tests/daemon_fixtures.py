"""Harness for the daemon's end-to-end and safety tests: diffbotd against the plant.

`run_in_process` runs :class:`diffbot_hw.daemon.Daemon` against :class:`sim.plant.Plant`
in lockstep on a fresh python-can virtual channel and returns everything a test judges a
run by: the daemon's result, every frame the daemon received and sent with the daemon's
own monotonic timestamps (:class:`BusTrace`), the telemetry rows, the log records, and
the drives' states after the daemon exited (read from the plant, not from the daemon).

Time bases. Frames received are stamped with the DriveBus's receive time (the clock the
daemon's own feedback timeouts run on); frames sent are stamped in the DriveBus's send
listener, right after ``bus.send`` returned. "Control periods" are counted on the
daemon's cycle timeline: in lockstep each cycle is one nominal period of control time,
whatever the wall clock does, so a reaction is measured as the number of cycles the
daemon still ran after a fault became detectable (see :meth:`BusTrace.reaction`).
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import math
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can

from diffbot_hw.bus import DriveBus
from diffbot_hw.config import DaemonConfig, load_config
from diffbot_hw.daemon import Daemon, RunResult
from diffbot_hw.protocol.codec import (
    CanSimpleCodec,
    Cmd,
    Decoded,
    EncoderEstimates,
    FrameKind,
    SetAxisState,
)
from diffbot_hw.protocol.enums import AxisState
from diffbot_hw.torque_model import TorqueModel
from sim.plant import GroundTruth, Plant
from sim.scenario import SimConfig

REPO = Path(__file__).resolve().parents[1]
ROBOT_SIM_TOML = REPO / "config" / "robot-sim.toml"
FIGURE_EIGHT = REPO / "config" / "paths" / "figure_eight.json"
CODEC = CanSimpleCodec()
SETTLE = 0.3  # [s] the [imu] settle of daemon_config's runs (the file has 3 s)
IDLE = int(AxisState.IDLE)
CLOSED_LOOP = int(AxisState.CLOSED_LOOP_CONTROL)


def script(name: str) -> Path:
    """A console script of this venv (diffbotd, diffbot-sim)."""
    import sys

    return Path(sys.executable).parent / name


# ---- frames the daemon saw and sent ---------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Traced:
    """One frame at the daemon: ``rx`` (received) or ``tx`` (sent), monotonic time [s]."""

    t: float
    way: str
    arbitration_id: int
    data: bytes
    decoded: Decoded
    #: the order in which the trace saw it (frames stamped alike, e.g. on a feedback
    #: clock, are still ordered by it)
    seq: int = -1

    @property
    def node(self) -> int:
        return self.arbitration_id >> 5

    @property
    def cmd(self) -> int:
        return self.arbitration_id & 0x1F


@dataclasses.dataclass(frozen=True)
class Reaction:
    """How the daemon answered a fault that became detectable at ``t_detect``.

    ``cycles_after``: control cycles whose (non-stop) torque frames still went out after
    ``t_detect`` (the larger over the two nodes); the zero torque then goes out in the
    next cycle slot, so the reaction takes ``periods = cycles_after + 1`` control periods
    at most. ``zero_delay``/``idle_delay``: monotonic time from ``t_detect`` to the last
    of the two nodes' zero-torque and IDLE frames [s].
    """

    t_detect: float
    cycles_after: int
    zero_delay: float
    idle_delay: float

    @property
    def periods(self) -> int:
        return self.cycles_after + 1


class BusTrace:
    """Every frame through one DriveBus, in order, with the daemon's timestamps.

    Without a bus, frames are added with :meth:`add` (see :class:`Sniffer`).
    """

    def __init__(self, bus: DriveBus | None = None) -> None:
        self.frames: list[Traced] = []
        self._clock = bus.clock if bus is not None else time.monotonic
        self._lock = threading.Lock()
        if bus is not None:
            bus.add_frame_listener(self._on_rx)
            bus.add_send_listener(self._on_tx)

    def add(self, t: float, way: str, frame: can.Message) -> None:
        with self._lock:
            self.frames.append(
                Traced(
                    t,
                    way,
                    frame.arbitration_id,
                    bytes(frame.data),
                    CODEC.decode(frame),
                    len(self.frames),
                )  # fmt: skip
            )

    def _on_rx(self, frame: can.Message, decoded: Decoded, t: float) -> None:
        with self._lock:
            self.frames.append(
                Traced(t, "rx", frame.arbitration_id, bytes(frame.data), decoded, len(self.frames))
            )

    def _on_tx(self, frame: can.Message) -> None:
        t = self._clock()
        with self._lock:
            self.frames.append(
                Traced(
                    t,
                    "tx",
                    frame.arbitration_id,
                    bytes(frame.data),
                    CODEC.decode(frame),
                    len(self.frames),
                )  # fmt: skip
            )

    def snapshot(self) -> list[Traced]:
        with self._lock:
            return sorted(self.frames, key=lambda f: (f.t, f.seq))

    def rx(self, node: int | None = None, cmd: int | None = None) -> list[Traced]:
        return [
            f
            for f in self.snapshot()
            if f.way == "rx" and (node is None or f.node == node) and (cmd is None or f.cmd == cmd)
        ]

    def tx(self, node: int | None = None, cmd: int | None = None) -> list[Traced]:
        return [
            f
            for f in self.snapshot()
            if f.way == "tx" and (node is None or f.node == node) and (cmd is None or f.cmd == cmd)
        ]

    def torques(self, node: int) -> list[tuple[float, float]]:
        """(time, torque [Nm]) of every Set_Input_Torque sent to ``node``."""
        return [(f.t, f.decoded.msg.torque) for f in self.tx(node, Cmd.SET_INPUT_TORQUE)]

    def idle_frames(self, node: int) -> list[Traced]:
        return [
            f
            for f in self.tx(node, Cmd.SET_AXIS_STATE)
            if isinstance(f.decoded.msg, SetAxisState) and f.decoded.msg.requested_state == IDLE
        ]

    def idle_requests(self, node: int) -> list[float]:
        return [f.t for f in self.idle_frames(node)]

    def stop_sequence(self, node: int) -> tuple[float, float]:
        """(time of the zero torque that began the stop, time of the IDLE request).

        The stop is the run of zero-torque frames that immediately precedes the node's
        first IDLE request, and after which no non-zero torque is ever sent to it.
        Before and after are the order the frames went out in (a feedback clock stamps
        a cycle's frames alike). Raises AssertionError if the node never got zero torque
        followed by IDLE.
        """
        idles = self.idle_frames(node)
        assert idles, f"node {node}: no IDLE request was sent"
        idle = idles[0]
        torques = [(f.seq, f.t, f.decoded.msg.torque) for f in self.tx(node, Cmd.SET_INPUT_TORQUE)]
        before = [(t, q) for seq, t, q in torques if seq < idle.seq]
        assert before and before[-1][1] == 0.0, (
            f"node {node}: IDLE requested without a zero torque before it "
            f"(last torque {before[-1] if before else None})"
        )
        after = [(t, q) for seq, t, q in torques if seq > idle.seq and q != 0.0]
        assert not after, f"node {node}: non-zero torque after IDLE: {after[:3]}"
        i = len(before) - 1
        while i > 0 and before[i - 1][1] == 0.0:
            i -= 1
        return before[i][0], idle.t

    def reaction(self, t_detect: float, nodes: tuple[int, int] = (0, 1)) -> Reaction:
        """How many control cycles the daemon ran after ``t_detect`` before its stop."""
        cycles = 0
        zero = idle = -math.inf
        for node in nodes:
            t_zero, t_idle = self.stop_sequence(node)
            ran = [t for t, _ in self.torques(node) if t_detect < t < t_zero]
            cycles = max(cycles, len(ran))
            zero, idle = max(zero, t_zero), max(idle, t_idle)
        return Reaction(t_detect, cycles, zero - t_detect, idle - t_detect)


class Sniffer:
    """A listener on a virtual channel: every frame on it, host commands as ``tx``.

    Stamps are this process's monotonic receive times (for a daemon in another process:
    the order of its frames, and their times to within the bridge's latency).
    """

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.trace = BusTrace()
        self._host_commands = CanSimpleCodec().host_commands
        self._run = True
        self._thread = threading.Thread(target=self._loop, name="sniffer", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while self._run:
            frame = self.bus.recv(0.05)
            if frame is None or frame.is_remote_frame or frame.is_error_frame:
                continue
            way = "tx" if (frame.arbitration_id & 0x1F) in self._host_commands else "rx"
            self.trace.add(time.monotonic(), way, frame)

    def close(self) -> None:
        self._run = False
        self._thread.join(2.0)
        self.bus.shutdown()


# ---- the torque promise ------------------------------------------------------------------------

WHEEL_M_PER_TURN = 2 * math.pi * 0.2 / 20  # robot-sim.toml: radius 0.2 m, gear ratio 20
TORQUE_LIMIT = 3.5  # N m, robot-sim.toml axes.*.torque_limit
DIRECTION = {0: 1, 1: -1}


def assert_torques_inside_window(trace: BusTrace, stall: float = 300.0, v_max: float = 5.0) -> int:
    """DESIGN.md: every torque sent is finite, inside +-torque_limit and inside the torque
    model's window (eq. 33) at the measured wheel speed: that of one of the last two
    encoder samples received before the frame (one may arrive between the daemon's clamp
    and the send stamp). Zero is the stop's literal command and always allowed. Returns
    the number of frames checked against a window."""
    model = TorqueModel(stall, v_max)
    recent: dict[int, list[float]] = {0: [], 1: []}
    checked = 0
    for f in trace.snapshot():
        if f.node not in recent:
            continue
        if f.way == "rx" and f.cmd == Cmd.GET_ENCODER_ESTIMATES:
            msg = f.decoded.msg
            if f.decoded.kind is FrameKind.OK and isinstance(msg, EncoderEstimates):
                speed = msg.vel * WHEEL_M_PER_TURN * DIRECTION[f.node]
                recent[f.node] = [*recent[f.node][-1:], speed]
        elif f.way == "tx" and f.cmd == Cmd.SET_INPUT_TORQUE:
            tau = f.decoded.msg.torque
            assert math.isfinite(tau) and abs(tau) <= TORQUE_LIMIT, (f.node, tau)
            if tau == 0.0 or not recent[f.node]:
                continue
            k = 0.2 / 20 * DIRECTION[f.node]  # N m at the motor per N at the wheel
            inside = False
            for v in recent[f.node]:
                lo, hi = model.window(v)
                a, b = sorted((lo * k, hi * k))
                inside = inside or a - 1e-6 <= tau <= b + 1e-6
            assert inside, (f.node, tau, recent[f.node])
            checked += 1
    return checked


# ---- buses between the plant, the daemon and faults --------------------------------------------


class PlantBusTap:
    """The plant's bus, with one node's transmitter cut from a simulated time on.

    ``cut(node, at)``: from simulated time ``at`` [s] no frame of ``node`` reaches the
    bus any more (a drive whose CAN transceiver died): both its cyclic encoder estimates
    and heartbeats stop, RTR answers too. ``plant`` must be set before the run starts.
    """

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.plant: Plant | None = None
        self.cut_node: int | None = None
        self.cut_at = math.inf
        self.dropped = 0

    def cut(self, node: int, at: float) -> None:
        self.cut_node, self.cut_at = node, at

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        plant = self.plant
        if (
            self.cut_node is not None
            and msg.arbitration_id >> 5 == self.cut_node
            and plant is not None
            and plant.time >= self.cut_at - 1e-9
        ):
            self.dropped += 1
            return
        self.bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.bus.recv(timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()


class FailingSendBus(can.BusABC):
    """The daemon's bus, whose ``send`` raises CanOperationError once ``fail_when`` says so.

    ``fail_when(frame)`` is asked for every frame; the first frame it accepts (and, if
    ``persistent``, every frame after it) fails like a SocketCAN write with a full or
    dead controller. ``failures`` keeps (monotonic time, frame) of each failed send.
    """

    def __init__(
        self,
        inner: can.BusABC,
        fail_when: Callable[[can.Message], bool],
        *,
        persistent: bool = False,
    ) -> None:
        self.inner = inner
        self.fail_when = fail_when
        self.persistent = persistent
        self.failures: list[tuple[float, can.Message]] = []
        self.channel_info = f"failing({inner.channel_info})"
        super().__init__(channel=None)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if (self.persistent and self.failures) or (not self.failures and self.fail_when(msg)):
            self.failures.append((time.monotonic(), msg))
            raise can.CanOperationError("Failed to transmit: controller error (injected)")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


# ---- log capture (module-scoped runs cannot use caplog) --------------------------------------


class ListHandler(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def lines(self, min_level: int = logging.DEBUG) -> list[str]:
        return [
            f"{r.levelname} {r.name}: {r.getMessage()}"
            for r in self.records
            if r.levelno >= min_level
        ]


@contextmanager
def captured_logs() -> Iterator[ListHandler]:
    handler = ListHandler()
    root = logging.getLogger()
    old_level = root.level
    root.addHandler(handler)
    root.setLevel(logging.DEBUG)
    try:
        yield handler
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)


# ---- one run -------------------------------------------------------------------------------


def daemon_config(channel: str, csv_path: Path, **sections: dict[str, Any]) -> DaemonConfig:
    """config/robot-sim.toml (the shipped simulation config) on a virtual channel.

    ``sections`` are merged into the file's sections (e.g. ``path={"laps": 2}``), over
    ``loop.clock = "wall"`` and ``imu.settle = SETTLE``.
    """
    overrides: dict[str, Any] = {
        "bus": {"interface": "virtual", "channel": channel},
        "telemetry": {"csv": str(csv_path)},
        # the robot's wall clock: the safety cases bound reactions in wall time; the
        # file's feedback clock (simulated time, make demo) is tested on its own
        "loop": {"clock": "wall"},
        # a short standstill: these runs judge the boundary and the loop, not the gyro
        # bias the file's 3 s measure (tests/test_daemon_imu.py sets its own)
        "imu": {"settle": SETTLE},
    }
    for name, table in sections.items():
        overrides.setdefault(name, {}).update(table)
    return load_config(ROBOT_SIM_TOML, overrides)


@dataclasses.dataclass
class PlantCycle:
    t: float
    axis_state: tuple[int, int]
    torque_command: tuple[float, float]


@dataclasses.dataclass
class Outcome:
    """Everything one run left behind."""

    result: RunResult
    trace: BusTrace
    rows: list[dict[str, str]]
    logs: ListHandler
    plant_cycles: list[PlantCycle]
    drive_states_after: tuple[int, int]  # from the plant, after the daemon exited
    drive_errors_after: tuple[int, int]
    truth_after: GroundTruth
    extra: dict[str, Any]
    period: float
    feedback_timeout: float
    #: [s] simulated time before control time 0 (the [imu] settle); the logs' "sim" time
    #: base is lead + control time
    lead: float = 0.0

    def column(self, name: str) -> list[float]:
        return [float(r[name]) for r in self.rows]


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def run_in_process(
    tmp: Path,
    *,
    sim: SimConfig | None = None,
    sections: dict[str, dict[str, Any]] | None = None,
    plant_hook: Callable[[Plant, GroundTruth], None] | None = None,
    tap: Callable[[PlantBusTap], None] | None = None,
    daemon_bus: Callable[[can.BusABC, Plant], can.BusABC] | None = None,
    truth: bool = True,
    extra: dict[str, Any] | None = None,
    idle_wait: float = 3.0,
    run_timeout: float = 60.0,
) -> Outcome:
    """Daemon against the lockstep plant on a fresh virtual channel; see the module doc.

    ``plant_hook(plant, truth)`` runs on the plant's stepping thread after every cycle
    (inject faults at a simulated time); ``tap`` configures the plant-side bus tap;
    ``daemon_bus`` wraps the daemon's python-can bus (send failures).
    """
    channel = f"daemon-test-{uuid.uuid4().hex[:10]}"
    csv_path = tmp / "telemetry.csv"
    cfg = daemon_config(channel, csv_path, **(sections or {}))
    plant_can = can.Bus(interface="virtual", channel=channel)
    plant_tap = PlantBusTap(plant_can)
    if tap is not None:
        tap(plant_tap)
    cycles: list[PlantCycle] = []
    holder: dict[str, Plant] = {}

    def on_cycle(gt: GroundTruth) -> None:
        cycles.append(PlantCycle(gt.t, gt.axis_state, gt.torque_command))
        if plant_hook is not None:
            plant_hook(holder["plant"], gt)

    plant = Plant(sim or SimConfig(), plant_tap, on_cycle=on_cycle)  # type: ignore[arg-type]
    holder["plant"] = plant
    plant_tap.plant = plant
    daemon_can: can.BusABC = can.Bus(interface="virtual", channel=channel)
    if daemon_bus is not None:
        daemon_can = daemon_bus(daemon_can, plant)
    drive_bus = DriveBus(daemon_can, name=channel)
    trace = BusTrace(drive_bus)

    # The telemetry's true pose of a cycle: the plant's truth when the feedback the cycle
    # answers went out. The loop reads it after its torque frames, when the plant may or
    # may not have stepped with them already; so it is taken in the send listener of the
    # cycle's first command frame, before which the plant cannot step (lockstep: it waits
    # for both nodes' commands), and handed out once the cycle's last one went out.
    commands = (int(Cmd.SET_INPUT_TORQUE), int(Cmd.SET_INPUT_VEL))
    nodes = {cfg.left.node_id, cfg.right.node_id}
    sent: set[int] = set()
    taken: list[GroundTruth] = [plant.truth]
    cycle_truth: list[GroundTruth] = [plant.truth]

    def on_command(frame: can.Message) -> None:
        if frame.is_remote_frame or frame.arbitration_id & 0x1F not in commands:
            return
        if not sent:
            taken[0] = plant.truth
        sent.add(frame.arbitration_id >> 5)
        if sent >= nodes:
            cycle_truth[0] = taken[0]
            sent.clear()

    drive_bus.add_send_listener(on_command)

    def truth_source() -> tuple[float, float, float]:
        gt = cycle_truth[0]
        return gt.x, gt.y, gt.heading

    plant.start()
    try:
        with captured_logs() as logs:
            daemon = Daemon(cfg, truth_source=truth_source if truth else None, drive_bus=drive_bus)
            # In a thread, so that a daemon that hangs fails the test instead of the session.
            box: list[RunResult] = []
            runner = threading.Thread(target=lambda: box.append(daemon.run()), daemon=True)
            runner.start()
            runner.join(run_timeout)
            assert box, f"the daemon did not return within {run_timeout:g} s (hung?)"
            result = box[0]
        # The drives' states as the plant has them, once the daemon's last frames have
        # been acted on (a few lockstep cycles; each waits at most lockstep_timeout), or
        # once their own watchdogs had the time to act (idle_wait seconds of wall time).
        # No command comes any more, so every one of those cycles ends in the wait's
        # timeout: a run that waited long for its commands (tests/test_feedback_clock.py:
        # 1 s) need not wait that long for none (the drives' timers run on simulated time,
        # so the cycles are the same, only sooner).
        plant.config = dataclasses.replace(
            plant.config, lockstep_timeout=min(plant.config.lockstep_timeout, 0.05)
        )
        n0 = len(cycles)
        deadline = time.monotonic() + idle_wait
        while time.monotonic() < deadline and (
            len(cycles) < n0 + 3 or plant.truth.axis_state != (IDLE, IDLE)
        ):
            time.sleep(0.01)
        truth_after = plant.truth
        states = truth_after.axis_state
        errors = (int(plant.axes[0].active_errors), int(plant.axes[1].active_errors))
    finally:
        plant.stop()
        plant.close()
        drive_bus.close()
        plant_can.shutdown()
    assert plant.error is None, f"plant thread failed: {plant.error!r}"
    rows = read_rows(csv_path) if csv_path.exists() else []
    return Outcome(
        result=result,
        trace=trace,
        rows=rows,
        logs=logs,
        plant_cycles=cycles,
        drive_states_after=states,
        drive_errors_after=errors,
        truth_after=truth_after,
        extra=extra if extra is not None else {},
        period=1.0 / cfg.loop.rate_hz,
        feedback_timeout=cfg.loop.feedback_timeout,
        lead=round(cfg.imu.settle * cfg.loop.rate_hz) / cfg.loop.rate_hz if cfg.imu else 0.0,
    )


def when_driving(after: float, action: Callable[[Plant, GroundTruth], None]):
    """A plant hook that calls ``action`` once, ``after`` s of simulated time after the
    first cycle in which the plant held a non-zero torque command (the loop's start)."""
    started: list[float] = []
    done: list[float] = []

    def hook(plant: Plant, gt: GroundTruth) -> None:
        if not started:
            if any(tau != 0.0 for tau in gt.torque_command):
                started.append(gt.t)
            return
        if not done and gt.t >= started[0] + after - 1e-9:
            done.append(gt.t)
            action(plant, gt)

    return hook
