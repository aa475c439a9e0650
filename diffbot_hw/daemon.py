"""diffbotd: the control daemon that runs on the robot computer.

Lifecycle:

1. open the bus from ``[bus]`` (exit 3 with the cause when it cannot be opened);
2. build the path and the controller (before any drive is armed);
3. arm both drives with :class:`diffbot_hw.arming.Armed`: wait for both heartbeats
   (``loop.startup_timeout``; exit 4 naming the node), clear errors, torque control with
   passthrough input, request CLOSED_LOOP_CONTROL and wait for the heartbeat to confirm it
   on both axes (exit 4 naming node and state);
4. run the control loop (:mod:`diffbot_hw.loop`: read samples → limits → step → write)
   until the path ends, a fault, or a signal;
5. always (leaving ``Armed``): zero torque to both axes, then IDLE; flush telemetry, close
   the bus.

Exit status: 0 finished / stopped by SIGINT or SIGTERM / ``max_duration`` reached; 1 a fault
stopped the run (feedback lost, axis error or unexpected state, corrupt frame, failed send,
controller exception); 2 bad config or arguments; 3 bus not available; 4 drives did not come
up.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence

from controller.follower import Command, PathFollower
from controller.path import BezierPath, figure_eight
from controller.spatial import Inertia, corrupted
from controller.speed_plan import MotorLimits, plan_for_follower
from diffbot_hw import realtime
from diffbot_hw.arming import Armed, ArmingError
from diffbot_hw.bus import BusOpenError, DriveBus
from diffbot_hw.canlog import CanLogWriter
from diffbot_hw.clock import FeedbackClock
from diffbot_hw.config import ConfigError, DaemonConfig, load_config, parse_config
from diffbot_hw.imu import ImuNode
from diffbot_hw.loop import (
    ControlLoop,
    PoseSource,
    StopKind,
    StopReason,
    cross_track_filler,
)
from diffbot_hw.mcap_log import FoxgloveLog, RunClock, Scene
from diffbot_hw.mcap_process import FoxgloveProcessLog
from diffbot_hw.motor import Axis
from diffbot_hw.odometry import Pose, wrap_angle
from diffbot_hw.pathfile import load_path
from diffbot_hw.protocol.enums import ControlMode
from diffbot_hw.status_line import StatusLine, bar
from diffbot_hw.telemetry import TelemetryWriter

log = logging.getLogger("diffbotd")

EXIT_OK = 0
EXIT_FAULT = 1
EXIT_CONFIG = 2
EXIT_BUS = 3
EXIT_STARTUP = 4


StartupError = ArmingError  # the name diffbotd always had for it
"""The drives did not come up (no heartbeat, state not confirmed): exit 4."""


@dataclasses.dataclass
class RunResult:
    """What a run ended with, for the caller and the tests."""

    exit_code: int
    reason: StopReason | None
    cycles: int = 0
    laps: int = 0
    loop: ControlLoop | None = None
    messages: list[str] = dataclasses.field(default_factory=list)


def build_path(cfg: DaemonConfig) -> BezierPath:
    """The configured path (``path.file``, relative to the config), else the figure-eight.
    A file that cannot be read or used is a ConfigError naming ``path.file``."""
    file = cfg.path_file()
    if file is None:
        return figure_eight()
    try:
        return load_path(file)
    except (OSError, ValueError) as exc:
        why = f"no such file {file}" if isinstance(exc, FileNotFoundError) else str(exc)
        raise ConfigError(f"config key 'path.file' = {cfg.path.file!r}: {why}") from None


def check_embedding(cfg: DaemonConfig, pose_source: PoseSource | None) -> None:
    """Config keys that need something from the program running the daemon: ConfigError
    when it is missing (rather than silently doing something else)."""
    if cfg.pose.source == "external" and pose_source is None:
        raise ConfigError(
            "config key 'pose.source' = 'external': no external pose source in this program "
            "(a standalone diffbotd has none; programs that embed the daemon give one, e.g. "
            "the plant's truth); use 'odometry'"
        )


def start_on_path(path: BezierPath, pose: Pose, metres_per_radian: float = 0.5) -> float:
    """Arc length [m] where a robot at ``pose`` joins the path.

    The nearest point alone is ambiguous where branches cross (the figure-eight's centre
    is both s = 0 and s = L/2, one heading +45 degrees, the other +135 degrees): candidates
    every 5 cm are scored by distance plus heading disagreement (``metres_per_radian``),
    and the best is refined on the exact curve within half a metre.
    """
    n = max(64, int(path.length / 0.05))
    step = path.length / (n if path.closed else n - 1)
    best_s, best_score = 0.0, math.inf
    for i in range(n):
        p = path.at(i * step)
        score = math.hypot(p.x - pose.x, p.y - pose.y) + metres_per_radian * abs(
            wrap_angle(p.alpha - pose.heading)
        )
        if score < best_score:
            best_s, best_score = p.s, score
    s = path.wrap(path.nearest(pose.x, pose.y, s_hint=best_s, window=0.5)[0])
    # The end of a closed path is its start: begin the first lap, not end the last.
    return 0.0 if path.closed and path.length - s < 1e-3 else s


def build_follower(
    cfg: DaemonConfig, path: BezierPath, start_s: float | None = None
) -> PathFollower:
    """The configured controller, its target starting at ``start_s`` [m] (see
    :func:`start_on_path`). Every kind offers PathFollower's interface: step(state, limits,
    dt) -> Command, set_stop, set_inertia, travelled, laps, path."""
    r = cfg.robot
    base = Inertia(m=r.mass, I_o=r.inertia, x_o=r.com_x, y_o=r.com_y)
    inertia = corrupted(0, base) if r.inertia_schedule == "paper" else base
    if cfg.controller_kind == "pure_pursuit":
        from controller.pure_pursuit import PurePursuitFollower

        return PurePursuitFollower(path, cfg.controller, inertia, start_s=start_s)
    plan = None
    if cfg.controller.speed_planner:
        # the weaker drive bounds both wheels (the planner takes one eq. 33 motor)
        motor = MotorLimits(
            min(cfg.left.stall_force, cfg.right.stall_force),
            min(cfg.left.no_load_speed, cfg.right.no_load_speed),
        )
        plan = plan_for_follower(path, cfg.controller, base, motor)
    # the traction window's wheel loads describe the real robot, never the corrupted
    # estimate of the paper's experiments
    return PathFollower(
        path, cfg.controller, inertia, start_s=start_s, speed_plan=plan, load_inertia=base
    )


class Daemon:
    """One run of the daemon against a bus. ``run()`` returns a :class:`RunResult`.

    For simulation and tests: ``pose_source`` replaces odometry as the pose,
    ``truth_source`` fills the telemetry's true-pose columns, ``on_cycle`` sees every
    cycle (progress), and ``drive_bus`` injects an already opened bus.
    """

    def __init__(
        self,
        cfg: DaemonConfig,
        *,
        pose_source: PoseSource | None = None,
        truth_source: PoseSource | None = None,
        on_cycle: Callable[[float, Command, float], None] | None = None,
        drive_bus: DriveBus | None = None,
    ) -> None:
        self.cfg = cfg
        self.pose_source = pose_source
        self.truth_source = truth_source
        self.on_cycle = on_cycle
        self._drive_bus = drive_bus
        self._loop: ControlLoop | None = None
        self._stop_requested = threading.Event()
        self._stop_detail = ""

    def request_stop(self, detail: str = "stop requested") -> None:
        """Signal-safe: end the run after the current cycle."""
        self._stop_detail = detail
        self._stop_requested.set()
        if self._loop is not None:
            self._loop.stop(detail)

    # ---- run --------------------------------------------------------------------------

    def run(self) -> RunResult:
        cfg = self.cfg
        try:
            check_embedding(cfg, self.pose_source)
        except ConfigError as exc:
            log.error("%s", exc)
            return RunResult(EXIT_CONFIG, None, messages=[str(exc)])
        try:
            bus = self._drive_bus or DriveBus.open(cfg.bus)
        except BusOpenError as exc:
            log.error("%s", exc)
            return RunResult(EXIT_BUS, None, messages=[str(exc)])
        if cfg.loop.clock == "feedback":
            # simulated time against a lockstep plant: ages count encoder pairs (clock.py)
            feedback_clock = FeedbackClock(
                cfg.loop.period,
                (cfg.left.node_id, cfg.right.node_id),
                liveness=cfg.loop.liveness_timeout,
            )
            bus.clock = feedback_clock
            bus.add_frame_listener(feedback_clock.on_frame)
        can_log = None
        telemetry = None
        arming = contextlib.ExitStack()
        fox = None
        run_clock = RunClock(
            cfg.telemetry.time_base,
            1.0 / cfg.loop.rate_hz,
            # the loop's settle is a whole number of cycles before control time 0
            lead=(round(cfg.imu.settle * cfg.loop.rate_hz) / cfg.loop.rate_hz if cfg.imu else 0.0),
        )
        result = RunResult(EXIT_FAULT, None)
        rt_request = realtime.RealtimeRequest(
            priority=cfg.loop.priority,
            cpus=cfg.loop.cpus,
            lock_memory=cfg.loop.lock_memory,
            freeze_gc=cfg.loop.freeze_gc,
        )
        rt_report: realtime.RealtimeReport | None = None  # once applied: released at the end
        try:
            # Before the logs' listeners: after the loop the run's time follows the feedback.
            # Only the logs read that time (a listener less for every frame without them).
            tc = cfg.telemetry
            if tc.can_log or tc.mcap or tc.foxglove >= 0:
                bus.add_frame_listener(run_clock.on_rx)
            if cfg.telemetry.can_log:
                # One time base for the CAN log and the MCAP log: the run's clock
                # (telemetry.time_base; "sim" = control time, simulated in lockstep).
                can_log = CanLogWriter(
                    cfg.telemetry.can_log,
                    clock=run_clock.rx_time,
                    tx_clock=run_clock.tx_time,
                    channel=cfg.bus.channel,
                )
                bus.add_frame_listener(can_log.on_rx)
                bus.add_send_listener(can_log.on_tx)
            try:
                fox = _open_foxglove(cfg, run_clock)
            except (OSError, RuntimeError, ValueError) as exc:
                port = cfg.telemetry.foxglove >= 0 and "port" in str(exc).lower()
                which = "telemetry.foxglove" if port or not cfg.telemetry.mcap else "telemetry.mcap"
                message = f"config key '{which}': {exc}"
                log.error("%s", message)
                result = RunResult(EXIT_CONFIG, None, messages=[message])
                return result
            if fox is not None:
                bus.add_frame_listener(fox.on_rx)
                bus.add_send_listener(fox.on_tx)
            imu = None
            if cfg.imu is not None:
                # Listening before the reader starts: no frame of the IMU is missed.
                imu = ImuNode(cfg.imu).attach(bus)
                log.info(
                    "IMU: J1939 source address 0x%02X, %s, heading %s, timeout %g s",
                    cfg.imu.source_address,
                    "required" if cfg.imu.required else "optional (encoders without it)",
                    cfg.imu.odometry.heading,
                    cfg.imu.timeout,
                )
            bus.start()
            # Everything the loop needs is built before the drives are armed, so that the
            # loop is in charge from the first encoder pair after both axes are in closed
            # loop (DESIGN.md "Lockstep contract": no zero-torque cycles of a start-up
            # keep-alive whose number depends on how long this process takes).
            path = build_path(cfg)
            start = path.at(0.0)
            initial = Pose(
                start.x if cfg.pose.x is None else cfg.pose.x,
                start.y if cfg.pose.y is None else cfg.pose.y,
                start.alpha if cfg.pose.heading is None else cfg.pose.heading,
            )
            use_external = cfg.pose.source == "external"
            where = Pose(*self.pose_source()) if use_external else initial
            follower = build_follower(cfg, path, start_on_path(path, where))
            judge = {"speed_factor": cfg.loop.max_speed_factor, "jump_span": cfg.loop.period}
            left = Axis(bus, cfg.left, **judge)
            right = Axis(bus, cfg.right, **judge)
            filler = cross_track_filler(path)
            if fox is not None:
                fox.set_scene(run_clock.now(), _scene(path, cfg))
                fox.transform = None if cfg.telemetry.csv else filler
            if cfg.telemetry.csv:
                telemetry = TelemetryWriter(
                    cfg.telemetry.csv,
                    transform=filler,
                    forward=fox.put if fox is not None else None,
                )
                if fox is not None:
                    telemetry.on_drained = fox.kick  # the records it forwarded, in the same gap
            # Each cycle's items are written right after it (background.py: "Why kick").
            kick = tuple(w.kick for w in (telemetry, fox, can_log) if w is not None)
            loop = ControlLoop(
                left,
                right,
                follower,
                cfg.robot.track,
                cfg.loop,
                laps=cfg.path.laps,
                stop_decel=cfg.path.stop_decel,
                initial_pose=initial,
                pose_source=self.pose_source if cfg.pose.source == "external" else None,
                truth_source=self.truth_source,
                telemetry=telemetry if telemetry is not None else fox,
                on_cycle=self._cycle_hook(follower, run_clock, kick),
                on_settle=_kicking(run_clock.cycle, kick, cfg.loop.period),
                # The clock the bus stamps frames with: feedback ages are differences of
                # the two (an injected simulated-time clock in lockstep experiments).
                clock=bus.clock,
                cycle_thread_setup=(
                    (lambda: _log_realtime(realtime.apply_thread(rt_request), "cycle thread"))
                    if rt_request.priority or rt_request.cpus
                    else None
                ),
                imu=imu,
            )
            # Real-time settings (a gc pass among them) before arming too: once armed, the
            # first encoder pair waits for the loop, and its age counts against the
            # feedback timeout.
            report = rt_report = realtime.apply(rt_request)
            for line in report.lines():
                log.info("real-time: %s", line)
            armed = arming.enter_context(
                Armed(
                    (left, right),
                    startup_timeout=cfg.loop.startup_timeout,
                    state_timeout=cfg.loop.state_timeout,
                    cancelled=self._stop_requested.is_set,
                    where=f"{cfg.bus.interface}:{cfg.bus.channel}",
                    then=loop._on_encoder,
                    control_mode=(
                        ControlMode.VELOCITY_CONTROL
                        if loop.velocity
                        else ControlMode.TORQUE_CONTROL
                    ),
                )
            )
            if armed.armed:
                log.info(
                    "both axes in CLOSED_LOOP_CONTROL (%s mode, passthrough)",
                    "velocity" if loop.velocity else "torque",
                )
            if self._stop_requested.is_set():
                result = RunResult(EXIT_OK, StopReason(StopKind.REQUESTED, self._stop_detail, 0))
                return result
            self._loop = loop
            if self._stop_requested.is_set():
                loop.stop(self._stop_detail)
            log.info(
                "running: %s path %.2f m, %s, sync=%s at %g Hz",
                "closed" if path.closed else "open",
                path.length,
                f"{cfg.path.laps} lap(s)" if path.closed else "to its end",
                cfg.loop.sync,
                cfg.loop.rate_hz,
            )
            origin = run_clock.start()  # also the CAN log's: without it "sim" stays at 0
            if fox is not None:
                fox.origin = origin
            try:
                reason = loop.run()
            finally:
                run_clock.finish()  # the shutdown's frames keep the drives' period
            result = RunResult(
                EXIT_OK if reason.clean else EXIT_FAULT,
                reason,
                cycles=loop.cycles,
                laps=follower.laps,
                loop=loop,
            )
            log_fn = log.info if reason.clean else log.error
            log_fn("stopped at t=%.2f s: %s: %s", reason.t, reason.kind.value, reason.detail)
            if reason.fault is not None:
                log.debug("fault: %r", reason.fault)
            if imu is not None:
                log.info(
                    "IMU: %d rate, %d accel, %d bad frames; slip in %d of %d cycles; "
                    "fell back to the encoders %d time(s)",
                    imu.sample.rate_frames,
                    imu.sample.accel_frames,
                    imu.sample.bad_frames,
                    loop.slip_cycles,
                    loop.cycles,
                    loop.imu_lost,
                )
                gs = loop.gyro_state
                if gs is not None:
                    # what a later run may start from ([imu.odometry] bias, scale)
                    log.info(
                        "IMU: gyro bias %.5f rad/s, scale %.5f (learnt against the wheels; "
                        "[imu.odometry] scale = %.5f starts a run with it)",
                        gs.bias, gs.scale, gs.scale,
                    )  # fmt: skip
            return result
        except ConfigError as exc:  # the path file, found unusable before anything is armed
            log.error("%s", exc)
            result = RunResult(EXIT_CONFIG, None, messages=[str(exc)])
            return result
        except StartupError as exc:
            log.error("start-up failed: %s", exc)
            result = RunResult(EXIT_STARTUP, None, messages=[str(exc)])
            return result
        except Exception as exc:  # noqa: BLE001 - log it, make the motors safe, exit non-zero
            log.exception("daemon failed")
            result = RunResult(EXIT_FAULT, None, messages=[f"{type(exc).__name__}: {exc}"])
            return result
        finally:
            arming.close()  # zero torque, then IDLE
            if rt_report is not None:
                realtime.release(rt_request, rt_report)
            self._close(telemetry, can_log, bus, result, fox)

    def _cycle_hook(
        self,
        follower: PathFollower,
        run_clock: RunClock | None = None,
        kick: Sequence[Callable[[], None]] = (),
    ) -> Callable[[float, Command, float], None]:
        schedule = self.cfg.robot.inertia_schedule == "paper"
        base = Inertia(
            self.cfg.robot.mass, self.cfg.robot.inertia, self.cfg.robot.com_x, self.cfg.robot.com_y
        )
        user = self.on_cycle
        last_lap = 0
        pace = _pacer(kick, self.cfg.loop.period) if kick else None
        clock_cycle = run_clock.cycle if run_clock is not None else None

        def hook(t: float, cmd: Command, travelled: float) -> None:
            nonlocal last_lap
            if clock_cycle is not None:
                clock_cycle(t)
            if schedule and cmd.laps != last_lap:
                # IV.A: the estimate is replaced after each lap.
                last_lap = cmd.laps
                follower.set_inertia(corrupted(cmd.laps, base))
                log.info("lap %d: inertia estimate now %s", cmd.laps, follower.inertia)
            if user is not None:
                user(t, cmd, travelled)
            if pace is not None:
                pace()

        return hook

    def _close(self, telemetry, can_log, bus: DriveBus, result: RunResult, fox=None) -> None:
        loop = self._loop
        if loop is not None and loop.cycles:
            log.info("%s", loop.stats.period_summary().line("period"))
            log.info("%s", loop.stats.jitter_summary().line("jitter"))
            log.info("%s", loop.stats.latency_summary().line("latency"))
            log.info("late cycles: %d of %d", loop.stats.late, loop.stats.cycles)
            if loop.options.rehearse:
                log.info(
                    "rehearsals: %d, %d of them still running when their pair was due",
                    loop.rehearsals,
                    loop.rehearsals_late,
                )
        # The CSV writer forwards its records to the MCAP log: close it first.
        for closer, what in ((telemetry, "telemetry"), (can_log, "CAN log"), (fox, "MCAP log")):
            if closer is None:
                continue
            try:
                closer.close()
            except Exception as exc:  # noqa: BLE001
                log.error("%s could not be written: %s", what, exc)
                if result.exit_code == EXIT_OK:
                    result.exit_code = EXIT_FAULT
        if fox is not None:
            counts = fox.counts
            log.info(
                "foxglove: %d messages (%s)%s",
                sum(counts.values()),
                ", ".join(f"{k} {v}" for k, v in sorted(counts.items())),
                f", {fox.dropped} dropped by the live queue" if fox.dropped else "",
            )
        if self._drive_bus is None:
            bus.close()
        else:
            for node in (self.cfg.left.node_id, self.cfg.right.node_id):
                bus.unregister(node)


def _kicking(
    fn: Callable[[float], None], kick: Sequence[Callable[[], None]], period: float
) -> Callable[[float], None]:
    """``fn``, then the writers' kicks when paced in real time (see ``Daemon._cycle_hook``):
    a settle cycle's frames are written after it too."""
    if not kick:
        return fn
    pace = _pacer(kick, period)

    def call(t: float) -> None:
        fn(t)
        pace()

    return call


def _pacer(kick: Sequence[Callable[[], None]], period: float) -> Callable[[], None]:
    """Called after each cycle: runs the writers' kicks unless the previous call was less
    than half a ``period`` [s] ago. Paced in real time, the writers run in the idle time
    after the cycle (background.py, "Why kick"). Faster than real time (lockstep) there is
    no idle time: kicked writers would only contend with the next cycle, so there they
    write at their interval, in batches."""
    last = [-math.inf]

    def pace() -> None:
        now = time.monotonic()
        if now - last[0] >= 0.5 * period:
            for k in kick:
                k()
        last[0] = now

    return pace


def _open_foxglove(
    cfg: DaemonConfig, run_clock: RunClock
) -> FoxgloveLog | FoxgloveProcessLog | None:
    """The MCAP log and/or live view of ``[telemetry]`` (None when neither is asked for);
    the daemon's log lines go to its /log channel too."""
    tc = cfg.telemetry
    if not tc.mcap and tc.foxglove < 0:
        return None
    kind = FoxgloveProcessLog if tc.writer == "process" else FoxgloveLog
    fox = kind(
        tc.mcap or None,
        live_port=tc.foxglove if tc.foxglove >= 0 else None,
        rx_clock=run_clock.rx_time,
        tx_clock=run_clock.tx_time,
        name="diffbotd",
    )
    fox.forward_logging(run_clock.now, ("diffbotd", "diffbot_hw"))
    if fox.port is not None:
        log.info("foxglove live view on ws://127.0.0.1:%d (Foxglove: open connection)", fox.port)
    return fox


def _scene(path: BezierPath, cfg: DaemonConfig, spacing: float = 0.05) -> Scene:
    """The path as a polyline every ``spacing`` metres and the robot's outline."""
    n = max(16, int(path.length / spacing))
    last = n if path.closed else n + 1
    points = tuple((p.x, p.y) for p in (path.at(path.length * i / n) for i in range(last)))
    return Scene(path=points, closed=path.closed, track=cfg.robot.track)


# ---- command line ------------------------------------------------------------------------


def _log_realtime(report: realtime.RealtimeReport, where: str) -> None:
    for line in report.lines():
        log.info("real-time (%s): %s", where, line)


class Progress:
    """One status line on stderr: lap, distance, cross-track proxy and speed."""

    def __init__(self, total: float, laps: int, stream=sys.stderr, interval: float = 0.5):
        self.total = total
        self.laps = laps
        self.line = StatusLine(stream)
        self.interval = interval
        self._next = 0.0

    def __call__(self, t: float, cmd: Command, travelled: float) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + (self.interval if self.line.tty else 5.0)
        frac = min(1.0, travelled / self.total) if self.total > 0 else 1.0
        self.line.write(
            f"{bar(frac)} {frac * 100:5.1f}%  t={t:7.2f} s  lap {cmd.laps + 1}/{self.laps}  "
            f"s={cmd.s:6.2f} m  |e|={cmd.position_error:5.3f} m  v_cmd={cmd.v_cmd:4.2f} m/s"
        )

    def done(self) -> None:
        self.line.close()


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="diffbotd",
        description="Path-following control daemon for a differential-drive robot on CAN.",
        epilog=(
            "examples:\n"
            "  diffbotd --config config/robot.toml                 # the robot on can0\n"
            "  diffbotd --config config/robot-sim.toml --progress  # against diffbot-sim\n"
            "  diffbotd --config config/robot-sim.toml --channel ws://127.0.0.1:54701/\n"
            "  diffbotd --config config/robot-sim.toml --interface socketcan --channel vcan0\n"
            "(config/sim.toml is the plant's config: diffbot-sim --config config/sim.toml)\n"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", "-c", required=True, help="TOML config file")
    p.add_argument("--interface", help="override bus.interface")
    p.add_argument("--channel", help="override bus.channel")
    p.add_argument("--spin-us", type=int, help="override bus.spin_us (remote: busy-poll [us])")
    p.add_argument("--laps", type=int, help="override path.laps")
    p.add_argument("--csv", help="override telemetry.csv")
    p.add_argument("--can-log", help="override telemetry.can_log (.log, .asc, .blf)")
    p.add_argument("--mcap", help="override telemetry.mcap (a .mcap file for Foxglove)")
    p.add_argument(
        "--foxglove",
        nargs="?",
        type=int,
        const=8765,
        metavar="PORT",
        help="serve a live Foxglove view on 127.0.0.1 (default port 8765)",
    )
    p.add_argument("--sync", choices=("feedback", "timer"), help="override loop.sync")
    p.add_argument("--duration", type=float, help="override loop.max_duration [s]")
    p.add_argument("--progress", action="store_true", help="show a progress line on stderr")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p.parse_args(argv)


def _overrides(args: argparse.Namespace) -> dict:
    over: dict = {}

    def put(section: str, key: str, value) -> None:
        if value is not None:
            over.setdefault(section, {})[key] = value

    put("bus", "interface", args.interface)
    put("bus", "channel", args.channel)
    put("bus", "spin_us", args.spin_us)
    put("path", "laps", args.laps)
    put("telemetry", "csv", args.csv)
    put("telemetry", "can_log", args.can_log)
    put("telemetry", "mcap", args.mcap)
    put("telemetry", "foxglove", args.foxglove)
    put("loop", "sync", args.sync)
    put("loop", "max_duration", args.duration)
    return over


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        cfg = load_config(args.config, _overrides(args))
        check_embedding(cfg, None)  # diffbotd itself has no external pose source
        path = build_path(cfg)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"diffbotd: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    progress = None
    if args.progress:
        total = path.length * cfg.path.laps if path.closed else path.length
        progress = Progress(total, cfg.path.laps if path.closed else 1)
    daemon = Daemon(cfg, on_cycle=progress)

    def on_signal(signum: int, _frame: object) -> None:
        daemon.request_stop(f"{signal.Signals(signum).name} received")

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        result = daemon.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if progress is not None:
            progress.done()
    for message in result.messages:
        print(f"diffbotd: {message}", file=sys.stderr)
    return result.exit_code


__all__ = [
    "Daemon",
    "RunResult",
    "StartupError",
    "build_follower",
    "check_embedding",
    "start_on_path",
    "build_path",
    "main",
    "parse_config",
]


if __name__ == "__main__":
    sys.exit(main())
