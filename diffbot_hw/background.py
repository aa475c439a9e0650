"""A queue drained by a background thread: how telemetry and CAN logs stay off the hot path.

Producers call :meth:`BackgroundWriter.put` (one ``deque.append``, atomic under the GIL);
a daemon thread wakes every ``flush_interval`` seconds, or on :meth:`kick`, and hands each
item to :meth:`write` in order.

Why kick. The writer's work is Python and holds the interpreter lock; a batch that is
still running when the next encoder frames arrive delays the control cycle in the bus
reader thread by the rest of the batch (the GIL is not handed over until the writer
blocks or the 5 ms switch interval runs out). The daemon kicks its writers at the end of
every cycle, so each cycle's items are written in the idle time right after it (a control
period is ~10 ms, one cycle's items take ~0.1 ms) and the writer is asleep again when the
next frames come. The file is flushed at most every ``flush_interval``.

A failing write does not reach the producer (the control loop): the error is kept and
raised by :meth:`close`, which also writes what is still queued. Nothing is dropped.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Any


class BackgroundWriter:
    """Base class: subclasses implement :meth:`write` (one item) and :meth:`flush_sink`
    and :meth:`close_sink` (their file)."""

    def __init__(self, name: str, flush_interval: float = 0.2) -> None:
        self._queue: collections.deque[Any] = collections.deque()
        self._wake = threading.Event()
        self._stop = False
        self._closed = False
        self._flush_interval = flush_interval
        self._set = self._wake.set
        self.written = 0
        #: called in the writer thread after each drain that wrote something (e.g. the
        #: kick of the writer this one forwards to, so that both write in the same gap)
        self.on_drained: Callable[[], None] | None = None
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def put(self, item: Any) -> None:
        """Queue one item (from any thread)."""
        self._queue.append(item)

    def kick(self) -> None:
        """Write what is queued now rather than at the next interval (any thread; a few
        microseconds, nothing when the queue is empty)."""
        if self._queue:
            self._set()

    # -- for subclasses ----------------------------------------------------------------

    def write(self, item: Any) -> None:
        raise NotImplementedError

    def flush_sink(self) -> None:
        """Push buffered output to the file (called after each drain)."""

    def close_sink(self) -> None:
        """Close the file (called once, after the last drain)."""

    # -- machinery ---------------------------------------------------------------------

    def _drain(self) -> int:
        queue = self._queue
        write = self.write
        n = self.written
        while queue:
            write(queue.popleft())
            self.written += 1
        return self.written - n

    def _run(self) -> None:
        interval = self._flush_interval
        flushed = time.monotonic()
        try:
            while not self._stop:
                self._wake.wait(interval)
                self._wake.clear()
                if self._drain() and self.on_drained is not None:
                    self.on_drained()
                now = time.monotonic()
                if now - flushed >= interval:
                    # a kicked writer drains every cycle; its file is flushed at the interval
                    flushed = now
                    self.flush_sink()
        except Exception as exc:  # noqa: BLE001 - reported by close()
            self.error = exc

    def close(self) -> None:
        """Stop the thread, write everything queued, close; raises a write error."""
        if self._closed:
            return
        self._closed = True
        self._stop = True
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join()
        try:
            if self.error is None:
                self._drain()
        finally:
            self.close_sink()
        if self.error is not None:
            raise self.error

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
