"""A queue drained by a background thread: how telemetry and CAN logs stay off the hot path.

Producers call :meth:`BackgroundWriter.put` (one ``deque.append``, atomic under the GIL);
a daemon thread wakes every ``flush_interval`` seconds and hands each item to
:meth:`write` in order. A failing write does not reach the producer (the control loop):
the error is kept and raised by :meth:`close`, which also writes what is still queued.
Nothing is dropped.
"""

from __future__ import annotations

import collections
import threading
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
        self.written = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def put(self, item: Any) -> None:
        """Queue one item (from any thread)."""
        self._queue.append(item)

    # -- for subclasses ----------------------------------------------------------------

    def write(self, item: Any) -> None:
        raise NotImplementedError

    def flush_sink(self) -> None:
        """Push buffered output to the file (called after each drain)."""

    def close_sink(self) -> None:
        """Close the file (called once, after the last drain)."""

    # -- machinery ---------------------------------------------------------------------

    def _drain(self) -> None:
        queue = self._queue
        write = self.write
        while queue:
            write(queue.popleft())
            self.written += 1

    def _run(self) -> None:
        try:
            while not self._stop:
                self._wake.wait(self._flush_interval)
                self._wake.clear()
                self._drain()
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
