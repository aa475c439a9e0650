"""Raw CAN log of a run through python-can's writers (every format `can.Logger` can write).

Frames seen on the receive path and frames the daemon sends are queued from their threads
and written by a background thread, so file I/O never runs inside the reader thread or the
control cycle. Sent frames are marked ``is_rx = False`` so that the log shows both
directions.

Time base. Every frame, received or sent, is stamped when it is queued with the run's
clock (``clock``, wall time by default; in lockstep the caller passes the simulated time,
so the log shows the drives' 10 ms encoder period, not the compressed wall time). The stamp
and the append happen under one lock and a stamp never goes below the previous one, so the
file is in time order and monotonic although two threads write into it.

Channel. Frames are written with the bus's real channel name (``channel``): candump-style
text formats keep the name ("can0", "sim"); formats that store a channel number (.asc,
.blf, .trc, .mf4) get the name's number when it has a small one ("can1" → 1) and the
writer's default otherwise.

Formats. :func:`log_formats` lists what python-can can write in this environment
(`can.Logger`'s suffix registry, its plug-ins, and the ``.gz`` compressed text formats);
:func:`check_log_path` refuses anything else with an error naming the config key, so a bad
suffix stops a run at config time rather than when the log is opened.
"""

from __future__ import annotations

import functools
import pathlib
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import can.util
from can.io import logger as can_logger

from diffbot_hw.background import BackgroundWriter
from diffbot_hw.protocol.codec import Cmd, Decoded, split_id
from diffbot_hw.settings import ConfigError

__all__ = [
    "CanLogWriter",
    "FeedbackClock",
    "SettableClock",
    "check_log_path",
    "log_channel",
    "log_formats",
    "open_log_writer",
]

# Writers that store a numbered channel (a name would overflow or be dropped).
_NUMBERED_CHANNEL = frozenset({".asc", ".blf", ".trc", ".mf4"})
# python-can refuses to gzip these (can.io.logger._compress).
_NO_GZIP = frozenset({".blf", ".db"})


@functools.cache
def _writers() -> dict[str, type]:
    """python-can's suffix → writer registry, with installed plug-ins (as can.Logger sees it).
    Cached: reading the entry points scans every installed distribution."""
    can_logger._update_writer_plugins()
    return dict(can_logger.MESSAGE_WRITERS)


def _unavailable(suffix: str) -> str | None:
    """Why python-can cannot write `suffix` here (a missing optional dependency), or None."""
    if suffix == ".mf4":
        from can.io import mf4

        if getattr(mf4, "asammdf", None) is None:
            return "needs the optional package asammdf"
    return None


def log_formats() -> tuple[str, ...]:
    """Log file suffixes python-can can write here, e.g. ('.asc', '.blf', ..., '.log.gz')."""
    plain = sorted(s for s in _writers() if _unavailable(s) is None)
    gz = [f"{s}.gz" for s in plain if s not in _NO_GZIP]
    return tuple(plain + gz)


def _format_of(path: str | Path) -> str:
    """The suffix can.Logger selects the writer by: '.log', or '.log.gz' when compressed."""
    p = pathlib.PurePath(path)
    suffix = p.suffix.lower()
    if suffix == ".gz":
        suffixes = p.suffixes
        inner = suffixes[-2].lower() if len(suffixes) >= 2 else ""
        # can.Logger takes exactly two suffixes for a compressed file
        return f"{inner}.gz" if len(suffixes) == 2 else "".join(suffixes).lower()
    return suffix


def check_log_path(path: str | Path, key: str | None = "telemetry.can_log") -> None:
    """Raise ConfigError naming the config `key` unless python-can can write a log to
    `path` (key None: the message names the file only).

    An empty path means "no log" and passes. Only the format is checked (the file is not
    created): call this where the config is validated.
    """
    if str(path) == "":
        return
    fmt = _format_of(path)
    if fmt in log_formats():
        return
    why = _unavailable(fmt)
    detail = f"format {fmt!r} {why}" if why else f"unknown CAN log format {fmt or '(none)'!r}"
    what = f"config key '{key}' = {str(path)!r}" if key else f"CAN log {str(path)!r}"
    raise ConfigError(f"{what}: {detail}; python-can writes {', '.join(log_formats())}")


def log_channel(channel: object, path: str | Path) -> object:
    """The channel to store with each frame for the format of `path` (see module doc)."""
    if channel is None or channel == "":
        return None
    inner = _format_of(path).removesuffix(".gz")
    if inner not in _NUMBERED_CHANNEL:
        return "_".join(str(channel).split())  # one token: candump lines split on blanks
    number = can.util.channel2int(channel)
    return number if number is not None and 0 <= number < 256 else None


def open_log_writer(path: str | Path, channel: object = None) -> can.io.generic.MessageWriter:
    """can.Logger for `path` after :func:`check_log_path` (ConfigError for a bad suffix)."""
    check_log_path(path, key=None)
    kwargs = {}
    if channel is not None and _format_of(path).removesuffix(".gz") == ".log":
        kwargs["channel"] = str(channel)  # the default candump writes when a frame has none
    return can.Logger(str(path), **kwargs)


class SettableClock:
    """A clock that reads what it was last set to: the run's simulated time in lockstep
    (the loop sets it once per cycle; readers from any thread get the latest value)."""

    def __init__(self, t: float = 0.0) -> None:
        self._t = float(t)

    def set(self, t: float) -> None:
        self._t = float(t)

    def __call__(self) -> float:
        return self._t


class FeedbackClock:
    """Time read off the drives' cyclic feedback: `period` seconds per encoder-estimate
    frame of one node (the first node heard unless `node_id` is given), 0 at the first.

    In lockstep the plant sends those frames on its simulated 10 ms grid, so this is the
    simulated time, for a process (a recorder, the daemon) that has no other view of it;
    in real time it is the drive's own clock, good to the drive's period jitter. Feed it
    every received frame with :meth:`observe` (or add :meth:`on_rx` as a frame listener
    before the log's)."""

    def __init__(self, period: float = 0.01, node_id: int | None = None) -> None:
        if not period > 0.0:
            raise ValueError(f"feedback period must be positive, got {period!r}")
        self.period = float(period)
        self.node_id = node_id
        self._ticks = -1

    def observe(self, frame: can.Message) -> None:
        if frame.is_remote_frame or frame.is_error_frame or frame.is_extended_id:
            return
        node, cmd = split_id(frame.arbitration_id)
        if cmd != Cmd.GET_ENCODER_ESTIMATES:
            return
        if self.node_id is None:
            self.node_id = node
        if node == self.node_id:
            self._ticks += 1

    def on_rx(self, frame: can.Message, _decoded: Decoded, _t: float) -> None:
        self.observe(frame)

    def __call__(self) -> float:
        return max(self._ticks, 0) * self.period


class CanLogWriter(BackgroundWriter):
    """Background writer of every frame received and sent on one DriveBus.

    path: the log file, format by suffix (:func:`log_formats`); clock: the run's time base
    [s] (``time.time`` unless given; simulated time in lockstep); tx_clock: the same time
    base's stamp for a sent frame where it differs from a received one's (the daemon's
    ``mcap_log.RunClock.tx_time``: a send also marks the answers that follow it), else
    ``clock``; channel: the bus's channel name as configured (e.g. "can0"), written with
    every frame.
    """

    def __init__(
        self,
        path: str | Path,
        flush_interval: float = 0.2,
        *,
        clock: Callable[[], float] | None = None,
        tx_clock: Callable[[], float] | None = None,
        channel: object = None,
    ) -> None:
        super().__init__("can-log", flush_interval)
        self.path = Path(path)
        check_log_path(self.path, key=None)
        self.clock: Callable[[], float] = clock or time.time
        self.tx_clock: Callable[[], float] = tx_clock or self.clock
        self.channel = log_channel(channel, self.path)
        self._frame_channels: dict[object, object] = {}
        self._order = threading.Lock()
        self._last = -float("inf")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = open_log_writer(self.path, channel)
        self.start()

    @property
    def frames(self) -> int:
        return self.written

    # Listener signatures match DriveBus.add_frame_listener / add_send_listener.
    def on_rx(self, frame: can.Message, _decoded: Decoded, _t: float) -> None:
        self._queue_frame(frame, True)

    def on_tx(self, frame: can.Message) -> None:
        self._queue_frame(frame, False)

    def _channel_of(self, frame: can.Message) -> object:
        if self.channel is not None:
            return self.channel
        # No configured name: the frame's own, mapped for the format once per name.
        raw = frame.channel
        try:
            return self._frame_channels[raw]
        except KeyError:
            out = self._frame_channels[raw] = log_channel(raw, self.path)
            return out
        except TypeError:  # an unhashable channel object
            return log_channel(raw, self.path)

    def _queue_frame(self, frame: can.Message, is_rx: bool) -> None:
        # A copy: the frame object is shared with the bus's other listeners.
        copy = can.Message(
            arbitration_id=frame.arbitration_id,
            is_extended_id=frame.is_extended_id,
            is_remote_frame=frame.is_remote_frame,
            is_error_frame=frame.is_error_frame,
            dlc=frame.dlc,
            data=None if frame.is_remote_frame else frame.data,
            is_rx=is_rx,
            channel=self._channel_of(frame),
            check=False,
        )
        with self._order:
            t = self.clock() if is_rx else self.tx_clock()
            if t < self._last:
                t = self._last
            self._last = t
            copy.timestamp = t
            self.put(copy)

    def write(self, frame: can.Message) -> None:
        self._writer.on_message_received(frame)

    def close_sink(self) -> None:
        self._writer.stop()
