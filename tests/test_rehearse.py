"""A follower's rehearsal (``rehearse``, the real-time loop's cache warm-up) changes
nothing: the commands of a run with a rehearsal before every cycle are those of the same
run without, bit for bit, and a rehearsal gives what a deep copy's step gives."""

from __future__ import annotations

import copy
import dataclasses
import math
import random

import pytest

from controller.follower import PathFollower, RobotState, WheelLimits
from controller.params import FollowerParams
from controller.path import figure_eight
from controller.pure_pursuit import PurePursuitFollower, PurePursuitParams
from controller.spatial import TABLE_I_INERTIA, corrupted
from controller.speed_plan import MotorLimits, PlanParams, plan_speed
from controller.ukf import EnvironmentUKF
from sim.rigid_body import PlantParams, RigidBodyPlant

DT = 0.01
PLANT = PlantParams(rolling_coeff=0.01)


def _path_follower() -> PathFollower:
    path = figure_eight()
    params = FollowerParams()  # ground window, UKF on, slip rewind on
    plan = plan_speed(
        path,
        TABLE_I_INERTIA,
        params.ground,
        MotorLimits(PLANT.f_stall, PLANT.v_max),
        PlanParams(accel_cap=1.8),
    )
    return PathFollower(path, params, corrupted(0), speed_plan=plan, load_inertia=TABLE_I_INERTIA)


def _pure_pursuit() -> PurePursuitFollower:
    return PurePursuitFollower(figure_eight(), PurePursuitParams(drive_velocity=False))


def _run(make, rehearse: bool, cycles: int, seed: int = 7) -> list[str]:
    """Closed loop on the rigid-body plant; slip flagged in bursts (the estimate's rewind
    and history); with `rehearse`, each cycle is preceded by a rehearsal of a state near
    the coming one and by one of an unrelated state. Returns each command's repr (exact
    floats, nan included)."""
    rng = random.Random(seed)
    follower = make()
    follower.set_stop(30.0)
    plant = RigidBodyPlant(PLANT, heading=math.pi / 4)
    st = plant.state
    out = []
    slip = False
    for k in range(cycles):
        if k % 97 == 60:
            slip = True
        elif k % 97 == 70:
            slip = False
        (l1, h1), (l2, h2) = plant.motor_limits()
        state = RobotState(st.t, st.x, st.y, st.heading, st.v, st.omega, slip)
        limits = WheelLimits(l1, h1, l2, h2)
        if rehearse and k:
            follower.rehearse(dataclasses.replace(state, x=state.x + 0.01), limits, DT)
            odd = RobotState(
                st.t + 5.0, rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-4, 4),
                rng.uniform(-1, 2), rng.uniform(-2, 2), rng.random() < 0.3,
            )  # fmt: skip
            follower.rehearse(odd, limits, DT)
        cmd = follower.step(state, limits, DT)
        out.append(repr(cmd))
        st = plant.step(cmd.f_left, cmd.f_right, DT)
    return out


@pytest.mark.parametrize("make", [_path_follower, _pure_pursuit], ids=["paper", "pure_pursuit"])
def test_rehearsals_leave_the_run_unchanged(make) -> None:
    plain = _run(make, rehearse=False, cycles=600)
    rehearsed = _run(make, rehearse=True, cycles=600)
    assert len(plain) == len(rehearsed)
    first = next((k for k, (a, b) in enumerate(zip(plain, rehearsed, strict=True)) if a != b), None)
    assert first is None, f"cycle {first}: {plain[first]} != {rehearsed[first]}"


@pytest.mark.parametrize("make", [_path_follower, _pure_pursuit], ids=["paper", "pure_pursuit"])
def test_a_rehearsal_is_the_step_of_a_deep_copy(make) -> None:
    follower = make()
    plant = RigidBodyPlant(PLANT, heading=math.pi / 4)
    st = plant.state
    for k in range(300):
        (l1, h1), (l2, h2) = plant.motor_limits()
        state = RobotState(st.t, st.x, st.y, st.heading, st.v, st.omega, 150 <= k < 160)
        limits = WheelLimits(l1, h1, l2, h2)
        if k % 25 == 24:
            ahead = dataclasses.replace(state, t=state.t + DT)
            reference = copy.deepcopy(follower).step(ahead, limits, DT)
            assert repr(follower.rehearse(ahead, limits, DT)) == repr(reference)
        cmd = follower.step(state, limits, DT)
        st = plant.step(cmd.f_left, cmd.f_right, DT)


def test_the_twin_owns_what_a_step_changes_in_place() -> None:
    """A twin that shared the filter or the estimate history would pass the run test only
    while the shared parts happened not to change: check them directly after a rehearsal
    that updates the filter."""
    follower = _path_follower()
    state = RobotState(0.0, 0.0, 0.0, math.pi / 4, 0.0, 0.0)
    limits = WheelLimits(-300.0, 300.0, -300.0, 300.0)
    follower.step(state, limits, DT)
    follower.step(dataclasses.replace(state, t=DT, v=0.02, omega=0.01), limits, DT)
    before = (follower._ukf.estimate, follower._ukf.covariance.tolist(), list(follower._env_hist))
    follower.rehearse(dataclasses.replace(state, t=2 * DT, v=0.5, omega=-0.4), limits, DT)
    after = (follower._ukf.estimate, follower._ukf.covariance.tolist(), list(follower._env_hist))
    assert after == before
    twin = follower._twin()
    assert twin._ukf is not follower._ukf and twin._env_hist is not follower._env_hist
    pp = _pure_pursuit()
    assert all(a is not b for a, b in zip(pp._twin()._pi, pp._pi, strict=True))


@pytest.mark.parametrize("fast", [True, False], ids=["scalar", "filterpy"])
def test_a_filter_copy_is_independent(fast: bool) -> None:
    ukf = EnvironmentUKF(fast=fast)
    ukf.step(0.3, -0.2, 1.0, 2.0, 0.0, TABLE_I_INERTIA)
    twin = ukf.copy()
    before = (ukf.estimate, ukf.covariance.tolist())
    assert (twin.estimate, twin.covariance.tolist()) == before
    twin.step(5.0, 4.0, -3.0, 9.0, 0.0, TABLE_I_INERTIA)
    assert twin.estimate != before[0]
    assert (ukf.estimate, ukf.covariance.tolist()) == before
