"""Where the tools' frames come from: a live bus opened through diffbot_hw, or a recorded log.

Every command shares the same bus options (--interface/--channel/--bitrate/--bus-arg) and,
where it makes sense, --log FILE (anything python-can's LogReader reads: .log candump,
.asc, .blf, ...). Failures to open either become a ToolError with a one-line message.
"""

from __future__ import annotations

import argparse
import ast
import heapq
import inspect
import os
import textwrap
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import can

from diffbot_hw.bus import BusConfig, BusOpenError, open_bus

__all__ = [
    "DEFAULT_BITRATE",
    "HelpFormatter",
    "ToolError",
    "add_bus_args",
    "add_listen_arg",
    "add_log_arg",
    "add_tool_parser",
    "command_parser",
    "bus_config_from_args",
    "every",
    "finalize_bus_args",
    "iter_live",
    "iter_log",
    "iter_log_sorted",
    "open_bus_from_args",
    "reference_bitrate",
    "opened_bus",
]

DEFAULT_BITRATE = 1_000_000


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Wraps the prose of descriptions and epilogs; keeps indented example lines as typed."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        lines = []
        for line in text.splitlines():
            if not line or line.startswith(" "):
                lines.append(indent + line)
            else:
                lines.append(
                    textwrap.fill(line, width, initial_indent=indent, subsequent_indent=indent)
                )
        return "\n".join(lines)


class ToolError(Exception):
    """A failure the tool reports as one line and a non-zero exit status."""

    def __init__(self, message: str, status: int = 1) -> None:
        super().__init__(message)
        self.status = status


def _parse_kv(text: str) -> tuple[str, object]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    try:
        parsed: object = ast.literal_eval(value)
    except (ValueError, SyntaxError):
        parsed = value
    return key.strip(), parsed


def _positive_int(text: str) -> int:
    # 0 used to fall through to the default (1 Mbit/s) silently: refuse it at parse time.
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive bitrate [bit/s], got {value}")
    return value


def _env_int(name: str) -> int | None:
    value = os.environ.get(name)
    if not value:
        return None
    try:
        number = int(value)
    except ValueError:
        raise ToolError(f"${name} must be an integer, got {value!r}", status=2) from None
    if number <= 0:
        raise ToolError(f"${name} must be a positive bitrate [bit/s], got {number}", status=2)
    return number


def reference_bitrate(args: argparse.Namespace) -> int:
    """The bitrate bus-load figures are relative to (DEFAULT_BITRATE only when none is set;
    an explicit 0 or negative is an error, never the default)."""
    if args.bitrate is None:
        return DEFAULT_BITRATE
    if args.bitrate <= 0:
        raise ToolError(f"--bitrate must be positive, got {args.bitrate}", status=2)
    return args.bitrate


def add_bus_args(parser: argparse.ArgumentParser) -> None:
    """The python-can bus options every live command takes.

    Precedence: the option on the command line, then the [bus] section of --config (the
    daemon's TOML), then $DIFFBOT_CAN_INTERFACE / $DIFFBOT_CAN_CHANNEL /
    $DIFFBOT_CAN_BITRATE, then socketcan can0. See finalize_bus_args.
    """
    g = parser.add_argument_group("bus")
    g.add_argument(
        "-i",
        "--interface",
        help="python-can interface: socketcan, virtual, remote, ... "
        "(default: --config's [bus], $DIFFBOT_CAN_INTERFACE, socketcan)",
    )
    g.add_argument(
        "-c",
        "--channel",
        help="channel: can0, vcan0, a virtual channel name, ws://127.0.0.1:54701/ for remote "
        "(default: --config's [bus], $DIFFBOT_CAN_CHANNEL, can0)",
    )
    g.add_argument(
        "-b",
        "--bitrate",
        type=_positive_int,
        help="nominal bitrate [bit/s] passed to the interface (socketcan takes it from "
        "`ip link`) and the reference for bus load (default: --config's [bus], "
        f"$DIFFBOT_CAN_BITRATE, else {DEFAULT_BITRATE} for load figures)",
    )
    g.add_argument(
        "--bus-arg",
        action="append",
        type=_parse_kv,
        default=[],
        metavar="KEY=VALUE",
        help="extra keyword argument for the python-can bus (repeatable)",
    )
    g.add_argument(
        "--config",
        metavar="TOML",
        help="take the bus (and, for send, the axes) from a diffbotd config file",
    )


def finalize_bus_args(args: argparse.Namespace) -> None:
    """Fill interface/channel/bitrate/bus_arg by precedence; args.daemon_config is the
    parsed --config (or None). ToolError (status 2) for a config that cannot be used."""
    if not hasattr(args, "interface"):
        return
    cfg = None
    if getattr(args, "config", None):
        from diffbot_hw.config import load_config
        from diffbot_hw.settings import ConfigError

        try:
            cfg = load_config(args.config)
        except ConfigError as exc:
            raise ToolError(str(exc), status=2) from None
        except OSError as exc:
            raise ToolError(f"cannot read config {args.config}: {exc}", status=2) from None
    args.daemon_config = cfg
    bus = cfg.bus if cfg is not None else None
    env = os.environ
    args.interface = (
        args.interface
        or (bus.interface if bus else None)
        or env.get("DIFFBOT_CAN_INTERFACE")
        or "socketcan"
    )
    args.channel = (
        args.channel or (bus.channel if bus else None) or env.get("DIFFBOT_CAN_CHANNEL") or "can0"
    )
    if args.bitrate is None:
        args.bitrate = (bus.bitrate if bus else None) or _env_int("DIFFBOT_CAN_BITRATE")
    if bus is not None and bus.kwargs:
        args.bus_arg = [*bus.kwargs.items(), *args.bus_arg]


def add_log_arg(parser: argparse.ArgumentParser, *, required: bool = False) -> None:
    parser.add_argument(
        "--log",
        metavar="FILE",
        required=required,
        help="read a recorded log (.log candump, .asc, .blf, .mcap, ...) instead of the live bus",
    )


def add_listen_arg(parser: argparse.ArgumentParser, default: float) -> None:
    """``--duration``: how long a command that reports over a window listens to the live
    bus [s] (busload, latency; a log is read to its end)."""
    parser.add_argument(
        "--duration",
        type=float,
        default=default,
        help=f"live: listen this long [s] (default {default:g})",
    )


def command_parser(
    sub: argparse._SubParsersAction,
    name: str,
    help: str,  # noqa: A002 - argparse's own name for it
    description: str,
    examples: str,
) -> argparse.ArgumentParser:
    """A subparser whose help shows ``examples`` as its epilog, laid out by
    :class:`HelpFormatter`: every ``diffbot-can`` command and ``send`` action."""
    return sub.add_parser(
        name, help=help, description=description, epilog=examples, formatter_class=HelpFormatter
    )


def add_tool_parser(
    sub: argparse._SubParsersAction,
    name: str,
    run: Callable[[argparse.Namespace], int],
    *,
    examples: str,
    log: bool = True,
) -> argparse.ArgumentParser:
    """One ``diffbot-can`` command's subparser. ``run(args)`` is what the command does and
    its docstring is the command's help: the summary line is the one-line ``help``, the
    paragraphs after it the ``description``. ``examples`` is the epilog (shown by
    :class:`HelpFormatter`); the bus options of :func:`add_bus_args` and, with ``log``,
    ``--log FILE`` are added. The caller adds the command's own options to what this
    returns."""
    summary, _, body = inspect.cleandoc(run.__doc__ or "").partition("\n\n")
    if not summary:
        raise ValueError(f"diffbot-can {name}: {run.__qualname__} has no docstring to show")
    # One line a paragraph: HelpFormatter fills each line to the terminal's width.
    description = "\n".join(" ".join(par.split()) for par in body.split("\n\n"))
    p = command_parser(sub, name, summary, description, examples)
    add_bus_args(p)
    if log:
        add_log_arg(p)
    p.set_defaults(run=run)
    return p


def every(hz: float | None, action: Callable[[], None]) -> Callable[[float], None]:
    """A callback of a monotonic time ``now`` [s] that runs ``action`` at ``hz`` at most
    (the first call runs it at once); ``hz`` None or <= 0: never. For the RTR probes and
    polls the tools send from their receive loops' idle moments."""
    period = 1.0 / hz if hz is not None and hz > 0 else None
    next_at = time.monotonic()

    def tick(now: float) -> None:
        nonlocal next_at
        if period is None or now < next_at:
            return
        next_at = now + period
        action()

    return tick


def bus_config_from_args(args: argparse.Namespace):
    """diffbot_hw's BusConfig for the parsed bus options."""
    return BusConfig(
        interface=args.interface,
        channel=args.channel,
        bitrate=args.bitrate,
        kwargs=dict(args.bus_arg),
    )


def open_bus_from_args(args: argparse.Namespace) -> can.BusABC:
    """Open the bus named by the options through diffbot_hw.bus; ToolError on failure."""
    try:
        config = bus_config_from_args(args)
    except (ValueError, TypeError) as exc:
        raise ToolError(f"bad bus configuration: {exc}") from None
    try:
        return open_bus(config)
    except BusOpenError as exc:
        raise ToolError(f"cannot open bus: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - any driver failure is reported in one line
        raise ToolError(
            f"cannot open bus {args.interface}:{args.channel}: {type(exc).__name__}: {exc}"
        ) from None


@contextmanager
def opened_bus(args: argparse.Namespace) -> Iterator[can.BusABC]:
    bus = open_bus_from_args(args)
    try:
        yield bus
    finally:
        try:
            bus.shutdown()
        except Exception:  # noqa: BLE001 - shutting down a broken bus must not mask the cause
            # python-can-remote's shutdown raises on a socket the server already closed,
            # before python-can marks the bus shut down; its __del__ would then retry and
            # print a traceback at exit. The link is gone: mark it.
            bus._is_shutdown = True


_CAN_ERR_FLAG = 0x20000000


def iter_log(path: str) -> Iterator[can.Message]:
    """Frames of a recorded log, in file order, with their recorded timestamps.

    python-can's LogReader reads every format but MCAP, which
    :func:`diffbot_hw.mcap_log.read_frames` reads (the raw CAN channels of a daemon's run
    or of ``diffbot-can record x.mcap``). For candump logs (.log) it keeps an error
    frame's class and data only when the bus-error bit is set, and reads any other error
    frame as an extended data frame; the candump line itself says which it was, so those
    frames are rebuilt from it (the reader yields one frame per non-empty line).
    """
    if not os.path.exists(path):
        raise ToolError(f"log file not found: {path}")
    if path.lower().endswith(".mcap"):
        yield from _iter_mcap(path)
        return
    try:
        reader = can.LogReader(path)
    except Exception as exc:  # noqa: BLE001
        raise ToolError(f"cannot read log {path}: {exc}") from None
    try:
        if path.lower().endswith(".log"):
            with open(path, encoding="utf-8", errors="replace") as text:
                lines = (line for line in text if line.strip())
                for frame in reader:
                    yield _candump_error_frame(frame, next(lines, ""))
        else:
            yield from reader
    except ToolError:
        raise
    except Exception as exc:  # noqa: BLE001 - a corrupt line ends the log with a message
        raise ToolError(f"cannot read log {path}: {type(exc).__name__}: {exc}") from None
    finally:
        reader.stop()


def _iter_mcap(path: str) -> Iterator[can.Message]:
    from diffbot_hw.mcap_log import read_frames

    try:
        yield from read_frames(path)
    except (ValueError, KeyError, TypeError) as exc:
        raise ToolError(f"cannot read log {path}: {exc}") from None


def _candump_error_frame(frame: can.Message, line: str) -> can.Message:
    """`frame` as python-can read it, or the error frame its candump line describes."""
    parts = line.split()
    if len(parts) < 3 or "#" not in parts[2]:
        return frame
    ident, data = parts[2].split("#", 1)
    if len(ident) != 8:
        return frame
    try:
        can_id = int(ident, 16)
        payload = bytes.fromhex(data)
    except ValueError:
        return frame
    if not can_id & _CAN_ERR_FLAG:
        return frame
    return can.Message(
        timestamp=frame.timestamp,
        is_error_frame=True,
        arbitration_id=can_id & 0x1FFFFFFF,
        data=payload,
        dlc=len(payload),
        channel=frame.channel,
    )


def iter_log_sorted(path: str, horizon: float = 1.0) -> Iterator[can.Message]:
    """Frames of a log in timestamp order.

    A log written by several threads (a daemon logging what it receives and what it
    sends) may hold frames slightly out of order; interval statistics need them sorted.
    Frames are held back until one more than `horizon` seconds newer has been read, so
    memory stays bounded; disorder beyond the horizon is passed on as it is.
    """
    heap: list[tuple[float, int, can.Message]] = []
    seq = 0
    for frame in iter_log(path):
        ts = frame.timestamp or 0.0
        heapq.heappush(heap, (ts, seq, frame))
        seq += 1
        while heap and heap[0][0] < ts - horizon:
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


def iter_live(
    bus: can.BusABC,
    duration: float | None,
    *,
    poll: float = 0.05,
    on_idle: Callable[[float], None] | None = None,
) -> Iterator[can.Message]:
    """Frames received from `bus` for `duration` seconds (None: until interrupted).

    `on_idle(now)` is called about every `poll` seconds, also between frames, so that
    periodic work (refreshing a display, sending RTRs) goes on when the bus is quiet.
    """
    start = time.monotonic()
    end = None if duration is None else start + duration
    next_idle = start + poll
    while True:
        now = time.monotonic()
        if end is not None and now >= end:
            return
        timeout = poll if end is None else max(0.0, min(poll, end - now))
        frame = bus.recv(timeout=timeout)
        if frame is not None:
            yield frame
        if on_idle is not None:
            now = time.monotonic()
            if now >= next_idle:
                next_idle = now + poll
                on_idle(now)
