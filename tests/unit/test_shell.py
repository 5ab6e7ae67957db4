"""The process shell: options built from the config models, env, errors, exit codes (pure)."""

import os
import signal
import threading

import numpy as np
import pytest

from agents.agent import AgentConfig
from agents.agent import build_parser as agent_parser
from agents.vehicle import config_from_args as vehicle_config
from swarm.app import shell
from swarm.app.launcher import main as launch_main
from swarm.app.scenarios import load_scenario, scenario_to_toml
from swarm.core.errors import ConfigError, GraphError, LinkError
from swarm.core.loopstats import BoundedStats


def parse_agent(argv, environ=None):
    parser, specs = agent_parser()
    return shell.parse_model(AgentConfig, parser, specs, argv, environ=environ or {})[0]


def test_agent_options_come_from_the_model_with_its_defaults():
    cfg = parse_agent(["--id", "3", "--connect", "tcp/127.0.0.1:1", "--connect",
                       "tcp/127.0.0.1:2", "--no-reclaim", "--staleness", "0.5"])
    assert cfg.agent_id == 3 and cfg.staleness_s == 0.5 and cfg.reclaim_offboard is False
    assert cfg.network.connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert cfg.time_scale == AgentConfig.model_fields["time_scale"].default
    assert "mode" not in cfg.network.model_fields_set  # absent options stay unset


def test_environment_fills_what_flags_leave_out_and_flags_win():
    env = {"AGENT_ID": "4", "SCENARIO": "paper-consensus", "TIME_SCALE": "2.5"}
    cfg = parse_agent([], env)
    assert (cfg.agent_id, cfg.scenario, cfg.time_scale) == (4, "paper-consensus", 2.5)
    assert parse_agent(["--id", "2"], env).agent_id == 2


@pytest.mark.parametrize("argv, flag, shown", [
    (["--id", "0"], "--id", "(got 0)"),
    (["--id", "1", "--time-scale", "nan"], "--time-scale", "(got nan)"),
    (["--id", "1", "--staleness", "-1"], "--staleness", "(got -1)"),
    (["--id", "1", "--connect", "nowhere"], "--connect", "(got nowhere)"),
    (["--id", "1", "--inverse", "global"], "--inverse", "(got global)"),
])
def test_a_bad_value_is_one_line_naming_the_flag_not_the_field(argv, flag, shown):
    with pytest.raises(ConfigError) as info:
        parse_agent(argv)
    text = str(info.value)
    assert text.startswith(f"swarm agent: error: {flag}: ") and shown in text
    assert "\n" not in text and "agent_id" not in text and "staleness_s" not in text


def test_vehicle_nested_options_and_flag_names():
    cfg = vehicle_config(["--id", "2", "--position-hz", "40", "--max-speed", "3", "--gcs",
                          "none", "--start", "1", "-2"])
    assert cfg.rates.local_position_hz == 40 and cfg.dynamics.vehicle_max_speed == 3.0
    assert cfg.gcs is None and cfg.start == (1.0, -2.0)
    with pytest.raises(ConfigError, match=r"^swarm vehicle: error: --max-speed: .*\(got -3\)"):
        vehicle_config(["--max-speed", "-3"])


def test_help_shows_defaults_and_environment(capsys):
    parser, _ = agent_parser()
    text = " ".join(parser.format_help().split())  # unwrapped
    assert "--id N" in text and "env AGENT_ID" in text and "required" in text
    assert "--staleness S" in text and "(default 1.0)" in text and "--cfg FILE" in text


def _run(body):
    return shell.run_process("swarm test", lambda: (None, type("NS", (), {})()), body)


def test_run_process_exit_codes(capsys):
    assert _run(lambda config, stop: 0) == 0
    assert _run(lambda config, stop: (_ for _ in ()).throw(LinkError("no router"))) == 1
    assert "swarm test: link error: no router" in capsys.readouterr().err
    assert _run(lambda config, stop: (_ for _ in ()).throw(ConfigError("--id: bad"))) == 2
    assert capsys.readouterr().err.strip() == "swarm test: error: --id: bad"
    assert _run(lambda config, stop: (_ for _ in ()).throw(GraphError("agent 2"))) == 2


def test_sigterm_sets_the_stop_event_and_exits_0():
    def body(config, stop: threading.Event) -> int:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(5.0), "SIGTERM did not set the stop event"
        return 0

    before = signal.getsignal(signal.SIGTERM)
    assert _run(body) == 0
    assert signal.getsignal(signal.SIGTERM) == before  # handlers restored


def test_launch_refuses_a_nan_time_scale_before_starting_anything(tmp_path, capsys):
    assert launch_main(["--time-scale", "nan", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarm launch: error: --time-scale: ") and "nan" in err
    assert not (tmp_path / "run").exists()


def test_bounded_stats_keep_constant_memory_and_exact_percentiles():
    rng = np.random.default_rng(1)
    samples = rng.exponential(0.004, 50_000)
    stats = BoundedStats(bin_s=1e-5, max_s=0.5)
    size = len(stats.counts)
    for v in samples:
        stats.add(v)
    assert len(stats.counts) == size and stats.count == samples.size
    for q in (50, 99):
        assert stats.percentile(q) == pytest.approx(np.percentile(samples, q), abs=2e-5)
    assert stats.max == pytest.approx(samples.max()) and stats.mean == pytest.approx(
        samples.mean())


def test_scenario_to_toml_keeps_none(tmp_path):
    sc = load_scenario("paper-consensus")
    exact = sc.model_copy(update={"gains": sc.gains.model_copy(update={"max_speed": None})})
    path = tmp_path / "exact.toml"
    path.write_text(scenario_to_toml(exact))
    back = load_scenario(path)
    assert back.gains.max_speed is None and back == exact


def test_a_graph_without_a_spanning_tree_is_refused_naming_agents_and_fields(cut_graph):
    with pytest.raises(GraphError) as info:
        load_scenario(cut_graph)
    text = str(info.value)
    assert "agent(s) 3, 4" in text and "graph.pinning" in text and "graph.adjacency" in text
