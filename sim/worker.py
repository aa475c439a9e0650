"""A background worker: one daemon thread that runs until it is stopped.

The emulated drives' rig (sim/drive_rig.py) and the bench's echoing peer share this
life cycle: ``start`` returns the worker, ``stop`` sets the event the thread polls and
waits for it at most ``JOIN_TIMEOUT`` seconds, and ``with`` does both.
"""

from __future__ import annotations

import threading
from typing import Self

__all__ = ["Worker"]

#: [s] ``stop`` waits this long at most for the thread (it is a daemon thread)
JOIN_TIMEOUT = 2.0


class Worker:
    """Subclasses implement :meth:`_run`, which returns once ``self._stop`` is set."""

    def __init__(self, name: str | None = None) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def _run(self) -> None:
        raise NotImplementedError

    def start(self) -> Self:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(JOIN_TIMEOUT)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
