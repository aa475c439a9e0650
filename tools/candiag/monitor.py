"""`diffbot-can monitor`: a live table per axis and bus totals, refreshed in place.

The receive path is diffbot_hw's DriveBus (reader thread, classification counters, bus
health events); this module only keeps the latest values per node and draws them with
plain ANSI escapes (no curses). q, Q or Ctrl-C quit; --once prints one plain table after
--duration for scripts; --log shows the state at the end of a recording. A J1939 IMU
(Angular Rate / Acceleration Sensor frames, any source address) gets a row of its own and
its frames are not counted as unknown extended-id frames.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import select
import sys
import threading
import time
from collections import defaultdict, deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TextIO

import can

from diffbot_hw.bus import DriveBus
from diffbot_hw.protocol.codec import (
    BusVoltageCurrent,
    CanSimpleCodec,
    Cmd,
    Decoded,
    EncoderEstimates,
    FrameKind,
    GetError,
    Heartbeat,
    Torques,
)
from diffbot_hw.protocol.j1939_imu import ImuAccel, ImuCodec, ImuFrameKind, ImuRate
from tools.candiag.bits import message_bits
from tools.candiag.format import error_counters, errors_text, state_name
from tools.candiag.source import (
    ToolError,
    add_tool_parser,
    every,
    iter_log_sorted,
    open_bus_from_args,
    reference_bitrate,
)

EXAMPLES = """\
examples:
  diffbot-can monitor                             # can0, refresh 5 Hz, q quits
  diffbot-can monitor -i virtual -c sim --poll 2  # also ask torques/bus voltage at 2 Hz
  diffbot-can monitor --once --duration 1         # one plain table for scripts
  diffbot-can monitor --log run.blf               # state at the end of a recording
"""

RATE_WINDOW = 1.0  # s over which message rates and bus load are averaged
_POLLED = (Cmd.GET_TORQUES, Cmd.GET_BUS_VOLTAGE_CURRENT, Cmd.GET_ERROR)
_BUS_ERROR_KEYS = (
    ("error_frame", "error frames"),
    ("bus_off", "bus-off"),
    ("error_passive", "passive"),
    ("error_warning", "warning"),
    ("no_ack", "no-ack"),
    ("rx_overflow", "overflow"),
)
_BAD_FRAME_KEYS = (
    ("bad_dlc", "bad dlc"),
    ("non_finite", "non-finite"),
    ("unknown_cmd", "unknown"),
    ("malformed", "malformed"),
    ("extended_id", "extended"),
)
_HEALTH_KEYS = _BUS_ERROR_KEYS + _BAD_FRAME_KEYS


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = add_tool_parser(sub, "monitor", run, examples=EXAMPLES)
    p.add_argument(
        "--poll",
        type=float,
        nargs="?",
        const=2.0,
        default=0.0,
        metavar="HZ",
        help="send RTRs for torques, bus voltage and errors to each drive at HZ (default "
        "off; --poll alone: 2 Hz)",
    )
    p.add_argument("--refresh", type=float, default=5.0, help="screen refreshes per second")
    p.add_argument("--once", action="store_true", help="print one plain table and exit")
    p.add_argument(
        "--duration", type=float, help="exit after this many seconds (default with --once: 1)"
    )


@dataclass
class AxisView:
    """Latest values seen from one node; times in the model's clock."""

    node: int
    heartbeat: Heartbeat | None = None
    heartbeat_time: float | None = None
    encoder: EncoderEstimates | None = None
    torques: Torques | None = None
    bus: BusVoltageCurrent | None = None
    error: GetError | None = None
    rates: dict[int, deque] = field(default_factory=lambda: defaultdict(deque))


@dataclass
class ImuView:
    """Latest values seen from one J1939 IMU (by source address)."""

    source_address: int
    rate: ImuRate | None = None
    accel: ImuAccel | None = None
    rate_time: float | None = None
    rate_times: deque = field(default_factory=deque)
    accel_times: deque = field(default_factory=deque)


class MonitorModel:
    """Thread-safe store of per-axis state and bus totals, fed frame by frame."""

    def __init__(self, bitrate: int) -> None:
        self.bitrate = bitrate
        self.axes: dict[int, AxisView] = {}
        self.imus: dict[int, ImuView] = {}
        self.imu_frames = 0  # IMU frames, which the bus counts among its extended-id ones
        self._imu_codec = ImuCodec()
        self._frames: deque[tuple[float, int, int]] = deque()  # (t, exact bits, worst bits)
        self.total_frames = 0
        self.error_frames = 0
        self.kinds: dict[str, int] = defaultdict(int)
        self.tec_rec: tuple[int, int] | None = None  # controller error counters, last seen
        self._lock = threading.Lock()

    def add(self, frame: can.Message, decoded: Decoded, t: float) -> None:
        with self._lock:
            self.total_frames += 1
            if decoded.kind is FrameKind.ERROR_FRAME:
                self.error_frames += 1
                self.kinds["error_frame"] += 1
                counters = error_counters(frame)
                if counters is not None:
                    self.tec_rec = counters
                return
            bits = message_bits(frame)
            self._frames.append((t, bits.exact, bits.worst))
            if frame.is_extended_id and self._add_imu(frame, t):
                return
            if decoded.kind is not FrameKind.OK:
                self.kinds[decoded.kind.value] += 1
            if decoded.node_id < 0 or decoded.kind is FrameKind.RTR:
                return
            node = decoded.node_id
            view = self.axes.get(node)
            msg = decoded.msg
            if view is None:
                if decoded.cmd != Cmd.HEARTBEAT or decoded.kind is not FrameKind.OK:
                    return  # a node exists once it has sent a heartbeat
                view = self.axes[node] = AxisView(node)
            view.rates[decoded.cmd].append(t)
            if decoded.kind is not FrameKind.OK:
                return
            if isinstance(msg, Heartbeat):
                view.heartbeat, view.heartbeat_time = msg, t
            elif isinstance(msg, EncoderEstimates):
                view.encoder = msg
            elif isinstance(msg, Torques):
                view.torques = msg
            elif isinstance(msg, BusVoltageCurrent):
                view.bus = msg
            elif isinstance(msg, GetError):
                view.error = msg

    def _add_imu(self, frame: can.Message, t: float) -> bool:
        d = self._imu_codec.decode(frame, any_source=True)
        if d.kind is ImuFrameKind.OTHER or d.kind is ImuFrameKind.MALFORMED:
            return False
        self.imu_frames += 1
        view = self.imus.get(d.source_address)
        if view is None:
            view = self.imus[d.source_address] = ImuView(d.source_address)
        if d.kind is not ImuFrameKind.OK:
            self.kinds[f"imu_{d.kind.value}"] += 1
        elif isinstance(d.msg, ImuRate):
            view.rate, view.rate_time = d.msg, t
            view.rate_times.append(t)
        else:
            view.accel = d.msg
            view.accel_times.append(t)
        return True

    def nodes(self) -> list[int]:
        with self._lock:
            return sorted(self.axes)

    def _prune(self, now: float) -> None:
        horizon = now - RATE_WINDOW
        while self._frames and self._frames[0][0] < horizon:
            self._frames.popleft()
        for view in self.axes.values():
            for times in view.rates.values():
                while times and times[0] < horizon:
                    times.popleft()
        for imu in self.imus.values():
            for times in (imu.rate_times, imu.accel_times):
                while times and times[0] < horizon:
                    times.popleft()

    def render(self, now: float, header: str, health: dict[str, int] | None = None) -> list[str]:
        """The table as lines (no escapes). `health`: DriveBus counters, when live."""
        with self._lock:
            self._prune(now)
            lines = [header]
            lines.append(
                f"{'node':>4} {'state':<20} {'errors':<22} {'pos rev':>10} {'vel rev/s':>10} "
                f"{'torque tgt/est Nm':>18} {'Vbus V':>7} {'hb age':>7} {'hb/s':>5} "
                f"{'enc/s':>6} {'rtr/s':>5}"
            )
            if not self.axes:
                lines.append("  (no drive seen: no heartbeat yet)")
            for node in sorted(self.axes):
                lines.extend(self._axis_lines(self.axes[node], now))
            for sa in sorted(self.imus):
                lines.append(self._imu_line(self.imus[sa], now))
            fps = _rate([f[0] for f in self._frames], now)
            # Load: bits per second at the measured frame rate, with the mean frame length.
            n = len(self._frames)
            exact = fps * sum(f[1] for f in self._frames) / n if n else 0.0
            worst = fps * sum(f[2] for f in self._frames) / n if n else 0.0
            lines.append(
                f"bus: {fps:7.1f} frames/s  load {100 * exact / self.bitrate:5.1f} % "
                f"(worst-case stuffing {100 * worst / self.bitrate:5.1f} %) of "
                f"{self.bitrate} bit/s  total {self.total_frames} frames"
            )
            counts = dict(self.kinds)
            if health is not None:
                counts.update({k: health.get(k, 0) for k, _ in _HEALTH_KEYS})
                # The bus's CANSimple codec counts the IMU's 29-bit frames as extended ids.
                counts["extended_id"] = max(0, counts["extended_id"] - self.imu_frames)
            errs = "  ".join(f"{label} {counts.get(k, 0)}" for k, label in _BUS_ERROR_KEYS)
            if self.tec_rec is not None:
                errs += f"  tec {self.tec_rec[0]} rec {self.tec_rec[1]}"
            lines.append(f"bus errors: {errs}")
            bad = "  ".join(f"{label} {counts.get(k, 0)}" for k, label in _BAD_FRAME_KEYS)
            lines.append(f"bad frames: {bad}")
            if health is not None:
                lines.append(
                    f"tx: {health.get('tx_sent', 0)} sent, {health.get('tx_failed', 0)} failed"
                )
            return lines

    @staticmethod
    def _axis_lines(view: AxisView, now: float) -> list[str]:
        hb = view.heartbeat
        state = state_name(hb.axis_state) if hb else "-"
        errors = errors_text(hb.axis_error) if hb else "-"
        pos = f"{view.encoder.pos:10.3f}" if view.encoder else f"{'-':>10}"
        vel = f"{view.encoder.vel:10.3f}" if view.encoder else f"{'-':>10}"
        if view.torques:
            torque = f"{view.torques.target:8.3f}/{view.torques.estimate:<8.3f}"
        else:
            torque = "-"
        vbus = f"{view.bus.voltage:7.2f}" if view.bus else f"{'-':>7}"
        age = f"{now - view.heartbeat_time:6.2f}s" if view.heartbeat_time is not None else "-"

        def rate(cmd: int) -> float:
            return _rate(view.rates.get(cmd, ()), now)

        rtr = sum(rate(c) for c in _POLLED)
        out = [
            f"{view.node:>4} {state:<20} {errors:<22} {pos} {vel} {torque:>18} {vbus} "
            f"{age:>7} {rate(Cmd.HEARTBEAT):5.1f} {rate(Cmd.GET_ENCODER_ESTIMATES):6.1f} "
            f"{rtr:5.1f}"
        ]
        if view.error is not None and (view.error.active_errors or view.error.disarm_reason):
            out.append(
                f"     active: {errors_text(view.error.active_errors)}  "
                f"disarm reason: {errors_text(view.error.disarm_reason)}"
            )
        return out

    @staticmethod
    def _imu_line(view: ImuView, now: float) -> str:
        def xyz(msg, unit) -> str:
            if msg is None:
                return "-"
            return "/".join("n/a" if math.isnan(v) else f"{unit(v):.2f}" for v in msg.values)

        age = f"{now - view.rate_time:6.2f}s" if view.rate_time is not None else "-"
        return (
            f" imu {view.source_address:<3d} rate x/y/z {xyz(view.rate, math.degrees)} deg/s  "
            f"accel x/y/z {xyz(view.accel, float)} m/s^2  age {age}  "
            f"ARI/s {_rate(view.rate_times, now):5.1f}  ACCS/s {_rate(view.accel_times, now):5.1f}"
        )


def _rate(times, now: float) -> float:
    """Frames per second from the receive times in the window: intervals over the time they
    span, or over the time since the last frame once that is longer (a stream that stops
    decays to 0 instead of showing its old rate)."""
    n = len(times)
    if n < 2:
        return 0.0
    span = max(times[-1] - times[0], now - times[-1])
    return (n - 1) / span if span > 0 else 0.0


@contextmanager
def _quiet_bus_log() -> Iterator[None]:
    """The bus logs malformed frames as warnings; the table counts them instead."""
    logger = logging.getLogger("diffbot_hw.bus")
    old = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(old)


class _Keys:
    """Non-blocking single-key input from a terminal (cbreak), or nothing if not a tty."""

    def __init__(self, stream: TextIO) -> None:
        self.fd: int | None = None
        self._saved = None
        try:
            fd = stream.fileno()
        except (AttributeError, OSError, ValueError):
            return
        if not os.isatty(fd):
            return
        import termios
        import tty

        self.fd = fd
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)

    def wait(self, timeout: float) -> str:
        """Keys typed within `timeout` seconds ('' if none)."""
        if self.fd is None:
            time.sleep(timeout)
            return ""
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return ""
        try:
            return os.read(self.fd, 64).decode(errors="replace")
        except OSError:
            return ""

    def restore(self) -> None:
        if self.fd is not None and self._saved is not None:
            import termios

            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)


def run(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """live table per axis and bus totals (q or Ctrl-C quits)

    A table per axis (state, errors by name, position, velocity, torque target/estimate,
    bus voltage, heartbeat age, message rates) and bus totals (frames/s, bus load, error
    counters), refreshed in place. Listen-only unless --poll, which sends Get_Torques,
    Get_Bus_Voltage_Current and Get_Error RTRs. When stdout is not a terminal it prints
    one plain table, as with --once.
    """
    bitrate = reference_bitrate(args)
    codec = CanSimpleCodec()
    model = MonitorModel(bitrate)
    if args.log:
        last = None
        for frame in iter_log_sorted(args.log):
            last = frame.timestamp or 0.0
            model.add(frame, codec.decode(frame), last)
        if last is None:
            raise ToolError(f"no frames in {args.log}")
        for line in model.render(last, f"diffbot-can monitor  {args.log} (at its end)"):
            out.write(line + "\n")
        if not model.nodes():
            raise ToolError(f"no drive (heartbeat) in {args.log}")
        return 0
    duration = args.duration if args.duration is not None else (1.0 if args.once else None)
    where = f"{args.interface}:{args.channel}"
    bus = open_bus_from_args(args)
    drive_bus = DriveBus(bus, codec, name=where)
    drive_bus.add_frame_listener(model.add)
    with _quiet_bus_log(), drive_bus:
        if args.once or not _is_tty(out):
            status = _plain(args, drive_bus, model, where, duration, out)
        else:
            status = _interactive(args, drive_bus, model, where, duration, out)
    return status


def _columns(out: TextIO) -> int:
    """Terminal width (0 when unknown, e.g. a pty nobody sized)."""
    try:
        return os.get_terminal_size(out.fileno()).columns
    except (AttributeError, OSError, ValueError):
        return 0


def _is_tty(out: TextIO) -> bool:
    try:
        return os.isatty(out.fileno())
    except (AttributeError, OSError, ValueError):
        return False


def _poller(args: argparse.Namespace, drive_bus: DriveBus, model: MonitorModel):
    def poll() -> None:
        for node in model.nodes():
            for cmd in _POLLED:
                drive_bus.request(node, cmd)

    return every(args.poll, poll)


def _header(where: str, t: float, hint: str) -> str:
    return f"diffbot-can monitor  {where}  t={t:6.1f} s  {hint}"


def _plain(args, drive_bus, model, where, duration, out: TextIO) -> int:
    """No terminal or --once: gather, then print one table (or one per --duration end)."""
    tick = _poller(args, drive_bus, model)
    start = time.monotonic()
    end = start + (duration if duration is not None else 1.0)
    try:
        while (now := time.monotonic()) < end:
            tick(now)
            time.sleep(min(0.02, max(0.0, end - now)))
    except KeyboardInterrupt:
        pass
    now = time.monotonic()
    lines = model.render(now, _header(where, now - start, ""), drive_bus.counters())
    out.write("\n".join(lines) + "\n")
    out.flush()
    if not model.nodes():
        raise ToolError(f"no drive answered on {where} (no heartbeat seen)")
    return 0


def _interactive(args, drive_bus, model, where, duration, out: TextIO) -> int:
    keys = _Keys(sys.stdin)
    tick = _poller(args, drive_bus, model)
    refresh = 1.0 / max(0.5, min(args.refresh, 50.0))
    start = time.monotonic()
    quit_by = "duration"
    try:
        # Alternate screen and hidden cursor, restored whatever happens.
        out.write("\x1b[?1049h\x1b[?25l\x1b[H\x1b[2J")
        next_draw = start
        while True:
            now = time.monotonic()
            if duration is not None and now - start >= duration:
                break
            tick(now)
            if now >= next_draw:
                lines = model.render(
                    now, _header(where, now - start, "(q quits)"), drive_bus.counters()
                )
                # Wrapped lines would scroll the table: cut them to the terminal's width.
                width = _columns(out)
                if width:
                    lines = [line[:width] for line in lines]
                out.write("\x1b[H" + "".join(line + "\x1b[K\n" for line in lines) + "\x1b[J")
                out.flush()
                next_draw = now + refresh
            typed = keys.wait(min(0.05, max(0.0, next_draw - time.monotonic())))
            if any(c in typed for c in "qQ\x03\x04"):
                quit_by = "key"
                break
    except KeyboardInterrupt:
        quit_by = "interrupt"
    finally:
        keys.restore()
        out.write("\x1b[?25h\x1b[?1049l")
        out.flush()
    now = time.monotonic()
    # Leave the last table on the normal screen so that it can be read after quitting.
    lines = model.render(
        now, _header(where, now - start, f"(ended: {quit_by})"), drive_bus.counters()
    )
    out.write("\n".join(lines) + "\n")
    out.flush()
    if not model.nodes():
        raise ToolError(f"no drive answered on {where} (no heartbeat seen)")
    return 0
