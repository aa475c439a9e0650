"""One progress line on a stream: rewritten in place on a terminal, one line per update
elsewhere (a log file, a pipe), with a bar of the fraction done. The daemon's lap
progress and the sweep's run count write through it."""

from __future__ import annotations

import sys
from typing import TextIO

BAR_WIDTH = 30


def bar(fraction: float) -> str:
    """``[####    ]``: ``fraction`` (0..1) of :data:`BAR_WIDTH` cells filled."""
    return f"[{'#' * int(fraction * BAR_WIDTH):<{BAR_WIDTH}}]"


class StatusLine:
    """The line on ``stream``; :meth:`close` ends it with a newline on a terminal (where
    it was rewritten in place and has none)."""

    def __init__(self, stream: TextIO = sys.stderr) -> None:
        self.stream = stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())

    def write(self, text: str) -> None:
        self.stream.write(("\r" + text) if self.tty else (text + "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
