"""A minimal scripted CANSimple peer for the diffbot-can tests, and checks of the peer itself.

Not a plant: one thread per drive on a python-can bus, heartbeat and encoder frames on a
wall-clock schedule, a first-order wheel (velocity follows torque), state requests obeyed
at once, estop disarms, RTRs answered. It exists so the tools' tests do not depend on
PyBullet timing; the tests against sim's emulated drives live beside the others.
"""

from __future__ import annotations

import struct
import threading
import time
from contextlib import contextmanager

import can
import pytest

from diffbot_hw.protocol.codec import (
    BusVoltageCurrent,
    CanSimpleCodec,
    ClearErrors,
    Cmd,
    EncoderEstimates,
    Estop,
    FrameKind,
    GetError,
    Heartbeat,
    SetAxisState,
    SetInputTorque,
    Torques,
)
from diffbot_hw.protocol.enums import AxisError, AxisState

_channel_seq = iter(range(1_000_000))


def fresh_channel(prefix: str = "can-tools") -> str:
    """A virtual channel name no other test uses."""
    return f"{prefix}-{next(_channel_seq)}-{time.monotonic_ns()}"


class ScriptedDrive:
    """One emulated axis on its own virtual-bus handle."""

    def __init__(
        self,
        channel: str,
        node: int,
        *,
        hb_period: float = 0.1,
        enc_period: float = 0.01,
        gain: float = 10.0,
        watchdog: float = 0.3,
        ignore_idle: bool = False,
    ) -> None:
        self.node = node
        self.codec = CanSimpleCodec()
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.hb_period, self.enc_period = hb_period, enc_period
        self.gain = gain  # rev/s per Nm at steady state
        self.watchdog = watchdog
        self.ignore_idle = ignore_idle  # a broken drive that never leaves closed loop
        self.silent = False  # True: still listens, sends nothing (a cut feedback line)
        self.state = int(AxisState.IDLE)
        self.errors = 0
        self.torque = 0.0
        self.pos = 0.0
        self.vel = 0.0
        self.last_torque = 0.0
        self.received: list[tuple[float, object]] = []  # (time, typed message) from the host
        self.extra_frames: list[can.Message] = []  # sent once, at the next cycle
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"peer {node}")

    def start(self) -> ScriptedDrive:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()

    def _send(self, msg) -> None:
        if not self.silent:
            self.bus.send(self.codec.encode(self.node, msg))

    def _run(self) -> None:
        now = time.monotonic()
        next_hb, next_enc, last = now, now, now
        while not self._stop.is_set():
            frame = self.bus.recv(timeout=0.002)
            now = time.monotonic()
            if frame is not None:
                self._handle(frame, now)
            dt, last = now - last, now
            closed = self.state == AxisState.CLOSED_LOOP_CONTROL
            if closed and not self.ignore_idle and now - self.last_torque > self.watchdog:
                self.state, self.torque = int(AxisState.IDLE), 0.0
                self.errors |= int(AxisError.WATCHDOG_TIMER_EXPIRED)
            target = self.gain * self.torque if closed else 0.0
            self.vel += (target - self.vel) * min(1.0, dt / 0.05)
            self.pos += self.vel * dt
            while self.extra_frames:
                self.bus.send(self.extra_frames.pop(0))
            if self.silent:
                next_hb = next_enc = now
                continue
            if now >= next_enc:
                self._send(EncoderEstimates(self.pos, self.vel))
                next_enc += self.enc_period
            if now >= next_hb:
                self._send(Heartbeat(self.errors, self.state, 0, True))
                next_hb += self.hb_period

    def _handle(self, frame: can.Message, now: float) -> None:
        d = self.codec.decode(frame)
        if d.node_id != self.node:
            return
        if d.kind is FrameKind.RTR:
            answers = {
                Cmd.HEARTBEAT: Heartbeat(self.errors, self.state, 0, True),
                Cmd.GET_ERROR: GetError(self.errors, self.errors),
                Cmd.GET_ENCODER_ESTIMATES: EncoderEstimates(self.pos, self.vel),
                Cmd.GET_BUS_VOLTAGE_CURRENT: BusVoltageCurrent(24.0, 0.5),
                Cmd.GET_TORQUES: Torques(self.torque, 0.9 * self.torque),
            }
            if d.cmd in answers:
                self._send(answers[d.cmd])
            return
        if d.kind is not FrameKind.OK:
            return
        msg = d.msg
        self.received.append((now, msg))
        if isinstance(msg, SetAxisState):
            if msg.requested_state == AxisState.CLOSED_LOOP_CONTROL and self.errors:
                return
            if self.ignore_idle and self.state == AxisState.CLOSED_LOOP_CONTROL:
                return
            self.state = int(msg.requested_state)
            if self.state == AxisState.CLOSED_LOOP_CONTROL:
                self.last_torque = now
            else:
                self.torque = 0.0
        elif isinstance(msg, SetInputTorque):
            self.torque = msg.torque
            self.last_torque = now
        elif isinstance(msg, Estop):
            self.state, self.torque = int(AxisState.IDLE), 0.0
            self.errors |= int(AxisError.ESTOP_REQUESTED)
        elif isinstance(msg, ClearErrors):
            self.errors = 0


@contextmanager
def plant_on_virtual_bus():
    """sim's PyBullet plant (realtime mode) with its two emulated drives, nodes 0 and 1, on
    a fresh virtual channel; yields (channel, plant)."""
    from sim.plant import Plant
    from sim.scenario import SimConfig

    channel = fresh_channel("plant")
    bus = can.Bus(interface="virtual", channel=channel)
    plant = Plant(SimConfig(mode="realtime"), bus)
    plant.start()
    try:
        yield channel, plant
    finally:
        plant.stop()
        plant.close()
        bus.shutdown()
        if plant.error is not None:
            raise plant.error


@pytest.fixture(scope="module")
def plant():
    """Module-wide plant: (channel, plant). Tests leave its drives IDLE and error-free."""
    with plant_on_virtual_bus() as value:
        yield value


@contextmanager
def scripted_drives(channel: str, nodes=(0, 1), **kwargs):
    drives = [ScriptedDrive(channel, n, **kwargs).start() for n in nodes]
    try:
        yield drives
    finally:
        for d in drives:
            d.stop()


def test_peer_answers_rtr_and_sends_cyclic_frames():
    channel = fresh_channel()
    codec = CanSimpleCodec()
    with scripted_drives(channel, nodes=(3,)), can.Bus(interface="virtual", channel=channel) as bus:
        bus.send(codec.request(3, Cmd.GET_BUS_VOLTAGE_CURRENT))
        kinds = set()
        voltage = None
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            frame = bus.recv(0.05)
            if frame is None:
                continue
            d = codec.decode(frame)
            kinds.add(d.cmd)
            if d.cmd == Cmd.GET_BUS_VOLTAGE_CURRENT:
                voltage = d.msg.voltage
    assert {Cmd.HEARTBEAT, Cmd.GET_ENCODER_ESTIMATES} <= kinds
    assert voltage == 24.0


def test_peer_watchdog_disarms_without_torque_commands():
    channel = fresh_channel()
    codec = CanSimpleCodec()
    with scripted_drives(channel, nodes=(0,), watchdog=0.1) as (drive,):
        with can.Bus(interface="virtual", channel=channel) as bus:
            bus.send(codec.encode(0, SetAxisState(int(AxisState.CLOSED_LOOP_CONTROL))))
            time.sleep(0.3)
    assert drive.state == AxisState.IDLE
    assert drive.errors & AxisError.WATCHDOG_TIMER_EXPIRED


def bad_dlc_frame(node: int) -> can.Message:
    """An encoder frame cut to 4 bytes (the codec classifies it BAD_DLC)."""
    return can.Message(
        arbitration_id=(node << 5) | Cmd.GET_ENCODER_ESTIMATES,
        is_extended_id=False,
        data=struct.pack("<f", 1.0),
    )
