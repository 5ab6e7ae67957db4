"""Infotaxis and cooperative infotaxis, flown by the shared waypoint follower (pure).

``infotaxis``: Vergassola, Villermaux & Shraiman, "'Infotaxis' as a strategy
for searching without gradients", Nature 445, 406-409 (2007). Each agent holds
a posterior P(r0) over the source position r0 on a square grid of side
``InfotaxisParams.domain_m`` (uniform prior), laid at its first reading with its
centre upwind_offset_m upwind of the agent. At each
sensing instant it

1. updates its mean wind (an exponential average of its measured wind, time
   constant wind_tau_s);
2. multiplies P by the likelihood of its own binary detection (the sensor model
   of ``swarm.core.plume.sense``: reading above threshold) at its position,
   p(det | r, r0) = eps + (p_max - eps) (1 - exp(-R(r | r0) dt)), R the paper's
   2-D advection-diffusion encounter rate in the mean wind
   (``log_encounter_rate``, parameters in ``InfotaxisParams``), raised to the
   power beta = likelihood_power, and renormalises (cells are held at no less
   than floor times the peak, never zeroed);
3. chooses among staying and 4 (or 8) moves of length speed * dt the one of
   least expected entropy after the move (the infotaxis criterion)

       E[S'](r') = P_f(r') * 0 + sum_k rho_k(r') S(P l_k^beta | not found at r'),

   P_f(r') the posterior mass within found_radius_m of r' (the paper's "source
   found" term, which makes the criterion -P_f S + (1 - P_f) sum_k rho_k
   (S_k - S) relative to S), k in {detection, none}, rho_k the predictive
   probability of outcome k there. For a binary sensor the predictive is the
   exact mixture sum_r0 P(r0) p(k | r', r0) rather than the paper's Poisson
   counts of a mean rate. Among moves within entropy_tolerance of the least,
   the one nearest the posterior mean (a collapsed posterior: go to it).

The waypoint is the chosen move's end, cruise = speed, so the follower flies it
in about one sensing interval.

Three departures from the paper, because our readings are not its sparse
Poisson hits (the plume is nearly continuous in its core; measured, and the
choices explained, in docs/benchmarks.md): p_max < 1 (a miss inside the
modelled core is not fatal to a source hypothesis), beta < 1 (readings 0.25 s
apart are correlated), and the found term off by default (found_radius_m = 0):
our agents are never told "found", and with the term on they stop where their
own posterior piles up next to them.

``infotaxis-coop``: the same, with a shared likelihood: each agent also
multiplies in the likelihood of each fresh neighbour's latest binary
reading, taken where that neighbour published it was taken (Published.reading,
reading_position, detected), as in J.-B. Masson, "Olfactory searches with
limited space perception", PNAS 110(28), 11261-11266 (2013), and the
multi-searcher infotaxis literature. The graph's in- and out-neighbours are
heard (``hears_both_ways``, as paper-consensus+'s share_both_ways); a reading
heard twice (an agent process hears the same AgentState at two instants) is
counted once.

What the baselines are given so the comparison with paper-consensus+ is fair
(where it is not the method itself):

- a belief that covers every source the bench sets can draw: the grid is 200 m
  a side, its centre 30 m upwind of the first reading (``domain_m``,
  ``upwind_offset_m``), so it holds every source within 92 m upwind or
  crosswind of it whatever the wind's direction to the grid (the sets draw
  sources within 80 m of the group's centre, up to 90 deg off the downwind
  axis, starts within 12 m of it; the variant sweeps 100 m); an 80 m grid 25 m
  upwind missed the source for most far starts. (Centred on the reading, the
  grid's downwind half drew one 16-agent development run 73 m off: a source
  downwind of every reading is never ruled out.);
- the same hearing as the variant (above; readings are not relayed further
  than one hop);
- the same speed cap: ``speed`` None flies at the scenario's gains.max_speed
  (``swarm.policy.registry`` resolves it), 5 m/s in the sets, not 3;
- no irreversible pruning: cells are floored (``floor``) instead of zeroed, so
  an over-confident early posterior can recover the true source; the cells at
  the floor are left out of the moves' expected entropy only (cost);
- the model's D, tau and R fitted over the development set's draws (wind,
  meander, thresholds, noise: ``InfotaxisParams``), not at one wind and
  threshold; the held-out rough sets' meander (20-40 deg) lies outside them.

The model parameters are the paper's (diffusivity D, particle lifetime tau,
emission rate R, searcher size a) with values fitted to how often the filament
plume's readings exceed the threshold over the development set's draws
(``InfotaxisParams``). Cost per agent and sensing instant: O((1 + K) G + M G'),
G grid cells (G' of them above the floor), M moves, K heard readings.

No I/O, no clock; no randomness (the rng is not drawn from). Steps N agents at
once or one alone (an agent process): every row is computed from its own
state and its own Heard rows only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.special import k0e

from swarm.core.methods import FollowerParams, InfotaxisParams
from swarm.core.planning import IDLE, SEARCH, SURGE
from swarm.policy.base import FlownBy, Heard, Members, Observation, Plan, Published
from swarm.policy.geometry import unit_rows

#: Below this argument log K0 is computed exactly (scipy's k0e); above, from the
#: asymptotic series 0.5 log(pi / 2z) - z + log(1 - 1/(8z) + 9/(128 z^2) - 225/(3072 z^3)),
#: whose error at z = 8 is below 3e-5 (and falls like z^-4).
_K0_SERIES_FROM = 8.0


def log_k0(z: np.ndarray) -> np.ndarray:
    """log K0(z) for z > 0 (any shape, its dtype kept); K0 the modified Bessel function
    of the second kind."""
    z = np.asarray(z)
    # The series on z clipped to its range; the exact values replace the clipped ones.
    inv = 1.0 / np.maximum(z, z.dtype.type(_K0_SERIES_FROM))
    series = inv * (-0.125 + inv * (0.0703125 - 0.0732421875 * inv))
    out = 0.5 * np.log((0.5 * math.pi) * inv) - z + np.log1p(series)
    small = z < _K0_SERIES_FROM
    if small.any():
        zs = z[small]
        out[small] = np.log(k0e(zs)) - zs
    return out


def cell_offsets(params: InfotaxisParams) -> np.ndarray:
    """Cell centres (G, 2) m relative to the grid's centre: ceil(domain / resolution)
    cells a side, row-major (north index slowest)."""
    n = max(1, math.ceil(params.domain_m / params.resolution_m))
    c = (np.arange(n) - (n - 1) / 2.0) * params.resolution_m
    north, east = np.meshgrid(c, c, indexing="ij")
    return np.column_stack([north.ravel(), east.ravel()])


def log_encounter_rate(params: InfotaxisParams, wind: np.ndarray, sensors: np.ndarray,
                       cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(log R(r | r0) (M, G) 1/s, |r - r0| (M, G) m) for sensors r (M, 2) m and candidate
    sources r0 (G, 2) m in the mean wind (2,) m/s (toward where the air moves); see
    InfotaxisParams. Computed in float32 (cells' dtype when it is float32)."""
    measured = float(np.hypot(wind[0], wind[1]))
    speed = max(measured, params.min_wind)
    # No wind at all: any direction will do (north), the rate is nearly isotropic then.
    unit = np.asarray(wind, float) / measured if measured > 1e-9 else np.array([1.0, 0.0])
    d_coef, tau = params.diffusivity, params.lifetime_s
    lam = math.sqrt(d_coef * tau / (1.0 + speed * speed * tau / (4.0 * d_coef)))
    # ln(lambda / a) normalises the rate (the paper's absorbing searcher of size a); it is
    # kept positive when the plume is thinner than the sensor.
    norm = math.log(params.emission_rate / max(math.log(lam / params.sensor_radius_m), 0.1))
    dtype = np.float32
    sensors = np.asarray(sensors, dtype)
    cells = np.asarray(cells, dtype)
    dn = sensors[:, None, 0] - cells[None, :, 0]  # (M, G): r - r0, north
    de = sensors[:, None, 1] - cells[None, :, 1]
    k = speed / (2.0 * d_coef)
    log_rate = dn * dtype(unit[0] * k)
    log_rate += de * dtype(unit[1] * k)
    dn *= dn
    de *= de
    dn += de
    dist = np.sqrt(dn, out=dn)
    z = np.maximum(dist, dtype(params.sensor_radius_m))
    z *= dtype(1.0 / lam)
    log_rate += log_k0(z)
    log_rate += dtype(norm)
    return log_rate, dist


def detection_likelihoods(params: InfotaxisParams, wind: np.ndarray, sensors: np.ndarray,
                          cells: np.ndarray, dt: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For sensors (M, 2) m and sources (G, 2) m over one sensing interval dt s:
    (p(detection), log p(detection), log p(no detection), distance m), each (M, G)
    float32; p = eps + (p_max - eps) (1 - exp(-R dt)), p_max = saturation."""
    eps, top = params.false_alarm, params.saturation
    log_rate, dist = log_encounter_rate(params, wind, sensors, cells)
    log_rate += np.float32(math.log(dt))
    p_hit = np.exp(log_rate, out=log_rate)
    np.expm1(-p_hit, out=p_hit)
    p_hit *= np.float32(eps - top)
    p_hit += np.float32(eps)
    return p_hit, np.log(p_hit), np.log1p(-p_hit), dist


def entropy(p: np.ndarray) -> np.ndarray:
    """Shannon entropy (nats) of distributions along the last axis (zeros count 0)."""
    p = np.asarray(p, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0.0, p * np.log(np.where(p > 0.0, p, 1.0)), 0.0)
    return -terms.sum(axis=-1)


def bayes_update(p: np.ndarray, log_likelihood: np.ndarray) -> np.ndarray:
    """p (G,) times exp(log_likelihood) (G,), renormalised; a zero total (a reading the
    model gives probability 0 everywhere) leaves p unchanged."""
    shift = np.max(np.where(p > 0.0, log_likelihood, -np.inf))
    if not np.isfinite(shift):
        return p
    post = p * np.exp(log_likelihood - shift)
    total = post.sum()
    return post / total if total > 0.0 and np.isfinite(total) else p


def expected_entropy(p: np.ndarray, p_hit: np.ndarray, log_hit: np.ndarray,
                     log_miss: np.ndarray, found: np.ndarray, power: float = 1.0) -> np.ndarray:
    """Expected posterior entropy (M,) after moving to each of M places.

    p (G,) the posterior; p_hit (M, G) the detection probabilities there, log_hit and
    log_miss (M, G) the log likelihoods of a detection and of none; found (M, G) bool:
    sources within found_radius_m (a found source leaves entropy 0); power: the
    update's likelihood exponent (``bayes_update``). The sum over the two outcomes k
    of rho_k S_k: rho_k = sum_r0 p(r0) p(k | r', r0) over the sources not found, S_k the
    entropy of p l_k^power restricted to them, renormalised.
    """
    p = np.asarray(p, np.float64)
    with np.errstate(divide="ignore"):
        log_p = np.where(p > 0.0, np.log(np.where(p > 0.0, p, 1.0)), 0.0)
    q = np.where(found, np.float32(0.0), p.astype(np.float32)[None, :])  # not found
    qd = q.astype(np.float64)
    out = np.zeros(q.shape[0])
    for k, log_l in enumerate((log_hit, log_miss)):
        like = p_hit if k == 0 else 1.0 - p_hit
        rho = np.einsum("ij,ij->i", qd, like, dtype=np.float64)  # (1 - P_f) p(k | not found)
        tempered = like if power == 1.0 else np.exp(np.float32(power) * log_l)
        w = (q * tempered).astype(np.float64)
        z = w.sum(axis=1)
        # S_k = log z - (1/z) sum w (log p + power log l)
        cross = w @ log_p + power * np.einsum("ij,ij->i", w, log_l, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            s_k = np.log(z) - cross / z
        out += np.where(z > 0.0, rho * s_k, 0.0)
    return out


def move_set(directions: int) -> np.ndarray:
    """Unit moves (M, 2): stay first, then north, east, south, west (and the diagonals)."""
    angles = np.arange(directions) * (2.0 * math.pi / directions)
    return np.vstack([np.zeros((1, 2)), np.column_stack([np.cos(angles), np.sin(angles)])])


@dataclass(frozen=True)
class InfotaxisState:
    """N agents' search memory.

    centre (N, 2) m each grid's centre (NaN before the first reading); posterior
    (N, G), sums to 1 per row; wind (N, 2) m/s mean measured wind, NaN before the
    first reading; reading (N,) latest own reading (NaN before the first);
    reading_position (N, 2) m where it was taken; detected (N,) bool;
    last_detection_time (N,) s own (coop: or heard) latest,
    NaN if none; heard_ids (N, K) int and heard_positions (N, K, 2) m the neighbour
    readings counted at the previous instant (-1 / NaN padding): a repeat is skipped.
    """

    centre: np.ndarray
    posterior: np.ndarray
    wind: np.ndarray
    reading: np.ndarray
    reading_position: np.ndarray
    detected: np.ndarray
    last_detection_time: np.ndarray
    heard_ids: np.ndarray
    heard_positions: np.ndarray


def infotaxis_initial(start: np.ndarray, params: InfotaxisParams) -> InfotaxisState:
    """Uniform posteriors for agents starting at start (N, 2) m; each grid is laid at the
    agent's first reading (its centre is NaN until then)."""
    start = np.asarray(start, float)
    n, g = start.shape[0], cell_offsets(params).shape[0]
    return InfotaxisState(
        centre=np.full((n, 2), np.nan), posterior=np.full((n, g), 1.0 / g),
        wind=np.full((n, 2), np.nan),
        reading=np.full(n, np.nan), reading_position=start.copy(),
        detected=np.zeros(n, bool), last_detection_time=np.full(n, np.nan),
        heard_ids=np.full((n, 0), -1), heard_positions=np.full((n, 0, 2), np.nan))


def _fresh_heard(heard: Heard, row: int, prev_ids: np.ndarray,
                 prev_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row's heard readings to count: (ids (K',), positions (K', 2), detected (K',)),
    leaving out padding, readings not yet taken and repeats of the last instant's."""
    if heard.reading_position is None or heard.detected is None:
        return np.zeros(0, int), np.zeros((0, 2)), np.zeros(0, bool)
    ids = heard.ids[row] if heard.ids is not None else np.full(heard.mask.shape[1], -1)
    pos = heard.reading_position[row]
    ok = heard.mask[row] & np.isfinite(pos).all(axis=-1)
    if heard.reading is not None:
        ok &= np.isfinite(heard.reading[row])
    if prev_ids.size and ok.any():
        same = (ids[:, None] == prev_ids[None, :]) & (ids[:, None] >= 0) & np.all(
            pos[:, None, :] == prev_pos[None, :, :], axis=-1)
        ok &= ~same.any(axis=1)
    return ids[ok], pos[ok], np.asarray(heard.detected[row], bool)[ok]


def infotaxis_step(state: InfotaxisState, obs: Observation, params: InfotaxisParams,
                   cooperative: bool) -> tuple[InfotaxisState, Plan]:
    """One sensing instant for N agents (see the module docstring). obs.positions (N, 2) m
    are field positions (follower policies fly no offsets)."""
    x = np.asarray(obs.positions, float) + obs.offsets
    n = x.shape[0]
    dt = obs.sensing_dt
    alpha = -math.expm1(-dt / params.wind_tau_s)
    wind = np.where(np.isnan(state.wind), obs.wind, state.wind + alpha * (obs.wind - state.wind))
    cells0 = cell_offsets(params)
    if params.speed is None:
        raise ValueError("infotaxis.speed: None (the scenario's max_speed) must be resolved "
                         "before stepping (swarm.policy.registry.make_policy does)")
    moves = move_set(params.directions) * (params.speed * dt)
    posterior = state.posterior.copy()
    last = np.where(obs.detected, obs.t, state.last_detection_time)
    k_max = obs.heard.mask.shape[1] if cooperative else 0
    heard_ids = np.full((n, k_max), -1)
    heard_pos = np.full((n, k_max, 2), np.nan)
    waypoints = np.empty((n, 2))
    modes = np.empty(n, int)
    # The grid is laid at the first reading: its centre upwind_offset_m upwind of the agent.
    first = np.isnan(state.centre[:, 0])
    centre = np.where(first[:, None], x - params.upwind_offset_m * unit_rows(wind),
                      state.centre)
    for i in range(n):
        cells = cells0 + centre[i]
        sensors, outcomes = x[i : i + 1], np.array([bool(obs.detected[i])])
        if cooperative:
            ids, pos, det = _fresh_heard(obs.heard, i, state.heard_ids[i], state.heard_positions[i])
            heard_ids[i, : ids.size], heard_pos[i, : ids.size] = ids, pos
            sensors, outcomes = np.vstack([sensors, pos]), np.concatenate([outcomes, det])
            if det.any():
                last[i] = obs.t if np.isnan(last[i]) else max(last[i], obs.t)
        # The readings (own, heard) update every cell, those at the floor too: a source
        # made unlikely by early readings recovers when later ones favour it.
        _, hit, miss, _ = detection_likelihoods(params, wind[i], sensors, cells, dt)
        post = posterior[i]
        for k in range(sensors.shape[0]):
            post = bayes_update(post, params.likelihood_power
                                * (hit[k] if outcomes[k] else miss[k]))
        post = np.maximum(post, params.floor * post.max())
        post /= post.sum()
        posterior[i] = post
        # The moves are judged on the cells above the floor (together at most G * floor of
        # the mass): the cost of the choice follows the posterior's support.
        live = np.flatnonzero(post > params.floor * post.max() * (1.0 + 1e-9))
        if live.size == 0:  # a uniform posterior with floor = 1: every cell counts
            live = np.arange(post.size)
        p_live = post[live] / post[live].sum()
        ends = x[i] + moves
        p_hit, hit, miss, dist = detection_likelihoods(params, wind[i], ends, cells[live], dt)
        found = (dist <= params.found_radius_m if params.found_radius_m > 0.0
                 else np.zeros(dist.shape, bool))
        gain = expected_entropy(p_live, p_hit, hit, miss, found, params.likelihood_power)
        # Where no move is worth information (a collapsed posterior: infotaxis' search
        # has ended), go to the estimate: the move nearest the posterior mean among
        # those within entropy_tolerance of the best.
        mean = post @ cells
        near = np.linalg.norm(ends - mean, axis=-1)
        best = int(np.argmin(np.where(gain <= gain.min() + params.entropy_tolerance, near,
                                      np.inf)))
        waypoints[i] = ends[best]
        modes[i] = IDLE if best == 0 else (SURGE if obs.detected[i] else SEARCH)
    new = InfotaxisState(
        centre=centre, posterior=posterior, wind=wind,
        reading=np.asarray(obs.readings, float).copy(), reading_position=x.copy(),
        detected=np.asarray(obs.detected, bool).copy(), last_detection_time=last,
        heard_ids=heard_ids, heard_positions=heard_pos)
    return new, Plan(waypoints - obs.offsets, np.full(n, params.speed), modes)


def posterior_mean(state: InfotaxisState, params: InfotaxisParams) -> np.ndarray:
    """The posterior means (N, 2) m (the agents' source estimates)."""
    cells0 = cell_offsets(params)
    return state.posterior @ cells0 + state.centre


@dataclass(frozen=True)
class InfotaxisPolicy:
    """infotaxis (cooperative = False) or infotaxis-coop (True) as a policy."""

    params: InfotaxisParams = field(default_factory=InfotaxisParams)
    cooperative: bool = False
    follower: FollowerParams = field(default_factory=FollowerParams)
    flown_by: FlownBy = "follower"

    @property
    def name(self) -> str:
        return "infotaxis-coop" if self.cooperative else "infotaxis"

    @property
    def hears_both_ways(self) -> bool:
        """The cooperative form hears its out-neighbours' readings too, as paper-consensus+
        (share_both_ways) does: a tree's root would otherwise hear nobody."""
        return self.cooperative

    def initial(self, start: np.ndarray, sensing_dt: float, rng: np.random.Generator,
                members: Members | None = None) -> InfotaxisState:
        offsets = np.zeros_like(start) if members is None else members.offsets
        return infotaxis_initial(np.asarray(start, float) + offsets, self.params)

    def step(self, state: InfotaxisState, obs: Observation,
             rng: np.random.Generator) -> tuple[InfotaxisState, Plan]:
        return infotaxis_step(state, obs, self.params, self.cooperative)

    def published(self, state: InfotaxisState) -> Published:
        """Its latest reading, where and whether it was a detection (what the coop form
        hears); the posterior mean as its best position (recorders), with the latest
        detection time known."""
        n = state.centre.shape[0]
        mean = posterior_mean(state, self.params)
        laid = ~np.isnan(mean[:, 0])
        return Published(
            best_position=mean, best_value=np.where(laid, np.max(state.posterior, axis=1),
                                                    -np.inf),
            last_detection_time=state.last_detection_time.copy(),
            reading=state.reading.copy(), reading_position=state.reading_position.copy(),
            detected=state.detected.copy(), neighbourhood_best_position=np.full((n, 2), np.nan),
            neighbourhood_best_value=np.full(n, -np.inf))


__all__ = [
    "InfotaxisPolicy",
    "InfotaxisState",
    "bayes_update",
    "cell_offsets",
    "detection_likelihoods",
    "entropy",
    "expected_entropy",
    "infotaxis_initial",
    "infotaxis_step",
    "log_encounter_rate",
    "log_k0",
    "move_set",
    "posterior_mean",
]
