"""The daemon's config files load, and bad ones are refused with the key named."""

from __future__ import annotations

from pathlib import Path

import pytest

from diffbot_hw import config as c
from diffbot_hw.config import ConfigError, load_config, merge, parse_config

ROOT = Path(__file__).resolve().parents[1]
MINIMAL = {"axes": {"left": {"node_id": 0}, "right": {"node_id": 1, "direction": -1}}}


@pytest.mark.parametrize("name", ["robot.toml", "robot-sim.toml"])
def test_shipped_configs_load(name: str) -> None:
    cfg = load_config(ROOT / "config" / name)
    assert cfg.left.node_id != cfg.right.node_id
    assert cfg.path_file() is not None and cfg.path_file().exists()
    # The wheel positions given to the controller come from the track.
    assert cfg.controller.y_left == pytest.approx(cfg.robot.track / 2)
    assert cfg.controller.y_right == pytest.approx(-cfg.robot.track / 2)


def test_minimal_config_gets_documented_defaults() -> None:
    cfg = parse_config(MINIMAL)
    assert cfg.bus.interface == "socketcan" and cfg.bus.channel == "can0"
    assert cfg.loop.sync == "feedback" and cfg.loop.rate_hz == 100.0
    assert cfg.path_file() is None  # built-in figure-eight
    assert cfg.controller.L == 0.5 and cfg.controller.K_c == 1.2  # Table I


@pytest.mark.parametrize(
    ("doc", "fragment"),
    [
        ({}, "'axes.left' is required"),
        ({"axes": {"left": {"node_id": 0}}}, "'axes.right' is required"),
        (
            {"axes": {"left": {"node_id": 2}, "right": {"node_id": 2}}},
            "are both 2: each drive needs its own node id",
        ),
        ({**MINIMAL, "loop": {"sync": "sometimes"}}, "'loop.sync' = 'sometimes'"),
        ({**MINIMAL, "loop": {"rate_hz": 0}}, "'loop.rate_hz' = 0.0: must be at least 1.0"),
        ({**MINIMAL, "bus": {"interface": "pcan"}}, "'bus.interface' = 'pcan': must be one of"),
        ({**MINIMAL, "controller": {"K_c": 2.0}}, "critically damped"),
        ({**MINIMAL, "controller": {"kind": "mpc"}}, "'controller.kind' = 'mpc'"),
        ({**MINIMAL, "controller": {"y_left": 0.4}}, "derived from 'robot.track'"),
        ({**MINIMAL, "controller": {"Kc": 1.0}}, "unknown key(s) Kc"),
        (
            {**MINIMAL, "robot": {"com_hieght": 0.5}},
            "unknown key(s) com_hieght; allowed: caster_x, com_height, com_x, com_y,",
        ),
        ({**MINIMAL, "robot": {"mass": -1}}, "'robot.mass' = -1.0: must be greater than 0"),
        ({**MINIMAL, "lopo": {}}, "unknown config section(s) lopo"),
        (
            {"axes": {"left": {"node_id": 0, "direction": 0}, "right": {"node_id": 1}}},
            "'axes.left.direction' = 0",
        ),
    ],
)
def test_bad_configs_name_the_key(doc: dict, fragment: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(doc)
    assert fragment in str(info.value)


def test_missing_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_overrides_merge_per_key(tmp_path: Path) -> None:
    cfg = load_config(ROOT / "config" / "robot.toml", {"bus": {"channel": "vcan0"}})
    assert cfg.bus.channel == "vcan0" and cfg.bus.interface == "socketcan"


def test_readme_documents_every_config_key() -> None:
    import dataclasses

    from diffbot_hw import config as c

    readme = (ROOT / "README.md").read_text()
    sections = {
        "bus": c.BusSection,
        "robot": c.RobotSection,
        "ground": c.GroundSection,
        "axes.left": c.AxisSection,
        "path": c.PathSection,
        "loop": c.LoopSection,
        "pose": c.PoseSection,
        "telemetry": c.TelemetrySection,
        "imu": c.ImuSection,
        "imu.odometry": c.ImuSection.__dataclass_fields__["odometry"].default_factory,
    }
    missing = [
        f"{name}.{f.name}"
        for name, cls in sections.items()
        for f in dataclasses.fields(cls)
        if f"| `{name}`" not in readme or f"| `{f.name}` |" not in readme
    ]
    assert not missing, f"README config table lacks {missing}"


@pytest.mark.parametrize(
    "key", ["feedback_timeout", "heartbeat_timeout", "state_timeout", "startup_timeout"]
)
def test_impossible_timeout_is_refused_with_exit_2_naming_the_key(tmp_path, key, capsys):
    """A timeout the runtime cannot wait (threading overflows near 1e10 s) is a config
    error before anything is armed, not an OverflowError after."""
    from diffbot_hw.daemon import main

    cfg = tmp_path / "robot.toml"
    cfg.write_text(
        "[axes.left]\nnode_id = 0\n[axes.right]\nnode_id = 1\ndirection = -1\n"
        f"[loop]\n{key} = 1e10\n"
    )
    assert main(["--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert f"'loop.{key}' = 10000000000.0: must be at most" in err, err


def test_runtime_objects_are_the_config_sections():
    """One declaration per section: what the file is validated into is what runs."""
    from diffbot_hw.bus import BusConfig
    from diffbot_hw.drive import WheelDrive
    from diffbot_hw.loop import LoopOptions
    from diffbot_hw.motor import AxisConfig

    assert c.AxisSection is WheelDrive is AxisConfig
    assert c.BusSection is BusConfig and c.LoopSection is LoopOptions
    # Built in code, the same constraints hold as in a file.
    with pytest.raises(ValueError, match="feedback_timeout"):
        LoopOptions(feedback_timeout=1e10)
    with pytest.raises(ValueError, match="node_id"):
        WheelDrive(node_id=64)
    # diffbot-can send without --config uses the daemon's defaults (3.5 Nm).
    from tools.candiag.send import axis_config

    class Args:
        daemon_config = None
        torque_limit = None

    assert axis_config(Args(), 3) == WheelDrive(node_id=3)
    assert WheelDrive(node_id=3).torque_limit == c.parse_config(_minimal()).left.torque_limit


def _minimal():
    return {"axes": {"left": {"node_id": 0}, "right": {"node_id": 1, "direction": -1}}}


@pytest.mark.parametrize("log", ["x.log", "runs/x.blf", "x.csv", "x.trc", "x.db", "x.log.gz", ""])
def test_can_log_accepts_every_python_can_format(log: str) -> None:
    assert parse_config({**MINIMAL, "telemetry": {"can_log": log}}).telemetry.can_log == log


@pytest.mark.parametrize("log", ["x.pcap", "x", "x.blf.gz"])
def test_can_log_refuses_other_formats_at_config_time(log: str) -> None:
    with pytest.raises(ConfigError, match=r"'telemetry\.can_log' = .*python-can writes"):
        parse_config({**MINIMAL, "telemetry": {"can_log": log}})


def test_ground_and_robot_keys_reach_the_follower_and_only_there() -> None:
    doc = merge(MINIMAL, {"robot": {"com_height": 0.35, "caster_x": -0.6},
                          "ground": {"mu": 0.8, "min_wheel_load": 40.0}})  # fmt: skip
    g = parse_config(doc).controller.ground
    assert (g.com_height, g.caster_x, g.mu, g.min_wheel_load) == (0.35, -0.6, 0.8, 40.0)
    with pytest.raises(ConfigError, match="controller.ground"):
        parse_config(merge(MINIMAL, {"controller": {"ground": {"mu": 0.8}}}))
    with pytest.raises(ConfigError, match="ground.traction_margin"):
        parse_config(merge(MINIMAL, {"ground": {"traction_margin": 1.5}}))
    # one declaration: the [ground] section is the controller's GroundParams, the same
    # object the follower gets
    from controller.params import GroundParams

    cfg = parse_config(doc)
    assert isinstance(cfg.ground, GroundParams) and cfg.ground is cfg.controller.ground
    # the body's keys are checked under [robot] and refused under [ground]
    with pytest.raises(ConfigError, match=r"'robot\.com_height' = -0\.1: must be greater"):
        parse_config(merge(MINIMAL, {"robot": {"com_height": -0.1}}))
    with pytest.raises(ConfigError, match=r"'ground\.caster_x'.*'robot\.caster_x'"):
        parse_config(merge(MINIMAL, {"ground": {"caster_x": -0.6}}))
    with pytest.raises(ConfigError, match=r"'robot\.caster_x' = 0\.0: .*must not be 0"):
        parse_config(merge(MINIMAL, {"robot": {"caster_x": 0.0}}))
    with pytest.raises(ConfigError, match=r"'ground\.gravity' = 0\.0"):
        parse_config(merge(MINIMAL, {"ground": {"gravity": 0.0}}))


@pytest.mark.parametrize("spin", [-1, 20_001])
def test_bus_spin_is_range_checked(spin: int) -> None:
    with pytest.raises(ConfigError, match=r"'bus\.spin_us'"):
        parse_config({**MINIMAL, "bus": {"spin_us": spin}})
    assert parse_config({**MINIMAL, "bus": {"spin_us": 500}}).bus.spin_us == 500
