"""The real-time reader spin (``[loop] spin_us``, DriveBus.poll_from): the reader polls
inside the window around the next pair's due time, blocks outside it, loses no frame
either way; the loop opens a window after each cycle; the key is range-checked. The
rehearsal (``[loop] rehearse``) runs once when each window opens."""

from __future__ import annotations

import threading
import time
import uuid

import can
import pytest
from daemon_fixtures import run_in_process

from diffbot_hw.bus import MAX_SPIN_US, DriveBus
from diffbot_hw.config import ConfigError
from diffbot_hw.loop import LoopOptions, StopKind
from diffbot_hw.protocol import codec as C
from diffbot_hw.settings import from_table


class _Recording(can.BusABC):
    """A virtual bus that records the timeout of every recv."""

    def __init__(self, channel: str) -> None:
        self._bus = can.Bus(interface="virtual", channel=channel)
        self.timeouts: list[float | None] = []
        super().__init__(channel=channel)

    def send(self, msg, timeout=None):
        self._bus.send(msg, timeout)

    def recv(self, timeout=None):
        self.timeouts.append(timeout)
        return self._bus.recv(timeout)

    def _recv_internal(self, timeout):
        return self._bus.recv(timeout), False

    def shutdown(self):
        self._bus.shutdown()
        super().shutdown()


def _wait(pred, timeout=5.0):
    end = time.monotonic() + timeout
    while not pred() and time.monotonic() < end:
        time.sleep(0.005)
    return pred()


def test_the_reader_polls_inside_the_window_only_and_keeps_every_frame():
    channel = f"spin-{uuid.uuid4().hex[:8]}"
    rec = _Recording(channel)
    peer = can.Bus(interface="virtual", channel=channel)
    got: list[float] = []
    seen = threading.Event()

    def handler(decoded, t):
        got.append(decoded.msg.pos)
        seen.set()

    codec = C.CanSimpleCodec()
    bus = DriveBus(rec, poll_interval=0.02)
    bus.register(1, handler)
    try:
        bus.start()
        time.sleep(0.1)
        assert 0.0 not in rec.timeouts  # no window: the reader blocks
        # a window opening 50 ms from now: a frame before it is received all the same
        bus.poll_from(time.monotonic() + 0.08, 0.03)
        peer.send(codec.encode(1, C.EncoderEstimates(1.0, 0.0)))
        assert _wait(lambda: got == [1.0])
        assert 0.0 not in rec.timeouts  # still before the window
        assert _wait(lambda: 0.0 in rec.timeouts)  # inside it: polls
        peer.send(codec.encode(1, C.EncoderEstimates(2.0, 0.0)))
        assert _wait(lambda: got == [1.0, 2.0])
        # past the window's end the reader blocks again, and still receives
        assert _wait(lambda: bus._window is None)
        n = rec.timeouts.count(0.0)
        time.sleep(0.1)
        assert rec.timeouts.count(0.0) == n
        peer.send(codec.encode(1, C.EncoderEstimates(3.0, 0.0)))
        assert _wait(lambda: got == [1.0, 2.0, 3.0])
    finally:
        bus.close()
        peer.shutdown()


def test_the_loop_opens_a_window_after_each_cycle(tmp_path, monkeypatch):
    calls: list[tuple[float, float]] = []
    orig = DriveBus.poll_from

    def poll_from(self, due, lead, on_window=None):
        calls.append((due, lead))
        orig(self, due, lead, on_window)

    monkeypatch.setattr(DriveBus, "poll_from", poll_from)
    out = run_in_process(tmp_path, sections={"loop": {"max_duration": 0.2, "spin_us": 800}})
    assert out.result.reason is not None
    assert out.result.reason.kind is StopKind.DURATION, out.result.reason
    loop = out.result.loop
    assert loop is not None and loop.cycles > 0
    # every cycle but the last (the one that stopped) and the settle's
    assert len(calls) >= loop.cycles - 1
    assert all(lead == pytest.approx(800e-6) for _, lead in calls)


def test_without_spin_the_loop_opens_no_window(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(DriveBus, "poll_from", lambda self, *a: calls.append(a))
    out = run_in_process(tmp_path, sections={"loop": {"max_duration": 0.1}})
    assert out.result.reason.kind is StopKind.DURATION, out.result.reason
    assert calls == []


@pytest.mark.parametrize("value", [-1, MAX_SPIN_US + 1])
def test_spin_us_out_of_range_names_the_key(value):
    with pytest.raises(ConfigError, match=r"loop\.spin_us"):
        from_table(LoopOptions, {"spin_us": value}, "loop")


@pytest.mark.parametrize(
    "table", [{"clock": "feedback"}, {"sync": "timer"}], ids=["feedback-clock", "timer"]
)
def test_spin_us_needs_the_wall_clock_and_feedback_sync(table):
    with pytest.raises(ConfigError, match="spin_us"):
        from_table(LoopOptions, {"spin_us": 500, **table}, "loop")
    from_table(LoopOptions, table, "loop")  # fine without the spin


def test_the_window_calls_its_hook_once_as_it_opens_and_keeps_every_frame():
    channel = f"spin-{uuid.uuid4().hex[:8]}"
    rec = _Recording(channel)
    peer = can.Bus(interface="virtual", channel=channel)
    got: list[float] = []
    hooked: list[tuple[float, int]] = []
    codec = C.CanSimpleCodec()
    bus = DriveBus(rec, poll_interval=0.02)
    bus.register(1, lambda decoded, t: got.append(decoded.msg.pos))
    try:
        bus.start()
        opens = time.monotonic() + 0.05
        bus.poll_from(opens + 0.03, 0.03, lambda: hooked.append((time.monotonic(), len(got))))
        peer.send(codec.encode(1, C.EncoderEstimates(1.0, 0.0)))  # before the window
        assert _wait(lambda: got == [1.0])
        assert hooked == []
        assert _wait(lambda: bus._window is None)  # the window opened, polled and closed
        assert len(hooked) == 1, hooked
        assert hooked[0][0] >= opens and hooked[0][1] == 1
        peer.send(codec.encode(1, C.EncoderEstimates(2.0, 0.0)))
        assert _wait(lambda: got == [1.0, 2.0])
        assert len(hooked) == 1
    finally:
        bus.close()
        peer.shutdown()


def test_the_loop_rehearses_once_a_window(tmp_path, monkeypatch):
    from controller.progress import PathProgress

    rehearsed: list[float] = []
    orig = PathProgress.rehearse

    def rehearse(self, state, limits, dt):
        rehearsed.append(state.t)
        return orig(self, state, limits, dt)

    monkeypatch.setattr(PathProgress, "rehearse", rehearse)
    # a window of two periods opens as the cycle before ends, whenever the pairs come
    loop_table = {"max_duration": 0.3, "spin_us": MAX_SPIN_US, "rehearse": True}
    out = run_in_process(tmp_path, sections={"loop": loop_table})
    assert out.result.reason is not None
    assert out.result.reason.kind is StopKind.DURATION, out.result.reason
    loop = out.result.loop
    assert loop is not None and loop.cycles > 5
    # one rehearsal per window (the cycle that stopped opens none), each one period
    # past a driving cycle's control time
    assert loop.cycles - 2 <= len(rehearsed) <= loop.cycles
    assert len(set(rehearsed)) == len(rehearsed)
    assert all(t > 0.0 for t in rehearsed)
    assert loop.rehearsals == len(rehearsed)
    assert 0 <= loop.rehearsals_late <= loop.rehearsals


def test_rehearse_needs_the_spin():
    with pytest.raises(ConfigError, match="rehearse"):
        from_table(LoopOptions, {"rehearse": True}, "loop")
    assert from_table(LoopOptions, {"rehearse": True, "spin_us": 500}, "loop").rehearse
