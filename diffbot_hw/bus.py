"""Opening a CAN bus the python-can way, and the one receive path that feeds the axes.

`open_bus(BusConfig(...))` opens socketcan (robot: can0, development: vcan0), virtual
(in-process tests) or remote (python-can-remote websocket bridge, e.g. channel
"ws://127.0.0.1:54701/"). `DriveBus` owns that bus, one reader thread, the CANSimple
codec and the routing table node id → handler. Everything the receive path meets that is
not a well-formed frame for a registered node is classified, counted and reported as a
`BusEvent`; nothing raises out of it. `DriveBus.send` never raises either: it returns
whether the frame went out, and failures become events with counters.

The remote client ignores `set_filters`, so routing by node id happens here for every
interface alike.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import logging
import os
import queue
import random
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from enum import Enum
from typing import Any

import can
import can.interfaces

from diffbot_hw.protocol.codec import CanSimpleCodec, Cmd, Decoded, FrameKind
from diffbot_hw.settings import spec

__all__ = [
    "BUS_INTERFACES",
    "BusConfig",
    "BusEvent",
    "BusEventKind",
    "BusOpenError",
    "DriveBus",
    "FrameHandler",
    "RemoteServerHandle",
    "open_bus",
    "remote_server",
    "serve_hub",
    "serve_remote",
    "BridgeHub",
    "HUB_INTERFACE",
]

log = logging.getLogger(__name__)

#: The interfaces a config file may name (any python-can interface works in code).
BUS_INTERFACES = ("socketcan", "virtual", "remote")

#: Upper bound of BusConfig.spin_us: a spin is for hand-offs of a lockstep cycle (~1 ms).
MAX_SPIN_US = 20_000


@dataclass(frozen=True)
class BusConfig:
    """A bus in python-can's terms; also the config file's ``[bus]`` section.

    interface: "socketcan" | "virtual" | "remote" (in code any python-can interface name is
        passed on; a config file is held to BUS_INTERFACES).
    channel: "can0", "vcan0", a virtual channel name, or "ws://127.0.0.1:54701/" for remote.
    bitrate: bits/s, or None to leave it to the interface (socketcan and virtual ignore it;
        the bitrate of a SocketCAN link is set with `ip link`).
    kwargs: further keyword arguments for `can.Bus` (e.g. receive_own_messages).
    """

    interface: str = spec("socketcan", choices=BUS_INTERFACES, doc="python-can interface")
    channel: str = spec("can0", doc="can0 / vcan0, a virtual channel name, or ws://127.0.0.1:PORT/")
    bitrate: int | None = spec(None, gt=0, doc="bit/s; socketcan takes it from `ip link`")
    kwargs: dict[str, Any] = spec(default_factory=dict, doc="further can.Bus keyword arguments")
    spin_us: int = spec(
        0,
        min=0,
        max=MAX_SPIN_US,
        doc="remote: busy-poll the socket up to this many us before blocking (lockstep "
        "against a simulator; burns a core, 0 = off)",
    )

    def describe(self) -> str:
        rate = f" at {self.bitrate} bit/s" if self.bitrate else ""
        return f"interface={self.interface!r} channel={self.channel!r}{rate}"


class BusOpenError(OSError):
    """A bus that could not be opened; the message names interface, channel and cause."""

    def __init__(self, config: BusConfig, cause: BaseException | str) -> None:
        self.config = config
        self.cause = cause
        why = cause if isinstance(cause, str) else f"{type(cause).__name__}: {cause}"
        super().__init__(f"cannot open CAN bus {config.describe()}: {why}")


def open_bus(config: BusConfig) -> can.BusABC:
    """Open the python-can bus described by `config`, or raise BusOpenError."""
    kwargs = dict(config.kwargs)
    if config.bitrate is not None:
        kwargs["bitrate"] = config.bitrate
    if config.interface == "remote" and "://" not in config.channel:
        raise BusOpenError(config, "a remote channel is a URL like 'ws://127.0.0.1:54701/'")
    try:
        bus = can.Bus(interface=config.interface, channel=config.channel, **kwargs)
    except Exception as exc:  # python-can raises many types (OSError, CanError, ImportError..)
        raise BusOpenError(config, exc) from exc
    sock = getattr(bus, "socket", None)
    if config.interface == "remote" and sock is not None:
        # The client leaves Nagle on: 8-byte frames would wait for ACKs (tens of ms).
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError as exc:
            log.warning("remote bus %s: cannot set TCP_NODELAY: %s", config.channel, exc)
        _buffer_reads(bus, config.spin_us)
    elif config.spin_us:
        # not a mistake worth a warning: robot-sim.toml's spin with its bus overridden
        log.debug("bus %s: spin_us applies to the remote interface only", config.describe())
    return bus


def _buffer_reads(bus: can.BusABC, spin_us: int = 0) -> None:
    """Make the remote client read its websocket through a buffer (_BufferedWebSocket)."""
    _buffer_websocket(getattr(getattr(bus, "remote_protocol", None), "_ws", None), spin_us)


def _buffer_websocket(ws: Any, spin_us: int = 0) -> None:
    """Turn a python-can-remote WebSocket into a _BufferedWebSocket. Safe while another
    thread reads it: the unbuffered reads take exactly a frame's bytes from the socket, so
    the buffer starts empty at whatever point the next read begins."""
    try:
        from can_remote.websocket import WebSocket
    except ImportError:
        return
    if type(ws) is WebSocket:
        ws._rbuf = bytearray()
        # A socket with a timeout polls before each recv: no spin there (none is set here).
        ws._spin = spin_us * 1e-6 if not ws.socket.gettimeout() else 0.0
        ws.__class__ = _buffered_websocket_class()


_BUFFERED_WS: type | None = None
_MSG_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)
_yield = getattr(os, "sched_yield", lambda: None)
_randbits = random.getrandbits
_from_bytes = int.from_bytes


def _buffered_websocket_class() -> type:
    """python-can-remote's client WebSocket, reading the socket in large chunks.

    Its own reader asks the socket for each frame's header, length and payload apart and
    selects before every frame: three or four system calls a CAN frame, where a cycle's
    feedback (several frames) arrives as one TCP segment (the plant sends it corked). This
    subclass keeps what one recv returned and serves the frames from it: the same bytes,
    the same frames, in order; select only when the buffer is empty.

    With a spin (BusConfig.spin_us) an empty buffer is first refilled by non-blocking
    reads, for up to that long, before the blocking select: on a VM whose idle vCPUs halt
    a blocking wake-up costs ~60 us median and ~300 us p99 (bench/handoff.py), a poll that
    finds the data ~5 us. Each poll is a system call, which releases the GIL, but a thread
    that spins still competes for the GIL with its process's other threads: spin only in
    the thread that computes next (the daemon's reader, where feedback-synced cycles run)
    or while the process has nothing else to compute. A spin that ran out halves the
    next one (to 1/16 at least); one that found data restores the full length.

    Sends: ``with ws.held():`` collects the websocket frames sent inside the block (from
    any thread, in the order of the calls) and writes them with one ``sendall`` at its
    end: a cycle's frames as one segment, as TCP_CORK gives, without the two setsockopt
    calls around it (each a system call; the uncork also pushes the segment). The same
    frames, byte for byte: python-can-remote's protocol is one CAN frame per websocket
    message either way. The client's masking and the server's unmasking of short frames
    XOR the payload as one integer instead of byte by byte (RFC 6455 5.3)."""
    global _BUFFERED_WS
    if _BUFFERED_WS is not None:
        return _BUFFERED_WS
    from can_remote.websocket import WebSocket, WebsocketClosed

    class _BufferedWebSocket(WebSocket):
        _rbuf: bytearray
        _spin: float  # seconds
        _held: bytearray | None = None  # inside held(): the frames not yet written

        def send_frame(self, opcode: int, data: bytes | bytearray = b"") -> None:
            n = len(data)
            if n > 125:  # extended lengths: python-can-remote's own framing
                return super().send_frame(opcode, data)
            if self.mask:
                key = _randbits(32).to_bytes(4, "big")
                frame = bytearray((opcode | 0x80, n | 0x80)) + key
                if n:
                    pad = (key * (n // 4 + 1))[:n]
                    frame += (_from_bytes(data, "big") ^ _from_bytes(pad, "big")).to_bytes(n, "big")
            else:
                frame = bytearray((opcode | 0x80, n)) + data
            with self._send_lock:
                if self.closed:
                    return None
                held = self._held
                if held is not None:
                    held += frame
                else:
                    self.socket.sendall(frame)
            return None

        @contextmanager
        def held(self) -> Iterator[None]:
            with self._send_lock:
                outer = self._held is None
                if outer:
                    self._held = bytearray()
            try:
                yield
            finally:
                if outer:
                    self._write_held()

        def _write_held(self) -> None:
            with self._send_lock:
                out, self._held = self._held, None
                if not out or self.closed:
                    return
                try:
                    self.socket.sendall(out)
                except OSError as exc:
                    # The sends inside the block had returned: what fails now is the
                    # link, reported by the next send (DriveBus: "remote link closed").
                    self.closed = True
                    where = self.url or "client"  # a server's end has no URL
                    log.warning("websocket %s: write failed, link closed: %s", where, exc)

        def read_frame(self) -> tuple[int, bytearray]:
            buf = self._rbuf
            if len(buf) >= 2 and buf[1] & 0x7F <= 125:
                n = buf[1] & 0x7F
                masked = buf[1] & 0x80
                end = 2 + (4 if masked else 0) + n
                if len(buf) >= end:
                    opcode = buf[0] & 0xF
                    if masked:
                        pad = (buf[2:6] * (n // 4 + 1))[:n]
                        data = bytearray(
                            (_from_bytes(buf[6:end], "big") ^ _from_bytes(pad, "big")).to_bytes(
                                n, "big"
                            )
                        )
                    else:
                        data = buf[2:end]
                    del buf[:end]
                    return opcode, data
            return super().read_frame()

        def wait(self, timeout: float | None = None) -> bool:
            if self._rbuf:
                return True
            spin = getattr(self, "_spin_now", self._spin)
            if spin <= 0 or (timeout is not None and timeout <= 0):
                return super().wait(timeout)
            start = time.perf_counter()
            end = start + (spin if timeout is None else min(spin, timeout))
            recv = self.socket.recv
            while True:
                try:
                    chunk = recv(65536, _MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    if time.perf_counter() < end:
                        # Free on an idle machine; on a loaded one the task that is to
                        # answer (the peer) may be waiting for this core.
                        _yield()
                        continue
                    break
                # b"": closed; the read that follows reports it
                self._rbuf += chunk
                self._spin_now = self._spin
                return True
            # The peer did not answer within the spin: on a loaded machine it is waiting
            # for the core this spin holds. Halve the next spin (down to 1/16), so that a
            # spin that does not pay stops burning the core; a spin that finds data
            # restores the full length.
            self._spin_now = max(spin * 0.5, self._spin / 16)
            if timeout is not None:
                timeout = max(0.0, timeout - (time.perf_counter() - start))
            return self._block(timeout)

        # A reader woken to spin (BridgeHub: the plant's feedback went out, the host's
        # commands follow within a cycle): a socket pair beside the socket, written by
        # the thread that sent, only while this reader blocks. Closed with the websocket
        # object (garbage collection), never under a select that may still use it.
        _wake: tuple[socket.socket, socket.socket] | None = None
        _blocked = False
        wakes = 0  # times a blocked read was woken to spin

        def _block(self, timeout: float | None) -> bool:
            wake = self._wake
            if wake is None:
                return super().wait(timeout)
            self._blocked = True
            try:
                ready = select.select([self.socket, wake[0]], [], [], timeout)[0]
            finally:
                self._blocked = False
            if wake[0] in ready:
                with contextlib.suppress(OSError):
                    wake[0].recv(64)
                if self.socket not in ready:
                    self.wakes += 1
                    self._spin_now = self._spin
                    return self.wait(timeout)  # spins for the answer, then blocks again
            return self.socket in ready

        def wake_to_spin(self) -> None:
            """Called after sending the peer what it answers: a reader blocked on this
            websocket wakes and spins for the answer, so that the peer's send finds it
            polling (no wake-up of a blocked thread charged to the peer's send). The
            sender pays the wake-up instead. A no-op unless enabled (BridgeHub, spin)."""
            if self._blocked and self._wake is not None:
                with contextlib.suppress(OSError):
                    self._wake[1].send(b"\0")

        def enable_wake(self) -> None:
            if self._wake is None and self._spin > 0:
                r, w = socket.socketpair()
                r.setblocking(False)
                w.setblocking(False)
                self._wake = (r, w)

        def _read_exactly(self, n: int) -> bytearray:
            buf = self._rbuf
            while len(buf) < n:
                chunk = self.socket.recv(65536)
                if not chunk:
                    raise WebsocketClosed(1006, "Socket closed unexpectedly")
                buf += chunk
            out = buf[:n]
            del buf[:n]
            return out

    _BUFFERED_WS = _BufferedWebSocket
    return _BUFFERED_WS


class BusEventKind(Enum):
    """What the receive or transmit path met."""

    # receive path: frames that are not well-formed frames for a registered node
    FOREIGN_NODE = "foreign_node"  # well-formed frame for a node nobody registered
    RTR = "rtr"  # a remote request seen on the bus (another host polling)
    UNKNOWN_CMD = "unknown_cmd"
    BAD_DLC = "bad_dlc"
    NON_FINITE = "non_finite"
    EXTENDED_ID = "extended_id"
    MALFORMED = "malformed"
    # bus health, from error frames where the interface gives them (SocketCAN)
    ERROR_FRAME = "error_frame"  # any error frame (also counted by class below)
    BUS_OFF = "bus_off"
    ERROR_PASSIVE = "error_passive"
    ERROR_WARNING = "error_warning"
    ERROR_ACTIVE = "error_active"  # controller back to error-active
    RESTARTED = "restarted"
    TX_TIMEOUT = "tx_timeout"
    NO_ACK = "no_ack"
    RX_OVERFLOW = "rx_overflow"
    # transmit and reader failures
    SEND_FAILED = "send_failed"
    TX_BUFFER_FULL = "tx_buffer_full"
    RECEIVE_FAILED = "receive_failed"
    HANDLER_FAILED = "handler_failed"


_RX_KIND = {
    FrameKind.RTR: BusEventKind.RTR,
    FrameKind.UNKNOWN_CMD: BusEventKind.UNKNOWN_CMD,
    FrameKind.BAD_DLC: BusEventKind.BAD_DLC,
    FrameKind.NON_FINITE: BusEventKind.NON_FINITE,
    FrameKind.EXTENDED_ID: BusEventKind.EXTENDED_ID,
    FrameKind.MALFORMED: BusEventKind.MALFORMED,
    FrameKind.ERROR_FRAME: BusEventKind.ERROR_FRAME,
}

# Linux <linux/can/error.h>: error class in the id, controller status in data[1].
_CAN_ERR_TX_TIMEOUT = 0x001
_CAN_ERR_CRTL = 0x004
_CAN_ERR_ACK = 0x020
_CAN_ERR_BUSOFF = 0x040
_CAN_ERR_RESTARTED = 0x100
_CRTL_RX_OVERFLOW = 0x01
_CRTL_TX_OVERFLOW = 0x02
_CRTL_WARNING = 0x04 | 0x08
_CRTL_PASSIVE = 0x10 | 0x20
_CRTL_ACTIVE = 0x40
# What each bit reports, in the order they are reported.
_ERROR_CLASSES = (
    (_CAN_ERR_BUSOFF, BusEventKind.BUS_OFF),
    (_CAN_ERR_RESTARTED, BusEventKind.RESTARTED),
    (_CAN_ERR_TX_TIMEOUT, BusEventKind.TX_TIMEOUT),
    (_CAN_ERR_ACK, BusEventKind.NO_ACK),
)
_CONTROLLER_STATES = (
    (_CRTL_PASSIVE, BusEventKind.ERROR_PASSIVE),
    (_CRTL_WARNING, BusEventKind.ERROR_WARNING),
    (_CRTL_ACTIVE, BusEventKind.ERROR_ACTIVE),
    (_CRTL_RX_OVERFLOW | _CRTL_TX_OVERFLOW, BusEventKind.RX_OVERFLOW),
)

# Kinds that may repeat at frame rate: logged once per (kind, node, cmd), always counted.
_LOG_ONCE = {
    BusEventKind.FOREIGN_NODE,
    BusEventKind.RTR,
    BusEventKind.UNKNOWN_CMD,
    BusEventKind.EXTENDED_ID,
}

_OK = FrameKind.OK
_EXTENDED = FrameKind.EXTENDED_ID
#: DriveBus.dispatch's shortcut for extended frames once the first was reported: the
#: count _report keeps and the key it logs once under (the CANSimple decode's ids, -1).
_EXTENDED_COUNT = BusEventKind.EXTENDED_ID.value
_EXTENDED_KEY = (BusEventKind.EXTENDED_ID, -1, -1)


@dataclass(frozen=True, slots=True)
class BusEvent:
    """One reported occurrence. time is time.monotonic(); node_id/cmd -1 where none."""

    kind: BusEventKind
    time: float
    node_id: int = -1
    cmd: int = -1
    detail: str = ""


class _RateLimitedLog:
    """WARNING lines for bus events, at most two per kind and interval: the first event of
    an interval as an example, then (when the interval is over) how many more followed.
    A burst of garbage frames costs a few lines, not one per frame."""

    def __init__(self, name: str, interval: float) -> None:
        self.name = name
        self.interval = interval
        self._lock = threading.Lock()
        # kind -> [interval start, suppressed count, example text]
        self._open: dict[BusEventKind, list[Any]] = {}

    def report(self, kind: BusEventKind, node_id: int, cmd: int, detail: str, now: float) -> None:
        example = f"node={node_id} cmd=0x{cmd & 0xFF:02x} {detail}".rstrip()
        with self._lock:
            window = self._open.get(kind)
            if window is not None and now - window[0] < self.interval:
                window[1] += 1
                return
            if window is not None:
                self._summary(kind, window, now)
            self._open[kind] = [now, 0, example]
        log.warning("%s: %s %s", self.name, kind.value, example)

    def _summary(self, kind: BusEventKind, window: list[Any], now: float) -> None:
        if window[1]:
            log.warning(
                "%s: %d more %s event(s) in %.1f s after the first (%s)",
                self.name,
                window[1],
                kind.value,
                min(now - window[0], self.interval),
                window[2],
            )

    def flush(self) -> None:
        with self._lock:
            windows, self._open = self._open, {}
        for kind, window in windows.items():
            self._summary(kind, window, window[0] + self.interval)


FrameHandler = Callable[[Decoded, float], None]
"""Called in the receive thread with the decoded frame and its local receive time
(time.monotonic()). It gets every frame for its node whose id is CANSimple: OK, NON_FINITE,
BAD_DLC, UNKNOWN_CMD, RTR (so that an axis can treat a corrupt frame of its own as a fault)."""


class DriveBus:
    """One CAN bus shared by the axes: reader thread, routing by node id, health counters.

    Use as a context manager, or call start() and close(). Handlers run in the reader thread
    and must be short; an exception in one becomes a HANDLER_FAILED event.
    """

    def __init__(
        self,
        bus: can.BusABC,
        codec: CanSimpleCodec | None = None,
        *,
        name: str = "",
        send_timeout: float = 0.01,
        event_log_size: int = 256,
        on_event: Callable[[BusEvent], None] | None = None,
        owns_bus: bool = True,
        poll_interval: float = 0.05,
        clock: Callable[[], float] = time.monotonic,
        log_interval: float = 5.0,
    ) -> None:
        self.bus = bus
        self._hold = _holder(bus)  # what corked() enters, resolved once (it runs every cycle)
        self._remote = hasattr(bus, "remote_protocol")  # python-can-remote's client
        self.codec = codec or CanSimpleCodec()
        self.name = name or str(getattr(bus, "channel_info", "") or type(bus).__name__)
        self.send_timeout = send_timeout
        self.on_event = on_event
        self._owns_bus = owns_bus
        self._poll = poll_interval
        self._clock = clock
        self._handlers: dict[int, FrameHandler] = {}
        # every frame's listeners; those of extended-id frames (also the extended_only ones)
        self._frame_listeners: tuple[Callable[[can.Message, Decoded, float], None], ...] = ()
        self._extended_listeners: tuple[Callable[[can.Message, Decoded, float], None], ...] = ()
        self._send_listeners: tuple[Callable[[can.Message], None], ...] = ()
        # Keys fixed up front so that snapshots never race a growing dict. The two counts
        # of every frame are plain attributes (an attribute's increment is a third of a
        # dict item's): frames received, frames routed to a handler.
        self._frames = 0
        self._routed = 0
        self._rx_counts: dict[str, int] = dict.fromkeys([k.value for k in BusEventKind], 0)
        self._sent = 0  # frames that went out (an attribute, as _frames: every frame's)
        self._tx_counts: dict[str, int] = {
            "failed": 0,
            BusEventKind.SEND_FAILED.value: 0,
            BusEventKind.TX_BUFFER_FULL.value: 0,
        }
        self._events: deque[BusEvent] = deque(maxlen=event_log_size)
        self._seen_once: set[tuple[BusEventKind, int, int]] = set()
        self._log_limit = _RateLimitedLog(self.name, log_interval)
        self._event_lock = threading.Lock()
        self._send_lock = threading.Lock()
        # the reader runs while this is set (a plain attribute: read once per frame)
        self._running = False
        self._thread: threading.Thread | None = None
        self._rx_failing = False
        self._closed = False
        # poll_from's window (time.monotonic() start, end), or None: block as usual
        self._window: tuple[float, float, Callable[[], None] | None] | None = None

    @classmethod
    def open(cls, config: BusConfig, **kwargs: Any) -> DriveBus:
        """open_bus(config) wrapped in a DriveBus (not started)."""
        kwargs.setdefault("name", f"{config.interface}:{config.channel}")
        return cls(open_bus(config), **kwargs)

    # ---- routing -------------------------------------------------------------------------

    def register(self, node_id: int, handler: FrameHandler) -> None:
        """Route frames of `node_id` to `handler` (one handler per node)."""
        if not 0 <= node_id <= 63:
            raise ValueError(f"node id {node_id} outside 0..63")
        if node_id in self._handlers:
            raise ValueError(f"node {node_id} already has a handler on {self.name}")
        # Copy-on-write: the reader thread reads the dict without a lock.
        handlers = dict(self._handlers)
        handlers[node_id] = handler
        self._handlers = handlers

    def unregister(self, node_id: int) -> None:
        handlers = dict(self._handlers)
        handlers.pop(node_id, None)
        self._handlers = handlers

    def add_frame_listener(
        self,
        listener: Callable[[can.Message, Decoded, float], None],
        *,
        extended_only: bool = False,
    ) -> None:
        """Also call `listener(frame, decoded, rx_time)` for every received frame (tools),
        or with extended_only for every frame with a 29-bit id (J1939 nodes such as the
        IMU: not called for the drives' frames at all). Listeners are called in the order
        they were added."""
        if not extended_only:
            self._frame_listeners = (*self._frame_listeners, listener)
        self._extended_listeners = (*self._extended_listeners, listener)

    def add_send_listener(self, listener: Callable[[can.Message], None]) -> None:
        """Also call `listener(frame)` for every frame that went out (raw CAN logs)."""
        self._send_listeners = (*self._send_listeners, listener)

    # ---- lifecycle -----------------------------------------------------------------------

    def start(self) -> DriveBus:
        if self._thread is not None:
            return self
        self._running = True
        self._thread = threading.Thread(
            target=self._reader, name=f"can-rx {self.name}", daemon=True
        )
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._running = False
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)

    def close(self) -> None:
        """Stop the reader and shut the bus down (if this object owns it). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self.stop()
        self._log_limit.flush()
        if self._owns_bus:
            try:
                self.bus.shutdown()
            except Exception as exc:  # a dead remote link may fail to close cleanly
                log.warning("%s: shutdown failed: %s", self.name, exc)
                # Mark it shut down anyway, or python-can retries (and fails) in __del__.
                try:
                    can.BusABC.shutdown(self.bus)
                except Exception:
                    pass

    def __enter__(self) -> DriveBus:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def clock(self) -> Callable[[], float]:
        """The clock receive times are taken with (time.monotonic unless injected)."""
        return self._clock

    @clock.setter
    def clock(self, clock: Callable[[], float]) -> None:
        # before the axes are built: each Axis keeps the clock it was made with
        self._clock = clock

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ---- transmit ------------------------------------------------------------------------

    def send(self, frame: can.Message) -> bool:
        """Transmit one frame; True if it went out. Never raises: failures are counted and
        reported as SEND_FAILED or TX_BUFFER_FULL events."""
        failure: tuple[BusEventKind, str] | None = None
        # (acquire/release around try/finally: what `with lock:` does, without binding
        # the lock's __enter__/__exit__ on each of the cycle's sends)
        lock = self._send_lock
        lock.acquire()
        try:
            try:
                if self._remote and self._link_closed():
                    failure = (BusEventKind.SEND_FAILED, "remote link closed")
                else:
                    self.bus.send(frame, self.send_timeout)
            except can.CanOperationError as exc:
                kind = (
                    BusEventKind.TX_BUFFER_FULL
                    if _is_buffer_full(exc)
                    else (BusEventKind.SEND_FAILED)
                )
                failure = (kind, f"{type(exc).__name__}: {exc}")
            except Exception as exc:  # remote: websocket/socket errors; anything else
                failure = (BusEventKind.SEND_FAILED, f"{type(exc).__name__}: {exc}")
            if failure is None:
                self._sent += 1
                for listener in self._send_listeners:
                    try:
                        listener(frame)
                    except Exception as exc:  # a logger must never stop a torque frame
                        log.warning("%s: send listener failed: %s", self.name, exc)
                return True
            self._tx_counts["failed"] += 1
            self._tx_counts[failure[0].value] += 1
        finally:
            lock.release()
        fid = frame.arbitration_id
        # Reported outside the lock: an on_event callback may itself send (e.g. zero torque).
        self._report(failure[0], fid >> 5 & 0x3F, fid & 0x1F, failure[1], count=False)
        return False

    def corked(self) -> contextlib.AbstractContextManager[None]:
        """Frames sent inside ``with bus.corked():`` leave together (one TCP segment for
        the remote bridge: the far end wakes once per cycle's commands, not per frame);
        a no-op on other interfaces."""
        return self._hold()

    def _link_closed(self) -> bool:
        # The remote client's websocket drops frames silently once closed; say so instead.
        # (Asked of a remote client only, send checks _remote: no failed look-ups a send.)
        protocol = getattr(self.bus, "remote_protocol", None)
        ws = getattr(protocol, "_ws", None)
        return bool(getattr(ws, "closed", False))

    def send_msg(self, node_id: int, msg: Any) -> bool:
        """Encode a typed CANSimple message for `node_id` and send it."""
        try:
            frame = self.codec.encode(node_id, msg)
        except Exception as exc:
            with self._send_lock:
                self._tx_counts["failed"] += 1
                self._tx_counts[BusEventKind.SEND_FAILED.value] += 1
            self._report(
                BusEventKind.SEND_FAILED,
                node_id,
                int(getattr(msg, "CMD", -1)),
                f"encode failed: {exc}",
                count=False,
            )
            return False
        return self.send(frame)

    def request(self, node_id: int, cmd: Cmd) -> bool:
        """Send an RTR frame asking `node_id` for `cmd` (Get_* messages)."""
        return self.send(self.codec.request(node_id, cmd))

    # ---- health --------------------------------------------------------------------------

    def counters(self) -> dict[str, int]:
        """Snapshot: frames received, routed, per event kind, and tx sent/failed."""
        out = {"frames": self._frames, "routed": self._routed}
        out.update(self._rx_counts)
        tx = dict(self._tx_counts)
        out["tx_sent"] = self._sent
        out["tx_failed"] = tx["failed"]
        for kind in (BusEventKind.SEND_FAILED, BusEventKind.TX_BUFFER_FULL):
            out[kind.value] = tx[kind.value]
        return out

    def events(self) -> list[BusEvent]:
        """The most recent events (bounded log), oldest first."""
        with self._event_lock:
            return list(self._events)

    def _report(
        self,
        kind: BusEventKind,
        node_id: int = -1,
        cmd: int = -1,
        detail: str = "",
        *,
        count: bool = True,
    ) -> None:
        if count:
            self._rx_counts[kind.value] += 1
        if kind in _LOG_ONCE:
            key = (kind, node_id, cmd)
            if key in self._seen_once:
                return
            self._seen_once.add(key)
        event = BusEvent(kind, self._clock(), node_id, cmd, detail)
        with self._event_lock:
            self._events.append(event)
        if kind not in _LOG_ONCE:
            self._log_limit.report(kind, node_id, cmd, detail, event.time)
        callback = self.on_event
        if callback is not None:
            try:
                callback(event)
            except Exception:
                log.exception("%s: on_event callback failed", self.name)

    # ---- receive -------------------------------------------------------------------------

    def poll_from(
        self, due: float, lead: float, on_window: Callable[[], None] | None = None
    ) -> None:
        """Have the reader busy-poll for frames from `lead` s before `due` (a
        time.monotonic() value: when the next frame the caller waits for is expected)
        until `lead` s after it, instead of blocking; before the window it blocks as
        usual, and a frame later than the window is waited for as usual. Set by the
        feedback-synced cycle (LoopOptions.spin_us) for each next pair.

        Why: on a VM whose idle vCPUs halt, a blocking wake-up costs ~60 us median and
        ~300 us p99 (bench/handoff.py); a reader that polls has the frame within a few
        us and keeps its core running into the cycle. No gain was shown on the 2-core
        development VM (issue 14; ``bench/loop.py --only realtime --priority 50
        --rt-spin-us 1000``, two quiet runs: latency median 0.31 / 0.40 ms, p99 1.09 /
        0.68 ms, against 0.43 / 0.36 and 0.84 / 0.67 ms without). Each poll is a system
        call that releases the interpreter lock, so the process's other threads run
        meanwhile; the core is busy up to 2 x `lead` a period.

        `on_window`, if given, is called once in the reader thread when the window
        opens, before the polls (the loop's rehearsal, LoopOptions.rehearse); it must
        not raise."""
        self._window = (due - lead, due + lead, on_window)

    def _recv_window(self, recv: Callable[[float], can.Message | None]) -> can.Message | None:
        window = self._window
        assert window is not None
        start, end, on_window = window
        now = time.monotonic()
        if now < start:
            return recv(min(start - now, self._poll))  # wakes for frames before it, too
        if on_window is not None:
            self._window = (start, end, None)
            on_window()
            now = time.monotonic()
        while now < end:
            frame = recv(0.0)
            if frame is not None:
                return frame
            now = time.monotonic()
        self._window = None  # late: block until the frame comes (the cycle sets the next)
        return recv(self._poll)

    def _reader(self) -> None:
        backoff = 0.0
        recv = self.bus.recv
        while self._running:
            try:
                frame = recv(self._poll) if self._window is None else self._recv_window(recv)
            except Exception as exc:  # e.g. remote link closed, socket errors
                if not self._rx_failing:
                    self._report(BusEventKind.RECEIVE_FAILED, detail=f"{type(exc).__name__}: {exc}")
                else:
                    self._rx_counts[BusEventKind.RECEIVE_FAILED.value] += 1
                self._rx_failing = True
                backoff = min(0.5, backoff * 2 or 0.01)
                time.sleep(backoff)
                continue
            if self._rx_failing:
                self._rx_failing = False
                backoff = 0.0
            if frame is not None:
                self.dispatch(frame)

    def dispatch(self, frame: can.Message, rx_time: float | None = None) -> None:
        """Classify and route one frame (the reader thread calls this; tests may too)."""
        t = self._clock() if rx_time is None else rx_time
        self._frames += 1
        try:
            decoded = self.codec.decode(frame)
            kind = decoded.kind
            listeners = self._extended_listeners if frame.is_extended_id else self._frame_listeners
            for listener in listeners:
                try:
                    listener(frame, decoded, t)
                except Exception as exc:
                    self._report(
                        BusEventKind.HANDLER_FAILED,
                        decoded.node_id,
                        decoded.cmd,
                        f"frame listener: {type(exc).__name__}: {exc}",
                    )
            # The two kinds of every cycle first (a drive's frame; a J1939 frame, e.g. the
            # IMU's, two a cycle): what the general path below does with them, without
            # its enum-keyed lookups and the event text of a kind that is logged once.
            if kind is _OK:
                handler = self._handlers.get(decoded.node_id)
                if handler is not None:
                    self._routed += 1
                    handler(decoded, t)
                    return
            elif kind is _EXTENDED and _EXTENDED_KEY in self._seen_once:
                self._rx_counts[_EXTENDED_COUNT] += 1
                return
            if kind is FrameKind.ERROR_FRAME:
                self._error_frame(frame)
                return
            if kind is not FrameKind.OK:
                self._report(
                    _RX_KIND[kind],
                    decoded.node_id,
                    decoded.cmd,
                    f"id=0x{frame.arbitration_id:03x} dlc={frame.dlc}",
                )
            handler = self._handlers.get(decoded.node_id)
            if handler is None:
                if kind is FrameKind.OK:
                    self._report(BusEventKind.FOREIGN_NODE, decoded.node_id, decoded.cmd)
                return
            if kind is FrameKind.EXTENDED_ID or kind is FrameKind.MALFORMED:
                return
            self._routed += 1
            handler(decoded, t)
        except Exception as exc:
            self._report(
                BusEventKind.HANDLER_FAILED,
                frame.arbitration_id >> 5,
                frame.arbitration_id & 0x1F,
                f"{type(exc).__name__}: {exc}",
            )

    def _error_frame(self, frame: can.Message) -> None:
        cls_bits = frame.arbitration_id
        data = frame.data
        crtl = data[1] if len(data) > 1 else 0
        detail = f"class=0x{cls_bits:x} data={bytes(data).hex()}"
        self._report(BusEventKind.ERROR_FRAME, detail=detail)
        for bits, kind in _ERROR_CLASSES:
            if cls_bits & bits:
                self._report(kind, detail=detail)
        if cls_bits & _CAN_ERR_CRTL:
            for bits, kind in _CONTROLLER_STATES:
                if crtl & bits:
                    self._report(kind, detail=detail)


_TCP_CORK = getattr(socket, "TCP_CORK", None)


@contextmanager
def _cork(sock: socket.socket) -> Iterator[None]:
    try:
        sock.setsockopt(socket.IPPROTO_TCP, _TCP_CORK, 1)
    except OSError:  # closed, or not TCP: send as is
        yield
        return
    try:
        yield
    finally:
        try:
            sock.setsockopt(socket.IPPROTO_TCP, _TCP_CORK, 0)  # sends what is held
        except OSError:
            pass


def corked(bus: Any) -> contextlib.AbstractContextManager[None]:
    """Hold what `bus` sends inside the block and send it as one TCP segment at its end,
    where `bus` writes to a TCP socket (python-can-remote's client, a BridgeHub's local
    end); else a no-op. Fewer, fuller segments: the receiver wakes once per batch."""
    return _holder(bus)()


def _holder(bus: Any) -> Callable[[], contextlib.AbstractContextManager[None]]:
    """What :func:`corked` enters for `bus`: its own ``corked``, a cork on its TCP socket,
    or nothing to hold (SocketCAN's socket, the virtual bus)."""
    hold = getattr(bus, "corked", None)
    if hold is not None:
        return hold
    # python-can-remote's client as open_bus makes it: one write for the block
    hold = getattr(getattr(getattr(bus, "remote_protocol", None), "_ws", None), "held", None)
    if hold is not None:
        return hold
    sock = getattr(bus, "socket", None)
    if not _is_tcp(sock):
        return contextlib.nullcontext
    return functools.partial(_cork, sock)


def _is_tcp(sock: Any) -> bool:
    return (
        _TCP_CORK is not None
        and isinstance(sock, socket.socket)
        and sock.family in (socket.AF_INET, socket.AF_INET6)
        and sock.type == socket.SOCK_STREAM
    )


def _is_buffer_full(exc: can.CanOperationError) -> bool:
    code = getattr(exc, "error_code", None)
    if code in (errno.ENOBUFS, errno.EAGAIN):
        return True
    text = str(exc).lower()
    # socketcan: "Transmit buffer full"; virtual: a recipient's bounded queue is full.
    return "buffer full" in text or "could not send message to one or more recipients" in text


# ---- python-can-remote server (loopback only) ---------------------------------------------


@dataclass
class RemoteServerHandle:
    """A python-can-remote server running in a thread of this process."""

    server: Any
    thread: threading.Thread
    url: str
    hub: BridgeHub | None = None  # serve_hub's: closed with the server

    def stop(self, *, close_clients: bool = True) -> None:
        """Stop accepting, release the port, end every client handler; with close_clients
        also send each client a websocket close (python-can-remote's client then fails in
        its own shutdown(): a process that exits anyway leaves that to the OS)."""
        self.server.shutdown()
        for client in list(getattr(self.server, "clients", [])):
            client.running = False
            if not close_clients:
                continue
            try:
                client.terminate("server stopping")
            except Exception as exc:
                log.debug("closing remote client: %s", exc)
        self.server.server_close()
        self.thread.join(2.0)
        if self.hub is not None:
            self.hub.close()


def serve_remote(
    channel: str,
    *,
    interface: str = "virtual",
    port: int = 0,
    host: str = "127.0.0.1",
    **bus_config: Any,
) -> RemoteServerHandle:
    """Start a python-can-remote server bridging websocket clients to `interface:channel`.

    Binds loopback only (tests and the development setup never expose a bus). port=0 picks
    a free port; the client channel is handle.url ("ws://127.0.0.1:PORT/").
    """
    if host not in ("127.0.0.1", "localhost", "::1"):
        raise ValueError(f"remote server must bind loopback, not {host!r}")
    from can_remote import RemoteServer

    server = RemoteServer(host=host, port=port, channel=channel, interface=interface, **bus_config)
    thread = threading.Thread(
        target=server.serve_forever,
        kwargs={"poll_interval": 0.05},
        name=f"can-remote {channel}",
        daemon=True,
    )
    thread.start()
    return RemoteServerHandle(server, thread, f"ws://127.0.0.1:{server.server_port}/")


@contextmanager
def remote_server(channel: str, **kwargs: Any) -> Iterator[RemoteServerHandle]:
    """serve_remote as a context manager."""
    handle = serve_remote(channel, **kwargs)
    try:
        yield handle
    finally:
        handle.stop()


# ---- a bridge hub: remote clients and one local end, without a virtual bus -------------

#: python-can interface name of a BridgeHub's client ends (registered by serve_hub).
HUB_INTERFACE = "diffbot-hub"
_HUBS: dict[str, BridgeHub] = {}
_HUBS_LOCK = threading.Lock()
# can.Bus(interface=HUB_INTERFACE) finds HubPort here (python-can's own registry)
can.interfaces.BACKENDS.setdefault(HUB_INTERFACE, (__name__, "HubPort"))


class BridgeHub:
    """One CAN channel shared by a local end (`local`, e.g. the plant's bus) and the
    clients of a python-can-remote server (serve_hub): what a virtual channel behind
    serve_remote gives (every frame reaches every other end, stamped with the wall time
    of its sending, in the order each end sent), with fewer hand-offs.

    A virtual channel deep-copies each frame once per receiver and hands the local end's
    frames to a sender thread per client, which writes them to the client's websocket.
    Here frames are not copied (a sender must not change a frame after sending it) and,
    once a client's sender thread has drained what was queued for it, the thread that
    sends a frame writes it to that client's websocket itself: the plant's feedback goes
    out from the plant's thread, one thread switch per frame less (bench/loop.py).
    A client whose websocket fails is dropped from then on (it is gone)."""

    def __init__(self, channel: str, spin_us: int = 0) -> None:
        self.channel = channel
        self.spin_us = spin_us  # the clients' handlers spin on their websocket reads
        self._lock = threading.Lock()
        self._ports: list[HubPort] = []
        self.server: Any = None  # the RemoteServer, for its clients' protocols
        # Set: the clients' frames for the local end go to feed_local(frame), called in
        # the client's handler thread, instead of the local end's queue (sim.link.HubFeed:
        # the handler steps a fed plant, no hand-off to a plant thread).
        self.feed_local: Callable[[can.Message], None] | None = None
        self.local = _HubLocal(self)

    def _fan_out(self, msg: can.Message, source: object) -> None:
        msg.timestamp = time.time()
        direct = []
        feed = None if source is self.local else self.feed_local
        with self._lock:
            if source is not self.local and feed is None:
                self.local._queue.put(msg)
            for port in self._ports:
                if port is source or port._dead:
                    continue
                if port._proto is None:
                    port._queue.put(msg)
                else:
                    direct.append(port)
        for port in direct:
            try:
                port._proto.send_msg(msg)
            except Exception as exc:  # the client went away: its handler ends the port
                port._dead = True
                log.debug("%s: client dropped: %s", self.channel, exc)
        if feed is not None:
            feed(msg)  # outside the lock: what it sends comes back through here

    def _bind(self, port: HubPort) -> None:
        """Send to `port`'s websocket directly from now on, once nothing queued for it is
        left (so frames keep their order) and its protocol is among the server's clients."""
        server = self.server
        if server is None:
            return
        with self._lock:
            if port._proto is not None or not port._queue.empty():
                return
            for proto in list(getattr(server, "clients", ())):
                if getattr(proto, "bus", None) is port:
                    port._proto = proto
                    # The client's commands of a cycle arrive as one segment (it sends
                    # them corked): read them in one go, so that its handler thread hands
                    # the local end both at once instead of a thread switch for each.
                    ws = getattr(proto, "_ws", None)
                    _buffer_websocket(ws, self.spin_us)
                    # the plant's feedback wakes the handler to spin for the commands
                    # (real time: they come a cycle's compute later, not 10 ms later)
                    enable = getattr(ws, "enable_wake", None)
                    if enable is not None:
                        enable()
                    return

    def close(self) -> None:
        with _HUBS_LOCK:
            if _HUBS.get(self.channel) is self:
                del _HUBS[self.channel]


class HubPort(can.BusABC):
    """A client's end of a BridgeHub (python-can-remote's server opens one per client
    with ``interface=HUB_INTERFACE``)."""

    def __init__(self, channel: str, **_config: Any) -> None:
        with _HUBS_LOCK:
            hub = _HUBS.get(channel)
        if hub is None:
            raise can.CanInitializationError(f"no bridge hub {channel!r}")
        self._hub = hub
        self._queue: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self._proto: Any = None
        self._dead = False
        self.channel_info = f"bridge hub {channel}"
        super().__init__(channel=channel)
        with hub._lock:
            hub._ports.append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._hub._fan_out(msg, self)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._proto is None:
            self._hub._bind(self)
        return _get(self._queue, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return _get(self._queue, timeout), False

    def shutdown(self) -> None:
        hub = self._hub
        with hub._lock:
            if self in hub._ports:
                hub._ports.remove(self)
        super().shutdown()


class _HubLocal(can.BusABC):
    """The local end of a BridgeHub: a python-can bus for the plant."""

    def __init__(self, hub: BridgeHub) -> None:
        self._hub = hub
        self._queue: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self.channel_info = f"bridge hub {hub.channel} (local end)"
        super().__init__(channel=hub.channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._hub._fan_out(msg, self)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return _get(self._queue, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return _get(self._queue, timeout), False

    @contextmanager
    def corked(self) -> Iterator[None]:
        """What the local end sends inside the block reaches each client in one segment."""
        with contextlib.ExitStack() as stack:
            with self._hub._lock:
                ports = [p for p in self._hub._ports if p._proto is not None and not p._dead]
            woken = []
            for port in ports:
                ws = getattr(port._proto, "_ws", None)
                hold = getattr(ws, "held", None)
                if hold is not None:  # bound ports' websockets are buffered (_bind)
                    stack.enter_context(hold())
                    woken.append(ws)
                    continue
                sock = getattr(ws, "socket", None)
                if _is_tcp(sock):
                    stack.enter_context(_cork(sock))
            yield
        # after the writes: each client's handler spins for what the client answers
        for ws in woken:
            ws.wake_to_spin()


def _get(q: queue.SimpleQueue, timeout: float | None) -> can.Message | None:
    try:
        if timeout is None:
            return q.get()
        if timeout <= 0:
            return q.get_nowait()
        return q.get(timeout=timeout)
    except queue.Empty:
        return None


def serve_hub(
    channel: str, *, port: int = 0, host: str = "127.0.0.1", spin_us: int = 0
) -> tuple[RemoteServerHandle, can.BusABC]:
    """A python-can-remote server (loopback only, as serve_remote) whose clients share a
    BridgeHub with the returned local bus: serve_remote and a virtual bus on its channel,
    without the virtual bus's copies and thread hand-offs. spin_us: each client's handler
    busy-polls its websocket that long before blocking (see _buffered_websocket_class)."""
    if not 0 <= spin_us <= MAX_SPIN_US:
        raise ValueError(f"spin_us {spin_us} outside 0..{MAX_SPIN_US}")
    hub = BridgeHub(channel, spin_us)
    with _HUBS_LOCK:
        if channel in _HUBS:
            raise ValueError(f"bridge hub {channel!r} exists")
        _HUBS[channel] = hub
    try:
        # ignore_config: python-can's config loading accepts only its own interfaces; the
        # hub's name is found in can.interfaces.BACKENDS by can.Bus itself.
        handle = serve_remote(
            channel, interface=HUB_INTERFACE, port=port, host=host, ignore_config=True
        )
    except BaseException:
        hub.close()
        raise
    hub.server = handle.server
    handle.hub = hub
    return handle, hub.local
