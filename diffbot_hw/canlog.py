"""Raw CAN log of a run through python-can's writers (.log candump, .asc, .blf).

Frames seen on the receive path and frames the daemon sends are queued from their threads
(one deque append each) and written by a background thread, so file I/O never runs inside
the reader thread or the control cycle. Sent frames are stamped with their send time and
marked ``is_rx = False`` so that the log shows both directions.
"""

from __future__ import annotations

import collections
import threading
import time
from pathlib import Path

import can

from diffbot_hw.protocol.codec import Decoded

SUFFIXES = (".log", ".asc", ".blf")


class CanLogWriter:
    """Background writer of every frame received and sent on one DriveBus."""

    def __init__(self, path: str | Path, flush_interval: float = 0.2) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() not in SUFFIXES:
            raise ValueError(
                f"CAN log {self.path}: unknown format {self.path.suffix!r}; "
                f"use one of {', '.join(SUFFIXES)}"
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = can.Logger(str(self.path))
        self._queue: collections.deque[can.Message] = collections.deque()
        self._stop = False
        self._wake = threading.Event()
        self._interval = flush_interval
        self.frames = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="can-log", daemon=True)
        self._thread.start()

    # Listener signatures match DriveBus.add_frame_listener / add_send_listener.
    def on_rx(self, frame: can.Message, _decoded: Decoded, _t: float) -> None:
        self._queue.append(frame)

    def on_tx(self, frame: can.Message) -> None:
        self._queue.append(
            can.Message(
                timestamp=time.time(),
                arbitration_id=frame.arbitration_id,
                is_extended_id=frame.is_extended_id,
                is_remote_frame=frame.is_remote_frame,
                dlc=frame.dlc,
                data=frame.data,
                is_rx=False,
                channel=frame.channel,
            )
        )

    def _drain(self) -> None:
        queue = self._queue
        while queue:
            self._writer.on_message_received(queue.popleft())
            self.frames += 1

    def _run(self) -> None:
        try:
            while not self._stop:
                self._wake.wait(self._interval)
                self._wake.clear()
                self._drain()
        except Exception as exc:  # noqa: BLE001 - reported by close()
            self.error = exc

    def close(self) -> None:
        """Write what is queued, close the file; raises a write error seen on the way."""
        if self._stop:
            return
        self._stop = True
        self._wake.set()
        self._thread.join()
        try:
            if self.error is None:
                self._drain()
        finally:
            self._writer.stop()
        if self.error is not None:
            raise self.error
