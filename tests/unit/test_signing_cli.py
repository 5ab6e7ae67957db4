"""The signing key reaches `swarm vehicle` and `swarm agent` by file or environment, never argv."""

from __future__ import annotations

import pytest

from agents import agent, vehicle
from swarm.app import shell
from swarm.core.errors import ConfigError
from swarm.mavlink.signing_keys import write_signing_key

KEY = bytes(range(1, 33))


def _agent_config(argv: list[str]):
    parser, specs = agent.build_parser()
    return shell.parse_model(agent.AgentConfig, parser, specs, argv,
                             prepare=agent._signing_key_from_file_or_env)[0]


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "key.hex"
    write_signing_key(path, KEY)
    return path


def test_key_file_and_environment_fill_the_key(key_file, monkeypatch):
    monkeypatch.delenv("MAVLINK_SIGNING_KEY", raising=False)
    cfg = vehicle.config_from_args(["--signing-key-file", str(key_file)])
    assert cfg.signing_key_bytes() == KEY
    assert cfg.signing_state_path() == f"{key_file}.timestamps.json"
    agent_cfg = _agent_config(["--id", "1", "--signing-key-file", str(key_file)])
    assert agent_cfg.signing_key == KEY.hex()
    assert vehicle.config_from_args([]).signing_key is None
    monkeypatch.setenv("MAVLINK_SIGNING_KEY", KEY.hex())
    assert vehicle.config_from_args([]).signing_key_bytes() == KEY
    assert _agent_config(["--id", "1"]).signing_key == KEY.hex()
    assert KEY.hex() not in repr(_agent_config(["--id", "1"]))


@pytest.mark.parametrize("main", [vehicle.main, agent.main])
def test_the_key_on_argv_is_refused_without_echo(main, capsys):
    assert main(["--id", "1", "--signing-key", KEY.hex()]) == 2
    err = capsys.readouterr().err
    assert "--signing-key: the key is not taken on the command line" in err
    assert KEY.hex() not in err and err.count("\n") == 1


@pytest.mark.parametrize("main", [vehicle.main, agent.main])
def test_bad_key_sources_are_one_line_errors(main, tmp_path, monkeypatch, capsys):
    bad = tmp_path / "bad.hex"
    bad.write_text("12345")
    assert main(["--id", "1", "--signing-key-file", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"error: --signing-key-file: {bad}: must be 64 hex characters" in err
    assert "12345" not in err.replace(str(bad), "") and err.count("\n") == 1
    monkeypatch.setenv("MAVLINK_SIGNING_KEY", "not-hex")
    assert main(["--id", "1"]) == 2
    assert "error: MAVLINK_SIGNING_KEY: must be 64 hex" in capsys.readouterr().err


def test_agent_has_no_hex_key_option():
    parser, _ = agent.build_parser()
    assert "--signing-key-file" in parser.format_help()
    assert "HEX" not in parser.format_help()
    with pytest.raises(ConfigError):
        _agent_config(["--id", "1", "--signing-key-file", "/nonexistent/key"])
