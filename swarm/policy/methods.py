"""Every search method by name, and the parameters of all of them (pure).

``make_policy(method, scenario, params)`` is how the benchmark, the batch
simulator and the CLI turn a method name into a policy object
(``swarm.policy.base.Policy``).
"""

from __future__ import annotations

from swarm.core.config import Scenario
from swarm.policy.base import FollowerParams, FrozenParams, Policy
from swarm.policy.baselines import MothParams, PSOParams, RandomWalkParams, baseline_policy
from swarm.policy.paper import PaperPlusParams, PaperPlusPolicy, PaperPolicy

#: Methods flown by the sliding-mode controller (the paper's and its variant).
COOPERATIVE_METHODS = ("paper-consensus", "paper-formation", "paper-consensus+")
#: Methods flown by the waypoint follower.
BASELINE_METHODS = ("pso", "moth", "random-walk")
METHODS = COOPERATIVE_METHODS + BASELINE_METHODS


class BaselineParams(FrozenParams):
    """Parameters of every method beyond the scenario's (a bench set's [baselines])."""

    follower: FollowerParams = FollowerParams()
    pso: PSOParams = PSOParams()
    moth: MothParams = MothParams()
    random_walk: RandomWalkParams = RandomWalkParams()
    paper_plus: PaperPlusParams = PaperPlusParams()


def make_policy(method: str, scenario: Scenario, params: BaselineParams | None = None) -> Policy:
    """The policy of a method name in METHODS for scenario; ValueError names unknown ones.

    "paper-consensus" and "paper-formation" are the same policy: the formation
    is the scenario's offsets.
    """
    p = params or BaselineParams()
    if method in ("paper-consensus", "paper-formation"):
        return PaperPolicy(scenario, name=method)
    if method == "paper-consensus+":
        return PaperPlusPolicy(scenario, p.paper_plus)
    if method in BASELINE_METHODS:
        params = {"pso": p.pso, "moth": p.moth, "random-walk": p.random_walk}[method]
        return baseline_policy(method, params, p.follower, scenario.gains.max_speed)
    raise ValueError(f"method: unknown method {method!r} (known: {', '.join(METHODS)})")


__all__ = [
    "BASELINE_METHODS",
    "COOPERATIVE_METHODS",
    "METHODS",
    "BaselineParams",
    "make_policy",
]
