"""The control loop's time base: wall time, or feedback time (simulated time in lockstep).

``[loop] clock = "wall"`` stamps frames and measures feedback/heartbeat ages on the host's
monotonic clock, as a robot needs. ``clock = "feedback"`` is for a plant in lockstep over
a bus (``make demo``): :class:`FeedbackClock` advances one control period per complete
encoder pair (an encoder frame from each axis), so every age the loop judges counts in
the plant's simulated time and a host stalled by other load cannot end a deterministic
run. A plant that died sends no more pairs; after ``liveness`` seconds of wall time
without one the clock runs on at the wall rate, so the usual feedback and heartbeat
timeouts stop the run ``liveness + timeout`` wall seconds after the last pair.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from diffbot_hw.protocol.codec import Cmd

CLOCKS = ("wall", "feedback")


class FeedbackClock:
    """Time [s] = completed encoder pairs × ``period``, plus wall time beyond a stall.

    Feed it every received frame (:meth:`on_frame`, a :class:`~diffbot_hw.bus.DriveBus`
    frame listener, called before the frame's handler: a cycle triggered by the pair's
    second frame already reads the advanced time). ``nodes``: the two axes' node ids.
    Monotonic: wall time counted during a stall longer than ``liveness`` [s] is kept as an
    offset when the pairs resume.
    """

    def __init__(
        self,
        period: float,
        nodes: Iterable[int],
        liveness: float = 3.0,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        if not period > 0.0:
            raise ValueError(f"period must be > 0, got {period!r}")
        if not liveness > 0.0:
            raise ValueError(f"liveness must be > 0, got {liveness!r}")
        self.period = period
        self.liveness = liveness
        self._wall = wall
        self._nodes = frozenset(nodes)
        self._fresh: set[int] = set()
        self._pairs = 0
        self._offset = 0.0  # wall seconds of past stalls beyond the liveness limit
        self._last = wall()  # wall time of the last completed pair (or of creation)
        self._lock = threading.Lock()

    @property
    def pairs(self) -> int:
        """Complete encoder pairs seen."""
        return self._pairs

    def stalled(self) -> float:
        """Wall seconds since the last complete pair (since creation before the first)."""
        return self._wall() - self._last

    def __call__(self) -> float:
        excess = self._wall() - self._last - self.liveness
        t = self._pairs * self.period + self._offset
        return t + excess if excess > 0.0 else t

    def on_frame(self, _frame: Any, decoded: Any, _t: float) -> None:
        """Count an encoder frame of one of the axes (any payload: a corrupt estimate is
        still the plant's frame of that cycle, and the loop judges it on its own)."""
        if decoded.cmd != Cmd.GET_ENCODER_ESTIMATES or decoded.node_id not in self._nodes:
            return
        with self._lock:
            fresh = self._fresh
            fresh.add(decoded.node_id)
            if len(fresh) < len(self._nodes):
                return
            fresh.clear()
            now = self._wall()
            excess = now - self._last - self.liveness
            if excess > 0.0:
                self._offset += excess
            self._last = now
            self._pairs += 1
