"""The host's tests' drives: sim's emulated ODrive axes (sim/drive.py) on a bench rig
(sim/drive_rig.py), some misbehaving on purpose (sim/faults.py MisbehavingDrive).

`bench_drive(node, behaviour, ...)` builds one axis (behaviours: sim.faults.MISBEHAVIOURS);
`DriveRig(bus, axes, wheel)` serves them on a python-can bus and records what the host sent.
The defaults suit host tests: a fast heartbeat (20 ms) so confirmations are quick, the
watchdog off (the firmware's default) unless asked for, a short reboot.
Run as a script it serves the nodes behind a python-can-remote server (see test_remote.py).
"""

from __future__ import annotations

import sys
from contextlib import contextmanager

import can
from conftest import CODEC

from diffbot_hw.protocol.enums import AxisError
from sim.drive import DriveParams
from sim.drive_rig import DriveRig, FreeWheel
from sim.faults import MisbehavingDrive, Misbehaviour

__all__ = [
    "GEAR_RATIO",
    "WHEEL_RADIUS",
    "DriveRig",
    "FreeWheel",
    "bench_axes",
    "bench_drive",
    "bench_rig",
]

# diffbot_hw.motor.AxisConfig's defaults, so the host's conversions match the drive's.
GEAR_RATIO = 20.0
WHEEL_RADIUS = 0.2


def bench_drive(
    node_id: int,
    behaviour: str = "normal",
    *,
    state_delay: float = 0.0,
    heartbeat_period: float = 0.02,
    encoder_period: float = 0.01,
    watchdog_timeout: float = 0.0,
    reboot_time: float = 0.05,
    error_bits: int = int(AxisError.DRV_FAULT),
    drop_after: float = 0.15,
    drop_error: int = 0,
    direction: int = 1,
) -> MisbehavingDrive:
    how = Misbehaviour(behaviour, int(error_bits), drop_after, drop_error)
    params = DriveParams(
        node_id=node_id,
        direction=direction,
        heartbeat_period=heartbeat_period,
        encoder_period=encoder_period,
        watchdog_timeout=watchdog_timeout,
        reboot_time=reboot_time,
    )
    return MisbehavingDrive(
        params, WHEEL_RADIUS, GEAR_RATIO, CODEC, how=how, state_delay=state_delay
    )


@contextmanager
def bench_rig(channel: str, nodes=(0, 1), wheel: FreeWheel | None = None, **drive_kw):
    """A running rig with `bench_drive(node, **drive_kw)` for each node on its own handle
    of virtual `channel`."""
    bus = can.Bus(interface="virtual", channel=channel)
    rig = DriveRig(bus, [bench_drive(n, **drive_kw) for n in nodes], wheel, codec=CODEC)
    rig.start()
    try:
        yield rig
    finally:
        rig.stop()
        bus.shutdown()
        if rig.error is not None:
            raise rig.error


@contextmanager
def bench_axes(specs, name: str = "bench"):
    """``bench_drive(*spec)`` for each spec served on a fresh virtual channel, and the
    robot side's :class:`Axis` of each on a started DriveBus: yields (rig, axes)."""
    from conftest import fresh_channel

    from diffbot_hw.bus import DriveBus
    from diffbot_hw.motor import Axis, AxisConfig

    nodes = [bench_drive(*spec) for spec in specs]
    channel = fresh_channel(name)
    peer_bus = can.Bus(interface="virtual", channel=channel)
    drive_bus = DriveBus(can.Bus(interface="virtual", channel=channel), CODEC).start()
    peer = DriveRig(peer_bus, nodes, codec=CODEC).start()
    try:
        yield peer, [Axis(drive_bus, AxisConfig(node_id=n.node_id)) for n in nodes]
    finally:
        peer.stop()
        drive_bus.close()
        peer_bus.shutdown()


def main() -> None:
    """Serve drive nodes behind a loopback python-can-remote server until stdin closes.

    argv: channel node_id[:behaviour] ...  The wheels turn freely at 2π rad/s (20 motor
    rev/s). Prints the client URL on stdout.
    """
    from diffbot_hw.bus import serve_remote

    channel, specs = sys.argv[1], sys.argv[2:]
    axes = []
    for spec in specs:
        node_id, _, behaviour = spec.partition(":")
        axes.append(bench_drive(int(node_id), behaviour or "normal"))
    handle = serve_remote(channel)
    bus = can.Bus(interface="virtual", channel=channel)
    wheel = FreeWheel(damping=0.0, speed=2 * 3.141592653589793)
    with DriveRig(bus, axes, wheel, codec=CODEC):
        print(handle.url, flush=True)
        sys.stdin.read()
    handle.stop()
    bus.shutdown()


if __name__ == "__main__":
    main()
