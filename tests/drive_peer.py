"""A scripted CANSimple drive for tests: answers like an ODrive axis, or misbehaves on purpose.

Behaviours (per node):
  "normal"      follows state requests after `transition_delay`
  "silent"      never sends anything (a drive that is not there)
  "refuse"      heartbeats, but ignores state requests (stays where it is)
  "error"       a CLOSED_LOOP request sets `error_bits` and leaves the axis IDLE
  "drop"        reaches CLOSED_LOOP, then after `drop_after` s falls back to IDLE with
                `drop_error` set (0 for a silent drop)
Everything received is recorded in `received` as (node_id, message) for assertions.
Run as a script it serves the nodes behind a python-can-remote server (see test_remote.py).
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field

import can

from diffbot_hw.protocol import codec as C
from diffbot_hw.protocol.enums import AxisError, AxisState


@dataclass
class PeerNode:
    node_id: int
    behaviour: str = "normal"
    state: int = AxisState.IDLE
    error: int = 0
    procedure_result: int = 0
    pos: float = 0.0
    vel: float = 0.0
    torque: float = 0.0
    error_bits: int = int(AxisError.DRV_FAULT)
    drop_after: float = 0.15
    drop_error: int = 0
    transition_delay: float = 0.0
    control_mode: int | None = None
    input_mode: int | None = None
    limits: tuple[float, float] | None = None
    # pending transition: (time, state)
    pending: tuple[float, int] | None = None
    drop_at: float | None = None
    received: list = field(default_factory=list)


class DrivePeer:
    """Drive emulator thread on a python-can bus (virtual in-process, or the remote server's)."""

    def __init__(
        self,
        bus: can.BusABC,
        nodes: list[PeerNode],
        *,
        heartbeat_period: float = 0.02,
        encoder_period: float = 0.01,
    ) -> None:
        self.bus = bus
        self.codec = C.CanSimpleCodec()
        self.nodes = {n.node_id: n for n in nodes}
        self.heartbeat_period = heartbeat_period
        self.encoder_period = encoder_period
        self.received: list[tuple[int, object]] = []
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="drive-peer", daemon=True)

    def start(self) -> DrivePeer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def __enter__(self) -> DrivePeer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def messages(self, node_id: int, cls: type) -> list:
        with self.lock:
            return [m for n, m in self.received if n == node_id and isinstance(m, cls)]

    def _send(self, node_id: int, msg: object) -> None:
        try:
            self.bus.send(self.codec.encode(node_id, msg), timeout=0.1)
        except can.CanError:
            pass

    def _heartbeat(self, node: PeerNode) -> C.Heartbeat:
        return C.Heartbeat(node.error, int(node.state), node.procedure_result, False)

    def _run(self) -> None:
        next_hb = next_enc = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            for node in self.nodes.values():
                if node.pending and now >= node.pending[0]:
                    node.state = node.pending[1]
                    node.pending = None
                    if node.behaviour == "drop" and node.state == AxisState.CLOSED_LOOP_CONTROL:
                        node.drop_at = now + node.drop_after
                if node.drop_at is not None and now >= node.drop_at:
                    node.state, node.error, node.drop_at = AxisState.IDLE, node.drop_error, None
            if now >= next_hb:
                next_hb = now + self.heartbeat_period
                for node in self.nodes.values():
                    if node.behaviour != "silent":
                        self._send(node.node_id, self._heartbeat(node))
            if now >= next_enc:
                next_enc = now + self.encoder_period
                for node in self.nodes.values():
                    if node.behaviour != "silent":
                        self._send(node.node_id, C.EncoderEstimates(node.pos, node.vel))
            timeout = max(0.0, min(next_hb, next_enc) - time.monotonic())
            frame = self.bus.recv(timeout)
            if frame is not None:
                self._handle(frame)

    def _handle(self, frame: can.Message) -> None:
        decoded = self.codec.decode(frame)
        node = self.nodes.get(decoded.node_id)
        if node is None or node.behaviour == "silent":
            return
        if decoded.kind is C.FrameKind.RTR:
            with self.lock:
                self.received.append((node.node_id, ("RTR", decoded.cmd)))
            answer = {
                C.Cmd.GET_TORQUES: lambda: C.Torques(node.torque, 0.9 * node.torque),
                C.Cmd.GET_BUS_VOLTAGE_CURRENT: lambda: C.BusVoltageCurrent(24.0, 1.5),
                C.Cmd.GET_ERROR: lambda: C.GetError(node.error, node.error),
                C.Cmd.GET_ENCODER_ESTIMATES: lambda: C.EncoderEstimates(node.pos, node.vel),
                C.Cmd.HEARTBEAT: lambda: self._heartbeat(node),
            }.get(C.Cmd(decoded.cmd))
            if answer is not None:
                self._send(node.node_id, answer())
            return
        if decoded.kind is not C.FrameKind.OK:
            return
        msg = decoded.msg
        with self.lock:
            self.received.append((node.node_id, msg))
        if isinstance(msg, C.SetInputTorque):
            node.torque = msg.torque
        elif isinstance(msg, C.SetControllerMode):
            node.control_mode, node.input_mode = msg.control_mode, msg.input_mode
        elif isinstance(msg, C.SetLimits):
            node.limits = (msg.vel_limit, msg.current_limit)
        elif isinstance(msg, C.ClearErrors):
            node.error = 0
        elif isinstance(msg, C.Estop):
            node.state, node.error = AxisState.IDLE, node.error | AxisError.ESTOP_REQUESTED
        elif isinstance(msg, C.SetAxisState):
            self._request_state(node, msg.requested_state)

    def _request_state(self, node: PeerNode, state: int) -> None:
        if node.behaviour == "refuse":
            return
        if node.behaviour == "error" and state == AxisState.CLOSED_LOOP_CONTROL:
            node.error |= node.error_bits
            node.state = AxisState.IDLE
            return
        if node.error and state != AxisState.IDLE:
            return  # an ODrive in error does not arm
        node.pending = (time.monotonic() + node.transition_delay, int(state))


def main() -> None:
    """Serve drive nodes behind a loopback python-can-remote server until stdin closes.

    argv: channel node_id[:behaviour] ...  Prints the client URL on stdout.
    """
    from diffbot_hw.bus import serve_remote

    channel, specs = sys.argv[1], sys.argv[2:]
    nodes = []
    for spec in specs:
        node_id, _, behaviour = spec.partition(":")
        nodes.append(PeerNode(int(node_id), behaviour or "normal", pos=1.0, vel=20.0))
    handle = serve_remote(channel)
    bus = can.Bus(interface="virtual", channel=channel)
    with DrivePeer(bus, nodes):
        print(handle.url, flush=True)
        sys.stdin.read()
    handle.stop()
    bus.shutdown()


if __name__ == "__main__":
    main()
