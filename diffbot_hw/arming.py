"""Arming and disarming drives, in one place: :class:`Armed`, a context manager.

Entry: keep every axis fed with zero torque (each encoder frame of an axis is answered
with a literal 0 Nm frame: it feeds the drive's watchdog, and a lockstep plant advances
instead of timing out), wait for every heartbeat, clear errors, torque control with
passthrough input, zero torque, request CLOSED_LOOP_CONTROL and wait for the heartbeat to
confirm it on each axis; then forget faults latched before arming. Failures raise
:class:`ArmingError` naming the node.

``control_mode=ControlMode.VELOCITY_CONTROL`` (a controller that sends wheel speeds, the
baseline as people run it): the same sequence with the drive's velocity loop gains set
first (``Set_Vel_Gains`` from each axis's :class:`~diffbot_hw.drive.WheelDrive`), velocity
control with passthrough input, and "zero" meaning ``Set_Input_Vel`` 0 rev/s with 0 Nm
feed-forward (a zero-torque frame would leave the last speed setpoint in force).

Exit, on every way out (normal end, exception, a failure during entry itself): zero
(torque, or velocity in velocity mode) to every axis, then IDLE, then wait a little for
the heartbeats to confirm it (resending IDLE ``retries`` times); never raises. Used by
diffbotd and ``diffbot-can send``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import KW_ONLY, dataclass, field

from diffbot_hw.motor import Axis, AxisFault
from diffbot_hw.protocol.enums import AxisState, ControlMode, InputMode

__all__ = ["Armed", "ArmingError"]

EncoderHandler = Callable[[Axis, object], None]

log = logging.getLogger(__name__)


class ArmingError(RuntimeError):
    """The drives did not come up (no heartbeat, a command not sent, state not confirmed)."""


def _zero_torque(axis: Axis) -> bool:
    return axis.zero()


def _zero_velocity(axis: Axis) -> bool:
    return axis.zero_velocity()


class _ZeroHold:
    """Encoder responder: once every axis has reported since the last answer, zero torque
    to all of them (one answer per feedback cycle, as the loop gives).

    With ``then``, from the first frame at which every axis's latest heartbeat says
    CLOSED_LOOP_CONTROL, frames go to ``then`` instead (in the reader thread, in frame
    order): the first pair after arming is the control loop's, however long the arming
    thread takes to notice (DESIGN.md "Lockstep contract": no zero-torque cycles whose
    number depends on wall time)."""

    def __init__(
        self,
        axes: Sequence[Axis],
        then: EncoderHandler | None = None,
        zero: Callable[[Axis], bool] | None = None,
    ) -> None:
        self.axes = axes
        self.then = then
        self.zero = zero if zero is not None else _zero_torque
        self._fresh = {a.node_id: False for a in axes}

    def __call__(self, axis: Axis, stamped: object) -> None:
        then = self.then
        if then is not None and all(a.state == AxisState.CLOSED_LOOP_CONTROL for a in self.axes):
            then(axis, stamped)
            return
        fresh = self._fresh
        fresh[axis.node_id] = True
        if all(fresh.values()):
            for key in fresh:
                fresh[key] = False
            zero = self.zero
            for a in self.axes:
                zero(a)


@dataclass(eq=False)
class Armed:
    """``with Armed(axes, ...) as armed:`` the axes are in CLOSED_LOOP_CONTROL at zero torque.

    ``startup_timeout`` [s] for the heartbeats, ``state_timeout`` [s] per state request;
    ``cancelled()`` (e.g. a signal arrived) ends the heartbeat wait early, without arming
    (``armed.armed`` stays False). After exit, ``idle_confirmed`` holds the node ids whose
    IDLE a heartbeat confirmed and ``unconfirmed`` the others. With ``hold`` the zero-torque
    answers go on after arming until the caller sets its own ``on_encoder`` (the loop);
    without, the caller must command the axes itself at once (a tool's own send loop).
    ``then`` (the control loop's encoder trigger) takes the encoder frames over from the
    zero-torque answers the moment every axis is in CLOSED_LOOP_CONTROL.
    ``clear_errors=False`` arms only a drive without errors (an operator's tool must not
    clear them unasked: the request then fails naming the error). ``control_mode``:
    TORQUE_CONTROL (default) or VELOCITY_CONTROL (see the module docstring).
    """

    axes: Sequence[Axis]
    _: KW_ONLY
    startup_timeout: float = 3.0
    state_timeout: float = 1.0
    confirm_timeout: float = 0.3
    retries: int = 0
    cancelled: Callable[[], bool] = lambda: False
    where: str = ""
    hold: bool = True
    clear_errors: bool = True
    then: EncoderHandler | None = None
    control_mode: int = ControlMode.TORQUE_CONTROL
    armed: bool = field(default=False, init=False)
    idle_confirmed: list[int] = field(default_factory=list, init=False)
    unconfirmed: list[int] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        if self.control_mode not in (ControlMode.TORQUE_CONTROL, ControlMode.VELOCITY_CONTROL):
            raise ValueError(f"Armed: control mode {self.control_mode!r} is not supported")
        self.control_mode = ControlMode(self.control_mode)
        self.velocity = self.control_mode == ControlMode.VELOCITY_CONTROL
        self._zero = _zero_velocity if self.velocity else _zero_torque
        self.axes = tuple(self.axes)

    def __enter__(self) -> Armed:
        try:
            self._arm()
        except BaseException:
            self.disarm()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.disarm()

    # ---- arming ---------------------------------------------------------------------------

    def _keep_alive(self, then: EncoderHandler | None = None) -> None:
        hold = _ZeroHold(self.axes, then, self._zero)
        for axis in self.axes:
            axis.on_encoder = hold

    def _arm(self) -> None:
        axes = self.axes
        self._keep_alive(self.then)
        deadline = time.monotonic() + self.startup_timeout
        while time.monotonic() < deadline and not self.cancelled():
            if all(a.heartbeat is not None for a in axes):
                break
            time.sleep(0.005)
        if self.cancelled():
            return
        missing = [a.node_id for a in axes if a.heartbeat is None]
        if missing:
            where = f" on {self.where}" if self.where else ""
            raise ArmingError(
                f"no heartbeat from node(s) {', '.join(map(str, missing))} within "
                f"{self.startup_timeout:g} s{where}"
            )
        for axis in axes:
            drive = axis.drive
            if not (
                (not self.clear_errors or axis.clear_errors())
                and (
                    not self.velocity
                    or axis.set_vel_gains(drive.vel_gain, drive.vel_integrator_gain)
                )
                and axis.set_controller_mode(self.control_mode, InputMode.PASSTHROUGH)
                and self._zero(axis)
            ):
                raise ArmingError(f"node {axis.node_id}: could not send the start-up commands")
        for axis in axes:
            try:
                axis.request_state(AxisState.CLOSED_LOOP_CONTROL, self.state_timeout)
            except AxisFault as exc:
                raise ArmingError(str(exc)) from exc
        for axis in axes:
            axis.clear_faults()
            if not self.hold:
                axis.on_encoder = None
        self.armed = True

    # ---- disarming ------------------------------------------------------------------------

    def disarm(self) -> None:
        """Zero (torque, or velocity in velocity mode) to every axis, then IDLE, then wait
        for confirmation; never raises."""
        axes = self.axes
        what = "zero velocity" if self.velocity else "zero torque"
        for axis in axes:
            try:
                self._zero(axis)
            except Exception:  # noqa: BLE001 - the next axis must still be stopped
                log.exception("node %d: %s failed", axis.node_id, what)
        for attempt in range(self.retries + 1):
            for axis in axes:
                if attempt and axis.state == AxisState.IDLE:
                    continue
                try:
                    if not axis.idle():
                        log.error("node %d: IDLE request could not be sent", axis.node_id)
                except Exception:  # noqa: BLE001
                    log.exception("node %d: IDLE request failed", axis.node_id)
            # Zero keeps answering the encoder frames meanwhile (ignored in IDLE),
            # so a lockstep plant keeps stepping and its next heartbeat comes at once.
            self._keep_alive()
            deadline = time.monotonic() + self.confirm_timeout
            for axis in axes:
                while axis.state not in (AxisState.IDLE, None) and time.monotonic() < deadline:
                    time.sleep(0.005)
            if all(a.state == AxisState.IDLE for a in axes):
                break
        for axis in axes:
            axis.on_encoder = None
        self.idle_confirmed = [a.node_id for a in axes if a.state == AxisState.IDLE]
        self.unconfirmed = [a.node_id for a in axes if a.state != AxisState.IDLE]
        for node in self.unconfirmed:
            log.warning("node %d: IDLE not confirmed by heartbeat yet", node)
        if axes:
            log.info("axes %s: %s, IDLE", ", ".join(str(a.node_id) for a in axes), what)
