"""config/sim.toml documents the defaults; the TOML loader refuses what it does not know;
the CLI's flags land in the SimConfig."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from sim.cli import config_from_args, parse_args
from sim.faults import Disarm, EncoderFreeze, PayloadShift
from sim.scenario import SimConfig, config_from_dict, load_config
from sim.world import bezier_points

REPO = Path(__file__).resolve().parents[1]


def test_sim_toml_states_exactly_the_defaults():
    cfg = load_config(REPO / "config" / "sim.toml")
    assert cfg == SimConfig(path_file="config/paths/figure_eight.json")
    assert (cfg.left.node_id, cfg.left.direction) == (0, 1)
    assert (cfg.right.node_id, cfg.right.direction) == (1, -1)


@pytest.mark.parametrize(
    "doc",
    [
        {"robot": {"wheel_radiuss": 0.2}},
        {"drive": {"left": {"node": 0}}},
        {"faults": {"disarm": [{"node": 0, "time": 1.0}]}},
        {"stepping": {"dt": 0.005}},
        {"bogus": {}},
    ],
)
def test_unknown_keys_are_errors(doc):
    with pytest.raises((ValueError, TypeError)):
        config_from_dict(doc)


@pytest.mark.parametrize(
    ("doc", "key"),
    [
        ({"robot": {"caster": {"x": "a"}}}, "'robot.caster.x' = 'a': must be a number"),
        ({"motor": {"stall_force": True}}, "'drive.left.stall_force' = True"),
        ({"world": {"obstacles": [{"x": 1.0, "z": 2.0}]}}, "'world.obstacles[0]': unknown"),
        ({"world": {"slope_deg": "steep"}}, "'world.slope_deg'"),
        ({"stepping": {"mode": "fast"}}, "'stepping.mode' = 'fast': must be one of"),
        ({"stepping": {"cycle": -0.01}}, "'stepping.cycle' = -0.01: must be greater than 0"),
        ({"start": {"heading": "north"}}, "'start.heading'"),
        ({"faults": {"disarm": [{"node": 0, "at": "x"}]}}, "'faults.disarm[0].at'"),
        ({"path": {"file": 3}}, "'path.file' = 3: must be a string"),
    ],
)
def test_bad_values_are_errors_naming_the_key(doc, key):
    with pytest.raises(ValueError, match=re.escape(key)):
        config_from_dict(doc)


def test_toml_faults_obstacles_and_per_drive_motor():
    cfg = config_from_dict(
        {
            "motor": {"stall_force": 150.0},
            "drive": {"watchdog_timeout": 0.5, "right": {"stall_force": 140.0}},
            "world": {"slope_deg": 3.0, "obstacles": [{"x": 1.0, "y": 2.0}]},
            "faults": {
                "loss_pct": 1.5,
                "encoder_freeze": [{"node": 1, "at": 2.0}],
                "payload_shift": [{"at": 3.0, "dx": 0.1}],
            },
        }
    )
    assert cfg.left.stall_force == 150.0 and cfg.right.stall_force == 140.0
    assert cfg.left.watchdog_timeout == cfg.right.watchdog_timeout == 0.5
    assert cfg.world.slope == pytest.approx(0.05235987755982988)
    assert cfg.world.obstacles[0].height == 0.10
    assert cfg.faults.encoder_freeze == (EncoderFreeze(1, 2.0),)
    assert cfg.faults.payload_shift == (PayloadShift(3.0, 0.1, 0.0, None),)


def test_cli_flags_override(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no config/sim.toml here: defaults
    args = parse_args(
        [
            "--interface",
            "virtual",
            "--realtime",
            "--start",
            "1,2,0.5",
            "--obstacle",
            "3,0",
            "--loss",
            "2",
            "--disarm",
            "1@4.5:MOTOR_OVER_TEMP",
            "--freeze-encoder",
            "0@2",
            "--payload-shift",
            "5:0.1,-0.2,30",
            "--stall-force",
            "150",
        ]
    )
    cfg = config_from_args(args)
    assert cfg.mode == "realtime" and cfg.start == (1.0, 2.0, 0.5)
    assert cfg.world.obstacles[0].x == 3.0
    assert cfg.faults.loss_pct == 2.0
    assert cfg.faults.disarm == (Disarm(1, 4.5, "MOTOR_OVER_TEMP"),)
    assert cfg.faults.encoder_freeze == (EncoderFreeze(0, 2.0),)
    assert cfg.faults.payload_shift == (PayloadShift(5.0, 0.1, -0.2, 30.0),)
    assert cfg.left.stall_force == cfg.right.stall_force == 150.0


def test_bezier_sampling_hits_the_end_points_and_a_known_midpoint():
    seg = [(0.0, 0.0), (1.0, 2.0), (3.0, 2.0), (4.0, 0.0)]
    pts = bezier_points([seg, [(4.0, 0.0), (5.0, -1.0), (6.0, -1.0), (7.0, 0.0)]], per_segment=10)
    assert pts[0] == (0.0, 0.0) and pts[-1] == (7.0, 0.0)
    assert len(pts) == 21
    # B(1/2) = (P0 + 3 P1 + 3 P2 + P3) / 8
    assert pts[5] == pytest.approx((2.0, 1.5))


def test_obstacles_on_path_sit_on_it_square_to_the_tangent():
    from sim.world import obstacles_on_path

    square = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0), (0.0, 0.0)]
    obs = obstacles_on_path(square, [0.125, 0.375, 0.9])
    assert (obs[0].x, obs[0].y, obs[0].yaw) == pytest.approx((2.0, 0.0, 0.0))
    assert (obs[1].x, obs[1].y, obs[1].yaw) == pytest.approx((4.0, 2.0, math.pi / 2))
    assert (obs[2].x, obs[2].y) == pytest.approx((0.0, 1.6))
    assert obs[2].height == 0.10


def test_setup_flag_sets_the_true_motors(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = config_from_args(parse_args(["--setup", "B"]))
    assert cfg.left.stall_force == cfg.right.stall_force == 150.0


def test_an_unknown_disarm_error_is_refused_at_argument_parsing(capsys):
    """Not a KeyError when the fault fires at t = 0.5 s: exit 2 before anything runs,
    naming the allowed values."""
    with pytest.raises(SystemExit) as exc:
        parse_args(["--disarm", "0@0.5:FOO"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--disarm" in err and "'FOO'" in err and "DRV_FAULT" in err and "ESTOP_REQUESTED" in err
    with pytest.raises(SystemExit) as exc:
        parse_args(["--disarm", "zero@later"])
    assert exc.value.code == 2
    assert "NODE@T[:ERROR]" in capsys.readouterr().err


def test_an_unknown_disarm_error_in_the_config_names_the_table():
    with pytest.raises(ValueError, match=r"'faults\.disarm\[0\]': disarm error 'FOO'.*DRV_FAULT"):
        config_from_dict({"faults": {"disarm": [{"node": 0, "at": 1.0, "error": "FOO"}]}})
