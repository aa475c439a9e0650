"""The real-time control loop: read → limits → step → write, as in DESIGN.md.

One cycle:

1. read: one immutable :class:`~diffbot_hw.motor.AxisSample` per axis (``Axis.read()``):
   what the bus reader thread received and judged on receipt, with ages and any latched
   :class:`~diffbot_hw.fault.Fault`; everything below computes from these two samples only;
2. state: wheel speeds → v_B, ω_B; wheel odometry (or an external pose source) → pose;
   with an IMU (``[imu]``, :class:`~diffbot_hw.imu.ImuNode`): the cycle's
   :meth:`~diffbot_hw.imu.ImuNode.reading` (as a tuple: ``inputs``) feeds
   :class:`~diffbot_hw.odometry.GyroOdometry` (heading from the gyro, bias at standstill,
   slip), ω_B is the gyro's less its bias, and while a wheel slips v_B is the odometry's
   and the follower is told (its UKF skips those measurements);
3. limits: the samples' force windows (the drive's eq. 33 window at the sampled speed,
   narrowed by its absolute torque limit: :class:`~diffbot_hw.drive.WheelDrive`);
4. step: ``PathFollower.step(state, limits, dt)``;
5. write: ``Axis.write(force, sample)``, clamped against the same sample's window, one
   Set_Input_Torque frame per axis; or, for a controller with ``drive_velocity`` (the
   baseline in the drives' velocity mode), ``Axis.write_velocity(speed, sample, force)``,
   one Set_Input_Vel frame per axis (the speed setpoint, the force as feed-forward);
6. telemetry: one record, handed to a background writer.

Steps 1-5 are only what the torque frames need, and every fault check (a cycle that finds
one stops before its write); the rest of a cycle (timing statistics, counters, the
telemetry record, the caller's hook) runs after the second frame is out: on a real robot
the latency from the encoder pair to the torque frames is the host's CPU on a cold cache,
so the less code and memory before the write, the sooner the torques go out.

Trigger. ``sync = "feedback"``: the cycle starts when both axes have sent an encoder frame
since the last cycle (what a drive's cyclic encoder message gives, and what the lockstep
plant waits on). The control time then advances by exactly one nominal period per cycle:
the drives' feedback period is the time base, so host scheduling jitter does not leak into
the controller's v_B,cl(t) or its finite differences. The cycle runs in the bus reader
thread, inside the handler of the pair's second frame: no hand-off to another thread
(and no wait for the interpreter lock it holds) between the frame and the torque frames;
the thread that called :meth:`ControlLoop.run` only watches for a stop request and for
feedback that stopped coming. ``sync = "timer"``: an absolute-deadline timer on the
monotonic clock in the calling thread, the control time is the measured time.

Clock. Frame stamps and ages use the bus's clock: ``[loop] clock = "wall"`` the host's
monotonic clock, ``"feedback"`` :class:`diffbot_hw.clock.FeedbackClock` (one period per
encoder pair: simulated time against a lockstep plant, with a wall-clock liveness limit).

Safety. Frames are judged when they arrive (non-finite or short frames, an encoder
estimate faster than ``max_speed_factor`` times the no-load speed or a position jump no
such speed makes, an axis error or a state other than CLOSED_LOOP_CONTROL in a
heartbeat), and the first fault stays latched, so a good frame right behind a bad one
hides nothing. Each cycle (and each expired feedback wait) the loop stops on the earliest
fault of the two samples, or on encoder feedback older than ``feedback_timeout`` or a
heartbeat older than ``heartbeat_timeout``; also on a failed send or an exception in the
controller. The :class:`StopReason` carries the :class:`~diffbot_hw.fault.Fault`; its
kind maps to the stop kind (``FAULT_STOPS``) and so to the exit status. An IMU with
``required = true`` is judged with the axes: a bad frame (latched on receipt: implausible,
sensor error, not available, stuck values) is an ``IMU_FAULT``, no good rate frame for its
``timeout`` an ``IMU_SILENT`` (a lost feedback). Without ``required`` the same conditions
make the cycle use the encoders (one warning when the gyro is lost, one line when it is
back). The caller's
:class:`~diffbot_hw.arming.Armed` then sends zero torque and IDLE to both axes. A fault
received before a cycle's read stops that cycle; one received during a cycle stops the
next, so the stop follows within one control period plus, for lost feedback, the timeout.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import logging
import math
import threading
import time
from collections.abc import Callable

from controller.follower import Command, PathFollower, RobotState, WheelLimits
from controller.path import BezierPath
from diffbot_hw.bus import MAX_SPIN_US
from diffbot_hw.clock import CLOCKS
from diffbot_hw.fault import Fault, FaultKind
from diffbot_hw.imu import ImuFault, ImuFaultKind, ImuNode
from diffbot_hw.motor import Axis, AxisSample
from diffbot_hw.odometry import GyroOdometry, GyroOdometryState, Pose, WheelOdometry
from diffbot_hw.settings import check_fields, spec
from diffbot_hw.telemetry import COLUMNS, TelemetryWriter
from diffbot_hw.timing import CycleStats

log = logging.getLogger(__name__)

PoseSource = Callable[[], tuple[float, float, float]]
"""Returns (x, y, heading) of {B} in the world [m, m, rad]; e.g. the plant's ground truth."""


class StopKind(enum.Enum):
    FINISHED = "finished"  # end of the path / configured laps reached, robot stopped
    REQUESTED = "requested"  # SIGINT/SIGTERM or stop() from another thread
    FEEDBACK_LOST = "feedback_lost"
    AXIS_FAULT = "axis_fault"  # axis error, unexpected state, corrupt frame
    SEND_FAILED = "send_failed"
    CONTROLLER_ERROR = "controller_error"
    DURATION = "duration"  # max_duration reached
    SENSOR_FAULT = "sensor_fault"  # a required IMU sent a bad frame


#: Stops after which the run counts as successful (exit status 0).
CLEAN_STOPS = frozenset({StopKind.FINISHED, StopKind.REQUESTED, StopKind.DURATION})


#: The stop a fault of each kind causes (and so the exit status, see daemon.py).
FAULT_STOPS = {
    FaultKind.NO_FEEDBACK: StopKind.FEEDBACK_LOST,
    FaultKind.AXIS_ERROR: StopKind.AXIS_FAULT,
    FaultKind.UNEXPECTED_STATE: StopKind.AXIS_FAULT,
    FaultKind.CORRUPT_FRAME: StopKind.AXIS_FAULT,
    FaultKind.IMPLAUSIBLE: StopKind.AXIS_FAULT,
    FaultKind.SEND_FAILED: StopKind.SEND_FAILED,
    FaultKind.IMU_SILENT: StopKind.FEEDBACK_LOST,
    FaultKind.IMU_FAULT: StopKind.SENSOR_FAULT,
}

#: IMU fault kinds that mean "nothing (good) arrived" rather than "a bad frame arrived".
_IMU_SILENCE = (ImuFaultKind.NO_DATA, ImuFaultKind.STALE)


@dataclasses.dataclass(frozen=True)
class StopReason:
    kind: StopKind
    detail: str
    t: float  # control time [s] of the cycle that stopped
    fault: Fault | None = None  # the fault that stopped the run, where one did

    @classmethod
    def of(cls, fault: Fault, t: float) -> StopReason:
        return cls(FAULT_STOPS[fault.kind], str(fault), t, fault)

    @property
    def clean(self) -> bool:
        return self.kind in CLEAN_STOPS


#: Upper bounds of the timeouts: waits the runtime can honour (threading's waits overflow
#: near 1e10 s) and that still stop a robot whose feedback is gone.
MAX_FEEDBACK_TIMEOUT = 10.0
MAX_STATE_TIMEOUT = 600.0


@dataclasses.dataclass(frozen=True)
class LoopOptions:
    """The ``[loop]`` config section and the loop's runtime options: one class."""

    rate_hz: float = spec(100.0, min=1.0, max=2000.0, doc="control rate [Hz]")
    sync: str = spec("feedback", choices=("feedback", "timer"), doc="cycle trigger")
    clock: str = spec(
        "wall",
        choices=CLOCKS,
        doc="time base of frame stamps and ages: wall, or feedback (one period per encoder "
        "pair: simulated time against a lockstep plant; needs sync = feedback)",
    )
    liveness_timeout: float = spec(
        3.0,
        gt=0.0,
        max=MAX_STATE_TIMEOUT,
        doc="clock = feedback: wall seconds without an encoder pair after which time runs "
        "on at the wall rate (a dead plant then ends the run via the feedback timeout)",
    )
    feedback_timeout: float = spec(
        0.05, gt=0.0, max=MAX_FEEDBACK_TIMEOUT, doc="max age of encoder feedback [s]"
    )
    heartbeat_timeout: float = spec(
        0.35, gt=0.0, max=MAX_FEEDBACK_TIMEOUT, doc="max age of a heartbeat [s]"
    )
    startup_timeout: float = spec(
        3.0, gt=0.0, max=MAX_STATE_TIMEOUT, doc="wait for both heartbeats [s]"
    )
    state_timeout: float = spec(
        1.0, gt=0.0, max=MAX_STATE_TIMEOUT, doc="wait for an axis state to be confirmed [s]"
    )
    priority: int = spec(0, min=0, max=99, doc="SCHED_FIFO priority; 0 = leave alone")
    cpus: tuple[int, ...] = spec((), doc="CPU affinity of the daemon")
    lock_memory: bool = spec(False, doc="mlockall(MCL_CURRENT|MCL_FUTURE)")
    freeze_gc: bool = spec(True, doc="freeze and disable the garbage collector while running")
    spin_us: int = spec(
        0,
        min=0,
        max=MAX_SPIN_US,
        doc="real time (sync = feedback, clock = wall): the bus reader busy-polls from this "
        "many us before the next encoder pair is due until it arrives or as long past due, "
        "then blocks (a core kept awake for the cycle: DriveBus.poll_from); 0 = off. "
        "Lockstep spins with [bus] spin_us",
    )
    rehearse: bool = spec(
        False,
        doc="real time, with spin_us: when the reader's poll window opens before each "
        "encoder pair, it runs the latest cycle's controller step again on a twin of the "
        "controller (PathFollower.rehearse: nothing of the controller changes), so that "
        "the cycle finds its code and data in the core's caches (~0.2 ms of CPU a period)",
    )
    max_duration: float = spec(
        0.0, min=0.0, doc="stop after this many seconds (after [imu] settle); 0 = no limit"
    )
    stop_speed: float = spec(
        0.02, gt=0.0, doc="[m/s] both wheels below this at the end of the path: finished"
    )
    finish_distance: float = spec(0.05, gt=0.0, doc="[m] of path left that counts as its end")
    max_speed_factor: float = spec(
        1.5,
        gt=1.0,
        doc="encoder plausibility: no wheel faster than this times its no-load speed (eq. 33)",
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if self.clock == "feedback" and self.sync != "feedback":
            # a timer's deadlines on a clock that only the feedback advances never expire
            raise ValueError(f"clock = 'feedback' needs sync = 'feedback', not {self.sync!r}")
        if self.spin_us and (self.sync != "feedback" or self.clock != "wall"):
            # the window is on the wall clock, in the thread the feedback's cycles run in
            raise ValueError(
                f"spin_us = {self.spin_us} needs sync = 'feedback' and clock = 'wall' "
                f"(not {self.sync!r}, {self.clock!r}); lockstep spins with [bus] spin_us"
            )
        if self.rehearse and not self.spin_us:
            raise ValueError("rehearse needs spin_us > 0: it runs when the poll window opens")

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


def cross_track_filler(path: BezierPath) -> Callable[[tuple], tuple]:
    """Telemetry transform that fills ``cross_track_error`` in the writer thread.

    The distance of {B} to the nearest path point (on the target's branch: the search
    window keeps the figure-eight's crossing from switching branches) costs about as much
    as a controller step; computed here it overlaps with the wait for the next cycle
    instead of lengthening this one.
    """
    ix, iy, i_s = COLUMNS.index("x"), COLUMNS.index("y"), COLUMNS.index("target_s")
    i_e = COLUMNS.index("cross_track_error")

    def fill(record: tuple) -> tuple:
        _, cross = path.nearest(record[ix], record[iy], s_hint=record[i_s], window=1.0)
        return record[:i_e] + (cross,) + record[i_e + 1 :]

    return fill


class ControlLoop:
    """Runs the path follower against two axes until the path ends, a fault, or stop().

    ``track`` is the wheel separation [m]. With ``pose_source`` the pose comes from it
    (the plant's ground truth in simulation), otherwise from wheel odometry.
    ``truth_source``, where the embedding program has one, only fills the telemetry's
    true-pose columns. ``on_cycle(t, command, travelled)`` is called after each cycle's
    write (progress display); it must be quick. With ``sync = "feedback"`` cycles run in
    the bus reader thread (``cycle_thread_setup`` is called there once, before the first).
    ``imu``: an attached :class:`~diffbot_hw.imu.ImuNode`; odometry is then
    :class:`~diffbot_hw.odometry.GyroOdometry` with the node's ``params.odometry``.
    """

    def __init__(
        self,
        left: Axis,
        right: Axis,
        follower: PathFollower,
        track: float,
        options: LoopOptions,
        *,
        laps: int = 1,
        stop_decel: float = 0.5,
        initial_pose: Pose | None = None,
        pose_source: PoseSource | None = None,
        truth_source: PoseSource | None = None,
        telemetry: TelemetryWriter | None = None,
        on_cycle: Callable[[float, Command, float], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        cycle_thread_setup: Callable[[], None] | None = None,
        imu: ImuNode | None = None,
        on_settle: Callable[[float], None] | None = None,
    ) -> None:
        self.left = left
        # Both torque frames of a cycle in one segment over the remote bridge (DriveBus);
        # None where the bus holds nothing (its cork a nullcontext: entering and leaving
        # one costs about as much as a torque frame's encode, every cycle).
        corked = getattr(left.bus, "corked", None)
        no_op = corked is None or isinstance(corked(), contextlib.nullcontext)
        self._corked: Callable[[], contextlib.AbstractContextManager[None]] | None = (
            None if no_op else corked
        )
        self.right = right
        self.follower = follower
        # a controller that sends wheel speeds to drives armed in VELOCITY_CONTROL
        self.velocity = bool(getattr(follower, "drive_velocity", False))
        self.track = track
        self.options = options
        self._period = options.period  # [s] nominal (a property: computed once, not a cycle)
        self.laps = laps  # closed paths: stop after this many laps
        self.stop_decel = stop_decel  # [m/s^2] for the final stop
        self.pose_source = pose_source
        self.truth_source = truth_source
        self.telemetry = telemetry
        self.on_cycle = on_cycle
        self.clock = clock
        # called once in the thread the feedback-synced cycles run in (the bus reader):
        # real-time scheduling is per thread
        self._thread_setup = cycle_thread_setup
        self._runner: threading.Thread | None = None  # the thread in run()
        self.imu = imu
        self.on_settle = on_settle  # after each settle cycle's write, with its (negative) t
        self.odometry: WheelOdometry | GyroOdometry
        if imu is None:
            self.odometry = WheelOdometry(track, initial_pose or Pose())
        else:
            self.odometry = GyroOdometry(imu.params.odometry, initial_pose or Pose())
        self.gyro_state: GyroOdometryState | None = None  # the latest GyroOdometry update
        self.imu_lost = 0  # times the cycle fell back to the encoders
        self.slip_cycles = 0
        self._imu_ok: bool | None = None  # None: not judged yet
        self._t_first: float | None = None  # bus time of the first cycle
        self._slip_for = 0.0  # [s] the gyro has disagreed with the wheels without a break
        #: cycles of the IMU's settle (standstill before the run; not counted in `cycles`,
        #: the control time starts after them)
        self.settle_cycles = 0
        self._settle_total = round(imu.params.settle * options.rate_hz) if imu else 0
        self._gyro_dropped = False  # the gyro disagreed with the wheels too long
        # sync = "timer": (encoder pairs completed, the latest pair), pairs used by odometry
        self._pair: tuple = (0, None, None)
        self._pairs_used = 0
        self.stats = CycleStats(options.period)
        self.cycles = 0
        self.saturated = [0, 0]  # cycles with each wheel's command at a window bound
        self._stop = threading.Event()
        self._stopping = False  # _stop is set (a plain flag: the cycle reads it, no call)
        self._stop_detail = ""
        self._trigger = threading.Event()
        # per node: an encoder frame since the last pair completed; the pair's other node
        self._fresh = {left.node_id: False, right.node_id: False}
        self._partner = {left.node_id: right.node_id, right.node_id: left.node_id}
        self._timer = options.sync == "timer"
        self._trigger_time = 0.0
        self._t_prev = 0.0
        self._last_cmd: Command | None = None
        # sync = "feedback": cycles run in the bus reader thread once run() has begun
        self._inline = False
        self._cycle_lock = threading.Lock()
        self._wake = threading.Event()  # a stop reason, or stop()
        self._reason: StopReason | None = None
        self._error: BaseException | None = None
        self._t_ctrl = 0.0
        self._total = 0.0
        self._last_pair = 0.0  # time.monotonic() of the latest inline cycle's start
        # ([loop] rehearse) the latest cycle's controller inputs, and when the next pair is due
        self._rehearsal: tuple[RobotState, WheelLimits] | None = None
        self._due = 0.0
        self.rehearsals = 0
        #: rehearsals still running when their pair was due: a pair that arrived then
        #: waited for it, and its latency, measured from its dispatch, does not show it
        self.rehearsals_late = 0

    # ---- trigger (bus reader thread) --------------------------------------------------

    def _on_encoder(self, axis: Axis, stamped: object) -> None:
        fresh = self._fresh
        node = axis.node_id
        other = self._partner[node]
        if not fresh[other]:
            fresh[node] = True  # the pair's first frame
        else:
            self._trigger_time = stamped.time
            fresh[node] = fresh[other] = False
            if self._inline:
                # sync = "feedback": the cycle runs here, in the reader thread, the moment
                # its pair is complete (no hand-off to another thread and its GIL wait)
                self._inline_cycle()
            else:
                # sync = "timer": the pair for the odometry, on the drives' time base
                # (one assignment: the timer thread reads count and pair as one)
                self._pair = (self._pair[0] + 1, self.left.encoder, self.right.encoder)
                self._trigger.set()

    def stop(self, detail: str = "stop requested") -> None:
        """Ask the loop to end after the current cycle (thread- and signal-safe)."""
        self._stop_detail = detail
        self._stopping = True
        self._stop.set()
        self._trigger.set()
        self._wake.set()

    # ---- run ----------------------------------------------------------------------------

    def run(self) -> StopReason:
        """Run cycles until a stop; returns why. Never raises for faults it can name."""
        opts = self.options
        left, right = self.left, self.right
        path = self.follower.path
        self._total = path.length * self.laps if path.closed else path.length
        self.follower.set_stop(self._total, self.stop_decel)
        left.on_encoder = self._on_encoder
        right.on_encoder = self._on_encoder
        try:
            if opts.sync == "feedback":
                return self._run_feedback()
            return self._run_timer()
        finally:
            self._inline = False
            left.on_encoder = None
            right.on_encoder = None

    def _run_feedback(self) -> StopReason:
        """Cycles in the bus reader thread (:meth:`_inline_cycle`); this thread watches:
        a stop request, and every ``feedback_timeout`` of wall time the samples' ages (a
        run whose feedback stopped has no cycle left to notice it)."""
        opts = self.options
        self._runner = threading.current_thread()
        judged = self._last_pair = time.monotonic()
        with self._cycle_lock:
            # from now on pairs start their cycles; one completed before run() began (the
            # hand-over at arming) has its cycle here, before any later pair's
            self._inline = True
            if self._trigger.is_set():
                self._trigger.clear()
                self._locked_cycle()
        while True:
            if self._stop.is_set():
                with self._cycle_lock:  # after the cycle in progress, if one is
                    self._finish(StopReason(StopKind.REQUESTED, self._stop_detail, self._t_ctrl))
            if self._reason is not None:
                break
            # the wait of the feedback timeout starts at the latest pair (or judgement),
            # as a wait for the next pair would
            delay = max(self._last_pair, judged) + opts.feedback_timeout - time.monotonic()
            if delay > 0.0:
                if self._wake.wait(delay):
                    self._wake.clear()
                continue
            with self._cycle_lock:
                judged = time.monotonic()
                if self._reason is None:
                    fault = self._judge(self.left.read(), self.right.read())
                    if fault is not None:
                        self._finish(StopReason.of(fault, self._t_ctrl))
        if self._error is not None:
            raise self._error
        return self._reason  # type: ignore[return-value]

    def _finish(self, reason: StopReason) -> None:
        """The run's stop reason, once: no cycle runs after it (callers hold the lock or
        are the only thread still cycling)."""
        if self._reason is None:
            self._reason = reason
            self._inline = False
        self._wake.set()

    def _inline_cycle(self) -> None:
        """One feedback-synced cycle; the control time advances one period per cycle."""
        # `with lock:` written out: its __exit__ call with three arguments costs more
        # instructions than acquire and release together, on the path to the write
        lock = self._cycle_lock
        lock.acquire()
        try:
            self._locked_cycle()
        finally:
            lock.release()

    def _locked_cycle(self) -> None:
        if self._reason is not None:
            return
        if self._stopping:
            self._finish(StopReason(StopKind.REQUESTED, self._stop_detail, self._t_ctrl))
            return
        if self._thread_setup is not None and threading.current_thread() is not self._runner:
            setup, self._thread_setup = self._thread_setup, None
            setup()
        self._last_pair = time.monotonic()
        try:
            now = self.clock()
            if self.cycles:
                self._t_ctrl += self._period
            t = self._t_ctrl
            reason = self._cycle(t, now, self._trigger_time, self._total)
            limit = self.options.max_duration
            if reason is None and limit and t >= limit:
                reason = StopReason(StopKind.DURATION, f"max_duration {limit:g} s", t)
            spin = self.options.spin_us
            if spin and reason is None:
                # the next pair is due a period after this one arrived
                poll_from = getattr(self.left.bus, "poll_from", None)
                if poll_from is not None:
                    self._due = self._last_pair + self._period
                    poll_from(
                        self._due,
                        spin * 1e-6,
                        self._rehearse if self.options.rehearse else None,
                    )
        except BaseException as exc:  # re-raised by run(), as a cycle in it would
            self._error = exc
            reason = StopReason(StopKind.CONTROLLER_ERROR, repr(exc), self._t_ctrl)
        if reason is not None:
            self._finish(reason)

    def _rehearse(self) -> None:
        """``[loop] rehearse``, in the reader thread when the next pair's poll window opens
        (no cycle is running): the latest cycle's controller step again, one period on,
        on a twin of the controller. Its result is dropped; what it leaves behind is the
        controller's code and tables in the core's caches for the cycle that follows."""
        last = self._rehearsal
        if last is None or self._reason is not None:
            return
        state, limits = last
        period = self._period
        try:
            self.follower.rehearse(dataclasses.replace(state, t=state.t + period), limits, period)
        except Exception:  # noqa: BLE001 - the cycle's own step reports a failing controller
            log.debug("rehearsal failed", exc_info=True)
            self._rehearsal = None
            return
        self.rehearsals += 1
        if time.monotonic() > self._due:
            self.rehearsals_late += 1

    def _run_timer(self) -> StopReason:
        opts = self.options
        period = opts.period
        left, right = self.left, self.right
        clock = self.clock
        t_ctrl = 0.0
        next_deadline = clock() + period
        while True:
            if self._stop.is_set():
                return StopReason(StopKind.REQUESTED, self._stop_detail, t_ctrl)
            now = clock()
            delay = next_deadline - now
            if delay > 0:
                self._stop.wait(delay)
                if self._stop.is_set():
                    continue
            now = clock()
            # Absolute deadlines: a late cycle is not followed by a burst.
            next_deadline += period
            if next_deadline < now:
                next_deadline = now + period
            enc_l, enc_r = left.encoder, right.encoder
            t_trigger = max(
                enc_l.time if enc_l is not None else now,
                enc_r.time if enc_r is not None else now,
            )
            if self.cycles:
                t_ctrl += now - self._t_prev
            self._t_prev = now
            reason = self._cycle(t_ctrl, now, t_trigger, self._total)
            if reason is not None:
                return reason
            if opts.max_duration and t_ctrl >= opts.max_duration:
                return StopReason(
                    StopKind.DURATION, f"max_duration {opts.max_duration:g} s", t_ctrl
                )

    def _judge(self, s_l: AxisSample, s_r: AxisSample) -> Fault | None:
        """The earlier fault of the two samples (latched on receipt, or missing/stale
        feedback): which check runs first does not decide what the stop says."""
        opts = self.options
        enc, hb = opts.feedback_timeout, opts.heartbeat_timeout
        f_l, f_r = s_l.judge(enc, hb), s_r.judge(enc, hb)
        if f_r is not None and (f_l is None or f_r.time < f_l.time):
            return f_r
        return f_l  # the left of equal times, as min() gave

    def _judge_imu(self, f: ImuFault | None, now: float) -> Fault | None:
        """A required IMU's fault: the first bad frame (latched on receipt, as an axis's),
        or no good rate frame for ``timeout`` (before the first frame: ``timeout`` after the
        first cycle); `f` is the cycle's :meth:`ImuNode.fault`. Called for a required IMU
        only: one that is not falls back instead."""
        imu = self.imu
        assert imu is not None
        p = imu.params
        latched = imu.sample.latched
        if latched is not None:
            return Fault(
                FaultKind.IMU_FAULT, -1,
                f"IMU 0x{p.source_address:02X}: {latched.kind.value}: {latched.detail}",
                latched.time,
            )  # fmt: skip
        if f is not None and f.kind in _IMU_SILENCE:
            if (
                f.kind is ImuFaultKind.NO_DATA
                and now - (now if self._t_first is None else self._t_first) <= p.timeout
            ):
                return None
            return Fault(FaultKind.IMU_SILENT, -1, f"IMU 0x{p.source_address:02X}: {f.detail}", now)
        return None

    def _note_imu(
        self, yaw_rate: float | None, fault: ImuFault | None, t: float, now: float
    ) -> None:
        """One warning when the gyro is lost (the encoders take over), one line when it is
        back: a flapping sensor is visible without flooding the log. `yaw_rate` and `fault`
        are the cycle's (:meth:`ImuNode.inputs`)."""
        ok = yaw_rate is not None
        if ok == self._imu_ok:
            return
        first = self._imu_ok is None
        self._imu_ok = ok
        if ok:
            if not first:
                log.info("t=%.2f s: IMU back: heading and yaw rate from the gyro again", t)
        elif (
            first
            and fault is not None
            and fault.kind is ImuFaultKind.NO_DATA
            and now - (now if self._t_first is None else self._t_first) <= self.imu.params.timeout  # type: ignore[union-attr]
        ):
            self._imu_ok = None  # the first frames may still be on their way
        else:
            self.imu_lost += 1
            why = fault.detail if fault is not None else "no usable rate"
            log.warning(
                "t=%.2f s: IMU lost (%s): falling back to wheel odometry and encoder yaw rate",
                t,
                why,
            )

    def _timer_odometry_input(self, p_l: float, p_r: float) -> tuple[float | None, float, float]:
        """``sync = "timer"``: (dt, left, right) for the odometry, on the drives' time base.

        The timer is not locked to the feedback: a cycle may find the estimates of the
        cycle before (the next pair not in yet), then two periods' worth of travel, or
        one axis's new estimate beside the other's old one. Differenced over the timer's
        measured period those read as a wheel speed of 0, then twice the truth, and a yaw
        rate from one wheel alone; GyroOdometry's slip checks (wheels against gyro and
        accelerometer) saw slip that was not there, and a timer phase where that repeated
        for seconds dropped the gyro as faulty (issue 14). Host jitter does the same in a
        milder form. So the odometry steps on encoder pairs as they completed in the
        reader thread (:meth:`_on_encoder`): the latest pair's positions, one nominal
        period per pair since the previous step (the drives' feedback period is the time
        base, as with ``sync = "feedback"``), and no step (None) when no pair completed.
        Before the first pair (the hand-over at arming) the sample's positions are used.
        """
        pairs, enc_l, enc_r = self._pair
        n = pairs - self._pairs_used
        if not n:
            return (None if pairs else self.options.period), p_l, p_r
        self._pairs_used = pairs
        if enc_l is not None and enc_r is not None:
            p_l = self.left.turns_to_metres(enc_l.value.pos)
            p_r = self.right.turns_to_metres(enc_r.value.pos)
        return n * self.options.period, p_l, p_r

    def _unwritten(self, reason: StopReason, now: float) -> StopReason:
        """A cycle that stops before its write: its start still counts in the timing
        statistics (a written cycle's is taken after its write; a settle cycle has none)."""
        if self.settle_cycles >= self._settle_total:
            self.stats.start(now)
        return reason

    def _cycle(self, t: float, now: float, t_trigger: float, total: float) -> StopReason | None:
        left, right = self.left, self.right
        opts = self.options
        # 1. read: one sample per axis; everything below computes from these only.
        s_l, s_r = left.read(now), right.read(now)
        fault = self._judge(s_l, s_r)
        imu = self.imu
        if imu is not None:
            if self._t_first is None:
                self._t_first = now
            yaw_rate, accel_x, accel_y, imu_fault = imu.inputs(now)
            if fault is None and imu.params.required:
                fault = self._judge_imu(imu_fault, now)
        if fault is not None:
            return self._unwritten(StopReason.of(fault, t), now)
        # 2. state (a fault-free sample has a plausible encoder estimate)
        v_l, v_r = s_l.wheel_speed, s_r.wheel_speed
        v = 0.5 * (v_l + v_r)
        omega = (v_r - v_l) / self.track
        slip = False
        gyro = math.nan
        p_l, p_r = s_l.wheel_position, s_r.wheel_position
        dt: float | None = self._period
        if self._timer:
            dt, p_l, p_r = self._timer_odometry_input(p_l, p_r)
        if imu is None:
            pose = self.odometry.update(p_l, p_r)
        else:
            if self._gyro_dropped:
                yaw_rate = accel_x = accel_y = None
            if (yaw_rate is not None) is not self._imu_ok:  # lost, or back: a log line
                self._note_imu(yaw_rate, imu_fault, t, now)
            if dt is None:  # no encoder pair since the latest step: nothing to add
                st = self.gyro_state
                dt = 0.0
            else:
                st = self.odometry.update(p_l, p_r, dt, yaw_rate, accel_x, accel_y, (v_l, v_r))
            self.gyro_state = st
            pose = st.pose
            slip = st.slip
            self.slip_cycles += slip
            if yaw_rate is not None:
                gyro = yaw_rate
                omega = st.yaw_rate  # the gyro's, less the bias estimate
            if slip:
                v = st.speed  # a spinning wheel's speed is not the body's
            # the rate check's own time (not the accelerometer's, not the slip flag's
            # hold): wheels against gyro for seconds is a wrong gyro (GyroOdometry)
            self._slip_for = st.disagree_for
            if st.bias_step:
                log.info(
                    "t=%.2f s: IMU 0x%02X: gyro bias step of %+.4f rad/s against the wheels: "
                    "bias now %.5f rad/s, heading since its onset corrected",
                    t, imu.params.source_address, st.bias_step, st.bias,
                )  # fmt: skip
            if self._slip_for > imu.params.max_slip_time and not self._gyro_dropped:
                # No wheel slips for seconds on end: the gyro is wrong (a bias step, a
                # sensor failing without saying so).
                detail = (
                    f"IMU 0x{imu.params.source_address:02X}: gyro disagrees with the wheels "
                    f"for {self._slip_for:.2f} s (rate error {st.rate_error:+.3f} rad/s)"
                )
                if imu.params.required:
                    fault = Fault(FaultKind.IMU_FAULT, -1, detail, now)
                    return self._unwritten(StopReason.of(fault, t), now)
                self._gyro_dropped = True
                self.imu_lost += 1
                self._imu_ok = False
                log.warning("t=%.2f s: %s: wheel odometry for the rest of the run", t, detail)
        if self.pose_source is not None:
            x, y, heading = self.pose_source()
        else:
            x, y, heading = pose.x, pose.y, pose.heading
        if self.settle_cycles < self._settle_total:
            # Still on purpose before the run (zero torque, no follower step, no record,
            # control time held at 0): GyroOdometry sees standstill and measures the
            # gyro's bias. Every check above ran as in any cycle.
            sent = (left.write(0.0, s_l).sent, right.write(0.0, s_r).sent)
            if not all(sent):
                node = (left if not sent[0] else right).node_id
                fault = Fault(FaultKind.SEND_FAILED, node, "torque frame not sent", now)
                return StopReason(StopKind.SEND_FAILED, fault.detail, t, fault)
            self.settle_cycles += 1
            if self.on_settle is not None:
                # control time of this settle cycle: negative, 0 is the first counted one
                self.on_settle((self.settle_cycles - 1 - self._settle_total) * opts.period)
            if self.settle_cycles == self._settle_total:
                bias = self.gyro_state.bias if self.gyro_state is not None else math.nan
                log.info(
                    "IMU settle: %d cycles at standstill, gyro bias %.5f rad/s; driving",
                    self._settle_total,
                    bias,
                )
            return None
        # 3. limits
        (lo_l, hi_l), (lo_r, hi_r) = s_l.force_window, s_r.force_window
        try:
            limits = WheelLimits(lo_l, hi_l, lo_r, hi_r)
            state = RobotState(t, x, y, heading, v, omega, slip)
            # 4. update
            cmd = self.follower.step(state, limits, self._period)
            f_l, f_r = cmd.f_left, cmd.f_right
            if not (math.isfinite(f_l) and math.isfinite(f_r)):
                raise ValueError(f"controller returned non-finite forces ({f_l}, {f_r})")
            if self.velocity and not (
                math.isfinite(cmd.speed_left) and math.isfinite(cmd.speed_right)
            ):
                raise ValueError(
                    f"controller returned non-finite wheel speeds "
                    f"({cmd.speed_left}, {cmd.speed_right})"
                )
        except Exception as exc:  # noqa: BLE001 - any controller failure stops the robot
            log.exception("controller failed at t=%.3f s", t)
            reason = StopReason(StopKind.CONTROLLER_ERROR, f"{type(exc).__name__}: {exc}", t)
            return self._unwritten(reason, now)
        # 5. write
        if self._corked is None:
            sent_l, sent_r = self._write(cmd, s_l, s_r)
        else:
            with self._corked():
                sent_l, sent_r = self._write(cmd, s_l, s_r)
        # Everything from here on runs after the frames are out: none of it delays the write
        # (the timing statistics, counters, telemetry, the caller's hook).
        t_sent = self.clock()
        latency = t_sent - t_trigger
        stats = self.stats
        period = stats.start(now)  # the measured period of this cycle's start
        stats.latency(latency)
        self.cycles += 1
        self._rehearsal = (state, limits)
        self._last_cmd = cmd
        if not (sent_l.sent and sent_r.sent):
            which = ", ".join(
                f"node {a.node_id}" for a, c in ((left, sent_l), (right, sent_r)) if not c.sent
            )
            node = (left if not sent_l.sent else right).node_id
            what = "velocity" if self.velocity else "torque"
            fault = Fault(FaultKind.SEND_FAILED, node, f"{what} frame not sent to {which}", t_sent)
            return StopReason(StopKind.SEND_FAILED, fault.detail, t, fault)
        sat_l = f_l <= lo_l + 1e-6 or f_l >= hi_l - 1e-6
        sat_r = f_r <= lo_r + 1e-6 or f_r >= hi_r - 1e-6
        saturated = self.saturated
        saturated[0] += sat_l
        saturated[1] += sat_r
        # 6. telemetry
        if self.telemetry is not None:
            self._record(
                t, x, y, heading, v, omega, cmd, lo_l, hi_l, lo_r, hi_r, sat_l, sat_r, period,
                latency, slip, gyro,
            )  # fmt: skip
        travelled = self.follower.travelled
        if self.on_cycle is not None:
            self.on_cycle(t, cmd, travelled)
        if total - travelled < opts.finish_distance and max(abs(v_l), abs(v_r)) < opts.stop_speed:
            return StopReason(StopKind.FINISHED, f"path end reached after {t:.2f} s", t)
        return None

    def _write(self, cmd: Command, s_l: AxisSample, s_r: AxisSample) -> tuple:
        """Speeds (with the forces as feed-forward) to drives in velocity mode, else forces:
        the two axes' TorqueCommand or VelocityCommand."""
        if self.velocity:
            return (
                self.left.write_velocity(cmd.speed_left, s_l, cmd.f_left),
                self.right.write_velocity(cmd.speed_right, s_r, cmd.f_right),
            )
        return self.left.write(cmd.f_left, s_l), self.right.write(cmd.f_right, s_r)

    def _record(
        self,
        t: float,
        x: float,
        y: float,
        heading: float,
        v: float,
        omega: float,
        cmd: Command,
        lo_l: float,
        hi_l: float,
        lo_r: float,
        hi_r: float,
        sat_l: bool,
        sat_r: bool,
        period: float,
        latency: float,
        slip: bool = False,
        gyro: float = math.nan,
    ) -> None:
        """One telemetry row (COLUMNS) of a written cycle; the window is the motor's
        (lo_l, hi_l, lo_r, hi_r) [N]."""
        nan = math.nan
        truth = self.truth_source
        x_true, y_true, heading_true = (nan, nan, nan) if truth is None else truth()
        # a controller that used the limits unchanged: the motor window is it
        wheel = cmd.wheel_window
        w0, w1, w2, w3 = (lo_l, hi_l, lo_r, hi_r) if wheel is None else wheel
        gs = self.gyro_state
        self.telemetry.put(  # type: ignore[union-attr]
            (
                round(t, 6),
                x,
                y,
                heading,
                v,
                omega,
                cmd.target_x,
                cmd.target_y,
                cmd.target_heading,
                cmd.s,
                cmd.v_cmd,
                nan,  # cross_track_error: filled in by the writer thread (cross_track_filler)
                cmd.heading_error,
                cmd.f_left,
                cmd.f_right,
                lo_l,
                hi_l,
                lo_r,
                hi_r,
                cmd.tau_env,
                cmd.fx_env,
                cmd.case.name,
                1 if sat_l else 0,
                1 if sat_r else 0,
                cmd.laps,
                period,
                latency,
                x_true,
                y_true,
                heading_true,
                cmd.v_limit,
                cmd.load_left,
                cmd.load_right,
                cmd.traction_left,
                cmd.traction_right,
                w0,
                w1,
                w2,
                w3,
                1 if slip else 0,
                gyro,
                nan if gs is None else gs.bias,
                cmd.speed_left,
                cmd.speed_right,
            )
        )
