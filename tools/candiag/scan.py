"""`diffbot-can scan`: which drives are on the bus, found by their heartbeats, and which
J1939 IMUs, found by their Angular Rate / Acceleration Sensor frames (any source address)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from typing import TextIO

import can

from diffbot_hw.protocol.codec import CanSimpleCodec, Cmd, FrameKind, GetError, Heartbeat
from diffbot_hw.protocol.enums import ProcedureResult
from diffbot_hw.protocol.j1939_imu import ImuAccel, ImuCodec, ImuFrameKind, ImuRate
from tools.candiag.format import errors_text, state_name
from tools.candiag.source import (
    ToolError,
    add_tool_parser,
    iter_log_sorted,
    opened_bus,
)

EXAMPLES = """\
examples:
  diffbot-can scan                          # listen 0.5 s on can0, ask each drive Get_Error
  diffbot-can scan -i virtual -c sim --timeout 1
  diffbot-can scan --passive                # listen only, send nothing
  diffbot-can scan --log run.log            # drives seen in a recording
IMUs are listed below the drives; exit status 1 when no drive answers.
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = add_tool_parser(sub, "scan", run, examples=EXAMPLES)
    p.add_argument("--timeout", type=float, default=0.5, help="listen this long [s] (default 0.5)")
    p.add_argument("--passive", action="store_true", help="send nothing (no Get_Error RTR)")
    p.add_argument(
        "--probe",
        action="store_true",
        help="also send a heartbeat RTR to every node id 0..63 (finds drives with the "
        "cyclic heartbeat disabled)",
    )


@dataclass
class DriveSeen:
    node: int
    heartbeat: Heartbeat | None = None
    heartbeats: list[float] = field(default_factory=list)
    encoder_frames: list[float] = field(default_factory=list)
    error: GetError | None = None

    def period_ms(self, times: list[float]) -> float | None:
        if len(times) < 2:
            return None
        return 1000.0 * (times[-1] - times[0]) / (len(times) - 1)


@dataclass
class ImuSeen:
    source_address: int
    rate_frames: list[float] = field(default_factory=list)
    accel_frames: list[float] = field(default_factory=list)
    rate: ImuRate | None = None
    accel: ImuAccel | None = None

    @staticmethod
    def hz(times: list[float]) -> float | None:
        if len(times) < 2 or times[-1] <= times[0]:
            return None
        return (len(times) - 1) / (times[-1] - times[0])


def collect(
    codec: CanSimpleCodec,
    frames,
    drives: dict[int, DriveSeen],
    imus: dict[int, ImuSeen] | None = None,
    imu_codec: ImuCodec | None = None,
) -> None:
    """Update `drives` from frames: heartbeats, encoder estimates and Get_Error answers;
    and `imus` (if given) from the J1939 IMU frames of any source address."""
    imu_codec = imu_codec or ImuCodec()
    for frame in frames:
        if frame.is_extended_id:
            if imus is not None:
                _collect_imu(imu_codec, frame, imus)
            continue
        d = codec.decode(frame)
        if d.kind is not FrameKind.OK:
            continue
        ts = frame.timestamp or 0.0
        if d.cmd == Cmd.HEARTBEAT:
            seen = drives.setdefault(d.node_id, DriveSeen(d.node_id))
            seen.heartbeat = d.msg
            seen.heartbeats.append(ts)
        elif d.node_id in drives:
            if d.cmd == Cmd.GET_ENCODER_ESTIMATES:
                drives[d.node_id].encoder_frames.append(ts)
            elif d.cmd == Cmd.GET_ERROR:
                drives[d.node_id].error = d.msg


def _collect_imu(imu_codec: ImuCodec, frame: can.Message, imus: dict[int, ImuSeen]) -> None:
    d = imu_codec.decode(frame, any_source=True)
    if d.kind is not ImuFrameKind.OK:
        return
    seen = imus.setdefault(d.source_address, ImuSeen(d.source_address))
    ts = frame.timestamp or 0.0
    if isinstance(d.msg, ImuRate):
        seen.rate = d.msg
        seen.rate_frames.append(ts)
    else:
        seen.accel = d.msg
        seen.accel_frames.append(ts)


def _recv_for(bus: can.BusABC, seconds: float):
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        frame = bus.recv(timeout=min(left, 0.05))
        if frame is not None:
            yield frame


def run(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """list the drives present (by heartbeat) with state and errors

    Listen for heartbeats and list each drive's node id, axis state, axis errors and
    procedure result, heartbeat period and encoder rate. Unless --passive, also asks
    each drive found for Get_Error (RTR) to show active errors and the disarm reason.
    Lists J1939 IMUs (Angular Rate, Acceleration Sensor frames) by source address with
    their message rates and latest values. Exits non-zero when no drive answers.
    """
    codec = CanSimpleCodec()
    imu_codec = ImuCodec()
    drives: dict[int, DriveSeen] = {}
    imus: dict[int, ImuSeen] = {}
    if args.log:
        collect(codec, iter_log_sorted(args.log), drives, imus, imu_codec)
        where = args.log
    else:
        where = f"{args.interface}:{args.channel}"
        with opened_bus(args) as bus:
            if args.probe:
                for node in range(64):
                    bus.send(codec.request(node, Cmd.HEARTBEAT))
            collect(codec, _recv_for(bus, args.timeout), drives, imus, imu_codec)
            if drives and not args.passive:
                for node in sorted(drives):
                    bus.send(codec.request(node, Cmd.GET_ERROR))
                # Answers come within a few ms; stop as soon as every drive has answered.
                end = time.monotonic() + max(0.2, args.timeout / 2)
                while time.monotonic() < end and any(d.error is None for d in drives.values()):
                    collect(codec, _recv_for(bus, 0.02), drives)
    if not drives:
        _write_imus(imus, out)
        raise ToolError(
            f"no drive answered on {where}"
            + ("" if args.log else f" within {args.timeout:g} s")
            + " (no heartbeat seen)"
        )
    out.write(
        f"{'node':>4}  {'state':<22} {'axis errors':<24} {'procedure':<12} "
        f"{'hb ms':>6} {'enc Hz':>7}  active errors / disarm reason\n"
    )
    for node in sorted(drives):
        seen = drives[node]
        hb = seen.heartbeat
        assert hb is not None
        hb_period = seen.period_ms(seen.heartbeats)
        enc = seen.period_ms(seen.encoder_frames)
        try:
            proc = ProcedureResult(hb.procedure_result).name
        except ValueError:
            proc = str(hb.procedure_result)
        extra = "-"
        if seen.error is not None:
            extra = (
                f"{errors_text(seen.error.active_errors)} / {errors_text(seen.error.disarm_reason)}"
            )
        out.write(
            f"{node:>4}  {state_name(hb.axis_state):<22} {errors_text(hb.axis_error):<24} "
            f"{proc:<12} {'-' if hb_period is None else f'{hb_period:.0f}':>6} "
            f"{'-' if enc is None else f'{1000.0 / enc:.0f}':>7}  {extra}\n"
        )
    out.write(f"{len(drives)} drive(s) on {where}\n")
    _write_imus(imus, out, where)
    return 0


def _write_imus(imus: dict[int, ImuSeen], out: TextIO, where: str | None = None) -> None:
    if not imus:
        return
    out.write(
        f"{'imu':>4}  {'ARI Hz':>7} {'ACCS Hz':>8}  {'rate x/y/z deg/s':<26} accel x/y/z m/s^2\n"
    )
    for sa in sorted(imus):
        seen = imus[sa]
        ari, accs = seen.hz(seen.rate_frames), seen.hz(seen.accel_frames)
        rate = _xyz(seen.rate, math.degrees)
        accel = _xyz(seen.accel, float)
        out.write(
            f"{sa:>4}  {'-' if ari is None else f'{ari:.0f}':>7} "
            f"{'-' if accs is None else f'{accs:.0f}':>8}  {rate:<26} {accel}\n"
        )
    if where is not None:
        out.write(f"{len(imus)} IMU(s) on {where}\n")


def _xyz(msg, unit) -> str:
    if msg is None:
        return "-"
    return "/".join("n/a" if math.isnan(v) else f"{unit(v):.2f}" for v in msg.values)
