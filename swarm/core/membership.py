"""Switching topology from membership: the "ranked" graph policy (pure).

The paper fixes the graph; with a fixed graph an agent that everyone hears
(directly or not) is a single point of failure. Under the ranked policy the
graph is a function of who is alive, computed by each agent from what it can
see itself (liveliness tokens), with no agreement round:

- members are ranked by id; the lowest alive id is pinned (b_i = 1, it hears
  the virtual leader / holds the group decision);
- every other alive agent i hears (a_ij = 1) the up-to-k alive members with
  the largest ids below its own: its nearest predecessors in rank.

Every graph this rule produces keeps a directed spanning tree from the
leader: edges only run from lower to higher ids (a DAG), and every alive
agent that hears nobody is pinned, so following in-edges from any agent ends
at a pinned one. This holds for *each agent's own view*: if two agents see
different alive sets (liveliness still propagating, or a network split),
each part's lowest visible member pins itself and leads its part, so H = L +
B restricted to the alive agents is nonsingular in every case. An agent that
pins itself while a lower id exists in the scenario says so (it may be
leading a split part).

Because the graph is a DAG, the distributed (Lambda H)^-1 (one Jacobi sweep
per tick, see ``controller``) is exact after depth-many ticks of a new graph,
whatever Jacobi terms were carried over from the old one.

Ids here are 1-based agent ids, as on the wire.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from swarm.core.errors import GraphError
from swarm.core.graph import Graph


def ranked_in_neighbours(agent_id: int, alive: Iterable[int], k: int) -> tuple[int, ...]:
    """The up-to-k alive ids just below agent_id, ascending (whom agent_id hears)."""
    if k < 1:
        raise GraphError(f"graph.k: must be >= 1, got {k}")
    lower = sorted(j for j in set(alive) if j < agent_id)
    return tuple(lower[-k:])


def ranked_out_neighbours(agent_id: int, alive: Iterable[int], k: int) -> tuple[int, ...]:
    """The alive ids that hear agent_id under the ranked rule, ascending."""
    alive_set = set(alive)
    return tuple(j for j in sorted(alive_set) if j > agent_id
                 and agent_id in ranked_in_neighbours(j, alive_set, k))


def ranked_pinned(agent_id: int, alive: Iterable[int]) -> bool:
    """True when no alive id is below agent_id: it hears the virtual leader."""
    return not any(j < agent_id for j in alive)


def ranked_graph(n: int, alive: Iterable[int], k: int) -> Graph:
    """The ranked policy's graph over all n agents (ids 1..n) for an alive set.

    Rows and columns of agents not alive are zero except their pinning (b = 1),
    so the matrix stays nonsingular and a batch solve can keep one shape; no
    alive agent hears them.
    """
    alive_set = {int(j) for j in alive}
    bad = sorted(j for j in alive_set if not 1 <= j <= n)
    if bad:
        raise GraphError(f"alive ids {bad} outside 1..{n}")
    A = np.zeros((n, n))
    b = np.zeros(n)
    for i in range(1, n + 1):
        if i not in alive_set:
            b[i - 1] = 1.0
            continue
        for j in ranked_in_neighbours(i, alive_set, k):
            A[i - 1, j - 1] = 1.0
        if ranked_pinned(i, alive_set):
            b[i - 1] = 1.0
    return Graph(A, b)


class SilentMembers:
    """Members that hold a liveliness token but publish no state (hung, not gone).

    A hung process (stopped, deadlocked) keeps its Zenoh liveliness token for its
    session's whole lease, because the session's own threads still answer. On
    liveliness alone it would stay in the ranked graph: its followers would hear
    it go stale and treat it as on target for good, and a hung pinned agent would
    keep the pinning. So an id that was heard at least once and has had no fresh
    state for ``after_s`` counts as gone for the graph. Its states are still
    listened to, so one fresh state brings it back. An id never heard yet is not
    silent: agents declare their token before their vehicle answers.

    Times are sim seconds; ids 1-based, as on the wire.
    """

    def __init__(self, after_s: float) -> None:
        if not after_s > 0:
            raise GraphError(f"silent_after_s: must be > 0, got {after_s!r}")
        self.after_s = float(after_s)
        self._last_fresh: dict[int, float] = {}

    def update(self, now: float, watched: Iterable[int], fresh: Iterable[int]) -> frozenset[int]:
        """The silent ids among ``watched`` (whose states are subscribed) at ``now``, given
        the ids with a fresh state now. Ids no longer watched are forgotten."""
        watched_set = {int(j) for j in watched}
        for j in set(fresh) & watched_set:
            self._last_fresh[int(j)] = now
        for j in set(self._last_fresh) - watched_set:
            del self._last_fresh[j]
        return frozenset(j for j, t in self._last_fresh.items() if now - t > self.after_s)


def candidate_adjacency(n: int, both_ways: bool = False) -> np.ndarray:
    """(n, n): every edge the ranked policy can ever produce (i hears any j < i; with
    both_ways, a decision layer that hears out-neighbours too, any j != i).

    The router's access control grants these, and an agent watches the
    liveliness of exactly these candidates.
    """
    if both_ways:
        return np.ones((n, n)) - np.eye(n)
    return np.tril(np.ones((n, n)), k=-1)


def both_ways(adjacency: np.ndarray) -> np.ndarray:
    """(n, n) bool: i hears j in either direction (a_ij > 0 or a_ji > 0)."""
    a = np.asarray(adjacency) > 0
    return a | a.T


__all__ = ["SilentMembers", "both_ways", "candidate_adjacency", "ranked_graph",
           "ranked_in_neighbours", "ranked_out_neighbours", "ranked_pinned"]
