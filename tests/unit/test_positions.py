"""Unit tests of the one staleness rule (swarm.net.transport.is_fresh) and of the plume
server's positions table (swarm.net.positions), over the in-memory transport."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.core.errors import ConfigError
from swarm.net.messages import AgentState
from swarm.net.positions import AgentPositions
from swarm.net.transport import InMemoryBus, InMemoryTransport, check_staleness, is_fresh

STALENESS_S = 2.0
NOW = 10.0


def state(agent_id: int, seq: int, stamp: float, position=(1.0, 2.0)) -> AgentState:
    pos = [float(position[0]), float(position[1])]
    return AgentState(sender=agent_id, agent_id=agent_id, seq=seq, stamp=stamp, position=pos,
                      velocity=[0.0, 0.0], reference=pos, tracking_error=[0.0, 0.0])


class FakeWall:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_state_exactly_staleness_old_is_fresh_and_one_older_is_not():
    assert is_fresh(NOW, NOW - STALENESS_S, STALENESS_S)
    assert not is_fresh(NOW, np.nextafter(NOW - STALENESS_S, -np.inf), STALENESS_S)
    assert not is_fresh(NOW, NOW - STALENESS_S - 1e-6, STALENESS_S)
    assert is_fresh(NOW, NOW, STALENESS_S)
    # Stamped ahead of the reader's clock: fresh (Admission bounds how far ahead).
    assert is_fresh(NOW, NOW + 5.0, STALENESS_S)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_a_staleness_not_above_zero_is_refused_by_name(bad):
    with pytest.raises(ConfigError, match="staleness_s"):
        check_staleness(bad)
    with pytest.raises(ConfigError, match="staleness_s"):
        AgentPositions(reset_after_s=2.0).recent(NOW, bad)


# Stamps around the boundary: exactly stale_s old, a hair older, fresh, ahead of now.
STAMPS = {1: NOW - STALENESS_S, 2: NOW - STALENESS_S - 1e-9, 3: NOW - 0.5, 4: NOW + 0.5}


def test_the_positions_table_and_the_transport_keep_the_same_agents_at_the_boundary():
    bus = InMemoryBus()
    agent = InMemoryTransport(bus)
    listener = InMemoryTransport(bus)  # an agent hearing neighbours 1-4
    server = InMemoryTransport(bus, watch_all_alive=False)  # the plume server hears all
    table = AgentPositions(reset_after_s=2.0, wall_clock=FakeWall())
    listener.subscribe_states(STAMPS)
    server.subscribe(server.keys.all_states(), AgentState, table.on_state)
    for agent_id, stamp in STAMPS.items():
        agent.publish_state(state(agent_id, 0, stamp, position=(agent_id, -agent_id)))
    ids, positions = table.recent(NOW, STALENESS_S)
    assert ids == [1, 3, 4]
    assert sorted(listener.latest_states(NOW, STALENESS_S)) == ids
    np.testing.assert_array_equal(positions, [[1.0, -1.0], [3.0, -3.0], [4.0, -4.0]])
    assert positions.shape == (3, 2)
    for tr in (agent, listener, server):
        tr.close()


def test_no_agent_heard_is_an_empty_table():
    ids, positions = AgentPositions(reset_after_s=2.0).recent(NOW, STALENESS_S)
    assert ids == [] and positions.shape == (0, 2)


def test_the_table_keeps_the_latest_state_by_the_admission_rule():
    wall = FakeWall()
    table = AgentPositions(reset_after_s=2.0, wall_clock=wall)
    table.on_state(state(1, 5, 9.0, position=(1.0, 1.0)))
    table.on_state(state(1, 4, 9.5, position=(2.0, 2.0)))  # older seq: not kept
    assert table.dropped == {"out_of_order": 1}
    table.on_state(state(1, 6, 9.6, position=(3.0, 3.0)))
    assert table.recent(NOW, STALENESS_S)[1].tolist() == [[3.0, 3.0]]
    # Silent for longer than reset_after_s (wall): a restart may count from 0 again.
    wall.t += 2.5
    table.on_state(state(1, 0, 9.8, position=(4.0, 4.0)))
    assert table.recent(NOW, STALENESS_S)[1].tolist() == [[4.0, 4.0]]
    assert table.dropped == {"out_of_order": 1}


def test_a_forged_future_stamp_is_not_kept_once_the_table_has_a_clock():
    table = AgentPositions(reset_after_s=2.0, sim_clock=lambda: NOW, wall_clock=FakeWall())
    table.on_state(state(1, 0, NOW + 60.0))
    assert table.dropped == {"future_stamp": 1}
    assert table.recent(NOW, STALENESS_S)[0] == []
    table.on_state(state(1, 1, NOW))
    assert table.recent(NOW, STALENESS_S)[0] == [1]
