"""`diffbot-can dump`: decoded frames, one per line, or candump's log format with --raw."""

from __future__ import annotations

import argparse
import sys
from typing import TextIO

import can

from diffbot_hw.protocol.codec import CanSimpleCodec
from tools.candiag.format import FrameText, raw_line
from tools.candiag.source import (
    ToolError,
    add_tool_parser,
    iter_live,
    iter_log,
    opened_bus,
)

EXAMPLES = """\
examples:
  diffbot-can dump                              # everything on can0, decoded
  diffbot-can dump -i virtual -c sim --node 0 --message heartbeat,encoder_estimates
  diffbot-can dump --raw --duration 10 > run.log  # candump -L format, readable by LogReader
  diffbot-can dump --log run.log --node 1        # decode a recorded log
  diffbot-can dump -i virtual -c sim --message ari,accs   # only the J1939 IMU's frames
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = add_tool_parser(sub, "dump", run, examples=EXAMPLES)
    p.add_argument(
        "-n",
        "--node",
        type=int,
        action="append",
        help="only these node ids, or J1939 source addresses of IMU frames (repeatable)",
    )
    p.add_argument(
        "-m",
        "--message",
        action="append",
        help="only these messages, comma separated (Heartbeat, Get_Encoder_Estimates or "
        "encoder_estimates, ...; the IMU's ARI, ACCS, or imu for both; repeatable)",
    )
    p.add_argument("--raw", action="store_true", help="candump -L log format instead of decoding")
    p.add_argument("--absolute", action="store_true", help="absolute timestamps (decoded mode)")
    p.add_argument("--duration", type=float, help="stop after this many seconds (live bus)")
    p.add_argument("--count", type=int, help="stop after this many printed frames")


def frame_filter(text: FrameText, nodes: list[int] | None, messages: list[str] | None):
    """Predicate selecting frames by node id (IMU frames: source address) and message name;
    error frames always pass."""
    cmds: set[int] | None = None
    pgns: set[int] | None = None
    if messages:
        cmds, pgns = set(), set()
        for m in (m for spec in messages for m in spec.split(",") if m.strip()):
            imu = text.imu_pgns_of(m)
            if imu:
                pgns |= imu
            else:
                cmds.add(text.cmd_of(m))
    node_set = set(nodes) if nodes else None

    def keep(frame: can.Message) -> bool:
        if frame.is_error_frame:
            return True
        if frame.is_extended_id:
            imu = text.imu_of(frame)
            if imu is None:
                return node_set is None and cmds is None
            if node_set is not None and imu.source_address not in node_set:
                return False
            return pgns is None or imu.pgn in pgns
        node, cmd = (frame.arbitration_id >> 5) & 0x3F, frame.arbitration_id & 0x1F
        if node_set is not None and node not in node_set:
            return False
        return cmds is None or cmd in cmds

    return keep


def run(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """print decoded frames, one per line

    Print every frame on the bus (or in a log) decoded with the project's DBC: time, id,
    node, message, signals with units. Error frames and malformed frames are shown,
    never dropped.
    """
    codec = CanSimpleCodec()
    text = FrameText(codec)
    try:
        keep = frame_filter(text, args.node, args.message)
    except ValueError as exc:
        raise ToolError(str(exc), status=2) from None
    if args.log:
        _dump(iter_log(args.log), text, keep, args, out)
    else:
        with opened_bus(args) as bus:
            _dump(iter_live(bus, args.duration), text, keep, args, out)
    return 0


def _dump(frames, text: FrameText, keep, args: argparse.Namespace, out: TextIO) -> None:
    t0 = None
    printed = 0
    for frame in frames:
        if not keep(frame):
            continue
        if args.raw:
            out.write(raw_line(frame, None if args.log else args.channel) + "\n")
        else:
            if t0 is None:
                t0 = 0.0 if args.absolute else (frame.timestamp or 0.0)
            out.write(text.line(frame, t0) + "\n")
        printed += 1
        if printed % 64 == 0:
            out.flush()
        if args.count is not None and printed >= args.count:
            break
    out.flush()
