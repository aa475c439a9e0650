"""BackgroundWriter.kick: what is queued is written now, not at the next interval, and a
writer that forwards kicks the next one after its drain (on_drained)."""

from __future__ import annotations

import threading

from diffbot_hw.background import BackgroundWriter


class _Sink(BackgroundWriter):
    def __init__(self) -> None:
        super().__init__("test-sink", flush_interval=3600.0)  # the interval never comes
        self.items: list[object] = []
        self.got = threading.Event()
        self.start()

    def write(self, item: object) -> None:
        self.items.append(item)
        self.got.set()


def test_a_kick_drains_the_queue_before_the_interval() -> None:
    w = _Sink()
    try:
        w.kick()  # nothing queued: no wake-up, nothing written
        w.put("a")
        assert not w.got.wait(0.2)  # queued, not written: the interval is an hour away
        w.kick()
        assert w.got.wait(10.0)
        assert w.items == ["a"]
    finally:
        w.close()


def test_on_drained_runs_after_a_drain_that_wrote() -> None:
    first, second = _Sink(), _Sink()
    try:
        first.on_drained = second.kick
        second.put("forwarded")  # as TelemetryWriter.forward would, from its drain
        first.put("record")
        first.kick()
        assert first.got.wait(10.0)
        assert second.got.wait(10.0)  # kicked by the first's drain, not by its interval
        assert second.items == ["forwarded"]
    finally:
        first.close()
        second.close()
