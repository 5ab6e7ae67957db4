"""Write a new search policy and run it in the batch simulator against a built-in method.

The policy below, "upwind-to-best", is a few lines of numpy: each agent keeps the
best clue it knows (its own best detection, or a better one an in-neighbour
published) and publishes it, so clues travel along the graph; it surges upwind
while it detects, otherwise flies to its clue, and from there (or with no clue
at all) walks upwind. Like every method in ``swarm.policy`` it holds only its parameters; the
per-run state is a value passed in and out (``swarm.policy.base`` explains the
interface). The batch simulator flies it with the shared waypoint follower, on
the same plume, wind and sensor noise as the built-in method it is compared with.

Run (from a checkout, after ``python3 -m pip install -e .``):

    python3 examples/new_policy.py                        # plume-consensus, 120 s
    python3 examples/new_policy.py --scenario plume-switching --against moth --seconds 180

It prints each method's final error: the farthest agent's distance to the true
source at the end of the run, m.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from swarm.app.scenarios import load_scenario
from swarm.core.methods import FollowerParams
from swarm.core.planning import SEARCH, SURGE
from swarm.policy.base import FlownBy, Members, Observation, Plan, Published
from swarm.policy.registry import METHODS, make_policy
from swarm.sim.simulator import RunResult, simulate


@dataclass(frozen=True)
class Bests:
    """Per-run state of N agents: best detection (N, 2) m (NaN: none), its value (N,)
    (-inf: none), and when it was made (N,) s (NaN: never)."""

    position: np.ndarray
    value: np.ndarray
    time: np.ndarray


@dataclass(frozen=True)
class UpwindToBest:
    """Surge upwind while detecting; else go to the best clue (own or heard); else upwind.

    A ``swarm.policy.base.Policy``: name, flown_by, follower, initial, step, published."""

    speed: float = 2.0  # m/s cruise
    name: str = "upwind-to-best"
    flown_by: FlownBy = "follower"  # the simulator's waypoint follower, no formation offsets
    follower: FollowerParams = FollowerParams()

    def initial(self, start: np.ndarray, sensing_dt: float, rng: np.random.Generator,
                members: Members) -> Bests:
        n = start.shape[0]
        return Bests(np.full((n, 2), np.nan), np.full(n, -np.inf), np.full(n, np.nan))

    def step(self, state: Bests, obs: Observation,
             rng: np.random.Generator) -> tuple[Bests, Plan]:
        # The best clue: this agent's detection now, its best so far, or the best its
        # in-neighbours published last instant (padding and silent ones are masked).
        better = obs.detected & (obs.readings > state.value)
        position = np.where(better[:, None], obs.positions, state.position)
        value = np.where(better, obs.readings, state.value)
        when = np.where(better, obs.t, state.time)
        heard = np.where(obs.heard.mask, obs.heard.best_value, -np.inf)  # (N, K)
        rows, k = np.arange(len(value)), np.argmax(heard, axis=1)
        take = heard[rows, k] > value
        position = np.where(take[:, None], obs.heard.best_position[rows, k], position)
        value = np.where(take, heard[rows, k], value)
        when = np.where(take, obs.heard.last_detection_time[rows, k], when)

        wind = np.linalg.norm(obs.wind, axis=1, keepdims=True)
        upwind = obs.positions - 10.0 * obs.wind / np.maximum(wind, 1e-9)
        far = np.linalg.norm(position - obs.positions, axis=1) > 1.0  # False for NaN
        go_to_clue = ~obs.detected & far
        waypoints = np.where(go_to_clue[:, None], position, upwind)
        modes = np.where(obs.detected, SURGE, SEARCH)
        plan = Plan(waypoints, np.full(len(value), self.speed), modes)
        return Bests(position, value, when), plan

    def published(self, state: Bests) -> Published:
        return Published(state.position, state.value, state.time)


def final_error_m(result: RunResult) -> float:
    """The farthest agent's distance to the true source at the end, m (offsets removed)."""
    final = result.positions[-1] - result.offsets
    return float(np.linalg.norm(final - result.source, axis=1).max())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="plume-consensus", help="built-in name or TOML file")
    p.add_argument("--against", default="paper-consensus+", choices=METHODS,
                   help="built-in method to compare with (default paper-consensus+)")
    p.add_argument("--seconds", type=float, default=120.0, help="sim seconds to run")
    args = p.parse_args()

    scenario = load_scenario(args.scenario, duration_s=args.seconds)
    for policy in (UpwindToBest(), make_policy(args.against, scenario)):
        result = simulate(scenario, policy)
        print(f"{policy.name:>18}: final error {final_error_m(result):7.3f} m "
              f"after {result.times[-1]:.0f} s ({scenario.name}, seed {scenario.seed})")


if __name__ == "__main__":
    main()
