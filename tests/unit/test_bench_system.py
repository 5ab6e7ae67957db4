"""`swarm bench system`'s tick-logic floor: it does an agent's tick work, and its
figures and the agent floor built from them."""

from __future__ import annotations

import json
import time

import pytest

from swarm.bench import system
from swarm.mavlink.codec import decode_datagram, new_codec
from swarm.net.messages import AgentState
from swarm.runtime import agent_logic


def test_the_tick_logic_decodes_a_neighbour_and_packs_the_controllers_command():
    sc = system.bench_scenario(4, 50.0)
    heard = agent_logic.agent_context(sc, 2).heard_ids
    state, frame = system.tick_logic(sc, 2)()
    assert isinstance(state, AgentState) and state.agent_id == heard[0]
    msgs, dropped = decode_datagram(new_codec(1, 1), frame)
    assert not dropped and [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED"]
    # The command the controller computed for agent 2 from that neighbour, not zeros.
    memory = agent_logic.initial_memory(sc, 2, [1.0, 2.0])
    _, out = agent_logic.control_step(sc, 2, memory, 0.2, [1.0, 2.0], {heard[0]: state})
    assert (msgs[0].vx, msgs[0].vy) == pytest.approx(tuple(out.u[0]), rel=1e-6)
    assert abs(msgs[0].vx) + abs(msgs[0].vy) > 0.0


def test_the_logic_floor_writes_its_ticks_and_both_costs(tmp_path):
    out = tmp_path / "logic.json"
    # t = 0 after the floor's start-up (its scenario, its warm-up ticks): 0.6 s at 50 Hz.
    assert system._logic_floor(50.0, time.time() + 1.0, 0.6, str(out), back_to_back=200) == 0
    figures = json.loads(out.read_text())
    assert 29 <= figures["ticks"] <= 31
    assert figures["us_per_tick_back_to_back"] > 0.0
    assert figures["us_per_tick_at_rate"] > 0.0
    assert 0.0 < figures["cpu_fraction"] < 1.0


def test_the_agent_floor_adds_the_logic_beyond_the_sleep_to_the_io_floor():
    row = {"floor_io": {"cpu_fraction_steady": 0.0166},
           "floor_logic": {"cpu_fraction_steady": 0.031},
           "floor_loop": {"cpu_fraction_steady": 0.0044}}
    assert system.agent_floor_fraction(row) == pytest.approx(0.0166 + 0.031 - 0.0044)
    row["floor_logic"] = None  # its process wrote nothing
    assert system.agent_floor_fraction(row) is None


def test_each_floor_process_gets_the_arguments_its_flag_takes(tmp_path):
    sc = system.bench_scenario(4, 50.0)
    floors = system.floor_members(sc, 50.0, 1.8e9, 15.0, tmp_path, "tcp/127.0.0.1:7447")
    assert [m.name for m in floors] == [name for name, _ in system.FLOORS]
    seen = {}

    def take(flag):
        def run(*args, **_kw):
            seen[flag] = args
            return 0
        return run

    for member in floors:
        assert member.args[:2] == ("-m", "swarm.bench.system") and member.nice == 0
        flag = member.args[2]
        target = {"--bare-loop": "_bare_loop", "--cold-listener": "_cold_listener",
                  "--io-floor": "_io_floor", "--logic-floor": "_logic_floor"}[flag]
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(system, target, take(flag))
            assert system.main(list(member.args[2:])) == 0
        assert str(tmp_path / f"{member.name}.json") in seen[flag]
    assert seen["--bare-loop"] == (50.0, 1.8e9, 15.0, str(tmp_path / "floor_loop.json"))
    heard = [j + 1 for j in range(4) if sc.graph.adjacency[1][j] > 0]
    assert seen["--io-floor"][-2:] == ("tcp/127.0.0.1:7447", ",".join(map(str, heard)))
    assert seen["--cold-listener"][-1] == "tcp/127.0.0.1:7447"
