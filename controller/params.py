"""Parameters of the path follower: Table I of the paper plus what the paper leaves open."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

from controller.feasibility import RULES

__all__ = [
    "SpeedProfile",
    "GroundParams",
    "PlanParams",
    "FollowerParams",
    "WHEEL_WINDOWS",
    "LOAD_ACCELERATIONS",
    "SETUP_A_SPEED",
    "SETUP_B_SPEED",
    "UKF_MODELS",
]

UKF_MODELS = ("constrained", "paper")
WHEEL_WINDOWS = ("ground", "motor")
LOAD_ACCELERATIONS = ("delivered", "measured")


@dataclass(frozen=True)
class SpeedProfile:
    """Commanded forward speed ``v_B,cl(t) = base + amplitude cos(rate t)`` [m/s] (Table I)."""

    base: float = 1.0
    amplitude: float = 0.5
    rate: float = 1.0  # [rad/s]

    def __post_init__(self) -> None:
        for f in fields(self):
            if not math.isfinite(getattr(self, f.name)):
                raise ValueError(f"SpeedProfile.{f.name} must be finite")

    def __call__(self, t: float) -> float:
        return self.base + self.amplitude * math.cos(self.rate * t)


SETUP_A_SPEED = SpeedProfile(1.0, 0.5)
SETUP_B_SPEED = SpeedProfile(1.5, 0.5)


def _param(default: float, doc: str, **limits: float) -> Any:
    """A field with the schema a config reader validates against (``doc`` and the limits
    ``min``, ``max``, ``gt`` in the field's metadata, as ``diffbot_hw.settings.spec``
    writes them): :class:`GroundParams` is the daemon's ``[ground]`` section itself, and
    ``controller`` imports nothing of the project to declare it."""
    return field(default=default, metadata={"doc": doc, **limits})


@dataclass(frozen=True)
class GroundParams:
    """What the ground allows (DESIGN.md, "What the ground allows"; not in the paper).

    It is also the daemon's ``[ground]`` config section (its fields carry their schema),
    except that the robot's ``com_height`` and ``caster_x`` are written in ``[robot]``.

    Robot geometry the wheel-load model needs (:mod:`controller.ground`):
    - ``com_height`` h [m]: the *effective* height of the centre of mass for load
      transfer. The PyBullet robot's geometric COM is 0.34 m high, but its right wheel
      loses load as if h were about 0.40 m (the wheels' own spin and the caster's
      swivel add to the roll moment); 0.40 is the value measured from PyBullet's
      contact forces (tests/test_ground.py calibrates it).
    - ``caster_x`` x_c [m]: the caster's ground contact along {B}'s x (the PyBullet
      robot: swivel at -0.65 m, trail 0.05 m, trailing).
    - ``gravity`` g [m/s^2] (the plant's gravity when that is changed).

    Tyres and floor:
    - ``mu``: Coulomb friction tyre-floor (the PyBullet tyre: 2.5).
    - ``min_wheel_load`` N_min [N]: the speed planner keeps at least this normal load on
      each driven wheel (lift-off guard; about half the PyBullet robot's lighter wheel at
      rest).
    - ``traction_margin`` in (0, 1]: fraction of the friction circle mu N the speed
      planner plans with; the follower's traction window is the full circle, as its motor
      window is the driver's full one (the margins are the feedback's headroom).

    The two guards were chosen from PyBullet runs (``fastest`` / ``fastest_slippery``
    scenarios, true pose; flying lap, RMS / max cross-track error). With the follower's
    old 0.1 s ``speed_preview`` (three laps): N_min 50 N: 14.00 s, 22 / 100 mm; 60 N:
    14.06 s, 10 / 49 mm; 70 N: 14.22 s, 2.6 / 4.4 mm (mu 2.5, where lift-off binds).
    At mu 0.8 friction binds. With the preview 0 (four laps; share of cycles in which
    a tyre of the plant slips): traction margin 0.55: 15.13 s, 2.4 / 4.6 mm, no slip;
    0.6: 14.87 s, 2.5 / 4.8 mm, no slip; 0.65: 14.68 s, 2.5 / 4.8 mm, no slip; 0.7:
    14.52 s, 2.5 / 4.6 mm, no slip; 0.8: 14.33 s, 2.1 / 3.9 mm, slip 1.7 %; 0.9:
    14.63 s, 26 / 104 mm, slip 3.8 %; 1.0: 15.12 s, 44 / 137 mm, slip 8.0 %. The
    plant's tyres begin to slip between 0.7 and 0.8 of the nominal circle (the caster's
    swivel and the body's roll are not in the quasi-static model); 0.6 keeps a quarter
    below that onset. (The older choice 0.55 was made with the preview, whose early
    braking and catching up had 0.62 track at 10 / 46 mm.) On the rigid-body plant
    (tyres that never slip) 50 N already tracks to 1 mm: the plant's wheels need the
    headroom, not the controller.
    - ``motor_margin`` in (0, 1]: fraction of the motor window (eq. 33) the speed planner
      plans with, leaving the rest to the feedback (the controller's own window is the
      driver's full one).
    """

    com_height: float = _param(0.40, "effective COM height for load transfer [m]", gt=0.0)
    caster_x: float = _param(-0.70, "caster ground contact along {B}'s x [m]")
    gravity: float = _param(9.81, "g [m/s^2]", gt=0.0)
    mu: float = _param(2.5, "tyre-floor friction coefficient", gt=0.0)
    min_wheel_load: float = _param(70.0, "planner's lift-off guard [N]", min=0.0)
    traction_margin: float = _param(
        0.6, "fraction of the friction circle the planner uses", gt=0.0, max=1.0
    )
    motor_margin: float = _param(
        0.9, "fraction of the motor window (eq. 33) the planner uses", gt=0.0, max=1.0
    )

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            if not math.isfinite(val):
                raise ValueError(f"GroundParams.{f.name} must be finite, got {val!r}")
        for name in ("com_height", "gravity", "mu"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"GroundParams.{name} must be > 0, got {getattr(self, name)!r}")
        if self.caster_x == 0.0:
            raise ValueError("GroundParams.caster_x must not be 0 (the caster is off the axle)")
        if self.min_wheel_load < 0.0:
            raise ValueError(
                f"GroundParams.min_wheel_load must be >= 0 N, got {self.min_wheel_load!r}"
            )
        for name in ("traction_margin", "motor_margin"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(
                    f"GroundParams.{name} must be in (0, 1], got {getattr(self, name)!r}"
                )


@dataclass(frozen=True)
class PlanParams:
    """Tuning of :func:`plan_speed`.

    ``ds`` [m]: grid spacing; ``transition`` [m]: length over which curvature jumps are
    spread (a shorter ramp means a steeper kappa' and so a slower join: measured on the
    rigid-body plant at setup A, a stadium of 3 m straights and 1.5 m arcs, two laps,
    RMS / max cross-track error: 0.05 m 3.9 / 12 mm in 46.5 s, 0.1 m 6.7 / 22 mm in
    40.6 s, 0.15 m 9.9 / 30 mm, 0.3 m 14 / 51 mm, 1 m 18 / 66 mm, none 18 / 67 mm in
    35 s); ``accel_cap`` [m/s^2]: bound on |s_ddot| (0 = none); ``v_cap`` [m/s]: an upper
    bound on the speed (0 = none); ``motor_only``: plan with the motor windows alone (the
    paper's view; the ablation).
    """

    ds: float = 0.02
    transition: float = 0.1
    accel_cap: float = 0.0
    v_cap: float = 0.0
    motor_only: bool = False

    def __post_init__(self) -> None:
        for name in ("ds", "transition", "accel_cap", "v_cap"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"PlanParams.{name} must be finite and >= 0, got {v!r}")
        if self.ds <= 0.0:
            raise ValueError(f"PlanParams.ds must be > 0 m, got {self.ds!r}")


@dataclass(frozen=True)
class FollowerCommon:
    """What every path follower's tuning holds (:class:`FollowerParams` and the
    pure-pursuit baseline's): the wheel y-positions ``y_left`` / ``y_right`` [m] in {B}
    (track 0.6 m; the daemon sets them from the robot's track) and the desired speed
    ``speed``, ``v_B,cl(t)`` [m/s]."""

    y_left: float = 0.3
    y_right: float = -0.3
    speed: SpeedProfile = field(default_factory=lambda: SETUP_A_SPEED)

    def _check_wheels(self) -> None:
        if not self.y_left > self.y_right:
            raise ValueError(
                f"{type(self).__name__}: left wheel must be left of the right one: "
                f"y_left={self.y_left} <= y_right={self.y_right}"
            )


@dataclass(frozen=True)
class FollowerParams(FollowerCommon):
    """Tuning of :class:`controller.follower.PathFollower`.

    Table I: ``L`` [m], ``k_tv`` (eq. 9), ``k_bv`` [s/m] (eq. 14), ``K_c, K_M, K_K``
    (eq. 22, critically damped: ``K_c^2 = 4 K_M K_K``), ``mnc``, ``pnc``, ``p_init`` and
    the UKF's sigma-point ``alpha, beta, kappa`` (III.H).

    Not in Table I:
    - ``a_max`` = 2 m/s^2, the forward acceleration bound of eq. (14) (worked on the
      rigid-body plant of issue 2 with both setups);
    - ``y_left`` / ``y_right`` [m] and ``speed``: see :class:`FollowerCommon`;
    - ``accel_filter_tau`` [s]: time constant of the matched first-order low-pass applied
      to the finite-difference accelerations and, identically, to the UKF's model input
      (see :mod:`controller.follower`); 0 disables it (the paper literally). Default
      0.01 s, measured on the PyBullet plant with traction respected (issue 10,
      ``tools/experiments/tune_accel_filter.py``, 5 laps, true worst-lap RMS / max
      cross-track): setup B 4.3 / 13.2 mm at 0, 4.6 / 13.9 at 0.01, 5.3 / 16.7 at
      0.03 s; setup A 2.9 / 8.1, 2.9 / 8.7, 3.8 / 9.9; on the μ 0.8 floor at the
      planner's pace (``fastest_slippery``) 0 lets the wheel forces chatter (26.9 /
      116 mm, flying laps 16.2 s) and 0.005 s is marginal (4.3 / 18.2 mm), while
      0.01-0.03 s track to 2.5-2.7 / 4.9-6.6 mm in 15.5 s laps. The earlier 0.03 s
      filtered what was slip, not encoder noise.

    What the ground allows (beyond the paper): ``ground`` (:class:`GroundParams`) and
    ``wheel_window``: ``"ground"`` (default) hands the feasibility step (III.G) the motor
    window (eq. 33) intersected with each wheel's traction window
    (:mod:`controller.ground`); ``"motor"`` is the paper's motor-only window (ablation).
    ``speed_planner``: whoever builds the follower from these params (the daemon) plans
    the speed profile with ``plan`` (:class:`PlanParams`,
    :func:`controller.speed_plan.plan_for_follower`) and hands it to the follower.
    ``speed_preview`` [s]: with a speed plan (:mod:`controller.speed_plan`) the cap on
    ``v_B,cl`` is read this far ahead of the robot. Default 0: the cap already undoes
    eq. (14)'s lag with the plan's acceleration, and any preview makes the robot track
    the plan shifted that far ahead, i.e. brake early into every turn. Measured on the
    PyBullet plant (``fastest`` / ``fastest_slippery``, four laps, true pose; flying
    laps, plan bounds 13.88 / 15.12 s): preview 0.1 s 14.22 / 15.47 s, 0.05 s 14.04 /
    15.29 s, 0.02 s 13.95 / 15.19 s, 0 13.89 / 15.13 s, with RMS 2.2-2.8 mm, max
    4.3-5.0 mm, no slip and the plant's smallest wheel load 67 N (61 N at 0.1 s) at 0.

    ``load_acceleration``: where the traction window's wheel loads take the body's
    acceleration from (:mod:`controller.ground`, "Which acceleration"): ``"delivered"``
    (default), the last cycle's wheel forces through the 2x2 model on ``load_inertia``;
    ``"measured"``, the speeds' differences (the earlier choice: a wheel meeting a 5 cm
    step gave -1481 N on the other and the robot rolled over, ``obstacles_5cm``).
    ``slip_rewind`` [s]: at the start of a slip (:class:`controller.follower.RobotState`
    ``slip``) the environmental estimate goes back to its value this long ago, which
    the measurements that raised the flag have not yet pulled; 0 holds the estimate
    where the flag found it.

    Switches (the paper's ablations): ``estimate_environment`` (False: ``f_env = 0``),
    ``feasibility`` (False: plain per-wheel saturation, Fig. 8 right), ``feasibility_rule``
    (``"robust"`` | ``"paper"``), ``ukf_model`` (``"constrained"`` | ``"paper"``).
    """

    L: float = 0.5
    k_tv: float = 1.0
    k_bv: float = 2.0
    K_c: float = 1.2
    K_M: float = 0.25
    K_K: float = 1.44
    a_max: float = 2.0
    mnc: float = 0.5
    pnc: float = 100.0
    p_init: float = 50.0
    ukf_alpha: float = 0.1
    ukf_beta: float = 2.0
    ukf_kappa: float = 0.0
    accel_filter_tau: float = 0.01
    estimate_environment: bool = True
    feasibility: bool = True
    feasibility_rule: str = "robust"
    ukf_model: str = "constrained"
    ground: GroundParams = field(default_factory=GroundParams)
    plan: PlanParams = field(default_factory=PlanParams)
    speed_planner: bool = False
    wheel_window: str = "ground"
    speed_preview: float = 0.0
    load_acceleration: str = "delivered"
    slip_rewind: float = 0.1

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            if isinstance(val, float | int) and not isinstance(val, bool):
                if not math.isfinite(val):
                    raise ValueError(f"FollowerParams.{f.name} must be finite, got {val!r}")
        positive = ("L", "k_tv", "k_bv", "K_c", "K_M", "K_K", "a_max", "mnc", "pnc", "p_init")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"FollowerParams.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < self.ukf_alpha <= 1.0:
            raise ValueError(f"FollowerParams.ukf_alpha must be in (0, 1], got {self.ukf_alpha}")
        if self.ukf_beta < 0.0:
            raise ValueError(f"FollowerParams.ukf_beta must be >= 0, got {self.ukf_beta}")
        if self.accel_filter_tau < 0.0:
            raise ValueError(
                f"FollowerParams.accel_filter_tau must be >= 0 s, got {self.accel_filter_tau}"
            )
        self._check_wheels()
        spring = self.K_c**2
        if not math.isclose(spring, 4.0 * self.K_M * self.K_K, rel_tol=1e-6):
            raise ValueError(
                "orientation spring must be critically damped (eq. 22): "
                f"K_c^2 = {spring:.6g} != 4 K_M K_K = {4.0 * self.K_M * self.K_K:.6g}"
            )
        if self.feasibility_rule not in RULES:
            raise ValueError(
                f"feasibility_rule must be one of {RULES}, got {self.feasibility_rule!r}"
            )
        if self.wheel_window not in WHEEL_WINDOWS:
            raise ValueError(
                f"wheel_window must be one of {WHEEL_WINDOWS}, got {self.wheel_window!r}"
            )
        if self.load_acceleration not in LOAD_ACCELERATIONS:
            raise ValueError(
                f"load_acceleration must be one of {LOAD_ACCELERATIONS}, "
                f"got {self.load_acceleration!r}"
            )
        if self.slip_rewind < 0.0:
            raise ValueError(f"FollowerParams.slip_rewind must be >= 0 s, got {self.slip_rewind}")
        if self.speed_preview < 0.0:
            raise ValueError(
                f"FollowerParams.speed_preview must be >= 0 s, got {self.speed_preview}"
            )
        if not isinstance(self.ground, GroundParams):
            raise ValueError("FollowerParams.ground must be a GroundParams")
        if self.ukf_model not in UKF_MODELS:
            raise ValueError(f"ukf_model must be one of {UKF_MODELS}, got {self.ukf_model!r}")
        if not callable(self.speed):
            raise ValueError("FollowerParams.speed must be callable t -> v_B,cl [m/s]")
