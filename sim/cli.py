"""`diffbot-sim`: the simulated robot on a CAN bus, for the unchanged daemon.

    diffbot-sim --interface remote --port 54701 --lockstep --duration 60
    diffbot-sim --interface virtual --channel sim0 --realtime --gui
    diffbot-sim --config config/sim.toml --disarm 0@12.5:DRV_FAULT --loss 2
    diffbot-sim --lockstep --foxglove           # live view of the plant on 127.0.0.1:8765
    diffbot-sim --no-imu                      # the plant without its J1939 IMU
    diffbot-sim --imu-seed 3                  # another noise and bias-walk draw of it
    diffbot-sim --imu-silence 5 --imu-bias-step 8:0.02

interface "remote" hosts a python-can-remote server on 127.0.0.1 (never another address)
bridged to the plant (diffbot_hw.bus.serve_hub: a virtual channel's semantics without its
copies and thread hand-offs); the daemon connects with
`can.Bus(interface="remote", channel="ws://127.0.0.1:PORT/")`. Once the plant is ready the
CLI prints one line "diffbot-sim ready <interface> <channel-or-url>" on stdout.
SIGINT/SIGTERM: drives to IDLE (announced by heartbeat), server stopped, exit status 0.

``--foxglove[=PORT]`` serves the plant's side over the Foxglove WebSocket protocol on
127.0.0.1 (:mod:`diffbot_hw.mcap_log`, the daemon's channels): ``/tf`` and ``/truth`` the
true pose, ``/cycle`` the true state and the wheel forces the drives applied, ``/scene`` the
path, ``/can/rx`` what the plant received and ``/can/tx`` what it sent, at simulated time.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
import uuid
from dataclasses import replace
from pathlib import Path

import can

from diffbot_hw.bus import serve_hub  # the one loopback bridge server
from sim.faults import Disarm, EncoderFreeze, PayloadShift
from sim.imu import ImuBiasStep, ImuSilence, ImuStuck
from sim.scenario import SimConfig, load_config
from sim.world import Obstacle, load_path_points, obstacles_on_path

__all__ = ["main", "parse_args", "config_from_args"]

log = logging.getLogger("diffbot-sim")

DEFAULT_CONFIG = Path("config/sim.toml")
DEFAULT_PATH = Path("config/paths/figure_eight.json")


def _node_at(text: str) -> tuple[int, float, str | None]:
    """'NODE@T' or 'NODE@T:ERROR'."""
    head, _, err = text.partition(":")
    node, _, at = head.partition("@")
    return int(node), float(at), (err or None)


def _disarm(text: str) -> Disarm:
    """--disarm 'NODE@T' or 'NODE@T:ERROR', checked at argument parsing (exit 2)."""
    try:
        node, at, err = _node_at(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: want NODE@T[:ERROR]") from None
    try:
        return Disarm(node, at, err or "DRV_FAULT")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None


def _shift(text: str) -> PayloadShift:
    """'T:DX,DY' or 'T:DX,DY,MASS'."""
    at, _, rest = text.partition(":")
    vals = [float(v) for v in rest.split(",")]
    if len(vals) not in (2, 3):
        raise argparse.ArgumentTypeError(f"payload shift {text!r}: want T:DX,DY[,MASS]")
    return PayloadShift(float(at), vals[0], vals[1], vals[2] if len(vals) == 3 else None)


def _at_for(text: str) -> tuple[float, float]:
    """'T' or 'T:DURATION' (for good when no duration is given)."""
    at, _, duration = text.partition(":")
    return float(at), (float(duration) if duration else math.inf)


def _bias_step(text: str) -> ImuBiasStep:
    """'T:BZ' (gyro z, rad/s) or 'T:BX,BY,BZ'."""
    at, _, rest = text.partition(":")
    vals = [float(v) for v in rest.split(",")] if rest else []
    if len(vals) == 1:
        vals = [0.0, 0.0, vals[0]]
    if len(vals) != 3:
        raise argparse.ArgumentTypeError(f"IMU bias step {text!r}: want T:BZ or T:BX,BY,BZ")
    return ImuBiasStep(float(at), gyro=(vals[0], vals[1], vals[2]))


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(","))


class TruthWriter:
    """``--truth FILE.csv``: one row per cycle, ``t,x,y,heading`` of {B} [s, m, m, rad] at
    simulated time t, written on the stepping thread (buffered). In lockstep the daemon's
    control time is the same simulated time (cycle k at k periods, the hold before cycle 0
    takes none), so a tool merges the daemon's telemetry with this file by ``t``."""

    HEADER = ("t", "x", "y", "heading")

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = path.open("w", encoding="utf-8", newline="")
        self._fh.write(",".join(self.HEADER) + "\n")

    def on_cycle(self, gt) -> None:
        self._fh.write(f"{gt.t:.6f},{gt.x!r},{gt.y!r},{gt.heading!r}\n")

    def close(self) -> None:
        self._fh.close()


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="diffbot-sim", description=__doc__.split("\n\n")[0])
    bus = ap.add_argument_group("bus")
    bus.add_argument("--interface", choices=("virtual", "remote", "socketcan"), default="remote")
    bus.add_argument(
        "--channel",
        help="virtual: channel name; socketcan: device (vcan0/can0); "
        "remote: name of the in-process virtual channel behind the server",
    )
    bus.add_argument("--port", type=int, default=54701, help="remote: server port on 127.0.0.1")
    bus.add_argument("--bitrate", type=int, default=None)
    bus.add_argument(
        "--spin-us",
        type=int,
        default=0,
        metavar="N",
        help="remote: each client's handler busy-polls its socket up to N us before "
        "blocking, and in lockstep steps the plant in that thread (no plant-thread "
        "hand-off; for a VM whose idle cores halt; burns a core; default 0 = off). In real "
        "time a spin of many ms competes with the physics thread for the interpreter lock: "
        "a --realtime run with 20000 lost its feedback in one of two quiet runs",
    )
    run = ap.add_argument_group("run")
    mode = run.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime")
    run.add_argument("--gui", action="store_true", help="PyBullet GUI (default headless)")
    run.add_argument("--duration", type=float, default=None, help="simulated seconds")
    run.add_argument("--config", type=Path, default=None, help=f"TOML (default {DEFAULT_CONFIG})")
    run.add_argument(
        "--path", type=Path, default=None, help="Bezier control-point file (.json or .toml) to draw"
    )
    run.add_argument("--lockstep-timeout", type=float, default=None, help="wall seconds")
    run.add_argument(
        "--foxglove",
        nargs="?",
        type=int,
        const=8765,
        metavar="PORT",
        help="serve a live Foxglove view of the plant on 127.0.0.1 (default port 8765)",
    )
    run.add_argument(
        "--truth",
        type=Path,
        default=None,
        metavar="FILE.csv",
        help="write the ground truth (t, x, y, heading of {B}; simulated time) every cycle",
    )
    run.add_argument("-v", "--verbose", action="store_true")
    sc = ap.add_argument_group("scenario")
    sc.add_argument("--start", type=_floats, default=None, help="X,Y,HEADING of {B}")
    sc.add_argument("--obstacle", type=_floats, action="append", default=[], help="X,Y[,YAW]")
    sc.add_argument(
        "--obstacles-on-path",
        type=_floats,
        default=None,
        metavar="F1,F2,...",
        help="10 cm cuboids across the drawn path at these fractions of its length",
    )
    sc.add_argument("--slope-deg", type=float, default=None)
    sc.add_argument(
        "--setup",
        choices=("A", "B"),
        default=None,
        help="the paper's true motors: A = 300 N, B = 150 N stall force (5 m/s no-load)",
    )
    sc.add_argument("--stall-force", type=float, default=None, help="true motors' stall force N")
    sc.add_argument("--no-load-speed", type=float, default=None, help="true motors' m/s")
    fl = ap.add_argument_group("faults")
    fl.add_argument("--loss", type=float, default=None, help="frame loss %%")
    fl.add_argument("--loss-direction", choices=("tx", "rx", "both"), default=None)
    fl.add_argument("--delay", type=float, default=None, help="s added to sent frames")
    fl.add_argument("--corrupt", type=float, default=None, help="%% of sent frames bit-flipped")
    fl.add_argument("--freeze-encoder", action="append", default=[], metavar="NODE@T")
    fl.add_argument(
        "--disarm",
        type=_disarm,
        action="append",
        default=[],
        metavar="NODE@T[:ERROR]",
        help="axis NODE drops to IDLE at T s with ERROR (an AxisError name, default DRV_FAULT)",
    )
    fl.add_argument("--payload-shift", type=_shift, action="append", default=[], metavar="T:DX,DY")
    fl.add_argument("--seed", type=int, default=None)
    imu = ap.add_argument_group("imu")
    imu.add_argument("--no-imu", action="store_true", help="the plant carries no IMU")
    imu.add_argument(
        "--imu-seed", type=int, default=None, metavar="N", help="seed of the IMU's noise and walk"
    )
    imu.add_argument(
        "--imu-silence", action="append", default=[], metavar="T[:DUR]", help="IMU goes quiet"
    )
    imu.add_argument(
        "--imu-stuck", action="append", default=[], metavar="T[:DUR]", help="IMU values freeze"
    )
    imu.add_argument(
        "--imu-bias-step",
        type=_bias_step,
        action="append",
        default=[],
        metavar="T:BZ",
        help="gyro bias jumps by BZ rad/s (or T:BX,BY,BZ)",
    )
    return ap.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """The TOML (if any) with the command line's overrides applied on top."""
    path = args.config
    if path is None and DEFAULT_CONFIG.is_file():
        path = DEFAULT_CONFIG
    cfg = load_config(path) if path is not None else SimConfig()
    changes: dict = {}
    if args.mode:
        changes["mode"] = args.mode
    if args.lockstep_timeout is not None:
        changes["lockstep_timeout"] = args.lockstep_timeout
    if args.start is not None:
        x, y, *h = args.start
        changes["start"] = (x, y, h[0] if h else 0.0)
    world = cfg.world
    if args.obstacle:
        obs = tuple(Obstacle(o[0], o[1], o[2] if len(o) > 2 else 0.0) for o in args.obstacle)
        world = replace(world, obstacles=world.obstacles + obs)
    if args.slope_deg is not None:
        world = replace(world, slope=math.radians(args.slope_deg))
    changes["world"] = world
    motor = {}
    if args.setup is not None:
        motor.update(stall_force=300.0 if args.setup == "A" else 150.0, no_load_speed=5.0)
    if args.stall_force is not None:
        motor["stall_force"] = args.stall_force
    if args.no_load_speed is not None:
        motor["no_load_speed"] = args.no_load_speed
    if motor:
        changes["left"] = replace(cfg.left, **motor)
        changes["right"] = replace(cfg.right, **motor)
    f = cfg.faults
    fchanges: dict = {}
    for arg, key in (
        ("loss", "loss_pct"),
        ("loss_direction", "loss_direction"),
        ("delay", "delay"),
        ("corrupt", "corrupt_pct"),
        ("seed", "seed"),
    ):
        if getattr(args, arg) is not None:
            fchanges[key] = getattr(args, arg)
    if args.freeze_encoder:
        fchanges["encoder_freeze"] = f.encoder_freeze + tuple(
            EncoderFreeze(n, t) for n, t, _ in map(_node_at, args.freeze_encoder)
        )
    if args.disarm:
        fchanges["disarm"] = f.disarm + tuple(args.disarm)
    if args.payload_shift:
        fchanges["payload_shift"] = f.payload_shift + tuple(args.payload_shift)
    if fchanges:
        changes["faults"] = replace(f, **fchanges)
    if args.path is not None:
        changes["path_file"] = str(args.path)
    imu = cfg.imu
    if args.no_imu:
        imu = replace(imu, enabled=False)
    if args.imu_seed is not None:
        imu = replace(imu, seed=args.imu_seed)
    if args.imu_silence:
        imu = replace(
            imu, silence=imu.silence + tuple(ImuSilence(*_at_for(t)) for t in args.imu_silence)
        )
    if args.imu_stuck:
        imu = replace(imu, stuck=imu.stuck + tuple(ImuStuck(*_at_for(t)) for t in args.imu_stuck))
    if args.imu_bias_step:
        imu = replace(imu, bias_step=imu.bias_step + tuple(args.imu_bias_step))
    changes["imu"] = imu
    return replace(cfg, **changes)


#: The plant's per-cycle record on /cycle (GroundTruth, see sim.plant).
PLANT_COLUMNS = (
    "t", "x", "y", "heading", "v", "omega", "true_x", "true_y", "true_heading",
    "wheel_force_left", "wheel_force_right", "lateral", "z",
)  # fmt: skip


class _LiveView:
    """The plant's side of the bus and its ground truth on a live Foxglove server."""

    def __init__(self, port: int, points, closed: bool, track: float) -> None:
        from diffbot_hw.mcap_log import FoxgloveLog, Scene

        self.log = FoxgloveLog(live_port=port, columns=PLANT_COLUMNS, name="diffbot-sim")
        self.log.set_scene(0.0, Scene(path=tuple(map(tuple, points)), closed=closed, track=track))
        self.clock = lambda: 0.0
        print(f"diffbot-sim foxglove ws://127.0.0.1:{self.log.port}/", file=sys.stderr)

    def on_cycle(self, gt) -> None:
        self.log.put(
            (gt.t, gt.x, gt.y, gt.heading, gt.v, gt.omega, gt.x, gt.y, gt.heading,
             *gt.wheel_force, gt.lateral, gt.z)
        )  # fmt: skip

    def tap(self, bus: can.BusABC) -> _Tap:
        return _Tap(bus, self)

    def close(self) -> None:
        self.log.close()
        if self.log.dropped:
            log.warning("foxglove: %d messages dropped by the live queue", self.log.dropped)


class _Tap:
    """The plant's bus, with every frame it sends or receives copied to the live view."""

    def __init__(self, bus: can.BusABC, view: _LiveView) -> None:
        self.bus = bus
        self.view = view

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)
        self.view.log.frame("tx", self.view.clock(), msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        frame = self.bus.recv(timeout)
        if frame is not None:
            self.view.log.frame("rx", self.view.clock(), frame)
        return frame

    def shutdown(self) -> None:
        self.bus.shutdown()

    def __getattr__(self, name: str):
        return getattr(self.bus, name)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    try:
        cfg = config_from_args(args)
    except (ValueError, OSError, KeyError) as exc:
        print(f"diffbot-sim: bad configuration: {exc}", file=sys.stderr)
        return 2
    path_file = cfg.path_file or (str(DEFAULT_PATH) if DEFAULT_PATH.is_file() else None)
    points, closed = ([], False)
    if path_file:
        try:
            points, closed = load_path_points(path_file, per_segment=12)
        except (OSError, ValueError) as exc:
            log.warning("path %s not drawn: %s", path_file, exc)

    from sim.plant import Plant  # PyBullet is imported only once the arguments are good

    remote = None
    if args.interface == "remote":
        channel = args.channel or f"diffbot-sim-{uuid.uuid4().hex[:8]}"
        try:
            remote, bus = serve_hub(channel, port=args.port, spin_us=args.spin_us)
        except ValueError as exc:
            print(f"diffbot-sim: bad --spin-us: {exc}", file=sys.stderr)
            return 2
        except OSError as exc:
            print(f"diffbot-sim: cannot listen on 127.0.0.1:{args.port}: {exc}", file=sys.stderr)
            return 2
        where = remote.url
    else:
        channel = args.channel or ("vcan0" if args.interface == "socketcan" else "diffbot-sim")
        kwargs = {"bitrate": args.bitrate} if args.bitrate else {}
        try:
            bus = can.Bus(interface=args.interface, channel=channel, **kwargs)
        except (can.CanError, OSError) as exc:
            print(f"diffbot-sim: cannot open {args.interface} {channel}: {exc}", file=sys.stderr)
            return 2
        where = channel

    if args.obstacles_on_path:
        if not points:
            print("diffbot-sim: --obstacles-on-path needs a path file", file=sys.stderr)
            bus.shutdown()
            if remote is not None:
                remote.stop(close_clients=False)
            return 2
        extra = obstacles_on_path(points, args.obstacles_on_path)
        cfg = replace(cfg, world=replace(cfg.world, obstacles=cfg.world.obstacles + extra))
    live = None
    if args.foxglove is not None:
        try:
            live = _LiveView(args.foxglove, points, closed, cfg.robot.track)
        except (OSError, RuntimeError) as exc:
            where = f"127.0.0.1:{args.foxglove}"
            print(f"diffbot-sim: cannot serve Foxglove on {where}: {exc}", file=sys.stderr)
            bus.shutdown()
            if remote is not None:
                remote.close()
            return 2
        bus = live.tap(bus)
    truth = None
    if args.truth is not None:
        try:
            truth = TruthWriter(args.truth)
        except OSError as exc:
            print(f"diffbot-sim: cannot write --truth {args.truth}: {exc}", file=sys.stderr)
            bus.shutdown()
            if remote is not None:
                remote.stop(close_clients=False)
            return 2
    hooks = [h.on_cycle for h in (live, truth) if h is not None]
    plant = Plant(
        cfg,
        bus,
        gui=args.gui,
        path=points,
        closed=closed,
        on_cycle=(lambda gt: [h(gt) for h in hooks]) if hooks else None,
    )
    if truth is not None:
        truth.on_cycle(plant.truth)  # t = 0: what cycle 0's feedback shows
    if live is not None:
        live.clock = lambda: plant.time
    stop_requested = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        stop_requested.set()
        plant.request_stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(f"diffbot-sim ready {args.interface} {where} mode={cfg.mode}", flush=True)
    status = 0
    # With a spin the bridge's handler thread steps the plant itself (sim.link.HubFeed):
    # the thread that spins is then the one that computes next. Not with the GUI (PyBullet
    # stays on this thread) nor the live view (its tap sees the plant's bus reads).
    fed = (
        remote is not None
        and args.spin_us > 0
        and cfg.mode == "lockstep"
        and cfg.lockstep_timeout > 0
        and not args.gui
        and live is None
    )
    try:
        if fed:
            from sim.link import HubFeed

            HubFeed(plant, remote.hub).run(args.duration, stop_requested)
        else:
            plant.run(args.duration)
    except Exception:
        log.exception("plant failed")
        status = 1
    finally:
        plant.close()
        if remote is not None:
            time.sleep(0.2)  # let the server forward the final IDLE heartbeats
            remote.stop(close_clients=False)
        bus.shutdown()
        if live is not None:
            live.close()
        if truth is not None:
            truth.close()
    s = plant.stats
    log.info(
        "simulated %.2f s: %d cycles, %d rx, %d tx, %d lockstep timeouts, %d overruns",
        plant.time,
        s.cycles,
        s.frames_rx,
        s.frames_tx,
        s.lockstep_timeouts,
        s.overruns,
    )
    return status


if __name__ == "__main__":
    sys.exit(main())
