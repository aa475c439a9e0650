"""An in-process CAN link whose far end is a lockstep plant driven by the host's frames.

`PlantLink(plant)` gives the host (the daemon) a python-can bus, `link.host`; every frame
the host sends is handed to `Plant.feed` at once, in the sending thread, and the frames the
plant sends are queued for the host's receiver. The plant therefore needs no thread of its
own: the second torque command of a cycle steps the physics and publishes the next
feedback before the host's send returns. Per control cycle that removes the plant
thread's two hand-offs and python-can's virtual-bus copies; the order of events, and so
the trajectory, is the one lockstep over any bus gives (DESIGN.md "Lockstep contract";
tests/test_lockstep_determinism.py compares the two).

Frames are not copied: a sender must not change a can.Message after sending it (none of
ours does).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from typing import TYPE_CHECKING, Any

import can

if TYPE_CHECKING:
    from sim.plant import Plant

__all__ = ["HubFeed", "PlantLink"]

log = logging.getLogger(__name__)


class _HostBus(can.BusABC):
    """The host's end: send() feeds the plant, recv() reads what the plant sent."""

    def __init__(self, link: PlantLink, channel: str) -> None:
        self._link = link
        self.channel_info = f"plant link {channel}"
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._link._from_host(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # The host's reader takes every frame of every cycle through here: without filters
        # skip BusABC.recv's timing loop and logging (the same frames, in the same order).
        if self._filters is not None:
            return super().recv(timeout)
        return self._get(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._get(timeout), False

    def _get(self, timeout: float | None) -> can.Message | None:
        """The next frame the plant sent, or None after `timeout` (the one queue get of
        recv and _recv_internal; recv's without the pair _recv_internal returns)."""
        try:
            if timeout is None:
                return self._link._to_host.get()
            if timeout <= 0:
                return self._link._to_host.get_nowait()
            return self._link._to_host.get(timeout=timeout)
        except queue.Empty:
            return None


class _PlantEnd:
    """What the plant sees as its bus: send() queues a frame for the host."""

    corked = None  # nothing to hold: Plant._send finds that without a failed look-up

    def __init__(self, link: PlantLink) -> None:
        self._link = link
        self.channel_info = "plant link (plant end)"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._link._outbox.append(msg)

    def recv(self, timeout: float | None = None) -> None:
        raise RuntimeError("a linked plant is fed by the host's frames, it does not poll")


class PlantLink:
    """Connect `plant` (built with ``bus=None``) to a host bus; see the module doc."""

    def __init__(self, plant: Plant, channel: str = "sim") -> None:
        self.plant = plant
        self._to_host: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        # What the plant sends while it handles one frame goes out together when it is
        # done: the host's receiver wakes once to a whole cycle's feedback instead of
        # once per frame while the plant still holds the interpreter.
        self._outbox: list[can.Message] = []
        self._lock = threading.Lock()  # the host may send from two threads (start-up, stop)
        self.host = _HostBus(self, channel)
        plant.bus = _PlantEnd(self)  # type: ignore[assignment]
        self.error: BaseException | None = None
        self._closed = threading.Event()
        with self._lock:
            plant.begin_fed()
            self._flush()
        # Until the host has armed both axes the plant holds (simulated time stands still)
        # and announces itself with heartbeats every HOLD_HEARTBEAT s of wall time: the
        # host's start-up waits on them, and may not be listening yet.
        self._beacon = threading.Thread(target=self._hold_beacon, name="plant-link-hold")
        self._beacon.daemon = True
        self._beacon.start()

    def _hold_beacon(self) -> None:
        from sim.plant import HOLD_HEARTBEAT

        while not self._closed.wait(HOLD_HEARTBEAT):
            with self._lock:
                if not self.plant.holding:
                    return
                self.plant.hold_heartbeats()
                self._flush()

    def _from_host(self, msg: can.Message) -> None:
        with self._lock:
            try:
                self.plant.feed(msg)
            except BaseException as exc:  # the host's send fails, and it stops
                self.error = exc
                raise can.CanOperationError(f"plant failed: {exc!r}") from exc
            finally:
                self._flush()

    def _flush(self) -> None:
        out, self._outbox = self._outbox, []
        for frame in out:
            self._to_host.put(frame)

    def close(self) -> None:
        """Drives to IDLE (announced), like the end of `Plant.run`."""
        self._closed.set()
        self._beacon.join(1.0)
        with self._lock:
            self.plant.disarm_all()
            self._flush()
        self.host.shutdown()

    def __enter__(self) -> PlantLink:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class HubFeed:
    """A lockstep plant stepped by the bridge's client handler thread (diffbot-sim
    --interface remote --spin-us N): the two-process counterpart of PlantLink.

    `hub` is a diffbot_hw.bus.BridgeHub whose local end is `plant.bus`. The frames its
    clients send are handed to `Plant.feed` in the handler thread that read them, so the
    cycle's second torque command steps the physics and sends the next feedback from that
    thread: no hand-off to a plant thread, and the one thread that computes is the one
    that spins on the socket (no other thread of the process needs the GIL meanwhile).
    `run` keeps the threaded plant's liveness: a cycle without both commands for
    `lockstep_timeout` s of wall time is completed with the commands held (counted in
    `PlantStats.armed_timeouts` where armed), so a host that died does not hang the plant
    and the drives' watchdogs act. The order of events is fed lockstep's (PlantLink)."""

    def __init__(self, plant: Plant, hub: Any) -> None:
        self.plant = plant
        self.hub = hub
        self.error: BaseException | None = None
        self._lock = threading.Lock()  # several clients, the watchdog, the beacon
        self._done = threading.Event()
        self._end = math.inf
        with self._lock:
            plant.begin_fed()
        hub.feed_local = self._from_client

    def _from_client(self, msg: Any) -> None:
        with self._lock:
            if self._done.is_set():
                return
            try:
                self.plant.feed(msg)
            except BaseException as exc:  # ends the run; run() reports it
                self.error = exc
                self._done.set()
                return
            if self.plant.time >= self._end:
                self._done.set()

    def run(self, duration: float | None = None, stop: threading.Event | None = None) -> None:
        """Until `duration` s of simulated time, `stop` or a failure; then drives to IDLE.
        Heartbeats while holding, and the liveness limit, from this thread."""
        from sim.plant import HOLD_HEARTBEAT

        plant = self.plant
        limit = plant.config.lockstep_timeout
        self._end = math.inf if duration is None else plant.time + duration - 1e-9
        stop = stop or threading.Event()
        cycles, since = plant.stats.cycles, time.perf_counter()
        try:
            while not (self._done.is_set() or stop.is_set() or plant._stop.is_set()):
                self._done.wait(HOLD_HEARTBEAT if plant.holding else min(limit / 4, 0.05))
                with self._lock:
                    if self._done.is_set():
                        break
                    if plant.holding:
                        plant.hold_heartbeats()
                        continue
                    now = time.perf_counter()
                    if plant.stats.cycles != cycles:
                        cycles, since = plant.stats.cycles, now
                    elif now - since >= limit and plant.feed_timeout():
                        cycles, since = plant.stats.cycles, now
                        if plant.time >= self._end:
                            break
        finally:
            with self._lock:
                self._done.set()
                self.hub.feed_local = None
                plant.disarm_all()
        if self.error is not None:
            raise self.error
