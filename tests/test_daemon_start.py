"""Where the daemon's target starts: the branch the robot is heading along."""

from __future__ import annotations

import math

import pytest

from controller.path import figure_eight
from diffbot_hw.daemon import start_on_path
from diffbot_hw.odometry import Pose


@pytest.fixture(scope="module")
def path():
    return figure_eight()


def test_crossing_is_resolved_by_heading(path) -> None:
    # The centre of the figure-eight is s = 0 (heading +45 deg) and s = L/2 (+135 deg).
    s0 = start_on_path(path, Pose(0.001, -0.001, math.radians(45)))
    s1 = start_on_path(path, Pose(0.001, -0.001, math.radians(135)))
    # Never just below L: the follower would count a lap at once and stop a lap early.
    assert 0.0 <= s0 < 0.01
    assert s1 == pytest.approx(path.length / 2, abs=0.01)


def test_a_pose_off_the_path_starts_at_its_nearest_point(path) -> None:
    p = path.at(7.3)
    # 0.3 m to the left of the path, heading along it.
    pose = Pose(p.x - 0.3 * p.dy, p.y + 0.3 * p.dx, p.alpha)
    s = start_on_path(path, pose)
    assert s == pytest.approx(7.3, abs=0.05)
    assert path.nearest(pose.x, pose.y, s_hint=s, window=0.5)[1] == pytest.approx(0.3, abs=1e-3)


def test_travelled_counts_from_the_start_point(path) -> None:
    from controller.follower import PathFollower, RobotState, WheelLimits

    for s_start in (0.0, 3.0, path.length - 1e-4):
        follower = PathFollower(path, start_s=s_start)
        p = path.at(s_start)
        limits = WheelLimits(-300.0, 300.0, -300.0, 300.0)
        follower.step(RobotState(0.0, p.x, p.y, p.alpha, 0.0, 0.0), limits, 0.01)
        assert follower.travelled == pytest.approx(0.0, abs=1e-9)
        follower.step(RobotState(0.01, p.x, p.y, p.alpha, 1.0, 0.0), limits, 0.01)
        assert 0.0 <= follower.travelled < 0.05
