"""The parameters of every search method, and a scenario's choice of method (pure models).

A scenario names its method in ``[method]`` (``name``, default the paper's
hierarchy) with the parameters of every method beside it; the policies of
``swarm.policy`` are built from these models (``swarm.policy.registry``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from swarm.core.configbase import FrozenConfig

#: Methods a scenario may fly: the paper's hierarchy, its variant, and the baselines.
METHOD_NAMES = ("paper", "paper-consensus+", "paper-consensus+estimate", "pso", "moth",
                "random-walk", "infotaxis", "infotaxis-coop", "surge-cast-coop")


class FollowerParams(FrozenConfig):
    """The shared saturated proportional waypoint follower."""

    gain: float = Field(4.0, gt=0.0, description="1/s, k in k (w - x); 63 % of a 0.25 s step")

class PSOParams(FrozenConfig):
    """Plain PSO (paper eq. vpso/xpso/upso). Velocities are metres per sensing step."""

    inertia: float = Field(0.7, ge=0.0, lt=1.0, description="omega in vpso")
    alpha1: float = Field(0.25, gt=0.0, description="pull to the personal best (Table 1)")
    alpha2: float = Field(0.25, gt=0.0, description="pull to the neighbourhood best (Table 1)")
    explore_speed: float = Field(2.0, gt=0.0, description="m/s of a particle with no clue")
    explore_turn_std_deg: float = Field(
        15.0, ge=0.0, description="heading change per sensing step with no clue"
    )


class MothParams(FrozenConfig):
    """Independent moth-style agents (surge / cast / spiral)."""

    speed: float = Field(3.0, gt=0.0, description="m/s, cruise in every phase")
    hold_s: float = Field(1.0, ge=0.0, description="keep surging this long after a detection")
    cast_initial_m: float = Field(2.0, gt=0.0, description="first cast leg's half-width")
    cast_growth: float = Field(1.5, ge=1.0, description="half-width ratio of successive legs")
    cast_max_m: float = Field(30.0, gt=0.0, description="largest half-width")
    cast_drift_m: float = Field(1.0, ge=0.0, description="downwind shift per leg after a loss")
    lost_s: float = Field(40.0, gt=0.0, description="no detection this long -> spiral")
    spiral_spacing_m: float = Field(4.0, gt=0.0, description="distance between spiral turns")
    reach_m: float = Field(0.75, gt=0.0, description="a cast leg ends this close to its end")


class RandomWalkParams(FrozenConfig):
    """A correlated random walk that stops at its first detection."""

    speed: float = Field(2.0, gt=0.0, description="m/s")
    turn_std_deg: float = Field(20.0, ge=0.0, description="heading change std per sensing step")



class PaperPlusParams(FrozenConfig):
    """The paper's hierarchy with three planning / decision fixes (see ``paper_plus_step``).

    Each fixes a failure measured on the benchmark (docs/benchmarks.md):
    1. clueless_sweep: the paper's search target x_s + F re-draws F about the
       same x_s at every sensing instant, and while nobody has detected anything
       x_s is the start (eq. xl starts there): the swarm jitters at full speed
       within ~sigma of its starts and never finds a plume it does not start in.
       Here an agent that knows of no detection yet sweeps crosswind (across its
       measured wind) in legs of growing half-width, advancing upwind each leg.
    2. surge_upwind_m: surging to psi makes little upwind progress, because q_i
       (5 s horizon) sits a few metres upwind of the detection and c1 halves
       that. The surge reference is moved this far further upwind (a longer
       horizon instead overshoots near the source: false convergence).
    3. centre = "better": p_i = (alpha1 x_l + alpha2 x_g) / (alpha1 + alpha2)
       keeps an agent half-way between its own poor best and the neighbour's
       good one; here p_i is whichever of x_l, x_g has the higher reading.
    4. clue_search_scale: after delta_0 without a detection the paper jumps to
       x_s + F, F ~ N(phi, sigma^2) drawn anew each sensing instant (sigma 5 m).
       At the source, where detections come and go with the filaments, that
       flings a gathered swarm out of any 2 m radius every few tens of seconds,
       so it never settles. An agent that knows a clue (psi defined) scales its
       jump by this factor (0: hold at x_s = psi); clueless agents sweep (1.).
       The draw itself is unchanged, so the random stream is the paper's.
    5. lost_sweep: the search about psi with sigma 5 m keeps a swarm that met the
       plume's edge, or heard of one stray detection, jittering tens of metres from
       the source for the rest of the run (default-014, -045): the plume meandered
       away and the jumps never reach it. After lost_after_s without a known
       detection the agent casts as a moth does after losing the plume: crosswind
       legs of growing half-width about psi, advancing upwind, until a detection.
    6. best_memory_s: the particle-swarm bests are running maxima that never
       forget, so one strong early reading far downwind holds psi there for the
       rest of the run (default-029: eight agents parked 12-19 m from the source
       for minutes; heldout3-far-023 the same 30 m out). With a memory, g(x_l) and
       g(x_g) decay by exp(-dt / best_memory_s) every sensing instant, so a
       fresher detection nearer the source can take over. The decayed values are
       what the agent publishes, so its neighbours compare like with like.
    Everything else (decision.decide, planning.plan, controller.swarm_control,
    the gains, delta_0, the timing) is the paper's, unchanged.
    """

    sweep_initial_m: float = Field(4.0, gt=0.0, description="first half-width")
    sweep_growth: float = Field(1.5, ge=1.0)
    sweep_max_m: float = Field(
        100.0, gt=0.0, description="largest half-width, m. 40 m (until 2026-12-17) cannot "
        "reach a plume more than 40 m across the wind from the start: heldout-far 0.68, "
        "0.92 with 100 m, the default set unchanged (docs/benchmarks.md)")
    sweep_upwind_m: float = Field(
        2.0, ge=-10.0, le=10.0,
        description="upwind advance per leg, m (moves the sweep toward the source; negative: "
        "drifts downwind, into the widening plume)"
    )
    reach_m: float = Field(0.75, gt=0.0)
    clueless_sweep: bool = Field(True, description="sweep crosswind until a clue is known")
    surge_upwind_m: float = Field(
        3.0, ge=0.0, description="surge reference this far upwind of psi (0: paper's psi)"
    )
    cast_from: Literal["position", "reference"] = Field(
        "position", description="cast midpoint between x_s and the measured position "
        "(paper) or the previous reference (tried: no measurable effect)"
    )
    centre: Literal["paper", "better"] = Field(
        "better", description="p_i: the paper's alpha-weighted mean of x_l and x_g, or the "
        "better (higher-valued) of the two"
    )
    clue_search_scale: float = Field(
        1.0, ge=0.0, le=1.0, description="search jump x_s + scale * F of an agent that knows "
        "a clue (1: the paper's; 0: hold at psi)"
    )
    lost_sweep: bool = Field(
        False, description="an agent that knows a clue but has heard of no detection for "
        "lost_after_s sweeps crosswind about psi (the sweep's legs, origin psi) instead of "
        "the paper's random jumps about it"
    )
    lost_after_s: float = Field(
        20.0, gt=0.0, description="sim s since the latest known detection before a lost "
        "agent sweeps about psi"
    )
    best_memory_s: float | None = Field(
        None, gt=0.0, description="s, time constant over which the bests' values g(x_l), "
        "g(x_g) decay (None: never, the paper's running maximum)")
    share_both_ways: bool = Field(
        False, description="the decision layer also hears its out-neighbours (x_l, g(x_l), "
        "detection times flow both ways along every edge); the control layer keeps the "
        "directed graph. Fixes the agent that hears nobody (the paper's agent 2, the "
        "ranked graph's root) and so never learns of a plume the others found"
    )
    relay_best: bool = Field(
        False, description="an agent publishes the better of x_l and x_g (and its value), so "
        "the best known position travels as far over the graph as the detection time "
        "does; the paper's x_l alone travels one hop, and on 32-agent trees agents 3-6 "
        "hops from the detecting ones cast for minutes about stale bests 25-30 m off"
    )


class EstimateParams(FrozenConfig):
    """The source estimate every agent keeps (``swarm.policy.estimate``), whatever method
    it flies: a particle posterior over the source position and the plume's strength.

    The model is infotaxis' (``InfotaxisParams``: the time-averaged advection-diffusion
    plume's encounter rate in the agent's mean measured wind, fitted to the filament
    plume over the development set). The agents assume its diffusivity D, lifetime tau,
    sensor size a, false-alarm floor and saturation; they learn the source position and
    a multiplier m of the emission rate R (log-uniform prior over rate_range), which
    folds in the unknown release rate and detection threshold.
    """

    enabled: bool = Field(True, description="keep and publish an estimate")
    particles: int = Field(1000, ge=50, le=100_000, description="particles per agent")
    update_hz: float = Field(1.0, gt=0.0, description="sim Hz: readings (own and heard) are "
                             "weighed at this rate, the sensing instants between are skipped "
                             "(readings a sensing interval apart are nearly the same)")
    domain_m: float = Field(200.0, gt=0.0, description="m, side of the square uniform prior, "
                            "laid at the agent's first reading")
    upwind_offset_m: float = Field(30.0, description="m, the prior's centre lies this far "
                                   "upwind of the first reading")
    rate_range: tuple[float, float] = Field((0.25, 4.0), description="prior range of the "
                                            "emission-rate multiplier m (log-uniform)")
    likelihood_power: float = Field(0.5, gt=0.0, le=1.0, description="beta: each reading's "
                                    "likelihood is taken to this power (readings 1 / update_hz "
                                    "apart are still correlated; the model is not the plume)")
    resample_below: float = Field(0.5, gt=0.0, le=1.0, description="resample when the "
                                  "effective sample size falls below this fraction")
    jitter: float = Field(0.25, ge=0.0, description="after resampling, particles move by "
                          "a normal draw of this fraction of the posterior's spread")
    min_jitter_m: float = Field(0.05, ge=0.0, description="m, and at least this much")
    max_jitter_m: float = Field(1.0, gt=0.0, description="m, and at most this much: a move "
                                "scaled to a broad posterior's spread would scatter a narrow "
                                "mode within it, and readings that say nothing new (no "
                                "detection, far away) would not bring it back")
    births: float = Field(0.1, ge=0.0, lt=1.0, description="fraction of the particles "
                          "offered a fresh place at each resampling, half about recent "
                          "detections and half over the prior, taken by a Metropolis-Hastings "
                          "step on the kept readings (a source no particle was near is still "
                          "found)")
    birth_spread_m: float = Field(3.0, gt=0.0, description="m, std of the births about a "
                                  "detection")
    refresh_s: float = Field(5.0, gt=0.0, description="sim s: resample (and so give birth) "
                             "at least this often")
    history: int = Field(300, ge=1, description="readings kept per agent to judge the fresh "
                         "places (own and heard: the last this many, and the latest 200 "
                         "detections before them)")
    credible: float = Field(0.95, gt=0.0, lt=1.0, description="mass of the credible region")
    wind_tau_s: float = Field(10.0, gt=0.0, description="s, time constant of the mean wind")
    max_age_s: float = Field(5.0, gt=0.0, description="sim s: a declared estimate heard from "
                             "a neighbour counts while its origin's stamp is this recent")

    @field_validator("rate_range")
    @classmethod
    def _ordered(cls, value: tuple[float, float]) -> tuple[float, float]:
        low, high = value
        if not 0.0 < low <= high:
            raise ValueError(f"need 0 < low <= high, got {list(value)}")
        return value


class InfotaxisParams(FrozenConfig):
    """Infotaxis (Vergassola, Villermaux & Shraiman 2007) and its cooperative form.

    Each agent holds a posterior over the source position on a square grid of side
    domain_m, laid at its first reading with its centre upwind_offset_m upwind of it,
    and a detection model: the paper's 2-D encounter rate of an advection-diffusion
    plume in the agent's mean measured wind (speed V, unit u toward where the air
    moves), for a sensor at r and a source at r0, d = r - r0,

        R(d) = emission_rate / ln(lambda / a) exp(V (d . u) / (2 D)) K0(max(|d|, a) / lambda),
        lambda = sqrt(D tau / (1 + V^2 tau / (4 D))),

    D = diffusivity, tau = lifetime_s, a = sensor_radius_m, and a detection in a
    sensing interval dt with probability p = false_alarm + (saturation - false_alarm)
    (1 - exp(-R dt)); the posterior takes each likelihood to the power
    likelihood_power. D, tau and R are fitted (least squares, grid search) to the
    filament plume's detection frequency at 70 points 2-60 m downwind and up to 15 m
    crosswind of the source, over the first 40 draws of the development set
    (``default``: wind 0.5-1 m/s, meander 0-20 deg, thresholds 0.002-0.005, its
    noises), 150 s each: RMS 0.176 against 0.253 for the earlier single-wind fit
    (D 0.2, tau 200, R 16).
    """

    domain_m: float = Field(200.0, gt=0.0, description="side of the square posterior grid, "
                            "m: with upwind_offset_m = 30 it holds every source within 92 m "
                            "upwind or crosswind of the first reading, whatever the wind's "
                            "direction (the sets draw sources within 80 + 12 m of the starts, "
                            "up to 90 deg off the downwind axis; the variant sweeps 100 m)")
    upwind_offset_m: float = Field(30.0, description="the grid's centre lies this far upwind "
                                   "of the agent's first reading, m")
    resolution_m: float = Field(2.0, gt=0.0, description="grid cell side, m")
    diffusivity: float = Field(0.12, gt=0.0, description="D, m^2/s: the effective crosswind "
                               "spread of the time-averaged plume (meander included)")
    lifetime_s: float = Field(400.0, gt=0.0, description="tau, s: V tau is the plume's length")
    emission_rate: float = Field(8.0, gt=0.0, description="R, 1/s: scale of the encounter rate")
    sensor_radius_m: float = Field(0.5, gt=0.0, description="a, m: the rate is capped at |d| = a")
    false_alarm: float = Field(1e-3, gt=0.0, lt=1.0, description="floor on the detection "
                               "probability per sensing instant (model mismatch)")
    speed: float | None = Field(None, gt=0.0, description="m/s, cruise; a move is speed * "
                                "sensing_dt (None: the scenario's gains.max_speed, the cap "
                                "paper-consensus+ flies under)")
    directions: Literal[4, 8] = Field(4, description="moves besides staying: 4 (the paper's) "
                                      "or 8 directions")
    wind_tau_s: float = Field(10.0, gt=0.0, description="s, time constant of the mean wind")
    min_wind: float = Field(0.05, gt=0.0, description="m/s, floor on the mean wind speed V")
    found_radius_m: float = Field(0.0, ge=0.0, description="m: a move 'finds' the source "
                                  "within this distance, the criterion's -P_found S term (0: "
                                  "off; our agents never observe 'found', see docs)")
    saturation: float = Field(0.9, gt=0.0, le=1.0, description="p_max: the detection "
                              "probability in the plume's core (the filament plume is "
                              "continuous there; meander makes it miss)")
    likelihood_power: float = Field(0.2, gt=0.0, le=1.0, description="beta: the posterior "
                                    "takes l^beta (readings 1 / sensing_hz apart are "
                                    "correlated; beta ~ sensing interval / correlation time)")
    floor: float = Field(1e-12, ge=0.0, lt=1.0, description="posterior cells are held at "
                         "no less than this fraction of the peak, never zeroed (a source once "
                         "unlikely can recover); cells at the floor are left out of the moves' "
                         "expected entropy only")
    entropy_tolerance: float = Field(1e-4, ge=0.0, description="nats: among moves this close "
                                     "to the least expected entropy, the one nearest the "
                                     "posterior mean (a collapsed posterior: go to it)")


class SurgeCastCoopParams(FrozenConfig):
    """Cooperative surge-cast: moth agents (MothParams) that fly to a heard detection."""

    arrive_m: float = Field(1.5, gt=0.0, description="a heard detection is reached this close, m")
    memory_s: float = Field(60.0, gt=0.0, description="heard detections older than this are "
                            "ignored, s")


class EstimateGatherParams(FrozenConfig):
    """paper-consensus+estimate: paper-consensus+ searches; once an agent's declared source
    estimate (``EstimateParams``) is sure enough, its reference is that estimate."""

    engage_radius_m: float = Field(60.0, gt=0.0, description="m: an agent flies to its "
                                   "declared estimate once its credible radius is below this")
    release_radius_m: float = Field(90.0, gt=0.0, description="m: and back to the variant's "
                                    "own reference if the radius grows past this")
    probe_radius_m: float = Field(1.0, ge=0.0, description="m: agents take places on a "
                                  "circle of this radius about the estimate (by index), so "
                                  "their readings fall on both sides of it")
    probe_count: int = Field(4, ge=1, description="places on the circle at least (a swarm "
                             "of fewer agents leaves some empty)")


class MethodParams(FrozenConfig):
    """Parameters of every method beyond the scenario's (a bench set's [baselines])."""

    follower: FollowerParams = FollowerParams()
    pso: PSOParams = PSOParams()
    moth: MothParams = MothParams()
    random_walk: RandomWalkParams = RandomWalkParams()
    paper_plus: PaperPlusParams = PaperPlusParams()
    infotaxis: InfotaxisParams = InfotaxisParams()
    surge_cast_coop: SurgeCastCoopParams = SurgeCastCoopParams()
    estimate_gather: EstimateGatherParams = EstimateGatherParams()


class MethodConfig(MethodParams):
    """A scenario's [method]: which one flies it, with every method's parameters."""

    name: Literal["paper", "paper-consensus+", "paper-consensus+estimate", "pso", "moth",
                  "random-walk", "infotaxis", "infotaxis-coop", "surge-cast-coop"] = Field(
        "paper", description="paper: the paper's hierarchy, exactly; paper-consensus+: the "
        "variant (PaperPlusParams); paper-consensus+estimate: the variant, gathering on the "
        "swarm's declared source estimate once it is sure (EstimateGatherParams); pso / moth / "
        "random-walk / infotaxis / infotaxis-coop / surge-cast-coop: the baselines (follower)")


__all__ = [
    "METHOD_NAMES",
    "FollowerParams",
    "EstimateGatherParams",
    "EstimateParams",
    "InfotaxisParams",
    "MethodConfig",
    "MethodParams",
    "MothParams",
    "PSOParams",
    "PaperPlusParams",
    "RandomWalkParams",
    "SurgeCastCoopParams",
]
