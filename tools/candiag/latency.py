"""`diffbot-can latency`: feedback periods and command/feedback delays per axis.

All intervals are between frame timestamps (receive time on a live bus, recorded time in a
log), so a log gives the same figures as the bus it was recorded on. Per node:

- encoder period: between consecutive Get_Encoder_Estimates frames (cyclic feedback);
- heartbeat period: between consecutive heartbeats;
- feedback -> command: encoder frame to the next Set_Input_Torque of that node (the host's
  reaction: read, control step, write);
- command -> feedback: Set_Input_Torque to the next encoder frame of that node (the drive's
  side of the loop as the bus sees it);
- request -> answer: RTR frame to the data frame answering it (same id).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import TextIO

import can
import numpy as np

from diffbot_hw.protocol.codec import CanSimpleCodec, Cmd
from tools.candiag.source import (
    ToolError,
    add_listen_arg,
    add_tool_parser,
    every,
    iter_live,
    iter_log_sorted,
    opened_bus,
)

EXAMPLES = """\
examples:
  diffbot-can latency --duration 5                      # listen 5 s on can0
  diffbot-can latency -i virtual -c sim --probe 20      # also time Get_Torques RTR answers
  diffbot-can latency --log run.blf                     # from a recording of a daemon run
"""

METRICS = (
    ("encoder_period", "encoder period"),
    ("heartbeat_period", "heartbeat period"),
    ("feedback_to_command", "feedback -> command"),
    ("command_to_feedback", "command -> feedback"),
    ("request_to_answer", "request -> answer"),
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = add_tool_parser(sub, "latency", run, examples=EXAMPLES)
    add_listen_arg(p, 3.0)
    p.add_argument(
        "--probe",
        type=float,
        default=0.0,
        metavar="HZ",
        help="live: send Get_Torques RTRs to each drive seen at HZ and time the answers",
    )
    p.add_argument("-n", "--node", type=int, action="append", help="only these node ids")


@dataclass
class _NodeTrack:
    last_encoder: float | None = None
    last_heartbeat: float | None = None
    last_command: float | None = None
    pending_encoder_for_command: bool = False
    pending_command_for_encoder: bool = False
    pending_rtr: dict[int, float] = field(default_factory=dict)


@dataclass
class LatencyStats:
    """Collects the intervals of METRICS per node from timestamped frames."""

    nodes: set[int] | None = None
    samples: dict[int, dict[str, list[float]]] = field(
        default_factory=lambda: defaultdict(lambda: defaultdict(list))
    )
    _track: dict[int, _NodeTrack] = field(default_factory=lambda: defaultdict(_NodeTrack))

    def add(self, frame: can.Message, t: float | None = None) -> None:
        if frame.is_error_frame or frame.is_extended_id:
            return
        t = frame.timestamp if t is None else t
        node, cmd = (frame.arbitration_id >> 5) & 0x3F, frame.arbitration_id & 0x1F
        if self.nodes is not None and node not in self.nodes:
            return
        tr = self._track[node]
        s = self.samples[node]
        if frame.is_remote_frame:
            tr.pending_rtr.setdefault(cmd, t)
            return
        sent = tr.pending_rtr.pop(cmd, None)
        if sent is not None:
            s["request_to_answer"].append(t - sent)
        if cmd == Cmd.GET_ENCODER_ESTIMATES:
            if tr.last_encoder is not None:
                s["encoder_period"].append(t - tr.last_encoder)
            if tr.pending_command_for_encoder and tr.last_command is not None:
                s["command_to_feedback"].append(t - tr.last_command)
            tr.pending_command_for_encoder = False
            tr.last_encoder = t
            tr.pending_encoder_for_command = True
        elif cmd == Cmd.HEARTBEAT:
            if tr.last_heartbeat is not None:
                s["heartbeat_period"].append(t - tr.last_heartbeat)
            tr.last_heartbeat = t
        elif cmd == Cmd.SET_INPUT_TORQUE:
            # Only the first command after each feedback frame: a host that sends twice per
            # cycle would otherwise halve the apparent reaction time.
            if tr.pending_encoder_for_command and tr.last_encoder is not None:
                s["feedback_to_command"].append(t - tr.last_encoder)
            tr.pending_encoder_for_command = False
            if not tr.pending_command_for_encoder:
                tr.last_command = t
                tr.pending_command_for_encoder = True

    def report(self, out: TextIO) -> int:
        """Print the table; returns the number of nodes with any sample."""
        out.write(
            f"{'node':>4}  {'interval':<22} {'n':>6} {'median':>9} {'p99':>9} {'max':>9}  ms\n"
        )
        shown = 0
        for node in sorted(self.samples):
            s = self.samples[node]
            if not any(s.get(k) for k, _ in METRICS):
                continue
            shown += 1
            for key, label in METRICS:
                values = s.get(key)
                if not values:
                    continue
                med, p99, mx = summary_ms(values)
                out.write(
                    f"{node:>4}  {label:<22} {len(values):>6d} {med:>9.3f} {p99:>9.3f} {mx:>9.3f}\n"
                )
        return shown


def summary_ms(values: list[float]) -> tuple[float, float, float]:
    """(median, 99th percentile, max) of intervals in seconds, as milliseconds."""
    a = np.asarray(values, dtype=float) * 1000.0
    return float(np.median(a)), float(np.percentile(a, 99)), float(a.max())


def run(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """feedback period and command/feedback latency statistics per axis

    Per axis: encoder and heartbeat periods, encoder-to-torque-command (host reaction),
    torque-command-to-encoder and RTR request-to-answer delays, as count, median, p99
    and max in ms, from the live bus or a log.
    """
    stats = LatencyStats(nodes=set(args.node) if args.node else None)
    if args.log:
        for frame in iter_log_sorted(args.log):
            stats.add(frame)
        where = args.log
    else:
        where = f"{args.interface}:{args.channel}"
        codec = CanSimpleCodec()
        with opened_bus(args) as bus:
            seen: set[int] = set()

            def probe() -> None:
                for node in sorted(seen):
                    frame = codec.request(node, Cmd.GET_TORQUES)
                    # Stamped with the clock python-can stamps received frames with
                    # (time.time() on virtual, socketcan and remote alike).
                    t_sent = time.time()
                    try:
                        bus.send(frame, timeout=0.05)
                    except can.CanError:
                        continue
                    stats.add(frame, t_sent)

            on_idle = every(args.probe, probe)
            for frame in iter_live(bus, args.duration, poll=0.01, on_idle=on_idle):
                if (frame.arbitration_id & 0x1F) == Cmd.HEARTBEAT and not frame.is_extended_id:
                    seen.add((frame.arbitration_id >> 5) & 0x3F)
                stats.add(frame)
    if stats.report(out) == 0:
        raise ToolError(f"no drive feedback on {where}")
    return 0
