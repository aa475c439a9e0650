"""`diffbot-can send`: one command to one or more drives, through diffbot_hw's Axis.

Safety rules:

- Reads never change an axis: `send get` sends RTR requests only and leaves every drive
  as it found it (also one a running diffbotd is driving).
- The tool idles only the axes it armed or put in a state itself: whatever the action and
  however the command ends (normally, on an error, on Ctrl-C or SIGTERM), each of those is
  sent zero torque and IDLE, confirmed by its heartbeat; a drive that cannot be confirmed
  idle makes the command fail loudly. An axis another host is driving is not touched.
- Before an action that changes an axis (clear, state, torque, idle) the tool listens for
  OTHER_HOST_WINDOW s; a host command frame (codec.host_commands) to an addressed node that
  it did not send itself means another host (a running diffbotd) is in charge, and the
  tool refuses without --force. It also stops when such frames appear while it holds a
  drive. `estop` is never refused.
- Torque and every axis state but IDLE (calibrations, closed loop, homing, ...) move or
  energise the motor and need --yes.
- Torque is only ever applied for a bounded --duration (at most MAX_TORQUE_DURATION),
  inside the Axis's torque-model window and its absolute torque limit, and the report
  gives the torque actually sent after that clamping, not the one asked for.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import signal
import sys
import threading
import time
from collections.abc import Iterator
from typing import TextIO

from diffbot_hw.arming import Armed, ArmingError
from diffbot_hw.bus import DriveBus
from diffbot_hw.drive import WheelDrive
from diffbot_hw.motor import Axis, AxisFault
from diffbot_hw.protocol.codec import CanSimpleCodec, Cmd, SetAxisState
from diffbot_hw.protocol.enums import AxisState, ProcedureResult
from tools.candiag.format import FrameText, errors_text, state_name
from tools.candiag.source import ToolError, add_bus_args, command_parser, open_bus_from_args

MAX_TORQUE_DURATION = 10.0  # s: longest a torque is ever held by this tool
MAX_HOLD = 10.0  # s: longest closed loop (at zero torque) is held by `send state`
OTHER_HOST_WINDOW = 0.5  # s: host commands seen this recently mean another host is driving

EXAMPLES = """\
examples:
  diffbot-can send get --node 0 error            # RTR Get_Error and print the answer
  diffbot-can send get --node 1 bus_voltage_current
  diffbot-can send clear --node 0 --node 1       # clear errors on both wheels
  diffbot-can send state --node 0 full_calibration_sequence --timeout 30 --yes
  diffbot-can send state --node 0 closed_loop_control --hold 2 --yes   # then back to IDLE
  diffbot-can send torque --node 0 --torque 0.3 --duration 2 --yes     # 0.3 Nm for 2 s
  diffbot-can send idle --node 0
  diffbot-can send estop --node 0 --node 1
Reads (get) never change a drive. Every drive the command armed or put in a state is left
zero torque and IDLE when it ends (also on Ctrl-C); others are not touched. clear, state,
torque and idle refuse a drive another host sent commands to in the last 0.5 s (--force
overrides); torque and every state but idle need --yes.
"""

_GET_CHOICES = {
    "heartbeat": Cmd.HEARTBEAT,
    "error": Cmd.GET_ERROR,
    "encoder": Cmd.GET_ENCODER_ESTIMATES,
    "encoder_estimates": Cmd.GET_ENCODER_ESTIMATES,
    "bus_voltage": Cmd.GET_BUS_VOLTAGE_CURRENT,
    "bus_voltage_current": Cmd.GET_BUS_VOLTAGE_CURRENT,
    "torques": Cmd.GET_TORQUES,
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = command_parser(
        sub,
        "send",
        "request a state, clear errors, torque for a bounded time, estop, read a Get_",
        "Send one command to the addressed drives and report what they answer. "
        "Reads (get) never change a drive; a drive the command armed is left zero torque "
        "and IDLE when it ends. A drive another host (a running diffbotd) is commanding is "
        "refused without --force. To watch a running robot use get, dump, monitor or scan.",
        EXAMPLES,
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True

    def action(
        name: str, help_text: str, guarded: bool = True, moves: bool = False
    ) -> argparse.ArgumentParser:
        a = command_parser(actions, name, help_text, help_text, EXAMPLES)
        add_bus_args(a)
        a.add_argument(
            "-n",
            "--node",
            type=int,
            action="append",
            required=True,
            help="node id of the drive (repeatable)",
        )
        a.add_argument(
            "--timeout",
            type=float,
            default=1.0,
            help="seconds to wait for a heartbeat / confirmation (default 1)",
        )
        if guarded:
            a.add_argument(
                "--force",
                action="store_true",
                help="act even on a drive another host sent commands to in the last "
                f"{OTHER_HOST_WINDOW:g} s (a running diffbotd: it will stop with a fault); "
                "a hold still stops when that host goes on commanding",
            )
        if moves:
            a.add_argument(
                "--yes",
                action="store_true",
                help="confirm that the motor may be energised and turn (required)",
            )
        a.set_defaults(run=run)
        return a

    a = action("get", "RTR-request a Get_ message and print the answer", guarded=False)
    a.add_argument("message", choices=sorted(_GET_CHOICES), help="what to read")
    action("clear", "clear active errors").add_argument(
        "--identify", action="store_true", help="also blink the drive's LED"
    )
    a = action(
        "state",
        "request an axis state and wait until the heartbeat confirms it (every state but "
        "idle needs --yes)",
        moves=True,
    )
    a.add_argument("state", help="AxisState name (idle, closed_loop_control, ...) or number")
    a.add_argument(
        "--hold",
        type=float,
        help=f"closed loop only: hold it at zero torque this long [s] (required, <= "
        f"{MAX_HOLD:g}), then IDLE",
    )
    a.add_argument(
        "--feedback-timeout",
        type=float,
        default=0.5,
        help="stop (and IDLE) when heartbeat or encoder is older than this [s] (default 0.5)",
    )
    a = action(
        "torque",
        "apply a motor torque [Nm] for a bounded time, then IDLE (needs --yes)",
        moves=True,
    )
    a.add_argument("--torque", type=float, required=True, help="motor torque [Nm]")
    a.add_argument(
        "--duration",
        type=float,
        required=True,
        help=f"how long [s] to hold it (required, <= {MAX_TORQUE_DURATION:g})",
    )
    a.add_argument("--rate", type=float, default=100.0, help="command rate [Hz] (default 100)")
    a.add_argument(
        "--feedback-timeout",
        type=float,
        default=0.5,
        help="stop (and IDLE) when heartbeat or encoder is older than this [s] (default 0.5)",
    )
    a.add_argument(
        "--torque-limit",
        type=float,
        help="absolute motor torque limit [Nm] on top of the torque model (default: the "
        f"axis's in --config, else {WheelDrive.torque_limit:g}; never above --config's)",
    )
    action("idle", "zero torque and IDLE")
    action("estop", "emergency stop (the drive disarms with ESTOP_REQUESTED)", guarded=False)


def parse_state(text: str) -> AxisState:
    key = text.strip().upper().replace("-", "_")
    aliases = {"CLOSED_LOOP": "CLOSED_LOOP_CONTROL", "CLOSED": "CLOSED_LOOP_CONTROL"}
    key = aliases.get(key, key)
    try:
        return AxisState(int(key, 0))
    except ValueError:
        pass
    try:
        return AxisState[key]
    except KeyError:
        names = ", ".join(s.name.lower() for s in AxisState)
        raise ToolError(f"unknown axis state {text!r}; known: {names}", status=2) from None


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM ends the command the way Ctrl-C does, so the idle-on-exit path runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):  # noqa: ARG001
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


class HostWatch:
    """Host command frames received per node: what another host sends to the drives.

    A frame listener on the tool's DriveBus. The bus does not hand a process its own
    frames (python-can's receive_own_messages is off; SocketCAN and the remote bridge
    keep that), and the tool listens before it sends anything itself, so every host
    command seen comes from someone else.
    """

    def __init__(self, codec: CanSimpleCodec, clock=time.monotonic) -> None:
        self._commands = codec.host_commands
        self._codec = codec
        self._clock = clock
        self.started = clock()
        self._last: dict[int, tuple[float, int]] = {}  # node -> (rx time, cmd)
        self._counts: dict[int, int] = {}

    def on_rx(self, frame, decoded, t: float) -> None:
        if frame.is_remote_frame or frame.is_error_frame or frame.is_extended_id:
            return
        cmd = frame.arbitration_id & 0x1F
        if cmd not in self._commands:
            return
        node = frame.arbitration_id >> 5 & 0x3F
        self._last[node] = (self._clock(), cmd)
        self._counts[node] = self._counts.get(node, 0) + 1

    def seen_since(self, node: int, since: float) -> tuple[int, str] | None:
        """(frames so far, name of the last command) if a host command to `node` arrived
        after `since` (monotonic), else None."""
        last = self._last.get(node)
        if last is None or last[0] < since:
            return None
        return self._counts[node], self._codec.message_for(last[1]).name.split("_", 1)[1]

    def wait_window(self, window: float) -> None:
        """Block until the watch has listened for `window` s."""
        left = self.started + window - self._clock()
        if left > 0:
            time.sleep(left)


def run(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    _check_args(args)
    codec = CanSimpleCodec()
    where = f"{args.interface}:{args.channel}"
    drive_bus = DriveBus(open_bus_from_args(args), codec, name=where)
    watch = HostWatch(codec)
    drive_bus.add_frame_listener(watch.on_rx)
    args.host_watch = watch
    axes: list[Axis] = []
    commanded: set[int] = set()
    status = 0
    cause: BaseException | None = None
    with _sigterm_as_interrupt():
        try:
            drive_bus.start()
            for node in dict.fromkeys(args.node):
                axes.append(Axis(drive_bus, axis_config(args, node)))
            _wait_heartbeats(axes, args.timeout, where)
            if hasattr(args, "force"):
                _refuse_other_host(axes, watch, args.force, out)
            status = _ACTIONS[args.action](args, axes, commanded, codec, out)
        except (AxisFault, ArmingError) as exc:
            cause = ToolError(str(exc))
            raise cause from None
        except (ToolError, KeyboardInterrupt) as exc:
            cause = exc
            raise
        finally:
            try:
                _leave_safe(axes, commanded, args.timeout, out)
            except ToolError as stuck:
                # Both matter: why the command stopped, and that a drive may still be armed.
                if isinstance(cause, ToolError):
                    raise ToolError(f"{cause}; then {stuck}") from None
                raise
            finally:
                drive_bus.close()
    return status


def _refuse_other_host(axes: list[Axis], watch: HostWatch, force: bool, out: TextIO) -> None:
    """Listen OTHER_HOST_WINDOW s; refuse (unless forced) a node another host commands."""
    watch.wait_window(OTHER_HOST_WINDOW)
    since = time.monotonic() - OTHER_HOST_WINDOW
    busy = []
    for axis in axes:
        seen = watch.seen_since(axis.node_id, since)
        if seen is not None:
            busy.append(f"node {axis.node_id} ({seen[0]} command frame(s), last {seen[1]})")
    if not busy:
        return
    what = "; ".join(busy)
    if force:
        out.write(f"--force: acting although another host is commanding {what}\n")
        return
    raise ToolError(
        f"another host is commanding {what} in the last {OTHER_HOST_WINDOW:g} s: refused, "
        "nothing sent (stop that host first, or pass --force; `send get` reads without "
        "touching the drive)"
    )


def axis_config(args: argparse.Namespace, node: int) -> WheelDrive:
    """The drive's WheelDrive: from --config's [axes] when one has this node id (the
    daemon's direction, gearing, torque model and limit), else the defaults (the same
    class and defaults the daemon uses); an explicit --torque-limit lowers the limit,
    never raises it above the config's."""
    cfg = getattr(args, "daemon_config", None)
    base = WheelDrive(node_id=node)
    if cfg is not None:
        for drive in (cfg.left, cfg.right):
            if drive.node_id == node:
                base = drive
    limit = getattr(args, "torque_limit", None)
    if limit is not None and (cfg is None or limit < base.torque_limit):
        base = dataclasses.replace(base, torque_limit=limit)
    return base


def _check_args(args: argparse.Namespace) -> None:
    for node in args.node:
        if not 0 <= node <= 63:
            raise ToolError(f"node id {node} outside 0..63", status=2)
    if args.timeout <= 0:
        raise ToolError("--timeout must be positive", status=2)
    if getattr(args, "feedback_timeout", 1.0) <= 0:
        raise ToolError("--feedback-timeout must be positive", status=2)
    if args.action == "torque":
        if not args.yes:
            raise ToolError(
                "torque turns the motor: pass --yes to confirm (nothing was sent)", status=2
            )
        if not math.isfinite(args.torque):
            raise ToolError("--torque must be finite", status=2)
        if not 0 < args.duration <= MAX_TORQUE_DURATION:
            raise ToolError(
                f"--duration must be in (0, {MAX_TORQUE_DURATION:g}] s, got {args.duration:g}",
                status=2,
            )
        if args.torque_limit is not None and not (
            math.isfinite(args.torque_limit) and args.torque_limit > 0
        ):
            raise ToolError("--torque-limit must be positive", status=2)
        if not 1.0 <= args.rate <= 1000.0:
            raise ToolError("--rate must be in [1, 1000] Hz", status=2)
    if args.action == "state":
        state = parse_state(args.state)
        if state != AxisState.IDLE and not args.yes:
            raise ToolError(
                f"state {state.name.lower()} energises the motor (calibration or motion): "
                "pass --yes to confirm (nothing was sent)",
                status=2,
            )
        if state == AxisState.CLOSED_LOOP_CONTROL:
            if args.hold is None:
                raise ToolError(
                    "closed_loop_control needs --hold SECONDS: send never leaves a drive in "
                    "closed loop (use `send torque` to move it)",
                    status=2,
                )
            if not 0 < args.hold <= MAX_HOLD:
                raise ToolError(f"--hold must be in (0, {MAX_HOLD:g}] s", status=2)


def _wait_heartbeats(axes: list[Axis], timeout: float, where: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end and any(a.heartbeat is None for a in axes):
        time.sleep(0.005)
    missing = [a.node_id for a in axes if a.heartbeat is None]
    if missing:
        nodes = ", ".join(str(n) for n in missing)
        raise ToolError(f"no heartbeat from node {nodes} on {where} within {timeout:g} s")


def _heartbeat_after(axis: Axis, t: float, count: int, timeout: float):
    """The `count`-th heartbeat received after monotonic time t, or None on timeout."""
    end = time.monotonic() + timeout
    seen_time = t
    seen = 0
    while time.monotonic() < end:
        hb = axis.heartbeat
        if hb is not None and hb.time > seen_time:
            seen_time = hb.time
            seen += 1
            if seen >= count:
                return hb.value
        time.sleep(0.002)
    return None


def _hb_text(hb) -> str:
    return (
        f"state {state_name(hb.axis_state)}, errors {errors_text(hb.axis_error)}, "
        f"procedure {_proc_name(hb.procedure_result)}"
    )


def _proc_name(value: int) -> str:
    try:
        return ProcedureResult(value).name
    except ValueError:
        return str(value)


def _do_get(args, axes, commanded, codec, out) -> int:
    cmd = _GET_CHOICES[args.message]
    text = FrameText(codec)
    failed = []
    for axis in axes:
        answer = axis.fetch(cmd, timeout=args.timeout)
        if answer is None:
            failed.append(axis.node_id)
            continue
        frame = codec.encode(axis.node_id, answer.value)
        signals = "  ".join(f"{n}={v}" for n, v in text.signals(frame, int(cmd)))
        out.write(f"node {axis.node_id} {text.message_name(int(cmd))}: {signals}\n")
    if failed:
        raise ToolError(
            f"no answer to {text.message_name(int(cmd))} from node "
            f"{', '.join(map(str, failed))} within {args.timeout:g} s"
        )
    return 0


def _send_and_report(args, axes, out, send, frame: str, done: str) -> int:
    """``send(axis)`` to each axis (False: the ``frame`` could not be sent), then report
    the state of the second heartbeat after it (the first may predate the command)."""
    for axis in axes:
        t = time.monotonic()
        if not send(axis):
            raise ToolError(f"node {axis.node_id}: could not send {frame}")
        hb = _heartbeat_after(axis, t, 2, args.timeout)
        if hb is None:
            raise ToolError(f"node {axis.node_id}: no heartbeat after {frame}")
        out.write(f"node {axis.node_id}: {done}; now {_hb_text(hb)}\n")
    return 0


def _do_clear(args, axes, commanded, codec, out) -> int:
    def clear(axis: Axis) -> bool:
        return axis.clear_errors(identify=args.identify)

    return _send_and_report(args, axes, out, clear, "Clear_Errors", "errors cleared")


def _do_state(args, axes, commanded, codec, out) -> int:
    state = parse_state(args.state)
    if state == AxisState.CLOSED_LOOP_CONTROL:
        with _arming(axes, commanded, args.timeout):
            _report_armed(axes, out)
            out.write(f"holding closed loop at zero torque for {args.hold:g} s\n")
            _hold(
                axes, lambda _: 0.0, args.hold, 100.0, None, args.feedback_timeout, args.host_watch
            )
        return 0
    failures = []
    for axis in axes:
        t = time.monotonic()
        if state == AxisState.IDLE:
            hb = axis.request_state(state, args.timeout)
            out.write(f"node {axis.node_id}: {_hb_text(hb)}\n")
            continue
        # A procedure (calibration, homing, ...) runs and returns the axis to IDLE; report
        # its result. Wait for two heartbeats first: one may have left before the request.
        commanded.add(axis.node_id)  # ours from now on: idled on every way out
        if not axis.bus.send_msg(axis.node_id, _set_state(state)):
            raise ToolError(f"node {axis.node_id}: could not send Set_Axis_State")
        end = t + args.timeout
        hb = _heartbeat_after(axis, t, 2, args.timeout)
        if hb is None:
            raise ToolError(f"node {axis.node_id}: no heartbeat after requesting {state.name}")
        while hb.axis_state != AxisState.IDLE or hb.procedure_result == ProcedureResult.BUSY:
            left = end - time.monotonic()
            nxt = _heartbeat_after(axis, axis.heartbeat.time, 1, left) if left > 0 else None
            if nxt is None:
                break
            hb = nxt
        done = hb.axis_state == AxisState.IDLE and hb.procedure_result != ProcedureResult.BUSY
        if done:
            out.write(f"node {axis.node_id}: {state.name} finished; now {_hb_text(hb)}\n")
        else:
            out.write(
                f"node {axis.node_id}: {state.name} still running after {args.timeout:g} s; "
                f"{_hb_text(hb)}\n"
            )
        if not done or hb.procedure_result != ProcedureResult.SUCCESS or hb.axis_error:
            failures.append(axis.node_id)
    if failures:
        raise ToolError(f"{state.name} did not succeed on node {', '.join(map(str, failures))}")
    return 0


def _set_state(state: int) -> SetAxisState:
    return SetAxisState(int(state))


def _arming(axes: list[Axis], commanded: set[int], timeout: float) -> Armed:
    """The one arming routine (diffbot_hw.arming): torque mode, CLOSED_LOOP_CONTROL on
    every axis confirmed by heartbeat, zero torque fed meanwhile; on exit zero torque and
    IDLE, confirmed (three tries)."""
    for axis in axes:
        _wait_encoder(axis, timeout)
    commanded.update(a.node_id for a in axes)
    return Armed(
        axes,
        startup_timeout=timeout,
        state_timeout=timeout,
        confirm_timeout=min(timeout, 0.5),
        retries=2,
        hold=False,
        clear_errors=False,
    )


def _report_armed(axes: list[Axis], out: TextIO) -> None:
    for axis in axes:
        out.write(f"node {axis.node_id}: {_hb_text(axis.heartbeat.value)}\n")


def _wait_encoder(axis: Axis, timeout: float) -> None:
    end = time.monotonic() + timeout
    while axis.encoder is None and time.monotonic() < end:
        time.sleep(0.002)
    if axis.encoder is None:
        # Without a measured speed the torque window is (0, 0): nothing could be applied.
        raise ToolError(f"node {axis.node_id}: no encoder estimate within {timeout:g} s")


@dataclasses.dataclass
class Applied:
    """The torques [Nm] one axis was actually sent while held (after clamping)."""

    requested: float
    lo: float = math.inf
    hi: float = -math.inf
    commands: int = 0
    clamped: int = 0  # commands the window or the torque limit cut down

    def add(self, cmd) -> None:
        self.lo = min(self.lo, cmd.torque)
        self.hi = max(self.hi, cmd.torque)
        self.commands += 1
        # float32 on the wire: a difference beyond its rounding is a clamp
        if abs(cmd.torque - cmd.requested) > 1e-6 * max(1.0, abs(cmd.requested)):
            self.clamped += 1

    def text(self) -> str:
        if not self.commands:
            return "nothing applied"
        lo, hi = self.lo, self.hi
        value = f"{hi:+.4f} Nm" if abs(hi - lo) < 5e-5 else f"{lo:+.4f}..{hi:+.4f} Nm"
        clamp = f", clamped in {self.clamped} of {self.commands} commands" if self.clamped else ""
        return f"applied {value} (requested {self.requested:+.4f} Nm{clamp})"


def _hold(
    axes,
    torque_of,
    duration: float,
    rate: float,
    out: TextIO | None,
    max_age: float,
    watch: HostWatch | None = None,
) -> dict[int, Applied]:
    """Send torque_of(axis) to every axis at `rate` for `duration` s (feeds the watchdog).

    Before each command, the axis's sample must be fault-free (diffbot_hw's judgement on
    receipt: closed loop without errors, no corrupt or implausible frame) with a heartbeat
    and an encoder estimate younger than `max_age` s, and no other host may have sent the
    axis a command since the hold began (`watch`): otherwise the command stops and the
    drives are idled. The torque is clamped against that same sample's window; what was
    sent is returned per node.
    """
    period = 1.0 / rate
    start = time.monotonic()
    next_t = start
    next_print = start
    applied = {a.node_id: Applied(torque_of(a)) for a in axes}
    while (now := time.monotonic()) - start < duration:
        for axis in axes:
            sample = axis.read()
            hb = sample.heartbeat.value
            if hb.axis_state != AxisState.CLOSED_LOOP_CONTROL or hb.axis_error:
                raise ToolError(f"node {axis.node_id} left closed loop: {_hb_text(hb)}")
            fault = sample.judge(max_age, max_age)
            if fault is not None:
                raise ToolError(f"stopped: {fault}")
            other = watch.seen_since(axis.node_id, start) if watch is not None else None
            if other is not None:
                raise ToolError(
                    f"stopped: another host sent node {axis.node_id} {other[1]} while this "
                    "command held it"
                )
            cmd = axis.write_torque(torque_of(axis), sample)
            if not cmd.sent:
                raise ToolError(f"node {axis.node_id}: torque command could not be sent")
            applied[axis.node_id].add(cmd)
            if out is not None and now >= next_print:
                enc = sample.encoder.value
                out.write(
                    f"t={now - start:6.3f} s  node {axis.node_id}  torque {cmd.torque:+.4f} Nm "
                    f"(window {cmd.lo:+.3f}..{cmd.hi:+.3f})  pos {enc.pos:+.4f} rev  "
                    f"vel {enc.vel:+.4f} rev/s\n"
                )
        if out is not None and now >= next_print:
            next_print = now + 0.25
        # Absolute deadlines without drift; after a stall, resume the rate rather than
        # sending the missed commands in a burst.
        next_t = max(next_t + period, time.monotonic() - period)
        time.sleep(max(0.0, next_t - time.monotonic()))
    return applied


def _do_torque(args, axes, commanded, codec, out) -> int:
    for axis in axes:
        limit = axis.config.torque_limit
        if abs(args.torque) > limit:
            out.write(
                f"node {axis.node_id}: --torque {args.torque:+g} Nm is beyond the torque limit "
                f"{limit:g} Nm: at most {math.copysign(limit, args.torque):+g} Nm is applied\n"
            )
    with _arming(axes, commanded, args.timeout):
        _report_armed(axes, out)
        start = {a.node_id: a.encoder.value.pos for a in axes}
        applied = _hold(
            axes,
            lambda _: args.torque,
            args.duration,
            args.rate,
            out,
            args.feedback_timeout,
            args.host_watch,
        )
    for axis in axes:
        enc = axis.encoder.value
        out.write(
            f"node {axis.node_id}: {applied[axis.node_id].text()} for {args.duration:g} s; "
            f"moved {enc.pos - start[axis.node_id]:+.4f} rev, now {enc.vel:+.4f} rev/s\n"
        )
    return 0


def _do_idle(args, axes, commanded, codec, out) -> int:
    for axis in axes:
        commanded.add(axis.node_id)
        if not axis.idle(timeout=args.timeout):
            raise ToolError(f"node {axis.node_id}: IDLE not confirmed within {args.timeout:g} s")
        out.write(f"node {axis.node_id}: {_hb_text(axis.heartbeat.value)}\n")
    return 0


def _do_estop(args, axes, commanded, codec, out) -> int:
    return _send_and_report(args, axes, out, lambda axis: axis.estop(), "Estop", "estop sent")


_ACTIONS = {
    "get": _do_get,
    "clear": _do_clear,
    "state": _do_state,
    "torque": _do_torque,
    "idle": _do_idle,
    "estop": _do_estop,
}


def _leave_safe(axes: list[Axis], commanded: set[int], timeout: float, out: TextIO) -> None:
    """Zero torque and IDLE, confirmed, for every axis this command armed or put in a
    state. Others are left alone: one in closed loop is another host's (a running
    diffbotd), and idling it would stop that host's run."""
    stuck = []
    for axis in axes:
        if axis.node_id not in commanded:
            continue
        ok = False
        for _ in range(3):  # a lost frame must not leave the motor armed
            try:
                if axis.idle(timeout=min(timeout, 0.5)):
                    ok = True
                    break
            except KeyboardInterrupt:
                continue  # a second Ctrl-C must not skip the idle
        if ok:
            out.write(f"node {axis.node_id}: zero torque, IDLE confirmed\n")
        else:
            stuck.append(axis.node_id)
    out.flush()
    if stuck:
        nodes = ", ".join(map(str, stuck))
        raise ToolError(f"could not confirm IDLE on node {nodes}: check the drive NOW")
