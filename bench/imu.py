"""Median and p99 wall time of the IMU's pieces: J1939 encode/decode, ImuNode.receive (the
bus reader's cost per IMU frame), GyroOdometry.update (the loop's cost per cycle), and the
plant's ImuEmulator.frames (per sample, with a real PyBullet robot state); and one
lockstep cycle of the plant at rest (no host, lockstep_timeout 0) with and without its IMU.

Usage: ``python bench/imu.py [--n N]``.
"""

from __future__ import annotations

import argparse
import gc
import time

from _common import report

from diffbot_hw.imu import ImuNode
from diffbot_hw.odometry import GyroOdometry
from diffbot_hw.protocol.j1939_imu import ImuAccel, ImuCodec, ImuRate


def timed(fn, n: int) -> list[float]:
    out = []
    for k in range(n):
        t0 = time.perf_counter()
        fn(k)
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=5000)
    args = ap.parse_args()
    n = args.n
    codec = ImuCodec()
    rate = ImuRate(0.01, -0.02, 0.5, latency=0.002)
    accel = ImuAccel(0.3, -0.1, 9.81)
    frame = codec.encode(rate)
    node = ImuNode()
    odo = GyroOdometry()
    import pybullet as pb

    from sim.imu import ImuConfig, ImuEmulator
    from sim.robot import RobotParams, SimRobot

    cid = pb.connect(pb.DIRECT)
    pb.setGravity(0, 0, -9.81, physicsClientId=cid)
    robot = SimRobot(cid, RobotParams())
    raw = robot.raw_state()
    emu = ImuEmulator(ImuConfig(rate_hz=1e6))
    gc.disable()
    try:
        report("ImuCodec.encode (ARI)", timed(lambda k: codec.encode(rate), n))
        report("ImuCodec.encode (ACCS)", timed(lambda k: codec.encode(accel), n))
        report("ImuCodec.decode", timed(lambda k: codec.decode(frame), n))
        report("ImuNode.receive", timed(lambda k: node.receive(frame, k * 0.01), n))
        report(
            "GyroOdometry.update",
            timed(lambda k: odo.update(0.01 * k, 0.011 * k, 0.01, 0.003, 0.1, 0.05), n),
        )
        report("ImuEmulator.frames (2 fr.)", timed(lambda k: emu.frames(k * 1e-6, raw), n))
    finally:
        gc.enable()
        pb.disconnect(cid)
    plant_cycles(min(n, 1000))


def plant_cycles(n: int) -> None:
    import logging
    from dataclasses import replace

    import can

    from sim.imu import ImuConfig
    from sim.plant import Plant
    from sim.scenario import SimConfig

    logging.getLogger("sim.plant").setLevel(logging.ERROR)  # no host: every cycle times out
    for enabled in (True, False):
        bus = can.Bus(interface="virtual", channel=f"bench-imu-{enabled}")
        cfg = replace(SimConfig(), lockstep_timeout=0.0, imu=ImuConfig(enabled=enabled))
        with Plant(cfg, bus) as plant:
            report(
                f"Plant.cycle_lockstep imu={'on' if enabled else 'off'}",
                timed(lambda k: plant.cycle_lockstep(), n),
            )
        bus.shutdown()


if __name__ == "__main__":
    main()
