"""The simulated plant: PyBullet robot + world + two emulated drives on a python-can bus.

Two ways to advance time (SimConfig.mode):

lockstep (deterministic, as fast as the daemon answers)
    start-up handshake (DESIGN.md "Lockstep contract"): simulated time stays at 0 and no
    physics step runs until a controller is in the loop. Meanwhile the plant acts on every
    frame (state requests, limits, RTRs) and publishes heartbeats only (on every state
    change and every `HOLD_HEARTBEAT` s of wall time, which moves nothing simulated): no
    encoder frame, so no host answers one with a start-up keep-alive torque that could be
    mistaken for a control command. Once both axes are in CLOSED_LOOP_CONTROL, cycle 0
    publishes the feedback of t = 0 and waits, without a timeout, for a Set_Input_Torque
    of each axis: the controller's first commands.
    Thereafter each control cycle k at simulated time t = k * cycle: apply due timed
    faults, run the drives' watchdogs, publish the feedback due at t (encoder estimates
    every 10 ms, heartbeats every 100 ms of simulated time), then wait until both axes
    have received a Set_Input_Torque, then step `cycle / physics_dt` physics steps (10 ms
    at 5 ms) with those commands held. RTR requests are answered as they arrive. The wait
    has a liveness limit (`lockstep_timeout` s of wall time: a host that died must not
    hang the plant, and the drives' watchdogs must get to act); a cycle that hits it
    holds the previous commands, is counted in `PlantStats.armed_timeouts` when an axis
    was armed, and is the only way the wall clock can reach the trajectory.
    `lockstep_timeout = 0` is free running: no handshake and no waiting, every cycle acts
    on the frames already queued (single-threaded tests feed the bus by hand).

fed lockstep (sim/link.py, in-process experiments)
    the same handshake and cycles, driven by `feed(frame)` from the host's sending thread
    instead of a stepping thread polling the bus: the cycle's second torque command steps
    the physics and publishes the next feedback. No liveness limit: a host that stops
    sending stops the plant.

realtime (for testing the daemon's timing as on hardware)
    one physics step per `physics_dt` of wall time (absolute deadlines, no drift); frames
    are acted on as they arrive and the latest torque is held (zero-order hold) until the
    next step; feedback is published on its own simulated-time schedule.

Ground truth is captured by the stepping thread after every cycle (PyBullet's raw
numbers, swapped in atomically) and turned into an immutable `GroundTruth` on first
access of `Plant.truth` (or handed to `on_cycle`, called on the stepping thread);
experiments read it without the bus and without touching PyBullet from another thread.

In-process use (daemon and plant in one process, python-can virtual bus):

    bus = can.Bus(interface="virtual", channel="sim")
    plant = Plant(SimConfig(), bus)
    plant.start()                 # thread; mode from the config (lockstep by default)
    ...                           # daemon on can.Bus(interface="virtual", channel="sim")
    plant.stop()                  # drives to IDLE, thread joined
    plant.close()                 # PyBullet disconnected (the bus stays the caller's)
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can

from diffbot_hw.protocol.codec import (
    CanSimpleCodec,
    Cmd,
    FrameKind,
    SetInputTorque,
    SetInputVel,
    split_id,
)
from diffbot_hw.protocol.enums import AxisError, AxisState
from diffbot_hw.protocol.frozen import fast_init
from sim.drive import DriveAxis
from sim.faults import BusFaults, Disarm, EncoderFreeze, PayloadShift, TimedFaults
from sim.imu import ImuEmulator
from sim.robot import PayloadSpec, SimRobot, state_fields
from sim.scenario import SimConfig
from sim.world import World

__all__ = ["GroundTruth", "Plant", "PlantStats", "HOLD_HEARTBEAT"]

log = logging.getLogger(__name__)

#: Wall seconds between heartbeats while the lockstep plant holds for a controller: the
#: host's start-up waits on heartbeats, and simulated time does not pass to schedule them.
HOLD_HEARTBEAT = 0.02

#: The setpoints that pace lockstep (a drive in velocity mode is sent Set_Input_Vel).
_SETPOINTS = (SetInputTorque, SetInputVel)


@fast_init  # built every cycle (issue 14): diffbot_hw.protocol.frozen
@dataclass(frozen=True, slots=True)
class GroundTruth:
    """The robot as the simulator knows it, at simulated time t [s].

    x, y [m], heading [rad] of {B}; v [m/s] forward, lateral [m/s] sideways speed of {B};
    omega [rad/s] yaw rate; wheel_speed (left, right) [rad/s] forward positive;
    wheel_force (left, right) [N]: force the drives applied at the wheels in the last
    physics step (after the true motor's limits); torque_command (left, right) [N m at the
    motor]: the commands held; axis_state (left, right): AxisState values; caster_angle
    [rad]; z [m] height of {B} (obstacle crossing).
    """

    t: float
    x: float
    y: float
    heading: float
    v: float
    omega: float
    lateral: float
    wheel_speed: tuple[float, float]
    wheel_force: tuple[float, float]
    torque_command: tuple[float, float]
    axis_state: tuple[int, int]
    caster_angle: float
    z: float


@dataclass
class PlantStats:
    """Counters of a run."""

    cycles: int = 0
    physics_steps: int = 0
    frames_rx: int = 0
    frames_tx: int = 0
    foreign: int = 0  # frames for other node ids, or not CANSimple at all
    lockstep_timeouts: int = 0
    armed_timeouts: int = 0  # of those, cycles with an axis in CLOSED_LOOP_CONTROL
    hold_frames: int = 0  # frames acted on during the start-up handshake
    overruns: int = 0  # realtime steps that started late by more than one physics step
    send_errors: int = 0
    events: list[str] = field(default_factory=list)


class Plant:
    """Robot, world and drives in their own PyBullet client, talking on `bus`.

    bus: any python-can bus (virtual, remote, socketcan) or None for physics only.
    path: points (or a callable returning points) drawn on the floor; closed joins the
    ends. gui: open the PyBullet GUI instead of the headless DIRECT client.
    on_cycle: called from the stepping thread with each cycle's GroundTruth.
    """

    def __init__(
        self,
        config: SimConfig,
        bus: can.BusABC | None = None,
        *,
        gui: bool = False,
        path: Sequence[tuple[float, float]]
        | Callable[[], Sequence[tuple[float, float]]]
        | None = None,
        closed: bool = False,
        codec: CanSimpleCodec | None = None,
        on_cycle: Callable[[GroundTruth], None] | None = None,
    ) -> None:
        import pybullet as pb

        self._pb = pb
        self.config = config
        self.bus = bus
        self.codec = codec or CanSimpleCodec()
        self.on_cycle = on_cycle
        self.stats = PlantStats()
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.client < 0:
            raise RuntimeError("could not start a PyBullet client")
        pb.setPhysicsEngineParameter(
            fixedTimeStep=config.physics_dt,
            numSolverIterations=config.solver_iterations,
            deterministicOverlappingPairs=1,
            enableConeFriction=int(config.cone_friction),
            physicsClientId=self.client,
        )
        self.world = World(self.client, config.world, path, closed, draw=gui)
        self.robot = SimRobot(self.client, config.robot, config.start)
        r = config.robot
        self.axes = (
            DriveAxis(config.left, r.wheel_radius, r.gear_ratio, self.codec),
            DriveAxis(config.right, r.wheel_radius, r.gear_ratio, self.codec),
        )
        self._by_node = {a.node_id: a for a in self.axes}
        # The IMU sees PyBullet's gravity vector (tilted on a slope, see sim/world.py).
        eng = pb.getPhysicsEngineParameters(physicsClientId=self.client)
        gravity = tuple(eng[f"gravityAcceleration{k}"] for k in "XYZ")
        self.imu = ImuEmulator(config.imu, gravity) if config.imu.enabled else None
        self.bus_faults = BusFaults(config.faults)
        self.timed_faults = TimedFaults(config.faults)
        self._step_count = 0
        self._armed_timeouts = 0
        self._handshake_done = False
        self._wheel_torque = (0.0, 0.0)
        self._raw: tuple | None = None  # SimRobot.raw_state() since the last step, if taken
        self._joints: tuple | None = None  # SimRobot.joint_states() since the last step
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self._observe()
        self._truth_cache: tuple = (self._capture(), None)

    # -- time ---------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulated time [s] (an integer count of physics steps, so no drift)."""
        return self._step_count * self.config.physics_dt

    def _observe(self) -> None:
        # the wheels' and the swivel's states after this step: the cycle's capture reuses
        # them (one PyBullet query fewer a cycle, ~40k instructions)
        self._joints = joints = self.robot.joint_states()
        (angle_l, angle_r), (speed_l, speed_r) = self.robot.wheel_states(joints)
        left, right = self.axes
        left.observe(angle_l, speed_l)
        right.observe(angle_r, speed_r)

    def step_physics(self) -> None:
        """One physics step with the drives' current outputs (commands held)."""
        dt = self.config.physics_dt
        left = self.axes[0].wheel_torque(dt)
        right = self.axes[1].wheel_torque(dt)
        self._wheel_torque = (left, right)
        self.robot.apply_wheel_torques(left, right)
        self._pb.stepSimulation(physicsClientId=self.client)
        self._step_count += 1
        self.stats.physics_steps += 1
        self._raw = None
        self._observe()

    def _capture(self) -> tuple:
        """Everything ground truth needs, as PyBullet and the drives report it now."""
        a0, a1 = self.axes
        self._raw = raw = self.robot.raw_state(self._joints)
        return (
            self.time,
            raw,
            (a0.applied_force, a1.applied_force),
            (a0.input_torque, a1.input_torque),
            (int(a0.state), int(a1.state)),
        )

    @property
    def truth(self) -> GroundTruth:
        """Ground truth at the end of the latest cycle. Safe from any thread: it is built
        (once, on first access) from an immutable capture the stepping thread swapped in."""
        cache = self._truth_cache
        if cache[1] is None:
            cache = (cache[0], _truth_from_capture(cache[0]))
            self._truth_cache = cache
        return cache[1]

    def _raw_state(self) -> tuple:
        """SimRobot.raw_state(), the capture's while no physics step (or body change) came
        after it: the IMU of a cycle reads the state its truth snapshot already queried."""
        raw = self._raw
        if raw is None:
            raw = self._raw = self.robot.raw_state()
        return raw

    def _snapshot(self) -> None:
        self._truth_cache = (self._capture(), None)

    def _end_cycle(self) -> None:
        self.stats.cycles += 1
        self._snapshot()
        if self.on_cycle is not None:
            self.on_cycle(self.truth)

    # -- faults and timers ------------------------------------------------------------------

    def _timers(self, now: float) -> None:
        for event in self.timed_faults.due(now):
            self._apply_event(event, now)
        for axis in self.axes:
            axis.update(now)

    def _apply_event(self, event: EncoderFreeze | Disarm | PayloadShift, now: float) -> None:
        self._raw = self._joints = None  # a payload shift re-creates the body
        if isinstance(event, EncoderFreeze):
            axis = self._by_node.get(event.node)
            if axis is not None:
                axis.freeze_encoder()
        elif isinstance(event, Disarm):
            axis = self._by_node.get(event.node)
            if axis is not None:
                axis.disarm(AxisError[event.error], now)
        elif isinstance(event, PayloadShift):
            old = self.robot.payload
            new = old.shifted(event.dx, event.dy)
            if event.mass is not None:
                k = event.mass / old.mass
                new = PayloadSpec(
                    event.mass, new.position, tuple(i * k for i in new.inertia), new.size
                )
            self.robot.set_payload(new)
        self.stats.events.append(f"{now:.3f} {event}")

    # -- bus ----------------------------------------------------------------------------------

    def _send(self, frames: list[can.Message], now: float) -> None:
        if self.bus is None:
            return
        # tx() also releases delayed frames that are due, so it runs even with no frames.
        out = self.bus_faults.tx(frames, now)
        if not out:
            return
        # A cycle's feedback leaves as one batch where the bus can (the remote bridge: one
        # TCP segment, one wake-up of the host's reader instead of one per frame).
        hold = getattr(self.bus, "corked", None)
        if hold is None:
            self._send_direct(out)
        else:
            with hold():
                self._send_direct(out)

    def _publish(self, now: float) -> None:
        if self.bus is None:
            return
        frames = []
        # The IMU's frames go first: a host whose cycle starts on the encoder pair then has
        # this cycle's gyro reading, not a race with its own reader thread (determinism).
        if self.imu is not None:
            frames.extend(self.imu.frames(now, self._raw_state))
        for axis in self.axes:
            frames.extend(axis.feedback(now))
        self._send(frames, now)

    def _receive(self, frame: can.Message, now: float, faults: bool = True) -> int | None:
        """Act on one received frame; the node id if it was a torque command. faults=False
        bypasses the injected bus faults (the start-up hold: how many frames pass there
        depends on the wall clock, so they must not draw on the faults' random stream)."""
        self.stats.frames_rx += 1
        decoded = self.codec.decode(frame)
        axis = self._by_node.get(decoded.node_id)
        if axis is None:
            self.stats.foreign += 1
            return None
        # A setpoint (torque, or velocity for a drive in velocity mode) paces lockstep.
        is_torque = decoded.kind == FrameKind.OK and isinstance(decoded.msg, _SETPOINTS)
        if faults and self.bus_faults.rx_lost():
            return axis.node_id if is_torque else None
        answers = axis.handle(decoded, now)
        if answers:
            if faults:
                self._send(answers, now)
            else:
                self._send_direct(answers)
        return axis.node_id if is_torque else None

    # -- stepping modes -------------------------------------------------------------------------

    def cycle_lockstep(self, timeout: float | None = None) -> bool:
        """One lockstep cycle; False if the wait for commands timed out.

        timeout: wall seconds to wait for both torque commands (default
        `config.lockstep_timeout`; math.inf: until they come or `stop()`)."""
        now = self.time
        self._timers(now)
        if self.bus is not None:
            # Commands already waiting answer an earlier cycle's feedback (they came after
            # that cycle timed out). Apply them, as the latest commands, but do not count
            # them as this cycle's: otherwise the host stays one cycle behind for the rest
            # of the run, an extra 10 ms of delay that destabilised the daemon's loop.
            while (frame := self.bus.recv(0.0)) is not None:
                self._receive(frame, now)
        self._publish(now)
        got_all = True
        if self.bus is not None:
            waiting = set(self._by_node)
            limit = self.config.lockstep_timeout if timeout is None else timeout
            deadline = time.perf_counter() + limit
            while waiting and not self._stop.is_set():
                remaining = deadline - time.perf_counter()
                # recv(0) still hands out frames already queued: a zero timeout means
                # "act on what has arrived", which single-threaded tests rely on. An
                # endless wait still polls, so that stop() is seen.
                frame = self.bus.recv(min(max(remaining, 0.0), 0.1))
                if frame is None:
                    if remaining <= 0:
                        got_all = False
                        self._note_timeout(now, waiting)
                        break
                    continue
                waiting.discard(self._receive(frame, now))
        for _ in range(self.config.substeps):
            self.step_physics()
        self._end_cycle()
        return got_all

    def _note_timeout(self, now: float, waiting: set[int]) -> None:
        self.stats.lockstep_timeouts += 1
        armed = [a.node_id for a in self.axes if a.state == AxisState.CLOSED_LOOP_CONTROL]
        # With an axis armed a host is expected to answer every cycle: a timeout there
        # holds the last command and makes the run depend on wall-clock timing.
        if armed and (self._armed_timeouts % 100 == 0):
            log.warning(
                "t=%.2f s: no torque command from node(s) %s within %.3f s: holding the last "
                "(lockstep determinism lost for this cycle; %d such cycles so far)",
                now,
                sorted(waiting),
                self.config.lockstep_timeout,
                self._armed_timeouts + 1,
            )
        if armed:
            self._armed_timeouts += 1
            self.stats.armed_timeouts += 1

    # -- start-up handshake -------------------------------------------------------------------

    @property
    def handshake_done(self) -> bool:
        """Whether the lockstep start-up handshake has completed (a controller answered
        cycle 0)."""
        return self._handshake_done

    def _send_direct(self, frames: list[can.Message]) -> None:
        """Send without the injected bus faults (or, from :meth:`_send`, after them),
        counting what went out and what the bus refused."""
        for frame in frames:
            try:
                self.bus.send(frame)
                self.stats.frames_tx += 1
            except can.CanError:
                self.stats.send_errors += 1

    def _heartbeats(self) -> None:
        """Both axes' heartbeats now, outside the simulated-time schedule and the faults."""
        self._send_direct([self.codec.encode(a.node_id, a.heartbeat()) for a in self.axes])

    def _armed(self) -> bool:
        return all(a.state == AxisState.CLOSED_LOOP_CONTROL for a in self.axes)

    def hold_until_armed(self) -> bool:
        """Act on frames without advancing simulated time until both axes are in
        CLOSED_LOOP_CONTROL (the first half of the handshake); False if stopped first."""
        assert self.bus is not None
        now = self.time
        states = tuple(a.state for a in self.axes)
        self._heartbeats()
        next_beat = time.perf_counter() + HOLD_HEARTBEAT
        while not self._stop.is_set():
            if self._armed():
                return True
            frame = self.bus.recv(max(next_beat - time.perf_counter(), 0.0))
            if frame is not None:
                self.stats.hold_frames += 1
                self._receive(frame, now, faults=False)
                now_states = tuple(a.state for a in self.axes)
                if now_states != states:
                    # Announced before anything else: the host learns of the state before
                    # it sees cycle 0's encoder frames.
                    states = now_states
                    self._heartbeats()
                continue
            if time.perf_counter() >= next_beat:
                self._heartbeats()
                next_beat = time.perf_counter() + HOLD_HEARTBEAT
        return False

    def handshake(self) -> bool:
        """The lockstep start-up handshake: hold until both axes are armed, then cycle 0
        waits for both torque commands without a timeout. False if stopped first."""
        if self._handshake_done:
            return True
        if not self.hold_until_armed():
            return False
        self.cycle_lockstep(timeout=math.inf)
        self._handshake_done = not self._stop.is_set()
        return self._handshake_done

    # -- fed lockstep (sim/link.py: the host's frames drive the plant, no thread) ---------

    def begin_fed(self) -> None:
        """Start lockstep fed by `feed` (sim.link.PlantLink): the handshake's hold first.

        `answered_truth` is then the ground truth at the start of the latest cycle whose
        commands are complete: the state the host's feedback of that cycle showed (its
        telemetry's true pose, read after its commands went out and the plant stepped)."""
        self._fed_waiting: set[int] | None = None  # None: holding for the controller
        self.answered_truth = self.truth
        self._heartbeats()

    def feed(self, frame: can.Message) -> None:
        """One frame from the host, in fed lockstep. Holding: act on it without the bus
        faults, announce state changes (and answer every Set_Axis_State) with
        heartbeats, and once both axes are armed start cycle 0. Running: act on it; the
        cycle's second torque command steps the physics and starts the next cycle."""
        waiting = self._fed_waiting
        now = self.time
        if waiting is None:
            before = tuple(a.state for a in self.axes)
            self.stats.hold_frames += 1
            self._receive(frame, now, faults=False)
            state_request = (
                split_id(frame.arbitration_id)[1] == Cmd.SET_AXIS_STATE
                and not frame.is_remote_frame
            )
            if state_request or tuple(a.state for a in self.axes) != before:
                self._heartbeats()
            if self._armed():
                self._begin_fed_cycle()
            return
        node = self._receive(frame, now)
        if node is None:
            return
        waiting.discard(node)
        if not waiting:
            self.answered_truth = self.truth
            for _ in range(self.config.substeps):
                self.step_physics()
            self._end_cycle()
            self._handshake_done = True
            self._begin_fed_cycle()

    def feed_timeout(self) -> bool:
        """Fed lockstep's liveness limit (sim.link.HubFeed's watchdog calls it when no
        cycle completed for `lockstep_timeout` s of wall time): complete the current
        cycle with the commands held, as `cycle_lockstep` does when its wait times out.
        Not during the handshake (cycle 0 waits for the controller without a timeout).
        False if there was no cycle to complete."""
        waiting = getattr(self, "_fed_waiting", None)
        if not waiting or not self._handshake_done:
            return False
        self._note_timeout(self.time, waiting)
        self.answered_truth = self.truth
        for _ in range(self.config.substeps):
            self.step_physics()
        self._end_cycle()
        self._begin_fed_cycle()
        return True

    @property
    def holding(self) -> bool:
        """Fed lockstep: still holding for the controller (no cycle started)."""
        return getattr(self, "_fed_waiting", None) is None

    def hold_heartbeats(self) -> None:
        """Fed lockstep, holding: both heartbeats now (sim.link's start-up beacon)."""
        self._heartbeats()

    def _begin_fed_cycle(self) -> None:
        now = self.time
        self._timers(now)
        self._fed_waiting = set(self._by_node)
        self._publish(now)

    def run(self, duration: float | None = None, mode: str | None = None) -> None:
        """Advance until `duration` seconds of simulated time or `stop()`; then IDLE."""
        mode = mode or self.config.mode
        end = math.inf if duration is None else self.time + duration - 1e-9
        try:
            if mode == "lockstep":
                if self.bus is not None and self.config.lockstep_timeout > 0:
                    self.handshake()
                while not self._stop.is_set() and self.time < end:
                    self.cycle_lockstep()
            elif mode == "realtime":
                self._run_realtime(end)
            else:
                raise ValueError(f"unknown mode {mode!r}")
        finally:
            self.disarm_all()

    def _run_realtime(self, end: float) -> None:
        dt = self.config.physics_dt
        per_cycle = self.config.substeps
        start_step = self._step_count
        t0 = time.perf_counter()
        self._timers(self.time)
        self._publish(self.time)
        while not self._stop.is_set() and self.time < end:
            deadline = t0 + (self._step_count - start_step + 1) * dt
            while True:
                remaining = deadline - time.perf_counter()
                frame = self.bus.recv(max(remaining, 0.0)) if self.bus is not None else None
                if frame is not None:
                    self._receive(frame, self.time)
                    continue
                if remaining <= 0:
                    break
                if self.bus is None:
                    time.sleep(remaining)
            if time.perf_counter() - deadline > dt:
                self.stats.overruns += 1
            self.step_physics()
            now = self.time
            self._timers(now)
            self._publish(now)
            if (self._step_count - start_step) % per_cycle == 0:
                self._end_cycle()

    def start(self, duration: float | None = None, mode: str | None = None) -> threading.Thread:
        """Run in a background thread (for daemon and plant in one process)."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("plant already running")
        self._stop.clear()

        def target() -> None:
            try:
                self.run(duration, mode)
            except BaseException as exc:  # reported to the owner through .error
                self.error = exc

        self._thread = threading.Thread(target=target, name="diffbot-plant", daemon=True)
        self._thread.start()
        return self._thread

    def request_stop(self) -> None:
        """Make the stepping loop finish after the current cycle (safe from signal
        handlers and other threads); `run` then puts both drives to IDLE."""
        self._stop.set()

    def stop(self, timeout: float = 5.0) -> None:
        """Ask the stepping loop to finish (drives go to IDLE) and wait for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def disarm_all(self) -> None:
        """Both drives to IDLE, announced with a heartbeat each (clean shutdown)."""
        frames = []
        for axis in self.axes:
            axis.request_state(AxisState.IDLE, self.time)
            frames.append(self.codec.encode(axis.node_id, axis.heartbeat()))
        if self.bus is not None:
            for frame in frames:
                try:
                    self.bus.send(frame)
                except can.CanError:
                    self.stats.send_errors += 1
        self._snapshot()

    def close(self) -> None:
        """Stop if running and disconnect PyBullet (the bus belongs to the caller)."""
        self.stop()
        if self.client >= 0:
            try:
                self._pb.disconnect(physicsClientId=self.client)
            except self._pb.error:
                pass
            self.client = -1

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _truth_from_capture(capture: tuple) -> GroundTruth:
    t, raw, force, command, state = capture
    # state_fields, not state_from_raw: a BodyState built only to be copied cost ~26k
    # instructions a cycle (callgrind; 64k -> 38k for this function)
    x, y, heading, v, omega, lateral, _, wheel_speed, caster_angle, z = state_fields(raw)
    return GroundTruth(
        t, x, y, heading, v, omega, lateral, wheel_speed, force, command, state, caster_angle, z
    )
