"""`diffbot-can busload`: bus load from the on-wire length of each frame (see tools.candiag.bits).

Load = bits on the wire / (bitrate x time). Each frame counts with its exact length (its
actual stuff bits) and with the worst-case length for its size; the nominal (unstuffed)
length is the floor. Error frames are counted but not added to the load: their length
depends on how many nodes flag the error.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TextIO

import can

from diffbot_hw.protocol.codec import CanSimpleCodec
from tools.candiag.bits import message_bits
from tools.candiag.format import FrameText
from tools.candiag.source import (
    ToolError,
    add_listen_arg,
    add_tool_parser,
    iter_live,
    iter_log_sorted,
    opened_bus,
    reference_bitrate,
)

EXAMPLES = """\
examples:
  diffbot-can busload --duration 5                 # 5 s on can0 at 1 Mbit/s
  diffbot-can busload -b 250000 --window 1 --duration 10   # one report per second
  diffbot-can busload --log run.log -b 500000      # over a recorded log, with peak window
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = add_tool_parser(sub, "busload", run, examples=EXAMPLES)
    add_listen_arg(p, 2.0)
    p.add_argument(
        "--window",
        type=float,
        help="live: print a report every WINDOW s; log: also report the busiest window",
    )


@dataclass
class MessageLoad:
    """Per-id counters of frames and on-wire bits."""

    name: str
    node: int
    frames: int = 0
    bits_exact: int = 0
    bits_worst: int = 0
    bits_nominal: int = 0


@dataclass
class LoadMeter:
    """Accumulates on-wire bits of frames; reports load against a bitrate."""

    text: FrameText
    bitrate: int
    per_id: dict[tuple[int, bool], MessageLoad] = field(default_factory=dict)
    error_frames: int = 0
    first: float | None = None
    last: float | None = None

    def add(self, frame: can.Message) -> int:
        """Count one frame; returns its exact on-wire length (0 for an error frame)."""
        ts = frame.timestamp or 0.0
        if self.first is None:
            self.first = ts
        self.last = ts
        if frame.is_error_frame:
            self.error_frames += 1
            return 0
        key = (frame.arbitration_id, frame.is_extended_id)
        entry = self.per_id.get(key)
        if entry is None:
            imu = self.text.imu_of(frame)
            if imu is not None:
                entry = MessageLoad(self.text.imu_message_name(imu.pgn), imu.source_address)
            elif frame.is_extended_id:
                entry = MessageLoad("(extended id)", -1)
            else:
                cmd = frame.arbitration_id & 0x1F
                entry = MessageLoad(self.text.message_name(cmd), frame.arbitration_id >> 5)
            self.per_id[key] = entry
        bits = message_bits(frame)
        entry.frames += 1
        entry.bits_exact += bits.exact
        entry.bits_worst += bits.worst
        entry.bits_nominal += bits.nominal
        return bits.exact

    def totals(self) -> MessageLoad:
        tot = MessageLoad("total", -1)
        for e in self.per_id.values():
            tot.frames += e.frames
            tot.bits_exact += e.bits_exact
            tot.bits_worst += e.bits_worst
            tot.bits_nominal += e.bits_nominal
        return tot

    def report(self, span: float, out: TextIO) -> None:
        if span <= 0:
            raise ToolError("no time span to compute a load over (fewer than two frames)")
        cap = self.bitrate * span
        out.write(
            f"bus load over {span:.3f} s at {self.bitrate} bit/s ({cap:.0f} bit times available)\n"
        )
        out.write(
            f"{'id':>6} {'node':>4}  {'message':<24} {'frames':>7} {'rate/Hz':>8} "
            f"{'bits':>6} {'worst':>6} {'load%':>7} {'worst%':>7}\n"
        )
        rows = sorted(self.per_id.items(), key=lambda kv: (kv[0][1], kv[0][0]))
        for (fid, ext), e in rows:
            ident = f"{fid:08X}" if ext else f"0x{fid:03X}"
            self._row(out, ident, e, span, cap)
        self._row(out, "", self.totals(), span, cap)
        if self.error_frames:
            out.write(f"error frames: {self.error_frames} (not included in the load)\n")

    @staticmethod
    def _row(out: TextIO, ident: str, e: MessageLoad, span: float, cap: float) -> None:
        node = "" if e.node < 0 else str(e.node)
        avg = e.bits_exact / e.frames if e.frames else 0.0
        avg_worst = e.bits_worst / e.frames if e.frames else 0.0
        out.write(
            f"{ident:>6} {node:>4}  {e.name:<24} {e.frames:>7d} {e.frames / span:>8.1f} "
            f"{avg:>6.1f} {avg_worst:>6.1f} {100 * e.bits_exact / cap:>7.2f} "
            f"{100 * e.bits_worst / cap:>7.2f}\n"
        )


def run(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """bus load per message and total (exact and worst-case bit stuffing)

    Bus load computed from each frame's length on the wire: SOF..CRC with its exact
    stuff bits (the CRC-15 is computed from the frame's bits), plus CRC delimiter, ACK,
    EOF and intermission; also with worst-case stuffing. Relative to --bitrate, per
    message and in total, over a window of the live bus or over a log. The J1939 IMU's
    frames are named (ARI, ACCS), its source address as their node.
    """
    bitrate = reference_bitrate(args)
    if bitrate <= 0:
        raise ToolError("--bitrate must be positive", status=2)
    text = FrameText(CanSimpleCodec())
    if args.log:
        return _from_log(args, bitrate, text, out)
    with opened_bus(args) as bus:
        return _live(args, bitrate, bus, text, out)


def _live(
    args: argparse.Namespace, bitrate: int, bus: can.BusABC, text: FrameText, out: TextIO
) -> int:
    window = args.window or args.duration
    meter = LoadMeter(text, bitrate)
    total = LoadMeter(text, bitrate)
    t_start = time.monotonic()
    t_window = t_start
    for frame in iter_live(bus, args.duration):
        meter.add(frame)
        total.add(frame)
        now = time.monotonic()
        if args.window and now - t_window >= window:
            meter.report(now - t_window, out)
            out.write("\n")
            out.flush()
            meter = LoadMeter(text, bitrate)
            t_window = now
    span = time.monotonic() - t_start
    if not total.per_id and not total.error_frames:
        raise ToolError(f"no frames received in {args.duration:g} s")
    # Over a live window the load is bits per wall-clock second of listening, so a quiet
    # tail counts as idle bus time.
    total.report(span, out)
    return 0


def _from_log(args: argparse.Namespace, bitrate: int, text: FrameText, out: TextIO) -> int:
    meter = LoadMeter(text, bitrate)
    window = args.window
    recent: deque[tuple[float, int]] = deque()
    bits_in_window = 0
    peak = (0, 0.0)
    for frame in iter_log_sorted(args.log):
        bits = meter.add(frame)
        if window:
            ts = frame.timestamp or 0.0
            recent.append((ts, bits))
            bits_in_window += bits
            while recent and recent[0][0] <= ts - window:
                bits_in_window -= recent.popleft()[1]
            if ts - (meter.first or 0.0) >= window and bits_in_window > peak[0]:
                peak = (bits_in_window, ts)
    if meter.first is None:
        raise ToolError(f"no frames in {args.log}")
    span = (meter.last or 0.0) - meter.first
    meter.report(span, out)
    if window:
        out.write(
            f"busiest {window:g} s window: {100 * peak[0] / (bitrate * window):.2f} % "
            f"(exact stuffing), ending at t={peak[1] - meter.first:.3f} s\n"
        )
    return 0
