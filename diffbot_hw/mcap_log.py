"""Telemetry on the robotics ecosystem's timeline: MCAP files and a live Foxglove view.

One :class:`FoxgloveLog` turns what a run produces into Foxglove channels on its own
``foxglove.Context``, whose sinks are an MCAP file (``mcap=PATH``) and/or a Foxglove
WebSocket server on 127.0.0.1 (``live_port=PORT``). Producers (the control thread, the bus
reader thread) only append a tuple to a queue; a background thread
(:class:`diffbot_hw.background.BackgroundWriter`) builds the messages and logs them, so
neither encoding nor file I/O reaches the control cycle.

Channels (topics)
    ``/tf``        foxglove.FrameTransform ``world`` -> ``base_link`` from the record's pose
    ``/scene``     foxglove.SceneUpdate: the path polyline and the robot footprint (once,
                   the footprint locked to ``base_link``), the target every cycle
    ``/truth``     foxglove.PoseInFrame: the plant's ground truth, in cycles that have one
    ``/log``       foxglove.Log: log lines (:class:`LogForwarder` feeds Python logging in)
    ``/cycle``     JSON (schema ``diffbot.Cycle``): the per-cycle record of
                   :data:`diffbot_hw.telemetry.FIELDS`, one message per cycle
    ``/can/rx``, ``/can/tx``  JSON (``diffbot.CanFrame``): raw frames in each direction
    ``/can/rate``  JSON (``diffbot.CanRate``): frames per second in each direction over
                   :data:`RATE_WINDOW` of run time (the bus-rate plot)

Time. Every message is stamped with a time the caller gives, in the run's time base
(simulated time in lockstep, wall time on a robot): the record's own ``t`` plus
:attr:`FoxgloveLog.origin`, and for CAN frames the ``rx_clock`` / ``tx_clock`` the caller
passes (:class:`RunClock` keeps the daemon's). The writer reads no clock for a timestamp.

Loss. With an MCAP file nothing is dropped (the queue is unbounded, as for the CSV). Live
only, the queue holds at most ``live_queue`` items and drops the oldest, counted in
:attr:`FoxgloveLog.dropped`. Past the queue, what can be counted is counted: every message
handed to the live server (:attr:`FoxgloveLog.live_sent`). The server's per-client backlog
(``message_backlog_size``) drops a slow viewer's oldest messages inside the SDK and never
blocks; foxglove-sdk 0.30 reports that drop to no caller (no counter, no callback; only a
rate-limited warning in its own Rust log, which reaches Python logging only if
``foxglove.set_log_level`` ran before any sink started), so a viewer's loss is
``live_sent`` less what it received, known only at the viewer (bench/telemetry.py prints
both).

Sinks. The file and the live view are two contexts (``foxglove.Context``) with the same channels
(:class:`_Topic`): a message is built once and logged on each, on the live one only while a
viewer is subscribed. So a viewer that subscribes to ``/scene`` late gets the static scene
again without it landing in the file a second time: the file holds it once.

Shared with ``sim`` (``diffbot-sim --foxglove``): this module imports no controller code,
only :mod:`diffbot_hw.background` and :mod:`diffbot_hw.telemetry` of ours.

:func:`read_frames` reads the raw CAN back (``diffbot-can ... --log run.mcap``).
"""

from __future__ import annotations

import collections
import dataclasses
import itertools
import json
import logging
import math
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import can
import foxglove
from foxglove.channels import (
    FrameTransformChannel,
    LogChannel,
    PoseInFrameChannel,
    SceneUpdateChannel,
)
from foxglove.mcap import MCAPWriteOptions
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    FrameTransform,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from diffbot_hw.background import BackgroundWriter
from diffbot_hw.protocol.codec import Cmd
from diffbot_hw.telemetry import COLUMNS, field_of

__all__ = [
    "CAN_RATE",
    "CAN_RX",
    "CAN_TX",
    "CYCLE",
    "DEFAULT_PORT",
    "FoxgloveLog",
    "LOG",
    "LogForwarder",
    "RunClock",
    "SCENE",
    "Scene",
    "TF",
    "TOPICS",
    "TRUTH",
    "frame_schema",
    "read_frames",
    "record_schema",
]

TF = "/tf"
SCENE = "/scene"
TRUTH = "/truth"
LOG = "/log"
CYCLE = "/cycle"
CAN_RX = "/can/rx"
CAN_TX = "/can/tx"
CAN_RATE = "/can/rate"
TOPICS = (TF, SCENE, TRUTH, LOG, CYCLE, CAN_RX, CAN_TX, CAN_RATE)

WORLD = "world"
BASE = "base_link"
DEFAULT_PORT = 8765
RATE_WINDOW = 0.1  # [s] of run time per /can/rate message

_JSON_TYPES = {"number": ["number", "null"], "integer": "integer", "boolean": "boolean"}


def record_schema(columns: Sequence[str] = COLUMNS) -> dict[str, Any]:
    """JSON schema of the per-cycle record, generated from its description.

    Only ``t`` is required and further properties are allowed: a field added to the record
    later (traction windows, planner speed, slip flags) is simply one more property, and a
    reader of an older file finds it absent. Numbers are null where the record holds NaN.
    """
    props = {}
    for name in columns:
        f = field_of(name)
        prop: dict[str, Any] = {"type": _JSON_TYPES.get(f.kind, f.kind)}
        desc = ", ".join(x for x in (f.doc, f"[{f.unit}]" if f.unit else "") if x)
        if desc:
            prop["description"] = desc
        props[name] = prop
    return {
        "title": "diffbot.Cycle",
        "type": "object",
        "properties": props,
        "required": ["t"],
        "additionalProperties": True,
    }


def frame_schema() -> dict[str, Any]:
    """JSON schema of one raw CAN frame."""
    return {
        "title": "diffbot.CanFrame",
        "type": "object",
        "properties": {
            "id": {"type": "integer", "description": "arbitration id"},
            "extended": {"type": "boolean", "description": "29-bit id"},
            "remote": {"type": "boolean", "description": "RTR frame"},
            "error": {"type": "boolean", "description": "error frame"},
            "dlc": {"type": "integer"},
            "data": {"type": "array", "items": {"type": "integer"}, "description": "bytes"},
            "channel": {"type": ["string", "integer", "null"]},
        },
        "required": ["id", "extended", "dlc", "data"],
    }


def _rate_schema() -> dict[str, Any]:
    return {
        "title": "diffbot.CanRate",
        "type": "object",
        "properties": {
            "rx": {"type": "number", "description": "received frames per second"},
            "tx": {"type": "number", "description": "sent frames per second"},
            "window": {"type": "number", "description": "[s] of run time counted"},
        },
        "required": ["rx", "tx", "window"],
    }


@dataclasses.dataclass(frozen=True)
class Scene:
    """The static part of the 3-D view: the path as a polyline in ``world`` and the robot's
    footprint, a rectangle in ``base_link`` [m] (x from ``rear`` to ``front``, y within
    +-``width``/2), with the wheels on the axle at y = +-``track``/2."""

    path: tuple[tuple[float, float], ...] = ()
    closed: bool = False
    front: float = 0.35
    rear: float = -0.55
    width: float = 0.7
    track: float = 0.6


def _ns(t: float) -> int:
    return max(0, round(t * 1e9))


def _stamp(ns: int) -> Timestamp:
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _yaw(heading: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(heading / 2), w=math.cos(heading / 2))


def _number(v: Any) -> str:
    # repr of a finite float is valid JSON; NaN (unknown, e.g. no ground truth) is null.
    return repr(float(v)) if math.isfinite(v) else "null"


_TO_JSON: dict[str, Callable[[Any], str]] = {
    "number": _number,
    "integer": lambda v: str(int(v)),
    "boolean": lambda v: "true" if v else "false",
    "string": lambda v: json.dumps(str(v)),
}


def _record_encoder(columns: Sequence[str]) -> Callable[[tuple], bytes]:
    """JSON text of a record, from a template made once from the record's description:
    about five times quicker than json.dumps of a dict, and it runs every cycle."""
    template = "{" + ",".join(f"{json.dumps(c)}:%s" for c in columns) + "}"
    convert = tuple(_TO_JSON.get(field_of(c).kind, _number) for c in columns)

    def encode(record: tuple) -> bytes:
        return (template % tuple([f(v) for f, v in zip(convert, record, strict=True)])).encode()

    return encode


def _frame_json(frame: can.Message) -> bytes:
    """JSON text of a frame (the schema of :func:`frame_schema`)."""
    channel = "null" if frame.channel is None else json.dumps(frame.channel)
    ext = "true" if frame.is_extended_id else "false"
    rtr = "true" if frame.is_remote_frame else "false"
    err = "true" if frame.is_error_frame else "false"
    data = ",".join(map(str, frame.data))
    return (
        f'{{"id":{frame.arbitration_id},"extended":{ext},"remote":{rtr},"error":{err},'
        f'"dlc":{frame.dlc},"data":[{data}],"channel":{channel}}}'
    ).encode()


_GREY = Color(r=0.6, g=0.6, b=0.6, a=1.0)
_ORANGE = Color(r=1.0, g=0.55, b=0.0, a=0.9)
_BLUE = Color(r=0.2, g=0.45, b=0.9, a=1.0)
_RED = Color(r=0.9, g=0.15, b=0.1, a=1.0)


class _Topic:
    """One topic on each of the run's contexts: the file's and the live view's.

    Two contexts, not one with both sinks: a message logged on a context goes to all of its
    sinks (the SDK names no sink of a client from Python), and what only a viewer needs,
    the static scene again for one that subscribed late, must not land in the file a
    second time. A message is built once and logged on each; the live channel only while
    a viewer is subscribed to it (a cheap check), so a live view nobody watches costs
    nothing but the check.
    """

    __slots__ = ("file", "live", "live_sent")

    def __init__(self, make: Callable[[foxglove.Context], Any], file_ctx, live_ctx) -> None:
        self.file = None if file_ctx is None else make(file_ctx)
        self.live = None if live_ctx is None else make(live_ctx)
        self.live_sent = 0  # messages handed to the live server (a viewer subscribed)

    def log(self, msg: Any, log_time: int) -> None:
        if self.file is not None:
            self.file.log(msg, log_time=log_time)
        live = self.live
        if live is not None and live.has_sinks():
            live.log(msg, log_time=log_time)
            self.live_sent += 1

    def log_live(self, msg: Any, log_time: int) -> bool:
        """To the live view only; False when no viewer is subscribed."""
        live = self.live
        if live is None or not live.has_sinks():
            return False
        live.log(msg, log_time=log_time)
        self.live_sent += 1
        return True


class _Channels:
    """The channels of one run, on the file's context and/or the live view's, and how each
    item becomes messages."""

    def __init__(
        self,
        file_ctx: foxglove.Context | None,
        live_ctx: foxglove.Context | None,
        columns: Sequence[str],
    ) -> None:
        self.columns = tuple(columns)
        self._encode = _record_encoder(self.columns)
        index = {c: i for i, c in enumerate(self.columns)}
        self._pose = tuple(index.get(c) for c in ("x", "y", "heading"))
        self._target = tuple(index.get(c) for c in ("target_x", "target_y", "target_heading"))
        self._truth = tuple(index.get(c) for c in ("true_x", "true_y", "true_heading"))
        cycle_schema = record_schema(columns)

        def topic(make: Callable[[foxglove.Context], Any]) -> _Topic:
            return _Topic(make, file_ctx, live_ctx)

        self.tf = topic(lambda c: FrameTransformChannel(TF, context=c))
        self.scene = topic(lambda c: SceneUpdateChannel(SCENE, context=c))
        self.truth = topic(lambda c: PoseInFrameChannel(TRUTH, context=c))
        self.log = topic(lambda c: LogChannel(LOG, context=c))
        self.cycle = topic(lambda c: foxglove.Channel(CYCLE, schema=cycle_schema, context=c))
        self.rx = topic(lambda c: foxglove.Channel(CAN_RX, schema=frame_schema(), context=c))
        self.tx = topic(lambda c: foxglove.Channel(CAN_TX, schema=frame_schema(), context=c))
        self.rate = topic(lambda c: foxglove.Channel(CAN_RATE, schema=_rate_schema(), context=c))
        #: messages logged per topic (each once, whatever the number of sinks)
        self.counts: collections.Counter[str] = collections.Counter()
        #: static scenes sent again to the live view for viewers that subscribed late
        self.resent = 0
        self._rate_end: int | None = None
        self._rate_n = [0, 0]
        self.static: Scene | None = None
        self._scene_ns = 0  # latest /scene stamp: a resent static scene keeps the order

    # -- items ---------------------------------------------------------------------------

    def handle(self, item: tuple) -> None:
        kind = item[0]
        if kind == "cycle":
            self._cycle(item[1], item[2])
        elif kind == "rx" or kind == "tx":
            self._frame(kind, item[1], item[2])
        elif kind == "log":
            self._log(*item[1:])
        elif kind == "scene":
            self._scene(item[1], item[2])
        else:
            raise ValueError(f"unknown telemetry item {kind!r}")

    def _cycle(self, t: float, record: tuple) -> None:
        if len(record) != len(self.columns):
            raise ValueError(
                f"telemetry record has {len(record)} fields, the schema has {len(self.columns)}"
            )
        ns = _ns(t)
        stamp = _stamp(ns)
        self.cycle.log(self._encode(record), log_time=ns)
        self.counts[CYCLE] += 1
        ix, iy, ih = self._pose
        if ix is not None and iy is not None and ih is not None:
            self.tf.log(
                FrameTransform(
                    timestamp=stamp,
                    parent_frame_id=WORLD,
                    child_frame_id=BASE,
                    translation=Vector3(x=record[ix], y=record[iy], z=0.0),
                    rotation=_yaw(record[ih]),
                ),
                log_time=ns,
            )
            self.counts[TF] += 1
        jx, jy, jh = self._target
        if jx is not None and jy is not None and jh is not None:
            self.scene.log(
                self._target_update(stamp, record[jx], record[jy], record[jh]), log_time=ns
            )
            self.counts[SCENE] += 1
            self._scene_ns = max(self._scene_ns, ns)
        kx, ky, kh = self._truth
        if kx is not None and ky is not None and kh is not None:
            tx, ty, th = record[kx], record[ky], record[kh]
            if math.isfinite(tx) and math.isfinite(ty) and math.isfinite(th):
                self.truth.log(
                    PoseInFrame(
                        timestamp=stamp,
                        frame_id=WORLD,
                        pose=Pose(position=Vector3(x=tx, y=ty, z=0.0), orientation=_yaw(th)),
                    ),
                    log_time=ns,
                )
                self.counts[TRUTH] += 1

    @staticmethod
    def _target_update(stamp: Timestamp, x: float, y: float, heading: float) -> SceneUpdate:
        pose = Pose(position=Vector3(x=x, y=y, z=0.02), orientation=_yaw(heading))
        return SceneUpdate(
            entities=[
                SceneEntity(
                    timestamp=stamp,
                    frame_id=WORLD,
                    id="target",
                    spheres=[
                        SpherePrimitive(pose=pose, size=Vector3(x=0.08, y=0.08, z=0.08), color=_RED)
                    ],
                    arrows=[
                        ArrowPrimitive(
                            pose=pose,
                            shaft_length=0.25,
                            shaft_diameter=0.02,
                            head_length=0.08,
                            head_diameter=0.05,
                            color=_RED,
                        )
                    ],
                )
            ]
        )

    def _scene(self, t: float, scene: Scene) -> None:
        self.static = scene
        ns = _ns(t)
        self.scene.log(self.static_update(_stamp(ns)), log_time=ns)
        self.counts[SCENE] += 1
        self._scene_ns = max(self._scene_ns, ns)

    def resend_static(self) -> None:
        """The static scene once more, to the live view only (a viewer subscribed late), at
        the latest /scene time; the file has it once, from :meth:`_scene`."""
        if self.static is not None:
            ns = self._scene_ns
            self.resent += self.scene.log_live(self.static_update(_stamp(ns)), log_time=ns)

    def static_update(self, stamp: Timestamp) -> SceneUpdate:
        """The path and the footprint as one SceneUpdate (also re-sent to late viewers)."""
        scene = self.static or Scene()
        entities = []
        if scene.path:
            entities.append(
                SceneEntity(
                    timestamp=stamp,
                    frame_id=WORLD,
                    id="path",
                    lines=[
                        LinePrimitive(
                            type=LinePrimitiveLineType.LineLoop
                            if scene.closed
                            else LinePrimitiveLineType.LineStrip,
                            thickness=0.03,
                            points=[Point3(x=x, y=y, z=0.0) for x, y in scene.path],
                            color=_ORANGE,
                        )
                    ],
                )
            )
        f, r, hw = scene.front, scene.rear, scene.width / 2
        outline = [(f, hw), (r, hw), (r, -hw), (f, -hw)]
        wheels = []
        for y in (scene.track / 2, -scene.track / 2):
            wheels.append(Point3(x=-0.2, y=y, z=0.05))
            wheels.append(Point3(x=0.2, y=y, z=0.05))
        entities.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=BASE,
                id="footprint",
                frame_locked=True,
                lines=[
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineLoop,
                        thickness=0.02,
                        points=[Point3(x=x, y=y, z=0.05) for x, y in outline],
                        color=_BLUE,
                    ),
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineList,
                        thickness=0.06,
                        points=wheels,
                        color=_GREY,
                    ),
                ],
                arrows=[
                    ArrowPrimitive(
                        pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.06), orientation=_yaw(0.0)),
                        shaft_length=0.3,
                        shaft_diameter=0.03,
                        head_length=0.1,
                        head_diameter=0.07,
                        color=_BLUE,
                    )
                ],
            )
        )
        return SceneUpdate(entities=entities)

    def _frame(self, way: str, t: float, frame: can.Message) -> None:
        ns = _ns(t)
        channel = self.rx if way == "rx" else self.tx
        channel.log(_frame_json(frame), log_time=ns)
        topic = CAN_RX if way == "rx" else CAN_TX
        self.counts[topic] += 1
        self._count_rate(ns, 0 if way == "rx" else 1)

    def _count_rate(self, ns: int, way: int) -> None:
        window = _ns(RATE_WINDOW)
        if self._rate_end is None:
            self._rate_end = (ns // window + 1) * window
        while ns >= self._rate_end:
            rx, tx = self._rate_n
            self.rate.log(
                json.dumps(
                    {"rx": rx / RATE_WINDOW, "tx": tx / RATE_WINDOW, "window": RATE_WINDOW}
                ).encode(),
                log_time=self._rate_end,
            )
            self.counts[CAN_RATE] += 1
            self._rate_n = [0, 0]
            self._rate_end += window
            if ns - self._rate_end > 10 * window:  # a long silence: one gap, not many zeros
                self._rate_end = (ns // window + 1) * window
        self._rate_n[way] += 1

    def _log(self, t: float, level: int, message: str, name: str) -> None:
        ns = _ns(t)
        self.log.log(
            Log(
                timestamp=_stamp(ns),
                level=_LEVELS.get(level, LogLevel.Info),
                message=message,
                name=name,
            ),
            log_time=ns,
        )
        self.counts[LOG] += 1


_LEVELS = {
    logging.DEBUG: LogLevel.Debug,
    logging.INFO: LogLevel.Info,
    logging.WARNING: LogLevel.Warning,
    logging.ERROR: LogLevel.Error,
    logging.CRITICAL: LogLevel.Fatal,
}


class _Listener(foxglove.websocket.ServerListener):
    """Server listener: a viewer that subscribes to /scene late still gets the path."""

    def __init__(self, owner: FoxgloveLog) -> None:
        self._owner = owner

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if channel.topic == SCENE:
            self._owner.resend_static = True


class _Source(BackgroundWriter):
    """The producer side of a Foxglove log and its queue: what the loop, the bus reader
    and logging hand over (one append each, any thread), the record's completion
    (``transform``, the time ``origin + t``, ``forward``) and the live-only queue's
    bound. Subclasses log the completed items: :class:`FoxgloveLog` in its writer thread,
    :class:`diffbot_hw.mcap_process.FoxgloveProcessLog` in a process of its own."""

    #: the writer thread's name (see BackgroundWriter)
    thread_name = "foxglove"

    def __init__(
        self,
        mcap: str | Path | None = None,
        *,
        live_port: int | None = None,
        columns: Sequence[str] = COLUMNS,
        rx_clock: Callable[[], float] | None = None,
        tx_clock: Callable[[], float] | None = None,
        origin: float = 0.0,
        transform: Callable[[tuple], tuple] | None = None,
        forward: Callable[[tuple], None] | None = None,
        flush_interval: float = 0.05,
        live_queue: int = 4096,
        name: str = "diffbot",
        metadata: dict[str, str] | None = None,
    ) -> None:
        if mcap is None and live_port is None:
            raise ValueError("FoxgloveLog needs an MCAP file, a live port or both")
        super().__init__(self.thread_name, flush_interval)
        self.path = None if mcap is None else Path(mcap)
        if self.path is not None and self.path.suffix.lower() != ".mcap":
            raise ValueError(f"MCAP log {self.path}: the file name must end in .mcap")
        self.columns = tuple(columns)
        self.origin = origin
        self.rx_clock = rx_clock
        self.tx_clock = tx_clock
        self.transform = transform
        self.forward = forward
        self._t_index = self.columns.index("t") if "t" in self.columns else 0
        if self.path is None:
            # Live only: bounded, the oldest item goes when a new one arrives on a full queue.
            self._queue = collections.deque(maxlen=live_queue)
        self._puts = itertools.count()
        self._looks = 0
        self._forwarding: list[tuple[logging.Handler, tuple[str, ...]]] = []
        self.live_port = live_port
        self.live_queue = live_queue
        self.name = name
        self.metadata = metadata
        self._open()
        self.start()

    def _open(self) -> None:
        """Open the sinks (the subclass's); raise, leaving nothing open, if one fails."""
        raise NotImplementedError

    # -- producer side (any thread) --------------------------------------------------------

    def put(self, record: tuple) -> None:  # type: ignore[override]
        """Queue one per-cycle record; its time is ``origin + record.t``."""
        self._queue.append(("cycle", record))
        next(self._puts)

    def frame(self, way: str, t: float, frame: can.Message) -> None:
        """Queue a raw frame, ``way`` "rx" or "tx", at run time ``t`` [s]."""
        self._queue.append((way, t, frame))
        next(self._puts)

    def on_rx(self, frame: can.Message, _decoded: object = None, _rx_time: float = 0.0) -> None:
        """DriveBus frame listener; stamped with ``rx_clock()``."""
        self.frame("rx", self.rx_clock() if self.rx_clock is not None else 0.0, frame)

    def on_tx(self, frame: can.Message) -> None:
        """DriveBus send listener; stamped with ``tx_clock()``."""
        self.frame("tx", self.tx_clock() if self.tx_clock is not None else 0.0, frame)

    def log_line(self, t: float, level: int, message: str, name: str = "") -> None:
        """Queue a log line (``level`` a :mod:`logging` level) at run time ``t`` [s]."""
        self._queue.append(("log", t, level, message, name))
        next(self._puts)

    def set_scene(self, t: float, scene: Scene) -> None:
        """Queue the static scene (path and footprint): send it once per run."""
        self._queue.append(("scene", t, scene))
        next(self._puts)

    @property
    def dropped(self) -> int:
        """Items the bounded live-only queue let go (0 with an MCAP file); exact once the
        producers are quiet (after :meth:`close`)."""
        # itertools.count's next() is atomic under the GIL, so producers in several
        # threads count every put; one extra next() per look is taken back out.
        puts = next(self._puts) - self._looks
        self._looks += 1
        return max(0, puts - self.written - len(self._queue))

    def forward_logging(
        self, clock: Callable[[], float], loggers: Sequence[str], level: int = logging.INFO
    ) -> None:
        """Copy the named loggers' records to ``/log`` at ``clock()`` until :meth:`close`."""
        handler = LogForwarder(self, clock, level)
        for name in loggers:
            logging.getLogger(name).addHandler(handler)
        self._forwarding.append((handler, tuple(loggers)))

    def close(self) -> None:
        for handler, names in self._forwarding:
            for name in names:
                logging.getLogger(name).removeHandler(handler)
        self._forwarding.clear()
        super().close()

    # -- writer thread ----------------------------------------------------------------------

    def complete(self, item: tuple) -> tuple:
        """An item as the channels take it: a record completed (``transform``) and stamped
        ``("cycle", origin + t, record)``, then handed to ``forward``; others unchanged."""
        if item[0] != "cycle":
            return item
        record = item[1]
        if self.transform is not None:
            record = self.transform(record)
        if self.forward is not None:
            self.forward(record)
        return ("cycle", self.origin + record[self._t_index], record)


class FoxgloveLog(_Source):
    """The run's telemetry as Foxglove channels, to an MCAP file and/or a live server.

    ``mcap``: file to write (``.mcap``; replaced if it exists). ``live_port``: serve the
    same channels over the Foxglove WebSocket protocol on 127.0.0.1 (0 = a free port, see
    :attr:`port`). ``columns``: the record's fields (:data:`diffbot_hw.telemetry.COLUMNS`).
    ``rx_clock`` / ``tx_clock``: the run time [s] to stamp CAN frames with, called in the
    thread that hands over the frame (the caller's time base). ``transform`` completes each
    record in the writer thread (as :class:`diffbot_hw.telemetry.TelemetryWriter` does),
    ``forward`` gets each completed record (another writer's ``put``).

    Producer side (any thread, one append each): :meth:`put` (a record, the loop's
    ``telemetry.put``), :meth:`on_rx` / :meth:`on_tx` (DriveBus frame and send
    listeners), :meth:`frame` (a frame with its time), :meth:`log_line`, :meth:`set_scene`.
    The messages are built and logged in this process's writer thread, under its GIL;
    :class:`diffbot_hw.mcap_process.FoxgloveProcessLog` does that in a process of its own.
    """

    thread_name = "foxglove-log"

    def _open(self) -> None:
        self.resend_static = False
        # one context per sink (see _Topic): the file's and the live view's
        self._file_context = foxglove.Context() if self.path is not None else None
        self._live_context = foxglove.Context() if self.live_port is not None else None
        self.channels = _Channels(self._file_context, self._live_context, self.columns)
        self._mcap = None
        self.server = None
        try:
            if self.path is not None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._mcap = foxglove.open_mcap(
                    self.path,
                    allow_overwrite=True,
                    context=self._file_context,
                    writer_options=MCAPWriteOptions(profile="", compression_threads=0),
                )
                if self.metadata:
                    self._mcap.write_metadata("diffbot", dict(self.metadata))
            if self.live_port is not None:
                self.server = foxglove.start_server(
                    name=self.name,
                    host="127.0.0.1",
                    port=self.live_port,
                    context=self._live_context,
                    server_listener=_Listener(self),
                    message_backlog_size=self.live_queue,
                )
        except BaseException:
            self._close_sinks()
            raise

    @property
    def port(self) -> int | None:
        """The live server's port (the OS's choice for ``live_port=0``), or None."""
        return None if self.server is None else self.server.port

    @property
    def counts(self) -> dict[str, int]:
        """Messages logged so far per topic (each once: the file holds exactly these)."""
        return dict(self.channels.counts)

    @property
    def resent(self) -> int:
        """Static scenes sent again to the live view for viewers that subscribed late."""
        return self.channels.resent

    @property
    def live_sent(self) -> int:
        """Messages handed to the live server for subscribed viewers (static scenes resent
        to late viewers included). What a viewer receives is this less what the server's
        per-client backlog dropped, which the SDK does not report (see the module's Loss)."""
        ch = self.channels
        topics = (ch.tf, ch.scene, ch.truth, ch.log, ch.cycle, ch.rx, ch.tx, ch.rate)
        return sum(t.live_sent for t in topics)

    # -- writer thread ----------------------------------------------------------------------

    def write(self, item: tuple) -> None:
        self.log_completed(self.complete(item))

    def log_completed(self, item: tuple) -> None:
        """Log one completed item (:meth:`_Source.complete`) on the channels."""
        if self.resend_static:
            self.resend_static = False
            self.channels.resend_static()
        self.channels.handle(item)

    def flush_sink(self) -> None:
        pass  # the MCAP writer flushes whole chunks itself; a run's end finishes the file

    def close_sink(self) -> None:
        self._close_sinks()

    def _close_sinks(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None
        if self._mcap is not None:
            self._mcap.close()
            self._mcap = None


class LogForwarder(logging.Handler):
    """A logging handler that copies records to ``/log`` at the caller's run time."""

    def __init__(self, sink: _Source, clock: Callable[[], float], level: int = logging.INFO):
        super().__init__(level)
        self.sink = sink
        self.clock = clock

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.sink.log_line(self.clock(), record.levelno, record.getMessage(), record.name)
        except Exception:  # noqa: BLE001 - logging must never raise into the caller
            self.handleError(record)


class RunClock:
    """The run's time base for telemetry stamps [s], kept by the embedding program.

    ``"sim"``: the control time, so that in lockstep every message carries simulated time
    and two runs stamp alike. The loop calls :meth:`cycle` after cycle k's write, so what
    is sent from then on is stamped t_(k+1) (:meth:`tx_time`, :meth:`now`). A frame
    received after the first frame of a cycle went out is the drives' answer to that
    cycle, stamped t_k + period (:meth:`rx_time`): the lockstep plant steps only once it
    has both torques, and the first torque's send listener has run by then, so the stamp
    does not depend on thread timing. Before :meth:`start` everything is at 0.
    ``"wall"``: seconds since the epoch from ``wall`` (a robot's file lines up with other
    recordings); records are stamped ``origin + t`` with ``origin`` taken by :meth:`start`
    just before the first cycle.

    After the loop's last cycle (:meth:`finish`) the shutdown still runs in lockstep (zero
    torque, IDLE, waiting for its confirmation) without cycles to count: from then on each
    node's encoder estimate is stamped one period after that node's previous one
    (:meth:`on_rx`, a frame listener added before the logs', notes every node's stamp from
    the start), so the logs' tail keeps the drives' period. Per node, because the answers
    to the last cycle may straddle :meth:`finish` (one node's before, the other's after):
    keying the time to whichever node came first after it repeated the other's stamp.
    The daemon stamps its CAN log with this clock too: one time base for both logs.
    """

    def __init__(
        self,
        base: str = "sim",
        period: float = 0.01,
        wall: Callable[[], float] = time.time,
        lead: float = 0.0,
    ) -> None:
        if base not in ("sim", "wall"):
            raise ValueError(f"time base must be 'sim' or 'wall', got {base!r}")
        self.base = base
        self.period = period
        self.wall = wall
        #: [s] simulated time before control time 0 (the IMU settle: cycles that hold the
        #: robot still and are not counted); in "sim" the logs' time is lead + control
        #: time, so they run on through the settle at the drives' period
        self.lead = lead
        self.origin = 0.0
        self._t = 0.0
        self._rx = 0.0
        self._started = False
        self._follow = False  # after finish(): time from the feedback
        self._fb: float | None = None
        #: [s] the stamp of each node's latest encoder estimate
        self._enc: dict[int, float] = {}

    def start(self) -> float:
        """Fix the origin of the records' times (just before the first cycle)."""
        self.origin = self.wall() if self.base == "wall" else self.lead
        self._started = True
        return self.origin

    def cycle(self, t: float) -> None:
        """After cycle ``t``'s write: what follows belongs to the next cycle. ``t`` is the
        control time, negative in the settle before it (``-lead`` at its first cycle)."""
        if self.base == "sim":
            t += self.lead
        t += self.period
        if t > self._t:  # max(self._t, t + period), without max()'s argument tuple
            self._t = t

    def finish(self) -> None:
        """The loop has stopped: the time stays at the cycle after the last one (the
        feedback the plant publishes next) and then follows the feedback (:meth:`on_rx`);
        sends no longer move it."""
        if self._follow:
            return
        self._follow = True
        if self.base == "sim" and self._started:
            self._fb = max(self._t, self._rx)

    def on_rx(self, frame: can.Message, _decoded: object = None, _t: float = 0.0) -> None:
        """Frame listener (before the logs' stamp the frame): notes each node's encoder
        estimate's stamp; after :meth:`finish` a node's next estimate is one period after
        its previous one (the plant's simulated 10 ms grid in lockstep), and the time
        follows the latest of them."""
        if self.base != "sim" or not self._started:
            return
        if frame.is_remote_frame or frame.is_error_frame or frame.is_extended_id:
            return
        if frame.arbitration_id & 0x1F != Cmd.GET_ENCODER_ESTIMATES:
            return
        node = frame.arbitration_id >> 5
        fb = self._fb
        if fb is None:
            self._enc[node] = self._rx  # what rx_time() stamps it with
            return
        last = self._enc.get(node)
        # A node not heard yet answers the last cycle: the time finish() set.
        stamp = fb if last is None else last + self.period
        self._enc[node] = stamp
        self._fb = max(fb, stamp)

    def now(self) -> float:
        """The current cycle's time (log lines)."""
        if self.base == "wall":
            return self.wall()
        return self._t if self._fb is None else self._fb

    def tx_time(self) -> float:
        """Stamp of a frame going out now; frames received after it answer it."""
        if self.base == "wall":
            return self.wall()
        if self._fb is not None:
            return self._fb
        t = self._t
        if self._started:
            self._rx = max(self._rx, t + self.period)
        return t

    def rx_time(self) -> float:
        """Stamp of a frame received now."""
        if self.base == "wall":
            return self.wall()
        return self._rx if self._fb is None else self._fb


def read_frames(path: str | Path) -> Iterator[can.Message]:
    """The raw CAN frames of an MCAP file (``/can/rx`` and ``/can/tx``) in log-time order,
    as python-can messages: ``timestamp`` the log time [s], ``is_rx`` the direction.

    Reads any file :class:`FoxgloveLog` wrote (a daemon's run or ``diffbot-can record``);
    other channels are skipped. Raises ``ValueError`` for a file that is not MCAP.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        try:
            reader = make_reader(fh)
            for _schema, channel, message in reader.iter_messages(
                topics=[CAN_RX, CAN_TX], log_time_order=True
            ):
                m = json.loads(message.data)
                data = bytes(m.get("data", ()))
                yield can.Message(
                    timestamp=message.log_time / 1e9,
                    arbitration_id=int(m["id"]),
                    is_extended_id=bool(m.get("extended", False)),
                    is_remote_frame=bool(m.get("remote", False)),
                    is_error_frame=bool(m.get("error", False)),
                    dlc=int(m.get("dlc", len(data))),
                    data=data,
                    channel=m.get("channel"),
                    is_rx=channel.topic == CAN_RX,
                    check=False,
                )
        except McapError as exc:
            raise ValueError(f"{path}: not a readable MCAP file: {exc}") from exc
