"""`diffbot-can record` and `diffbot-can replay`: python-can log files, timing preserved.

Replay is a transmitter: by default it sends only what the drives sent (heartbeats,
encoder estimates, Get_ answers), so a log can stand in for the drives in front of a
daemon or the monitor without commanding any motor. --with-commands also replays the
host's commands (state requests, torques, RTRs); the nodes so commanded are sent zero
torque and IDLE when the replay ends, however it ends.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import os
import sys
import time
from typing import TextIO

import can

from diffbot_hw.canlog import FeedbackClock, check_log_path, log_channel, open_log_writer
from diffbot_hw.protocol.codec import CanSimpleCodec, SetAxisState, SetInputTorque
from diffbot_hw.protocol.enums import AxisState
from diffbot_hw.settings import ConfigError
from tools.candiag.source import (
    ToolError,
    add_tool_parser,
    iter_live,
    iter_log_sorted,
    opened_bus,
)

RECORD_EXAMPLES = """\
examples:
  diffbot-can record run.log                    # candump -L format until Ctrl-C
  diffbot-can record --duration 30 run.blf      # Vector BLF, 30 s
  diffbot-can record --duration 30 run.mcap     # MCAP: open in Foxglove, read with --log
  diffbot-can record -i virtual -c sim --duration 5 sim.asc
  diffbot-can record --time-base feedback lockstep.log   # simulated time of a lockstep run
"""

REPLAY_EXAMPLES = """\
examples:
  diffbot-can replay run.log -i virtual -c sim  # drive frames only, recorded timing
  diffbot-can replay run.blf --duration 10      # first 10 s of the log
  diffbot-can replay run.log --with-commands    # also the host's commands (moves motors!)
"""


@functools.cache
def _host_cmds() -> frozenset[int]:
    """Commands only the host sends (from the DBC); replaying them commands motors."""
    return CanSimpleCodec().host_commands


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = add_tool_parser(sub, "record", run_record, examples=RECORD_EXAMPLES, log=False)
    p.add_argument("file", help="output log file; the extension selects the format")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--count", type=int, help="stop after this many frames")
    p.add_argument(
        "--time-base",
        choices=("bus", "feedback"),
        default="bus",
        help="'bus': the interface's receive time stamps; 'feedback': the drives' clock, "
        "--feedback-period per encoder frame of one node (the simulated time of a lockstep "
        "run, whose wall time runs compressed)",
    )
    p.add_argument(
        "--feedback-period",
        type=float,
        default=0.01,
        help="encoder-estimate period of the drives [s] for --time-base feedback",
    )
    p.add_argument(
        "--feedback-node",
        type=int,
        help="node whose encoder frames keep the time (default: the first one heard)",
    )

    p = add_tool_parser(sub, "replay", run_replay, examples=REPLAY_EXAMPLES, log=False)
    p.add_argument("file", help="log file to replay (.log, .asc, .blf, ...)")
    p.add_argument("--duration", type=float, help="replay only the first DURATION s of the log")
    p.add_argument(
        "--with-commands",
        action="store_true",
        help="also replay the host's commands (state requests, torques, RTRs): moves motors",
    )
    p.add_argument(
        "--skip",
        type=float,
        default=60.0,
        help="compress silent gaps longer than SKIP s (MessageSync; default 60)",
    )
    p.add_argument("--node", type=int, action="append", help="only these node ids")


def add_parser(sub: argparse._SubParsersAction) -> None:
    add_parsers(sub)


def run_record(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """record the bus to a log file (.log, .asc, .blf, .mcap, ...)

    Write every frame received to FILE in the python-can format chosen by its extension
    (any python-can writes: .log candump -L, .asc, .blf, .csv, .trc, .db, .txt, and
    .gz-compressed text formats) or as MCAP (.mcap, channel /can/rx, for Foxglove and
    --log), until --duration or Ctrl-C, in time order and with the bus's channel name.
    Frames this process sends are not seen on some interfaces (virtual).
    """
    try:
        if not _is_mcap(args.file):
            check_log_path(args.file, key="file")
    except ConfigError as exc:
        raise ToolError(str(exc), status=2) from None
    if args.time_base == "feedback" and not args.feedback_period > 0:
        raise ToolError(f"--feedback-period must be positive, got {args.feedback_period}", 2)
    directory = os.path.dirname(os.path.abspath(args.file))
    if not os.path.isdir(directory):
        raise ToolError(f"directory does not exist: {directory}")
    feedback = (
        FeedbackClock(args.feedback_period, args.feedback_node)
        if args.time_base == "feedback"
        else None
    )
    with opened_bus(args) as bus:
        channel = _channel_name(args, bus)
        try:
            if _is_mcap(args.file):
                writer = _McapRecorder(args.file)
            else:
                writer = open_log_writer(args.file, channel)
        except Exception as exc:  # noqa: BLE001 - permission, missing plug-in, ...
            raise ToolError(f"cannot write {args.file}: {exc}") from None
        stored_channel = log_channel(channel, args.file)
        count = 0
        last = -float("inf")
        closed = None
        t0 = time.monotonic()
        try:
            for frame in iter_live(bus, args.duration):
                if feedback is not None:
                    feedback.observe(frame)
                    stamp = feedback()
                else:
                    stamp = frame.timestamp if frame.timestamp is not None else time.time()
                # Monotonic even if an interface's stamps jitter back.
                last = stamp = max(stamp, last)
                frame.timestamp = stamp
                frame.channel = stored_channel
                writer.on_message_received(frame)
                count += 1
                if args.count is not None and count >= args.count:
                    break
        except KeyboardInterrupt:
            pass  # Ctrl-C is how an open-ended recording ends
        except Exception as exc:  # noqa: BLE001 - the bus went away (remote server closed)
            closed = f"{type(exc).__name__}: {exc}"
        finally:
            writer.stop()
    out.write(f"recorded {count} frames in {time.monotonic() - t0:.1f} s to {args.file}\n")
    if closed is not None:
        raise ToolError(f"the bus failed during the recording ({closed}); the log is complete")
    return 0


def _channel_name(args: argparse.Namespace, bus: can.BusABC) -> str | None:
    """The channel the frames were recorded on, as the operator named it."""
    channel = getattr(args, "channel", None) or getattr(bus, "channel", None)
    if channel is None:
        return None
    if isinstance(channel, str) and "://" in channel:
        # a python-can-remote URL: keep host:port, one token a candump reader can split on
        channel = "remote-" + channel.split("://", 1)[1].strip("/").replace("/", "-")
    return str(channel)


def _is_mcap(file: str) -> bool:
    return file.lower().endswith(".mcap")


class _McapRecorder:
    """python-can Listener interface over diffbot_hw's MCAP log: the frames on /can/rx at
    their receive timestamps, the file Foxglove and ``--log`` read."""

    def __init__(self, path: str) -> None:
        from diffbot_hw.mcap_log import FoxgloveLog

        self._log = FoxgloveLog(path, name="diffbot-can record")

    def on_message_received(self, frame: can.Message) -> None:
        self._log.frame("rx" if frame.is_rx else "tx", frame.timestamp, frame)

    def stop(self) -> None:
        self._log.close()


def is_host_frame(frame: can.Message, host_cmds: frozenset[int] | None = None) -> bool:
    """True for what only the host sends: commands and RTR requests."""
    if frame.is_error_frame or frame.is_extended_id:
        return False
    cmds = _host_cmds() if host_cmds is None else host_cmds
    return frame.is_remote_frame or (frame.arbitration_id & 0x1F) in cmds


def run_replay(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """send a recorded log onto the bus with its original timing

    Send the frames of a python-can log with their recorded spacing (python-can
    MessageSync). Only frames the drives sent are replayed unless --with-commands; after
    a replay with commands every commanded node gets zero torque and IDLE.
    """
    codec = CanSimpleCodec()  # loaded before the timed replay starts
    host_cmds = codec.host_commands
    frames = _selected(iter_log_sorted(args.file), args)
    # MessageSync times every frame from the moment iteration starts: read the first one
    # (opening and parsing the log) before, or the whole replay runs that much early.
    first = next(frames, None)
    if first is None:
        raise ToolError(f"no frames to replay in {args.file}")
    commanded: set[int] = set()
    sent = skipped = failed = 0
    t0 = time.monotonic()
    with opened_bus(args) as bus:
        try:
            for frame in can.MessageSync(
                itertools.chain([first], frames), timestamps=True, skip=args.skip
            ):
                if frame.is_error_frame:
                    skipped += 1  # an error frame is the controller's report, not a frame
                    continue
                if is_host_frame(frame, host_cmds):
                    if not args.with_commands:
                        skipped += 1
                        continue
                    commanded.add((frame.arbitration_id >> 5) & 0x3F)
                try:
                    bus.send(_fresh(frame), timeout=0.1)
                    sent += 1
                except can.CanError:
                    failed += 1
        except KeyboardInterrupt:
            out.write("replay interrupted\n")
        finally:
            for node in sorted(commanded):
                _idle(bus, codec, node)
    out.write(
        f"replayed {sent} frames in {time.monotonic() - t0:.2f} s from {args.file}"
        f" ({skipped} skipped, {failed} failed)"
        + (f"; idled node(s) {sorted(commanded)}" if commanded else "")
        + "\n"
    )
    if sent == 0 and failed:
        raise ToolError("no frame could be sent")
    return 0


def _selected(frames, args: argparse.Namespace):
    first = None
    nodes = set(args.node) if args.node else None
    for frame in frames:
        ts = frame.timestamp or 0.0
        if first is None:
            first = ts
        if args.duration is not None and ts - first > args.duration:
            return
        if nodes is not None and not frame.is_error_frame:
            if frame.is_extended_id or ((frame.arbitration_id >> 5) & 0x3F) not in nodes:
                continue
        yield frame


def _fresh(frame: can.Message) -> can.Message:
    """A copy to transmit: the log's timestamp, channel and direction are not ours."""
    return can.Message(
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        is_remote_frame=frame.is_remote_frame,
        dlc=frame.dlc,
        data=None if frame.is_remote_frame else bytes(frame.data),
    )


def _idle(bus: can.BusABC, codec: CanSimpleCodec, node: int) -> None:
    for msg in (SetInputTorque(0.0), SetAxisState(int(AxisState.IDLE))):
        try:
            bus.send(codec.encode(node, msg), timeout=0.1)
        except can.CanError:
            pass
