"""Scenario configuration: frozen pydantic models, loaded from TOML.

Every model forbids unknown fields, so a typo in a scenario file is an error
that names the field. Positions are 2-D (north, east) in metres, local NED.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from swarm.core.configbase import NONE_WORD, FrozenConfig
from swarm.core.errors import ConfigError
from swarm.core.geodesy import check_geodetic
from swarm.core.graph import Graph
from swarm.core.methods import EstimateParams, MethodConfig

Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]


class GraphConfig(FrozenConfig):
    """Directed communication graph: a_ij > 0 means agent i hears agent j.

    policy "fixed" flies adjacency and pinning as written (the paper). policy
    "ranked" re-forms the graph from who is alive (``swarm.core.membership``):
    the lowest alive id is pinned, every other agent hears the up-to-k alive
    agents just below it in id; adjacency and pinning may then be left out
    (they are filled with the graph of the whole swarm alive) and, if given,
    must be that graph.
    """

    adjacency: list[list[float]] | None = Field(
        None, description="a_ij; required unless policy is 'ranked'")
    pinning: list[float] | None = Field(
        None, description="b_i > 0: agent i is pinned to the virtual leader; required unless "
        "policy is 'ranked'")
    policy: Literal["fixed", "ranked"] = Field(
        "fixed", description="fixed: the matrices as written, whoever is alive; ranked: "
        "re-formed from membership (lowest alive id pinned, each agent hears the k alive "
        "ids below it)")
    k: int = Field(2, ge=1, le=255, description="ranked: how many alive predecessors each "
                   "agent hears")
    decision: Literal["each", "pinned"] = Field(
        "each", description="each: every agent makes its own group decision psi_i from what "
        "it hears; pinned: the one pinned agent decides for the whole formation from every "
        "member's readings (it must hear every other agent) and the others fly its reference "
        "(swarm.policy.formation)")


class GainsConfig(FrozenConfig):
    """Decision and control gains; defaults are the paper's Table 1."""

    c1: float = Field(0.5, gt=0.0, lt=1.0, description="weight of the PSO centre in psi")
    omega_max: float = Field(2.0, gt=0.0, description="rad/s, bound on mean-wind turn rate")
    alpha1: float = Field(0.25, gt=0.0)
    alpha2: float = Field(0.25, gt=0.0)
    lambda1: float = Field(1.774, gt=0.0)
    lambda2: float = Field(2.85, gt=0.0)
    mu: float = Field(5.0, gt=0.0)
    m: float = Field(1e-3, gt=0.0)
    w: float = Field(2.0, gt=0.0)
    gamma_floor: float = Field(
        1e-3, ge=0.0, lt=1.0, description="floor on Gamma = 1 - tanh^2; 0 is paper-exact"
    )
    max_speed: float | None = Field(
        5.0, gt=0.0, description="m/s, saturation of the commanded velocity (keeps direction)"
    )
    inverse: Literal["centralised", "local", "distributed"] = Field(
        "distributed", description="how (Lambda H)^-1 is applied"
    )
    jacobi_sweeps: int = Field(1, ge=1, description="sweeps per control tick (distributed form)")
    saturation: Literal["command", "switching", "common", "guarded"] = Field(
        "command", description="how max_speed is kept: command: each agent's command is "
        "scaled to max_speed on its own (the paper's vehicles); switching: the switching "
        "term r is bounded before (Lambda H)^-1 so that no command needs scaling, which "
        "keeps the decoupling (controller.switching_limit); common: every agent's "
        "(Lambda H)^-1 term is scaled by one factor, the largest that keeps every command "
        "within max_speed (controller.common_scale; batch simulator only); guarded: as "
        "command, and a scaled command that would carry its agent farther from its own "
        "reference while beyond guard_radius_m is replaced by one straight home "
        "(controller.guard_outward)")
    guard_radius_m: float = Field(
        60.0, gt=0.0, description="m, saturation = guarded: a saturated agent farther than "
        "this from its own reference may not fly farther from it (docs/benchmarks.md: 20 m "
        "stalls far-start swarms at the guard, 100 m lets one runaway through)")


class DynamicsConfig(FrozenConfig):
    """x_dot = f(x, t) + u + disturbance, with the paper's f and disturbance by default."""

    drift: Literal["paper", "zero"] = "paper"
    drift_gain: float = Field(0.1, description="f = drift_gain sin(x) + forcing cos(2 pi nu t)")
    forcing_amplitude: float = 1.0
    forcing_frequency_hz: float = 1.0
    disturbance: Literal["paper", "zero"] = "paper"
    disturbance_amplitude: float = Field(0.3, ge=0.0, description="m/s, 0.3 sin(pi^2 t^2)")
    controller_drift: Literal["exact", "zero"] = Field(
        "exact", description="the controller's model of f: exact, or zero to test robustness"
    )
    velocity_lag_s: float = Field(0.0, ge=0.0, description="first-order lag of the vehicle")
    vehicle_max_speed: float | None = Field(None, gt=0.0, description="vehicle speed limit, m/s",
                                            json_schema_extra={"flag": "--max-speed"})
    vehicle_max_accel: float | None = Field(None, gt=0.0, description="vehicle acceleration "
                                            "limit, m/s^2",
                                            json_schema_extra={"flag": "--max-accel"})


class WindConfig(FrozenConfig):
    """Spatially uniform wind: a mean that turns slowly plus coloured gusts."""

    speed: float = Field(1.0, gt=0.0, le=5.0, description="m/s, mean airflow (paper: <= 1)")
    direction_deg: float = Field(0.0, description="direction the wind blows TOWARD, from north")
    meander: bool = True
    meander_std_deg: float = Field(10.0, ge=0.0, description="std of direction wander")
    meander_tau_s: float = Field(10.0, gt=0.0, description="correlation time of the wander")
    gust_std: float = Field(0.1, ge=0.0, description="m/s, std of coloured gust velocity")
    gust_tau_s: float = Field(2.0, gt=0.0)


class PlumeConfig(FrozenConfig):
    """Filament (puff) plume after Farrell et al. 2002."""

    source: Vec2 = Field(default_factory=lambda: [0.0, 0.0], description="m, ground truth")
    source_height: float = Field(0.0, description="m; sensors sample at this height")
    release_rate: float = Field(1.0, gt=0.0, description="q: mass units per second")
    filaments_per_second: float = Field(10.0, gt=0.0)
    initial_radius: float = Field(0.2, gt=0.0, description="r0, m")
    growth_rate: float = Field(0.02, ge=0.0, description="gamma, m^2/s, puff radius growth")
    diffusivity: float = Field(0.05, ge=0.0, description="K, m^2/s, centre random walk")
    max_age_s: float = Field(120.0, gt=0.0)
    dt: float = Field(0.1, gt=0.0, description="s, plume step")
    warmup_s: float = Field(60.0, ge=0.0, description="s the plume develops before t = 0")


class SensorConfig(FrozenConfig):
    threshold: float = Field(0.003, ge=0.0, description="detection threshold, mass/m^3")
    additive_noise_std: float = Field(0.0003, ge=0.0)
    multiplicative_noise_std: float = Field(0.1, ge=0.0)
    wind_noise_std: float = Field(0.05, ge=0.0, description="m/s, anemometer noise")


class PlanningConfig(FrozenConfig):
    """Surge / cast / search-and-exploration (paper section IV-B)."""

    delta0_s: float = Field(10.0, gt=0.0, description="no-detection timeout before searching")
    search_sigma: float = Field(5.0, ge=0.0, description="m, std of the exploration step")
    search_mean: Vec2 = Field(default_factory=lambda: [0.0, 0.0], description="phi, m")
    wind_horizon_s: float = Field(
        5.0, gt=0.0, description="longest filament travel time considered by q_i"
    )
    estimate_smoothing: float = Field(
        0.3, gt=0.0, le=1.0, description="weight of a new detection in the running q_i"
    )


class DropoutConfig(FrozenConfig):
    """Agents that fail during a batch run (the benchmark's fault option).

    count agents fail, each at a time drawn uniformly in window_s from the
    scenario's seed (its own stream: the plume, sensors and planning draws are
    unchanged); which ones: "any" (drawn), or "pinned" first (the agent that hears
    the virtual leader at the drawn time), then drawn. A failed agent stops (its
    vehicle holds where it is), publishes nothing more and no longer counts in
    the success metrics. The agent processes meet real failures instead (kill).
    """

    count: int = Field(0, ge=0, description="agents that fail (0: none)")
    window_s: Annotated[list[float], Field(min_length=2, max_length=2)] = Field(
        default_factory=lambda: [20.0, 90.0], description="s, [earliest, latest] failure time")
    target: Literal["any", "pinned"] = Field(
        "any", description="any: drawn among the alive; pinned: the pinned agent first")

    @model_validator(mode="after")
    def _ordered(self) -> DropoutConfig:
        lo, hi = self.window_s
        if not 0.0 <= lo <= hi:
            raise ValueError(f"window_s: need 0 <= earliest <= latest, got {self.window_s}")
        return self


class RatesConfig(FrozenConfig):
    sensing_hz: float = Field(2.0, gt=0.0, description="t_k: decision and planning rate")
    control_hz: float = Field(50.0, gt=0.0)
    physics_hz: float = Field(1000.0, gt=0.0)
    record_hz: float = Field(20.0, gt=0.0)


#: The swarm frame's default geodetic anchor, lat deg, lon deg, m AMSL: CSIR-CSIO,
#: Chandigarh, where the paper's authors work, at ground level.
DEFAULT_WORLD_ORIGIN = (30.7415, 76.7840, 350.0)


class WorldConfig(FrozenConfig):
    """[world]: where the swarm's frame is on Earth. Vehicles boot with local frames of
    their own; the agents carry positions and commands between the two (swarm.core.geodesy)."""

    origin: tuple[float, float, float] = Field(
        DEFAULT_WORLD_ORIGIN, description="lat deg, lon deg, alt m AMSL of the swarm frame's "
        "(0, 0, 0): north, east and down are measured from here")

    @field_validator("origin")
    @classmethod
    def _on_earth(cls, origin: tuple[float, float, float]) -> tuple[float, float, float]:
        return tuple(check_geodetic(origin, "world.origin"))


class VehicleFlightConfig(FrozenConfig):
    """[vehicle]: the flight around the mission: take-off altitude and vertical separation."""

    altitude_m: float = Field(5.0, gt=0.0, le=500.0, description="take-off and flight "
                              "altitude above each vehicle's home, m")
    altitude_step_m: float = Field(0.0, ge=0.0, le=100.0, description="agent i flies at "
                                   "altitude_m + (i - 1) * altitude_step_m, m (vertical "
                                   "separation; 0: all at altitude_m)")

    def altitude_of(self, agent_id: int) -> float:
        """Agent agent_id's (1-based) flight altitude above its home, m."""
        return self.altitude_m + (agent_id - 1) * self.altitude_step_m


class Scenario(FrozenConfig):
    """A whole run: graph, gains, dynamics, environment, starts, rates, duration."""

    name: str = "custom"
    description: str = ""
    mode: Literal["fixed", "plume"] = Field(
        "plume", description="fixed: control layer alone toward `reference`; plume: all layers"
    )
    reference: Vec2 = Field(default_factory=lambda: [0.0, 0.0], description="m, fixed mode")
    initial_positions: list[Vec2]
    formation_offsets: list[Vec2] | None = None
    graph: GraphConfig
    gains: GainsConfig = GainsConfig()
    dynamics: DynamicsConfig = DynamicsConfig()
    wind: WindConfig = WindConfig()
    plume: PlumeConfig = PlumeConfig()
    sensor: SensorConfig = SensorConfig()
    planning: PlanningConfig = PlanningConfig()
    rates: RatesConfig = RatesConfig()
    duration_s: float = Field(30.0, gt=0.0)
    seed: int = Field(0, ge=0, description="seeds every random stream (numpy SeedSequence)")
    success_radius_m: float = Field(2.0, gt=0.0)
    theta: float = Field(1e-3, gt=0.0, description="m, consensus accuracy (paper)")
    method: MethodConfig = MethodConfig()
    estimate: EstimateParams = EstimateParams()
    dropout: DropoutConfig = DropoutConfig()
    world: WorldConfig = WorldConfig()
    vehicle: VehicleFlightConfig = VehicleFlightConfig()

    @property
    def n_agents(self) -> int:
        return len(self.initial_positions)

    @model_validator(mode="before")
    @classmethod
    def _ranked_matrices(cls, data):
        """Fill a ranked graph's matrices (the whole swarm alive) when left out."""
        if not isinstance(data, dict) or not isinstance(data.get("graph"), dict):
            return data
        graph = data["graph"]
        positions = data.get("initial_positions")
        if graph.get("policy") != "ranked" or not isinstance(positions, list):
            return data
        from swarm.core.membership import ranked_graph

        n = len(positions)
        k = graph.get("k", 2)
        if not isinstance(k, int) or isinstance(k, bool) or not 1 <= k <= 255 or n == 0:
            return data  # the field validators name the problem
        full = ranked_graph(n, range(1, n + 1), k)
        filled = {"adjacency": full.adjacency.tolist(), "pinning": full.pinning.tolist()}
        for name, value in filled.items():
            given = graph.get(name)
            if given is None:
                continue
            try:
                same = np.array_equal(np.array(given, float), np.array(value, float))
            except (TypeError, ValueError):
                same = False
            if not same:
                raise ValueError(f"graph.{name}: with policy 'ranked' it must be the ranked "
                                 f"graph of the whole swarm, {value}, or left out; got {given}")
        return {**data, "graph": {**graph, **filled}}

    @model_validator(mode="after")
    def _shapes_agree(self) -> Scenario:
        n = self.n_agents
        if n == 0:
            raise ValueError("initial_positions: need at least one agent")
        if self.graph.adjacency is None or self.graph.pinning is None:
            raise ValueError("graph.adjacency and graph.pinning: required with policy 'fixed'")
        if self.graph.policy == "ranked" and self.graph.decision == "pinned":
            raise ValueError("graph.decision: 'pinned' needs a fixed graph (the deciding agent "
                             "hears everyone); policy 'ranked' re-forms it")
        if self.dropout.count >= n:
            raise ValueError(f"dropout.count: {self.dropout.count} of {n} agents would leave "
                             "nobody; at most n - 1")
        rows = self.graph.adjacency
        if len(rows) != n or any(len(r) != n for r in rows):
            raise ValueError(
                f"graph.adjacency: must be {n}x{n} to match initial_positions, got "
                f"{len(rows)} rows of lengths {[len(r) for r in rows]}"
            )
        if len(self.graph.pinning) != n:
            raise ValueError(f"graph.pinning: need {n} entries, got {len(self.graph.pinning)}")
        if self.formation_offsets is not None and len(self.formation_offsets) != n:
            raise ValueError(
                f"formation_offsets: need {n} entries, got {len(self.formation_offsets)}"
            )
        if self.graph.decision == "pinned":
            pinned = [i for i, b in enumerate(self.graph.pinning) if b > 0]
            if len(pinned) != 1:
                raise ValueError(f"graph.decision: 'pinned' needs exactly one pinned agent, "
                                 f"graph.pinning has {len(pinned)}")
            d = pinned[0]
            deaf = [j + 1 for j in range(n) if j != d and not rows[d][j] > 0]
            if deaf:
                raise ValueError(f"graph.decision: 'pinned' agent {d + 1} must hear every "
                                 f"other agent (graph.adjacency row {d + 1}); it does not "
                                 f"hear {deaf}")
        if self.rates.control_hz > self.rates.physics_hz:
            raise ValueError(
                f"rates.control_hz: {self.rates.control_hz} exceeds physics_hz "
                f"{self.rates.physics_hz}"
            )
        return self

    def offsets(self) -> list[list[float]]:
        """Formation offsets, zeros for consensus."""
        if self.formation_offsets is None:
            return [[0.0, 0.0] for _ in range(self.n_agents)]
        return [list(o) for o in self.formation_offsets]


def evaluation_target(scenario: Scenario) -> np.ndarray:
    """Where a run of scenario is judged from, (2,) [north, east] m: fixed mode flies to
    ``reference``, so that is its target; a plume run searches for ``plume.source``."""
    return np.array(scenario.reference if scenario.mode == "fixed" else scenario.plume.source,
                    float)


def format_validation_error(err: ValidationError, source: str) -> str:
    """One line per problem: `source: field.path: message (got value)`."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        got = e.get("input")
        shown = "" if isinstance(got, dict) else f" (got {got!r})"
        lines.append(f"{source}: {loc}: {e['msg']}{shown}")
    return "\n".join(lines)


def scenario_from_dict(data: dict, source: str = "<scenario>") -> Scenario:
    """Validate a plain dict; raise ConfigError naming each bad field and value.

    A graph in which the virtual leader does not reach every agent (H = L + B
    singular: the controller would divide by zero) raises GraphError naming the
    unreachable agents and the fields to change, before anything runs.
    """
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None
    require_spanning_tree(scenario, source)
    return scenario


def require_spanning_tree(scenario: Scenario, source: str = "<scenario>") -> None:
    """GraphError unless the leader reaches every agent of scenario's graph."""
    g = Graph(np.array(scenario.graph.adjacency, float), np.array(scenario.graph.pinning, float))
    g.require_leader_reaches_all(source)


def chirp_samples_per_period(physics_hz: float, duration_s: float) -> float:
    """Samples per period of 0.3 sin(pi^2 t^2) at the end of the run (frequency 2 pi^2 t)."""
    omega_end = 2.0 * math.pi**2 * duration_s
    return physics_hz * 2.0 * math.pi / omega_end if omega_end > 0 else math.inf


__all__ = [
    "NONE_WORD",
    "FrozenConfig",
    "require_spanning_tree",
    "DropoutConfig",
    "DynamicsConfig",
    "GainsConfig",
    "GraphConfig",
    "PlanningConfig",
    "PlumeConfig",
    "RatesConfig",
    "Scenario",
    "SensorConfig",
    "VehicleFlightConfig",
    "WindConfig",
    "WorldConfig",
    "DEFAULT_WORLD_ORIGIN",
    "chirp_samples_per_period",
    "evaluation_target",
    "format_validation_error",
    "scenario_from_dict",
]
