"""Where the source is: each agent's particle posterior, and the swarm's declared estimate (pure).

Every agent, whatever method it flies, keeps a belief over the source position
r0 (north, east, m) and a multiplier m of the plume's emission rate (its
strength: the release rate over the detection threshold, which no agent
knows), as P weighted particles. At every ``EstimateParams.update_hz``
instant it multiplies each particle's weight by the likelihood, to the power
beta, of its own latest binary reading (detection or none) and of each fresh
in-neighbour's latest reading, taken where that neighbour says it was taken
(AgentState ``sampled_at``, ``detected``). The likelihood is infotaxis'
(``swarm.policy.infotaxis``): the time-averaged advection-diffusion plume's
encounter rate R(r | r0) in the agent's mean measured wind, times m, and
p(detection) = eps + (p_max - eps) (1 - exp(-m R dt)) over one sensing
interval dt. When the effective sample size falls below a fraction of P the
particles are resampled (systematic) and moved by a normal draw scaled to the
posterior's spread (a regularised particle filter), so the belief refines
below any grid's cell wherever the readings pile up. A fraction ``births`` of
the resampled particles is offered a fresh place, half about recent
detections and half over the prior, and takes it by an independence
Metropolis-Hastings step on the agent's kept readings (the last ``history``
and the latest detections before them): the move leaves that posterior as
it is, so a fresh place gains mass only where the readings give it. The
uniform prior over 200 m puts one particle per 40 m^2, so without these
moves a source no particle lay near is found only by chance.

Each agent's own estimate is the posterior's main mode (``_mode``), the
covariance about it, and the credible radius: the radius around it that holds
``credible`` (95 %) of the weight. Moves after resampling are capped at
``max_jitter_m``. The swarm agrees on one estimate over the graph, with no central
fusion: each agent declares the estimate of least credible radius among its
own and the declared estimates its in-neighbours publish, each carried with
its origin (the agent whose own estimate it is) and its origin's stamp; one
older than ``max_age_s`` no longer counts, so an estimate echoed around a
cycle dies with its origin's update. On a graph where every agent is heard
by a path from every other, all agents declare the same estimate within a
few hops' delay.

The same functions step N agents at once (the batch simulator) or one alone
(an agent process); each agent draws from its own generator, seeded from the
scenario seed and its index, so the two shells agree for a seed. No I/O, no
clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.core.methods import EstimateParams, InfotaxisParams
from swarm.core.metrics import swarm_rows
from swarm.policy.geometry import unit_rows
from swarm.policy.infotaxis import log_k0


@dataclass(frozen=True)
class Declared:
    """N agents' declared estimates: point (N, 2) m (NaN: none yet), covariance (N, 3)
    m^2 [nn, ne, ee], radius (N,) m (inf: none), origin (N,) 0-based agent index whose
    own estimate it is (-1: none), stamp (N,) sim s of that origin's update (NaN: none)."""

    point: np.ndarray
    covariance: np.ndarray
    radius: np.ndarray
    origin: np.ndarray
    stamp: np.ndarray

    @staticmethod
    def none(shape: tuple[int, ...]) -> Declared:
        """No estimate, for shape (N,) agents or (N, K) heard slots."""
        return Declared(np.full((*shape, 2), np.nan), np.full((*shape, 3), np.nan),
                        np.full(shape, np.inf), np.full(shape, -1, int),
                        np.full(shape, np.nan))

    def rows(self, index: np.ndarray) -> Declared:
        """The declared estimates at index (any shape of row numbers)."""
        return Declared(self.point[index], self.covariance[index], self.radius[index],
                        self.origin[index], self.stamp[index])


@dataclass(frozen=True)
class EstimateHeard:
    """What each agent's fresh in-neighbours published, padded to K: mask (N, K) bool,
    ids (N, K) their 0-based indices (-1 padding), reading_position (N, K, 2) m (NaN: no
    reading yet), detected (N, K) bool, declared: their declared estimates (N, K)."""

    mask: np.ndarray
    ids: np.ndarray
    reading_position: np.ndarray
    detected: np.ndarray
    declared: Declared

    @staticmethod
    def nobody(n: int) -> EstimateHeard:
        return EstimateHeard(np.zeros((n, 0), bool), np.zeros((n, 0), int),
                             np.zeros((n, 0, 2)), np.zeros((n, 0), bool), Declared.none((n, 0)))


@dataclass(frozen=True)
class EstimateState:
    """N agents' source beliefs.

    index (N,) the agents' 0-based indices; laid (N,) whether the prior is laid (at
    the first update); particles (N, P, 2) m; log_rate (N, P) log m; log_weight (N, P)
    normalised log weights; wind (N, 2) m/s mean measured wind (NaN before the
    first reading); instant: sensing instants stepped; reading_position (N, 2) m and
    detected (N,) the latest own reading; heard_ids (N, K) and heard_positions
    (N, K, 2) the neighbour readings counted at the last update (a repeat is skipped);
    mean (N, 2), covariance (N, 3), radius (N,) each agent's own estimate (NaN / inf
    before the first update); declared: what each declares; resamples (N,) count;
    rngs: one generator per agent.
    """

    index: np.ndarray
    laid: np.ndarray
    particles: np.ndarray
    log_rate: np.ndarray
    log_weight: np.ndarray
    wind: np.ndarray
    instant: int
    reading_position: np.ndarray
    detected: np.ndarray
    heard_ids: np.ndarray
    heard_positions: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    radius: np.ndarray
    declared: Declared
    resamples: np.ndarray
    rngs: tuple[np.random.Generator, ...]
    #: Per agent, the readings weighed so far (the last EstimateParams.history):
    #: (positions (H, 2) m, detected (H,) bool, mean wind then (H, 2) m/s).
    history: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...] = ()
    #: (N, 2) m the centre of each agent's prior square (NaN before it is laid).
    prior_centre: np.ndarray | None = None
    #: (N,) sim s of each agent's latest resampling (-inf: none yet).
    resampled_at: np.ndarray | None = None


def agent_stream(seed: int, index: int) -> np.random.Generator:
    """Agent index's (0-based) own generator for its estimate: the same in both shells."""
    return np.random.default_rng([int(seed), 0xE57, int(index)])


def estimate_initial(index: np.ndarray, params: EstimateParams, seed: int) -> EstimateState:
    """Beliefs of the agents index (N,) (0-based) before their first reading."""
    index = np.asarray(index, int).reshape(-1)
    n, p = index.size, params.particles
    return EstimateState(
        index=index, laid=np.zeros(n, bool), particles=np.zeros((n, p, 2)),
        log_rate=np.zeros((n, p)), log_weight=np.full((n, p), -math.log(p)),
        wind=np.full((n, 2), np.nan), instant=0,
        reading_position=np.full((n, 2), np.nan), detected=np.zeros(n, bool),
        heard_ids=np.full((n, 0), -1), heard_positions=np.zeros((n, 0, 2)),
        mean=np.full((n, 2), np.nan), covariance=np.full((n, 3), np.nan),
        radius=np.full(n, np.inf), declared=Declared.none((n,)), resamples=np.zeros(n, int),
        rngs=tuple(agent_stream(seed, i) for i in index),
        history=tuple((np.zeros((0, 2)), np.zeros(0, bool), np.zeros((0, 2))) for _ in index),
        prior_centre=np.full((n, 2), np.nan), resampled_at=np.full(n, -np.inf))


def log_detection_likelihood(model: InfotaxisParams, wind: np.ndarray, sensors: np.ndarray,
                             sources: np.ndarray, log_rate: np.ndarray, dt: float
                             ) -> tuple[np.ndarray, np.ndarray]:
    """(log p(detection), log p(none)) (N, M, P) for N agents' sensors (N, M, 2) m and
    particles: sources (N, P, 2) m with log emission multipliers log_rate (N, P), in
    each agent's mean wind (N, 2) m/s, over one sensing interval dt s (float64)."""
    measured = np.hypot(wind[:, 0], wind[:, 1])
    speed = np.maximum(measured, model.min_wind)
    unit = np.where((measured > 1e-9)[:, None], wind / np.maximum(measured, 1e-300)[:, None],
                    np.array([1.0, 0.0]))
    d_coef, tau = model.diffusivity, model.lifetime_s
    lam = np.sqrt(d_coef * tau / (1.0 + speed * speed * tau / (4.0 * d_coef)))
    norm = np.log(model.emission_rate / np.maximum(np.log(lam / model.sensor_radius_m), 0.1))
    d = sensors[:, :, None, :] - sources[:, None, :, :]  # (N, M, P, 2): r - r0
    along = d @ unit[:, None, :, None]  # (N, M, P, 1)
    dist = np.sqrt(np.einsum("nmpk,nmpk->nmp", d, d))
    z = np.maximum(dist, model.sensor_radius_m) / lam[:, None, None]
    log_r = (along[..., 0] * (speed / (2.0 * d_coef))[:, None, None] + log_k0(z)
             + (norm + math.log(dt))[:, None, None] + log_rate[:, None, :])
    eps, top = model.false_alarm, model.saturation
    p_hit = eps + (top - eps) * -np.expm1(-np.exp(np.minimum(log_r, 50.0)))
    return np.log(p_hit), np.log1p(-p_hit)


def _lay_prior(state: EstimateState, params: EstimateParams, x: np.ndarray,
               wind: np.ndarray, rows: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform particles for the agents at rows (their first update): a square of side
    domain_m centred upwind_offset_m upwind of x, log m uniform over rate_range.
    Returns (particles, log_rate, prior_centre)."""
    particles, log_rate = state.particles.copy(), state.log_rate.copy()
    centres = state.prior_centre.copy()
    centre = x - params.upwind_offset_m * unit_rows(wind)
    low, high = (math.log(v) for v in params.rate_range)
    for i in rows:
        rng = state.rngs[i]
        particles[i] = centre[i] + (rng.random((params.particles, 2)) - 0.5) * params.domain_m
        log_rate[i] = rng.uniform(low, high, params.particles)
        centres[i] = centre[i]
    return particles, log_rate, centres


#: Detections older than the history window that are still kept (they are rare and say
#: the most: a source must explain them).
_OLD_DETECTIONS = 200


def _kept(history: tuple[np.ndarray, np.ndarray, np.ndarray], positions: np.ndarray,
          detected: np.ndarray, wind: np.ndarray, limit: int
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One agent's history with this update's weighed readings (positions (M, 2),
    detected (M,)) in wind (2,) appended: the last `limit` readings, and before them
    the latest _OLD_DETECTIONS detections."""
    pos, det, winds = history
    pos = np.concatenate([pos, positions])
    det = np.concatenate([det, detected])
    winds = np.concatenate([winds, np.tile(wind, (positions.shape[0], 1))])
    if pos.shape[0] <= limit:
        return pos, det, winds
    older = np.flatnonzero(det[:-limit])[-_OLD_DETECTIONS:]
    keep = np.concatenate([older, np.arange(pos.shape[0] - limit, pos.shape[0])])
    return pos[keep], det[keep], winds[keep]


def _propose(params: EstimateParams, rng: np.random.Generator, near: np.ndarray,
             centre: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """count candidate sources (count, 2) m and log m (count,): half about the detections
    `near` (D, 2) (when any), the rest uniform over the prior square."""
    n_near = count // 2 if near.shape[0] else 0
    sources = centre + (rng.random((count, 2)) - 0.5) * params.domain_m
    if n_near:
        picks = near[rng.integers(0, near.shape[0], n_near)]
        sources[:n_near] = picks + rng.normal(0.0, params.birth_spread_m, (n_near, 2))
    low, high = (math.log(v) for v in params.rate_range)
    return sources, rng.uniform(low, high, count)


def _log_proposal(params: EstimateParams, points: np.ndarray, near: np.ndarray,
                  centre: np.ndarray) -> np.ndarray:
    """log density (M,) of `_propose`'s position draw at points (M, 2) m (inside the
    prior square; the rate draw is the prior's and cancels)."""
    area = params.domain_m ** 2
    inside = np.all(np.abs(points - centre) <= params.domain_m / 2.0, axis=1)
    if not near.shape[0]:
        return np.full(points.shape[0], -math.log(area))
    sq = ((points[:, None, :] - near[None, :, :]) ** 2).sum(-1)
    var = params.birth_spread_m ** 2
    kernel = np.exp(-sq / (2.0 * var)).mean(axis=1) / (2.0 * math.pi * var)
    return np.log(0.5 * inside / area + 0.5 * kernel + 1e-300)


def _log_target(params: EstimateParams, model: InfotaxisParams,
                history: tuple[np.ndarray, np.ndarray, np.ndarray], sources: np.ndarray,
                log_rate: np.ndarray, centre: np.ndarray, dt: float) -> np.ndarray:
    """log (prior x likelihood^beta of the kept readings) (M,) of sources (M, 2), log m
    (M,), up to a constant: -inf outside the prior square."""
    pos, det, winds = history
    inside = np.all(np.abs(sources - centre) <= params.domain_m / 2.0, axis=1)
    out = np.where(inside, 0.0, -np.inf)
    if pos.shape[0]:
        m = sources.shape[0]
        hit, miss = log_detection_likelihood(
            model, winds, pos[:, None, :], np.broadcast_to(sources, (pos.shape[0], m, 2)),
            np.broadcast_to(log_rate, (pos.shape[0], m)), dt)
        out = out + params.likelihood_power * np.where(det[:, None], hit[:, 0],
                                                       miss[:, 0]).sum(axis=0)
    return out


def _birth_moves(params: EstimateParams, model: InfotaxisParams, rng: np.random.Generator,
                 history: tuple[np.ndarray, np.ndarray, np.ndarray], centre: np.ndarray,
                 particles: np.ndarray, log_rate: np.ndarray, count: int, dt: float) -> int:
    """Independence Metropolis-Hastings moves, in place, for `count` of one agent's
    equally weighted particles (P, 2) / (P,): each picked particle is offered a fresh
    candidate from `_propose`, taken with probability min(1, [target / proposal] of the
    candidate over that of the particle). The move leaves the posterior on the kept
    readings unchanged, so a candidate takes mass only where the readings give it.
    Returns how many were taken."""
    pos, det, _ = history
    near = pos[det][-50:]  # the latest detections
    sources, rates = _propose(params, rng, near, centre, count)
    picked = rng.choice(particles.shape[0], count, replace=False)
    both = np.concatenate([sources, particles[picked]])
    both_rates = np.concatenate([rates, log_rate[picked]])
    weight = (_log_target(params, model, history, both, both_rates, centre, dt)
              - _log_proposal(params, both, near, centre))
    with np.errstate(invalid="ignore"):
        log_ratio = weight[:count] - weight[count:]
    take = np.log(rng.random(count)) < np.nan_to_num(log_ratio, nan=-np.inf)
    particles[picked[take]], log_rate[picked[take]] = sources[take], rates[take]
    return int(take.sum())


def _fresh_readings(state: EstimateState, heard: EstimateHeard
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(counted (N, K) bool, ...) the heard readings to weigh: real, taken, and not the
    one counted at the last update from the same neighbour at the same place."""
    pos = heard.reading_position
    ok = heard.mask & np.isfinite(pos).all(axis=-1)
    if state.heard_ids.size and ok.any():
        same = ((heard.ids[:, :, None] == state.heard_ids[:, None, :])
                & (heard.ids[:, :, None] >= 0)
                & np.all(pos[:, :, None, :] == state.heard_positions[:, None, :, :], axis=-1))
        ok &= ~same.any(axis=2)
    return ok, np.where(ok[..., None], pos, np.nan)


#: Mean shift toward the posterior's main mode: windows (m) of the successive means.
_MODE_WINDOWS_M = (20.0, 8.0, 3.0)


def _mode(particles: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(N, 2) m: the weighted mean, moved to the weighted mean of the particles within each
    of _MODE_WINDOWS_M of it in turn. A few per cent of the weight far out (the ridge of
    sources upwind that explain a detection alike) would pull the plain mean metres off
    the mode where the rest of it lies."""
    point = np.einsum("np,npk->nk", w, particles)
    for window in _MODE_WINDOWS_M:
        near = np.sum((particles - point[:, None, :]) ** 2, axis=-1) <= window * window
        wn = np.where(near, w, 0.0)
        total = wn.sum(axis=1)
        moved = np.einsum("np,npk->nk", wn, particles) / np.maximum(total, 1e-300)[:, None]
        point = np.where((total > 0.0)[:, None], moved, point)
    return point


def _summaries(particles: np.ndarray, log_weight: np.ndarray, credible: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(estimate (N, 2), covariance (N, 3) [nn, ne, ee] about it, credible radius (N,)) of
    weighted particles: the estimate is the main mode (`_mode`), the radius the one
    about it holding `credible` of the weight."""
    w = np.exp(log_weight)
    mean = _mode(particles, w)
    d = particles - mean[:, None, :]
    cov = np.stack([np.einsum("np,np->n", w, d[..., 0] ** 2),
                    np.einsum("np,np->n", w, d[..., 0] * d[..., 1]),
                    np.einsum("np,np->n", w, d[..., 1] ** 2)], axis=-1)
    dist = np.hypot(d[..., 0], d[..., 1])
    order = np.argsort(dist, axis=1)
    held = np.cumsum(np.take_along_axis(w, order, axis=1), axis=1)
    at = np.minimum((held < credible).sum(axis=1), particles.shape[1] - 1)
    radius = np.take_along_axis(np.take_along_axis(dist, order, axis=1), at[:, None], 1)[:, 0]
    return mean, cov, radius


def _resample(state: EstimateState, params: EstimateParams, model: InfotaxisParams,
              particles: np.ndarray, log_rate: np.ndarray, log_weight: np.ndarray,
              cov: np.ndarray, history: tuple, centres: np.ndarray, dt: float, t: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Systematic resampling, a regularising move and births for the agents whose
    effective sample size fell below resample_below * P, or who last resampled
    refresh_s ago; the others unchanged. Returns (..., resamples, resampled_at)."""
    p = params.particles
    w = np.exp(log_weight)
    ess = 1.0 / np.sum(w * w, axis=1)
    resamples, resampled_at = state.resamples.copy(), state.resampled_at.copy()
    low, high = (math.log(v) for v in params.rate_range)
    due = (ess < params.resample_below * p) | (t - resampled_at >= params.refresh_s - 1e-9)
    for i in np.flatnonzero(due):
        rng = state.rngs[i]
        pick = _systematic(w[i], p, rng)
        spread = params.jitter ** 2 * np.array([[cov[i, 0], cov[i, 1]], [cov[i, 1], cov[i, 2]]])
        largest = float(np.linalg.eigvalsh(spread)[-1])
        if largest > params.max_jitter_m ** 2:
            spread *= params.max_jitter_m ** 2 / largest
        spread += params.min_jitter_m ** 2 * np.eye(2)
        particles[i] = particles[i, pick] + rng.multivariate_normal(np.zeros(2), spread, p)
        rate_std = params.jitter * float(np.std(log_rate[i, pick])) + 0.01
        log_rate[i] = np.clip(log_rate[i, pick] + rng.normal(0.0, rate_std, p), low, high)
        log_weight[i] = -math.log(p)
        half = params.domain_m / 2.0
        particles[i] = np.clip(particles[i], centres[i] - half, centres[i] + half)
        born = int(round(params.births * p))
        if born:
            _birth_moves(params, model, rng, history[i], centres[i], particles[i],
                         log_rate[i], born, dt)
        resamples[i] += 1
        resampled_at[i] = t
    return particles, log_rate, log_weight, resamples, resampled_at


def _systematic(weights: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """count indices drawn by systematic resampling from weights (M,) (summing to ~1)."""
    cdf = np.cumsum(weights)
    cdf /= cdf[-1]
    return np.minimum(np.searchsorted(cdf, (rng.random() + np.arange(count)) / count),
                      weights.size - 1)


def declare(own: Declared, heard: Declared, mask: np.ndarray, t: float,
            max_age_s: float) -> Declared:
    """Each agent's declared estimate: the least credible radius among its own (N,) and
    its fresh in-neighbours' declared ones (N, K) whose origin stamp is within max_age_s
    of t (and not ahead of it by more). Ties keep the own estimate."""
    age = t - heard.stamp
    usable = mask & np.isfinite(heard.radius) & (np.abs(age) <= max_age_s)
    origins = np.concatenate([own.origin[:, None], heard.origin], axis=1)  # (N, 1 + K)
    stamps = np.concatenate([own.stamp[:, None], heard.stamp], axis=1)
    ok = np.concatenate([np.isfinite(own.radius)[:, None], usable], axis=1)
    # Of one origin's estimates only its newest counts: an older, narrower one echoed
    # back around a cycle of the graph must not beat what its origin says now.
    same = (origins[:, :, None] == origins[:, None, :]) & ok[:, None, :]
    newer = same & (stamps[:, None, :] > stamps[:, :, None])
    ok &= ~newer.any(axis=2)
    radii = np.where(ok, np.concatenate([own.radius[:, None], heard.radius], axis=1), np.inf)
    radii[:, 0] = np.where(ok[:, 0], radii[:, 0], own.radius)  # own stays the fallback
    pick = np.argmin(radii, axis=1)  # 0: own; k + 1: heard slot k

    def choose(own_values: np.ndarray, heard_values: np.ndarray) -> np.ndarray:
        stacked = np.concatenate([own_values[:, None], heard_values], axis=1)
        return stacked[np.arange(stacked.shape[0]), pick]

    return Declared(choose(own.point, heard.point), choose(own.covariance, heard.covariance),
                    choose(own.radius, heard.radius), choose(own.origin, heard.origin),
                    choose(own.stamp, heard.stamp))


def estimate_step(state: EstimateState, params: EstimateParams, model: InfotaxisParams,
                  t: float, x: np.ndarray, detected: np.ndarray, wind: np.ndarray,
                  sensing_dt: float, heard: EstimateHeard) -> EstimateState:
    """One sensing instant for N agents: x (N, 2) m field positions where the readings
    detected (N,) bool were taken, measured wind (N, 2) m/s; the belief is weighed only
    every 1 / update_hz (see the module docstring)."""
    x = np.asarray(x, float)
    detected = np.asarray(detected, bool)
    every = max(1, round(1.0 / (params.update_hz * sensing_dt)))
    alpha = -math.expm1(-sensing_dt / params.wind_tau_s)
    mean_wind = np.where(np.isnan(state.wind), wind, state.wind + alpha * (wind - state.wind))
    base = dict(wind=mean_wind, instant=state.instant + 1, reading_position=x.copy(),
                detected=detected.copy())
    if state.instant % every != 0:
        return _replace(state, **base)
    particles, log_rate, centres = state.particles, state.log_rate, state.prior_centre
    fresh = ~state.laid
    if fresh.any():
        particles, log_rate, centres = _lay_prior(state, params, x, mean_wind,
                                                  np.flatnonzero(fresh))
        # A prior just laid is fresh: the refresh clock starts there.
        state = _replace(state, resampled_at=np.where(fresh, float(t), state.resampled_at))
    counted, heard_pos = _fresh_readings(state, heard)
    sensors = np.concatenate([x[:, None, :], np.nan_to_num(heard_pos)], axis=1)
    outcomes = np.concatenate([detected[:, None], np.asarray(heard.detected, bool)], axis=1)
    weigh = np.concatenate([np.ones((x.shape[0], 1), bool), counted], axis=1)
    hit, miss = log_detection_likelihood(model, mean_wind, sensors, particles, log_rate,
                                         sensing_dt)
    ll = np.where(outcomes[..., None], hit, miss)
    log_weight = state.log_weight + params.likelihood_power * np.where(
        weigh[..., None], ll, 0.0).sum(axis=1)
    log_weight -= np.logaddexp.reduce(log_weight, axis=1)[:, None]
    history = tuple(_kept(state.history[i], sensors[i][weigh[i]], outcomes[i][weigh[i]],
                          mean_wind[i], params.history) for i in range(x.shape[0]))
    mean, cov, radius = _summaries(particles, log_weight, params.credible)
    particles, log_rate, log_weight, resamples, resampled_at = _resample(
        state, params, model, particles.copy(), log_rate.copy(), log_weight, cov, history,
        centres, sensing_dt, t)
    own = Declared(mean, cov, radius, state.index.copy(), np.full(x.shape[0], float(t)))
    return _replace(
        state, **base, laid=np.ones(x.shape[0], bool), particles=particles, log_rate=log_rate,
        log_weight=log_weight, heard_ids=np.where(counted, heard.ids, -1),
        heard_positions=heard_pos, mean=mean, covariance=cov, radius=radius,
        declared=declare(own, heard.declared, heard.mask, t, params.max_age_s),
        resamples=resamples, history=history, prior_centre=centres,
        resampled_at=resampled_at)


def _replace(state: EstimateState, **fields) -> EstimateState:
    values = {name: getattr(state, name) for name in EstimateState.__dataclass_fields__}
    values.update(fields)
    return EstimateState(**values)


def heard_from(state: EstimateState, index: np.ndarray, mask: np.ndarray) -> EstimateHeard:
    """The batch shell's view: agents' published rows at the padded in-neighbour index
    (N, K), mask (N, K) False on padding and for silent neighbours."""
    mask = np.asarray(mask, bool)
    return EstimateHeard(mask, np.where(mask, index, -1), state.reading_position[index],
                         state.detected[index], state.declared.rows(index))


def swarm_estimate(declared: Declared, alive: np.ndarray | None = None) -> int:
    """The row of the swarm's estimate among N agents' declared ones: the least credible
    radius (what the graph's agreement converges to); -1 when nobody declares one."""
    return int(swarm_rows(np.asarray(declared.radius, float)[None, :], alive)[0])


def ellipse_axes(covariance: np.ndarray, credible: float) -> tuple[float, float, float]:
    """(semi-major m, semi-minor m, heading rad of the major axis from north toward east)
    of the Gaussian `credible` ellipse of one covariance [nn, ne, ee]."""
    nn, ne, ee = (float(v) for v in covariance)
    scale = -2.0 * math.log(1.0 - credible)  # chi-square with 2 degrees of freedom
    values, vectors = np.linalg.eigh(np.array([[nn, ne], [ne, ee]]))
    major = vectors[:, 1]
    return (math.sqrt(max(values[1], 0.0) * scale), math.sqrt(max(values[0], 0.0) * scale),
            math.atan2(major[1], major[0]))


__all__ = [
    "Declared",
    "EstimateHeard",
    "EstimateState",
    "agent_stream",
    "declare",
    "ellipse_axes",
    "estimate_initial",
    "estimate_step",
    "heard_from",
    "log_detection_likelihood",
    "swarm_estimate",
]
