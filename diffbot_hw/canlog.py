"""Raw CAN log of a run through python-can's writers (.log candump, .asc, .blf).

Frames seen on the receive path and frames the daemon sends are queued from their threads
(one deque append each) and written by a background thread, so file I/O never runs inside
the reader thread or the control cycle. Sent frames are stamped with their send time and
marked ``is_rx = False`` so that the log shows both directions.
"""

from __future__ import annotations

import time
from pathlib import Path

import can

from diffbot_hw.background import BackgroundWriter
from diffbot_hw.protocol.codec import Decoded

SUFFIXES = (".log", ".asc", ".blf")


class CanLogWriter(BackgroundWriter):
    """Background writer of every frame received and sent on one DriveBus."""

    def __init__(self, path: str | Path, flush_interval: float = 0.2) -> None:
        super().__init__("can-log", flush_interval)
        self.path = Path(path)
        if self.path.suffix.lower() not in SUFFIXES:
            raise ValueError(
                f"CAN log {self.path}: unknown format {self.path.suffix!r}; "
                f"use one of {', '.join(SUFFIXES)}"
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = can.Logger(str(self.path))
        self.start()

    @property
    def frames(self) -> int:
        return self.written

    # Listener signatures match DriveBus.add_frame_listener / add_send_listener.
    def on_rx(self, frame: can.Message, _decoded: Decoded, _t: float) -> None:
        self.put(frame)

    def on_tx(self, frame: can.Message) -> None:
        self.put(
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

    def write(self, frame: can.Message) -> None:
        self._writer.on_message_received(frame)

    def close_sink(self) -> None:
        self._writer.stop()
