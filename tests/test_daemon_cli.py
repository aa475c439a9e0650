"""diffbotd's command line: config defects are exit 2 naming the key, before any bus is
opened; the help's examples pass the daemon's config, not the plant's."""

from __future__ import annotations

from pathlib import Path

import pytest

from diffbot_hw.config import ConfigError, load_config
from diffbot_hw.daemon import EXIT_CONFIG, Daemon, main

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "robot.toml"
    # A bus nobody can open: reaching it would be exit 3, not 2.
    path.write_text(
        '[bus]\ninterface = "remote"\nchannel = "ws://127.0.0.1:9/"\n'
        "[axes.left]\nnode_id = 0\n[axes.right]\nnode_id = 1\ndirection = -1\n" + text
    )
    return str(path)


def test_a_missing_path_file_names_path_file(tmp_path, capsys):
    config = write(tmp_path, '[path]\nfile = "nowhere.json"\n')
    assert main(["--config", config]) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "config key 'path.file' = 'nowhere.json'" in err
    assert str(tmp_path / "nowhere.json") in err


def test_an_unusable_path_file_names_path_file(tmp_path, capsys):
    (tmp_path / "bad.json").write_text("{not json")
    config = write(tmp_path, '[path]\nfile = "bad.json"\n')
    assert main(["--config", config]) == EXIT_CONFIG
    assert "config key 'path.file' = 'bad.json'" in capsys.readouterr().err


def test_an_external_pose_source_is_refused_in_a_standalone_daemon(tmp_path, capsys):
    config = write(tmp_path, '[pose]\nsource = "external"\n')
    assert main(["--config", config]) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "config key 'pose.source' = 'external'" in err


def test_an_embedded_daemon_without_a_pose_source_is_refused_too(tmp_path):
    """Daemon(cfg) with pose.source = "external" and no pose_source: exit 2 before the bus
    is opened (the remote URL on port 9 would be exit 3), not a silent odometry run."""
    cfg = load_config(write(tmp_path, '[pose]\nsource = "external"\n'))
    result = Daemon(cfg).run()
    assert result.exit_code == EXIT_CONFIG
    assert any("pose.source" in m for m in result.messages)
    # With a pose source the same config gets past the check, to the bus (exit 3).
    assert Daemon(cfg, pose_source=lambda: (0.0, 0.0, 0.0)).run().exit_code == 3


def test_help_examples_pass_the_daemons_config(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    examples = [ln for ln in out.splitlines() if ln.strip().startswith("diffbotd ")]
    assert len(examples) >= 3
    for line in examples:
        config = line.split("--config", 1)[1].split()[0]
        assert config in ("config/robot.toml", "config/robot-sim.toml"), line
        cfg = load_config(REPO / config)  # each one is a valid daemon config
        assert cfg.left.node_id != cfg.right.node_id


def test_the_plants_config_is_not_a_daemon_config():
    """Why the examples matter: config/sim.toml is refused by the daemon."""
    with pytest.raises(ConfigError):
        load_config(REPO / "config" / "sim.toml")
