"""Every search method by name (pure): ``make_policy`` and a scenario's own ``policy_of``.

The benchmark, the batch simulator, the agent process and the CLI turn a
method name into a policy object (``swarm.policy.base.Policy``) here. The
parameters are the scenario's models (``swarm.core.methods``).
"""

from __future__ import annotations

from swarm.core.config import Scenario
from swarm.core.methods import InfotaxisParams, MethodParams
from swarm.policy.base import Policy
from swarm.policy.baselines import baseline_policy
from swarm.policy.cooperative import SurgeCastCoopPolicy
from swarm.policy.estimate_gather import EstimateGatherPolicy
from swarm.policy.formation import FormationPolicy
from swarm.policy.infotaxis import InfotaxisPolicy
from swarm.policy.paper import PaperPlusPolicy, PaperPolicy

#: Methods flown by the sliding-mode controller (the paper's and its variant), with the
#: benchmark's names ("paper-formation" is the paper's method on formation offsets).
COOPERATIVE_METHODS = ("paper-consensus", "paper-formation", "paper-consensus+",
                       "paper-consensus+estimate")
#: Methods flown by the waypoint follower.
BASELINE_METHODS = ("pso", "moth", "random-walk", "infotaxis", "infotaxis-coop",
                    "surge-cast-coop")
METHODS = COOPERATIVE_METHODS + BASELINE_METHODS
#: Kept for bench sets: their [baselines] table holds every method's parameters.
BaselineParams = MethodParams


def make_policy(method: str, scenario: Scenario, params: MethodParams | None = None) -> Policy:
    """The policy of a method name for scenario; ValueError names unknown ones.

    Names are the benchmark's (METHODS) or a scenario's [method] name ("paper" is
    "paper-consensus"; "paper-formation" is the same policy: the formation is the
    scenario's offsets). params default to the scenario's own [method] parameters.
    """
    p = params if params is not None else scenario.method
    if method in ("paper", "paper-consensus", "paper-formation"):
        return _decided(PaperPolicy(scenario, name="paper-consensus" if method == "paper"
                                    else method), scenario)
    if method == "paper-consensus+":
        return _decided(PaperPlusPolicy(scenario, p.paper_plus), scenario)
    if method == "paper-consensus+estimate":
        return _decided(EstimateGatherPolicy(PaperPlusPolicy(scenario, p.paper_plus),
                                             p.estimate_gather), scenario)
    if scenario.graph.decision == "pinned" and method in BASELINE_METHODS:
        raise ValueError(f"graph.decision: 'pinned' is for the sliding-mode methods; "
                         f"{method!r} flies each agent on its own")
    if method in ("infotaxis", "infotaxis-coop"):
        return InfotaxisPolicy(_infotaxis_params(p.infotaxis, scenario),
                               cooperative=method == "infotaxis-coop", follower=p.follower)
    if method == "surge-cast-coop":
        return SurgeCastCoopPolicy(p.moth, p.surge_cast_coop, follower=p.follower)
    if method in BASELINE_METHODS:
        given = {"pso": p.pso, "moth": p.moth, "random-walk": p.random_walk}[method]
        return baseline_policy(method, given, p.follower, scenario.gains.max_speed)
    raise ValueError(f"method: unknown method {method!r} (known: {', '.join(METHODS)})")


def _infotaxis_params(params: InfotaxisParams, scenario: Scenario) -> InfotaxisParams:
    """params with speed None resolved to the scenario's gains.max_speed (the cap the
    sliding-mode methods fly under); ValueError when neither is given."""
    if params.speed is not None:
        return params
    if scenario.gains.max_speed is None:
        raise ValueError("infotaxis.speed: None takes gains.max_speed, which is None too; "
                         "give one of them")
    return params.model_copy(update={"speed": scenario.gains.max_speed})


def _decided(policy: Policy, scenario: Scenario) -> Policy:
    """policy as the scenario's graph.decision says: each agent's own, or one for all."""
    if scenario.graph.decision == "pinned":
        return FormationPolicy(policy, scenario)
    return policy


def policy_of(scenario: Scenario) -> Policy:
    """The policy the scenario's [method] names, with its parameters."""
    return make_policy(scenario.method.name, scenario, scenario.method)


__all__ = [
    "BASELINE_METHODS",
    "COOPERATIVE_METHODS",
    "METHODS",
    "BaselineParams",
    "make_policy",
    "policy_of",
]
