"""The raw CAN log keeps every frame in both directions, readable by python-can."""

from __future__ import annotations

import can
import pytest

from diffbot_hw.canlog import CanLogWriter
from diffbot_hw.protocol.codec import CanSimpleCodec, EncoderEstimates, SetInputTorque


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_frames_round_trip_through_python_can_readers(tmp_path, suffix) -> None:
    codec = CanSimpleCodec()
    path = tmp_path / f"run{suffix}"
    log = CanLogWriter(path, flush_interval=0.001)
    sent = []
    for i in range(200):
        rx = codec.encode(i % 2, EncoderEstimates(float(i), -float(i)))
        rx.timestamp = 1000.0 + i * 0.01
        log.on_rx(rx, codec.decode(rx), 0.0)
        tx = codec.encode(i % 2, SetInputTorque(0.5 * i))
        log.on_tx(tx)
        sent += [rx, tx]
    log.close()
    back = list(can.LogReader(str(path)))
    assert len(back) == len(sent) == log.frames
    for a, b in zip(sent, back, strict=True):
        assert (a.arbitration_id, bytes(a.data)) == (b.arbitration_id, bytes(b.data))
    if suffix != ".log":  # candump's format has no direction field
        assert [m.is_rx for m in back[:4]] == [True, False, True, False]


def test_unknown_format_is_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="unknown format '.txt'"):
        CanLogWriter(tmp_path / "x.txt")
