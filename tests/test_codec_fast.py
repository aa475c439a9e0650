"""The codec's struct layouts (the hot frames' fast path) agree with cantools on the DBC.

Every layout is compiled from the DBC's signals; here each message type's encode and
decode through the codec is compared with cantools' own encode/decode of the same DBC
message, bit for bit, over random payloads and values including float32 edge cases.
"""

from __future__ import annotations

import math
import random
import struct

import can
import pytest

from diffbot_hw.protocol.codec import (
    MESSAGE_TYPES,
    CanSimpleCodec,
    Cmd,
    EncoderEstimates,
    FrameKind,
    SetInputTorque,
)

CODEC = CanSimpleCodec()
F32_EDGES = [0.0, -0.0, 1.0, -1.0, 1e-45, -1e-45, 3.4028234e38, -3.4028234e38, 1e-38,
             math.inf, -math.inf, math.nan, 0.1, 123.456, -7.25e6]  # fmt: skip


def _bits(v):
    """Comparable form of a decoded value (NaN == NaN, -0.0 != 0.0)."""
    return struct.pack("<d", v) if isinstance(v, float) else v


def test_the_hot_frames_have_a_struct_layout():
    for cmd in (Cmd.GET_ENCODER_ESTIMATES, Cmd.SET_INPUT_TORQUE):
        layout = CODEC._layouts[int(cmd)]
        assert layout.struct is not None and layout.encode_fast
        assert layout.struct.size == layout.length


# the messages with a payload (the bare commands, e.g. Estop, carry no signals to compare)
WITH_SIGNALS = sorted(c for c in MESSAGE_TYPES if CODEC._layouts[int(c)].signals)


@pytest.mark.parametrize("cmd", WITH_SIGNALS, ids=lambda c: Cmd(c).name)
def test_decode_matches_cantools_on_random_payloads(cmd):
    layout = CODEC._layouts[int(cmd)]
    rng = random.Random(int(cmd))
    message = CODEC.message_for(cmd)
    for k in range(1500):
        if k < len(F32_EDGES) ** 2 and layout.struct is not None and layout.encode_fast:
            vals = [F32_EDGES[k % len(F32_EDGES)], F32_EDGES[k // len(F32_EDGES)]]
            data = layout.struct.pack(*vals[: len(layout.signals)])
        else:
            data = bytes(rng.getrandbits(8) for _ in range(layout.length))
        frame = can.Message(arbitration_id=(3 << 5) | int(cmd), is_extended_id=False, data=data)
        got = CODEC.decode(frame)
        ref = message.decode_simple(data, decode_choices=False)
        expected = [ref[s] for s in layout.signals]
        assert got.msg is not None, got
        values = [getattr(got.msg, f) for f in layout.field_names]
        if layout.is_bool_last:
            expected[-1] = bool(expected[-1])
        assert [_bits(v) for v in values] == [_bits(v) for v in expected], data.hex()
        finite = all(math.isfinite(v) for v in values if isinstance(v, float))
        assert got.kind is (FrameKind.OK if finite else FrameKind.NON_FINITE)


@pytest.mark.parametrize("cls", [EncoderEstimates, SetInputTorque], ids=lambda c: c.__name__)
def test_encode_matches_cantools(cls):
    rng = random.Random(7)
    message = CODEC.message_for(cls.CMD)
    n = len(cls.SIGNALS)
    samples = [[a, b][:n] for a in F32_EDGES for b in F32_EDGES]
    samples += [[rng.uniform(-1e6, 1e6) for _ in range(n)] for _ in range(500)]
    samples += [[1e39] * n, [-1e300] * n]  # beyond float32: cantools' own handling
    for vals in samples:
        msg = cls(*vals)
        ref = message.encode(dict(zip(cls.SIGNALS, vals, strict=True)), strict=False)
        assert bytes(CODEC.encode(5, msg).data) == ref, vals
