"""Filament (puff) odor plume, meandering wind and the sensor model (docs/architecture.md,
"Plume model").

A pure module: every function takes its state and parameters and returns new
values. No I/O, no clock, no module state; randomness only from a
``numpy.random.Generator`` passed in.

Frames and units: horizontal positions are (north, east) in metres, local NED
order; filaments also carry a height z (up, metres). Wind and gust velocities
are (north, east) in m/s. Concentration is in release-mass units per m^3.

Wind
    Spatially uniform. The mean direction wanders as an Ornstein-Uhlenbeck (OU)
    process about ``WindConfig.direction_deg`` and a 2-D OU gust is added to the
    mean vector. Both use the exact OU discretisation, so their statistics do not
    depend on the step. The direction's turn rate is clipped to ``omega_max``
    (paper Table 1): an OU path has no finite rate, so at small steps the clip
    binds and shrinks the wander a little (see ``step_wind``).

Plume (after Farrell et al. 2002)
    Filaments are released at the source at ``filaments_per_second``, each with
    mass q / filaments_per_second. Each filament's centre is advected by the wind
    and random-walks with diffusivity K (displacement std sqrt(2 K dt) per axis,
    z included, so spread depends on elapsed time, not on the step), and its
    radius grows as r^2 = r0^2 + gamma * age. A filament is an isotropic 3-D
    Gaussian; the concentration at a point is the sum over filaments. Filaments
    released inside a step get their exact sub-step age and displacement, so any
    rate and any dt give the same statistics. Storage is a fixed ring buffer;
    every step is a handful of O(M) numpy operations, and sampling is, per
    cache-sized chunk of points x filaments, one (P x 5) @ (5 x M) product, one
    exp and one matrix-vector product.

Mean plume (what ``gaussian_plume`` and ``filament_mean_concentration`` give)
    With a steady wind U along x and no meander, a filament of age a sits at a
    Gaussian-distributed centre of mean U a x_hat and variance 2 K a per axis, so
    its expected concentration is a Gaussian of variance
    s^2(a) = 2 K a + r0^2 + gamma a = D a + r0^2 per axis (D = 2 K + gamma).
    The time average is the integral over ages, q * int N3(p; U a x_hat, s^2(a)) da.
    Shifting the age origin by r0^2 / D makes it the classical continuous point
    source with diffusivity D / 2 at the virtual origin x = -U r0^2 / D:

        C = q / (2 pi D R') exp(-U (R' - x') / D),  x' = x + U r0^2 / D,
        R' = sqrt(x'^2 + y^2 + z^2)

    (``filament_mean_concentration``; exact except within about r0 of the source,
    where it also counts the puffs 'younger than zero' of the virtual segment,
    and beyond x ~ U max_age_s, where the filaments have been retired). The
    Gaussian-plume formula that every plume model is checked against (``gaussian_plume``)
    is its paraxial (slender-plume) limit R' ~ x' + rho^2/(2x'): because
    sy^2 = D x / U + r0^2 = D x' / U exactly, it is exact on the centreline, and off
    axis its relative error is about -rho^2 / (2 x'^2) + U rho^4 / (8 D x'^3), i.e.
    -3 D / (8 U x') at rho = sy (-0.8 % at x = 5 m with the default parameters) and
    about 0 at rho = 2 sy. No correction of the Gaussian-plume formula is needed for
    the check; the along-wind spread it neglects only matters near the source or in
    very light wind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.core.config import PlumeConfig, SensorConfig, WindConfig
from swarm.core.errors import ConfigError

#: Extra ring-buffer slots beyond ceil(rate * max_age): the live count is at most
#: floor(rate * max_age) + 1, and one more absorbs rounding of accumulated ages.
CAPACITY_MARGIN = 2

#: Default bound on the number of point x filament pairs evaluated at once
#: (1 MiB of float64, cache-sized): measured 2x faster than 2**20 or more,
#: while 2**15 and smaller start to pay Python overhead per chunk.
DEFAULT_CHUNK_ELEMENTS = 1 << 17

#: Floor on Gaussian exponents before exp (see ``concentration``).
_EXP_FLOOR = -600.0


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ConfigError(f"dt: must be a finite time step > 0 s, got {dt!r}")
    return dt


def _frozen(a: np.ndarray) -> np.ndarray:
    """Mark an array read-only so a state cannot be mutated behind its owner's back."""
    a.flags.writeable = False
    return a


def _as_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim == 1 and p.shape[0] == 2:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points: expected a (P, 2) array of (north, east) m, got shape {p.shape}")
    return p


def _as_wind(wind: np.ndarray) -> np.ndarray:
    w = np.asarray(wind, dtype=float)
    if w.shape != (2,):
        raise ValueError(f"wind: expected a (2,) (north, east) m/s vector, got shape {w.shape}")
    return w


# --------------------------------------------------------------------------- wind


@dataclass(frozen=True, eq=False)
class WindState:
    """Uniform wind state (eq=False: arrays make field-wise == ambiguous).

    direction: rad, heading the mean wind blows TOWARD, from north (vector
        speed * [cos, sin] in (north, east)).
    gust: (2,) m/s, coloured-noise gust velocity added to the mean vector.
    """

    direction: float
    gust: np.ndarray


def initial_wind(cfg: WindConfig) -> WindState:
    """Wind at its mean direction with no gust (a deterministic start)."""
    return WindState(direction=math.radians(cfg.direction_deg), gust=_frozen(np.zeros(2)))


def _ou_coefficients(dt: float, tau: float) -> tuple[float, float]:
    """Exact OU step x' = rho x + sqrt(1 - rho^2) std xi: returns (rho, sqrt(1 - rho^2))."""
    return math.exp(-dt / tau), math.sqrt(-math.expm1(-2.0 * dt / tau))


def step_wind(
    state: WindState,
    cfg: WindConfig,
    dt: float,
    rng: np.random.Generator,
    omega_max: float = 2.0,
) -> WindState:
    """Advance the wind by dt seconds.

    The direction's deviation from cfg.direction_deg is an OU process (std
    meander_std_deg, correlation time meander_tau_s) and each gust component an
    OU process (std gust_std, time gust_tau_s), both stepped exactly, so any dt
    gives the same statistics. The direction then moves toward its OU target by
    at most omega_max * dt (omega_max: rad/s, paper Table 1). OU increments grow
    like sqrt(dt), so the clip binds once
    meander_std * sqrt(2 dt / meander_tau) approaches omega_max * dt; with the
    defaults (10 deg, 10 s, 2 rad/s) a 0.1 s step is clipped with probability
    ~1e-15, a 0.01 s step ~1 %, a 0.001 s step most of the time (wander then
    shrinks). Step the wind at the plume step, not at the physics rate.

    Draws three standard normals from rng per step when cfg.meander is on, none
    when it is off (direction fixed at the mean, gust zero).
    """
    dt = _check_dt(dt)
    if not (math.isfinite(omega_max) and omega_max > 0.0):
        raise ConfigError(f"omega_max: must be a finite rate > 0 rad/s, got {omega_max!r}")
    mean_dir = math.radians(cfg.direction_deg)
    if not cfg.meander:
        return WindState(direction=mean_dir, gust=_frozen(np.zeros(2)))
    xi = rng.standard_normal(3)

    rho, kick = _ou_coefficients(dt, cfg.meander_tau_s)
    dev = state.direction - mean_dir
    target = rho * dev + kick * math.radians(cfg.meander_std_deg) * xi[0]
    max_turn = omega_max * dt
    turn = min(max(target - dev, -max_turn), max_turn)

    rho_g, kick_g = _ou_coefficients(dt, cfg.gust_tau_s)
    gust = rho_g * np.asarray(state.gust, dtype=float) + (kick_g * cfg.gust_std) * xi[1:]
    return WindState(direction=mean_dir + dev + turn, gust=_frozen(gust))


def wind_velocity(state: WindState, cfg: WindConfig) -> np.ndarray:
    """(2,) m/s (north, east): speed * [cos, sin](direction) + gust."""
    return cfg.speed * np.array([math.cos(state.direction), math.sin(state.direction)]) + state.gust


def wind_at(state: WindState, cfg: WindConfig, points: np.ndarray) -> np.ndarray:
    """Wind at points (P, 2) m -> (P, 2) m/s; the field is spatially uniform."""
    p = _as_points(points)
    return np.tile(wind_velocity(state, cfg), (p.shape[0], 1))


# -------------------------------------------------------------------------- plume


@dataclass(frozen=True, eq=False)
class PlumeState:
    """Filaments in a fixed-capacity ring buffer (eq=False: arrays make == ambiguous).

    positions: (M, 3) filament centres (north, east, up), m; rows of inactive
        slots are meaningless.
    ages: (M,) s since release; inf for inactive slots.
    active: (M,) bool, ages <= max_age_s.
    next_slot: index the next released filament goes to.
    release_debt: fractional filaments owed, in [0, 1), so any rate and dt work.
    time: s since the start of the plume.

    Slots are filled in release order, so the live filaments form one contiguous
    arc (mod M) ending just before next_slot, oldest first. The arrays are
    read-only; every step returns new ones.
    """

    positions: np.ndarray
    ages: np.ndarray
    active: np.ndarray
    next_slot: int
    release_debt: float
    time: float

    @property
    def capacity(self) -> int:
        return int(self.ages.shape[0])

    @property
    def n_active(self) -> int:
        return int(np.count_nonzero(self.active))


def plume_capacity(cfg: PlumeConfig) -> int:
    """Ring-buffer size: ceil(filaments_per_second * max_age_s) + CAPACITY_MARGIN."""
    return math.ceil(cfg.filaments_per_second * cfg.max_age_s) + CAPACITY_MARGIN


def puff_mass(cfg: PlumeConfig) -> float:
    """Mass of one filament: release_rate / filaments_per_second."""
    return cfg.release_rate / cfg.filaments_per_second


def _source3(cfg: PlumeConfig) -> np.ndarray:
    return np.array([cfg.source[0], cfg.source[1], cfg.source_height], dtype=float)


def initial_plume(cfg: PlumeConfig) -> PlumeState:
    """An empty plume at time 0 with plume_capacity(cfg) slots."""
    m = plume_capacity(cfg)
    return PlumeState(
        positions=_frozen(np.tile(_source3(cfg), (m, 1))),
        ages=_frozen(np.full(m, np.inf)),
        active=_frozen(np.zeros(m, dtype=bool)),
        next_slot=0,
        release_debt=0.0,
        time=0.0,
    )


def step_plume(
    state: PlumeState,
    cfg: PlumeConfig,
    wind: np.ndarray,
    dt: float,
    rng: np.random.Generator,
) -> PlumeState:
    """Advance the plume by dt seconds in a uniform wind (2,) m/s (north, east).

    Live filaments move by wind * dt plus N(0, 2 K dt) per axis (z included) and
    age by dt. Filaments owed over the step (release_debt + rate * dt, the
    fraction carried over) are released at their exact times inside the step:
    the n-th is released (n - debt) / rate after the step starts, so it ends the
    step with age a = dt - (n - debt) / rate, at source + wind * a plus
    N(0, 2 K a) per axis. Filaments older than max_age_s are retired. Draws
    3 * (M + released) standard normals from rng.
    """
    dt = _check_dt(dt)
    w = _as_wind(wind)
    m = state.capacity
    if m < plume_capacity(cfg):
        raise ConfigError(
            f"plume state: capacity {m} is below {plume_capacity(cfg)} needed by "
            f"filaments_per_second={cfg.filaments_per_second} and max_age_s={cfg.max_age_s}"
        )
    k = cfg.diffusivity
    rate = cfg.filaments_per_second
    max_age = cfg.max_age_s

    # One (M, 3) allocation: the noise array becomes the new positions.
    positions = rng.standard_normal((m, 3))
    positions *= math.sqrt(2.0 * k * dt)
    positions += state.positions
    # Column by column: numpy's broadcast over a length-2 inner axis is ~10x slower.
    positions[:, 0] += w[0] * dt
    positions[:, 1] += w[1] * dt
    ages = state.ages + dt

    owed = state.release_debt + rate * dt
    n_owed = math.floor(owed)
    # Only filaments whose end-of-step age is within max_age are written, so a
    # step longer than max_age_s cannot overrun the buffer.
    n_first = max(1, math.ceil(state.release_debt + rate * (dt - max_age)))
    n = np.arange(n_first, n_owed + 1, dtype=float)
    if n.size:
        new_ages = np.maximum(dt - (n - state.release_debt) / rate, 0.0)
        new_pos = rng.standard_normal((n.size, 3))
        new_pos *= np.sqrt(2.0 * k * new_ages)[:, None]
        new_pos += _source3(cfg)
        new_pos[:, 0] += w[0] * new_ages
        new_pos[:, 1] += w[1] * new_ages
        slots = (state.next_slot + np.arange(n.size)) % m
        positions[slots] = new_pos
        ages[slots] = new_ages
    next_slot = (state.next_slot + n.size) % m

    active = ages <= max_age
    ages[~active] = np.inf
    return PlumeState(
        positions=_frozen(positions),
        ages=_frozen(ages),
        active=_frozen(active),
        next_slot=int(next_slot),
        release_debt=owed - n_owed,
        time=state.time + dt,
    )


def filament_radius_sq(ages: np.ndarray, cfg: PlumeConfig) -> np.ndarray:
    """Filament radius squared, m^2: r0^2 + growth_rate * age (ages in s)."""
    return cfg.initial_radius**2 + cfg.growth_rate * np.asarray(ages, dtype=float)


def _filament_terms(state: PlumeState, cfg: PlumeConfig,
                    ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The filament side of ``concentration``'s product: (5, M) rows and (M,) weights.

    Positions are taken relative to ref (3,) m, the source."""
    # -d^2/(2 r^2) = (2 p.f - |p|^2 - |f|^2) / (2 r^2) as one (P, 5) @ (5, M)
    # product. Coordinates are taken relative to the source to keep the
    # expansion's cancellation error negligible (~1e-12 at 100 m). The filament
    # side is built row-wise as (5, M): operations over a length-3 inner axis
    # are several times slower in numpy.
    n_live = state.n_active
    dense = 8 * n_live >= 7 * state.capacity
    if dense:
        # A developed plume fills its buffer: computing the few dead slots with
        # zero weight is cheaper than gathering the live ones.
        rel, ages = state.positions, state.ages
    else:
        idx = np.flatnonzero(state.active)
        rel, ages = np.take(state.positions, idx, axis=0), np.take(state.ages, idx)
    n_f = ages.shape[0]
    # Dead slots have age inf, hence inv_r2 = 0 when growth_rate > 0: their rows
    # of f_t are 0 and their exponent is 0, never NaN.
    inv_r2 = 1.0 / filament_radius_sq(ages, cfg)
    weights = inv_r2 * np.sqrt(inv_r2)
    weights *= puff_mass(cfg) / (2.0 * math.pi) ** 1.5
    if dense:
        weights *= state.active
    f_t = np.empty((5, n_f))
    f_t[:3] = rel.T
    for axis in range(3):
        f_t[axis] -= ref[axis]
    np.einsum("ij,ij->j", f_t[:3], f_t[:3], out=f_t[4])
    f_t[4] *= -0.5
    f_t[4] *= inv_r2
    f_t[:3] *= inv_r2
    np.multiply(inv_r2, -0.5, out=f_t[3])
    return f_t, weights


def concentration(
    state: PlumeState,
    cfg: PlumeConfig,
    points: np.ndarray,
    height: float | None = None,
    *,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> np.ndarray:
    """Instantaneous concentration at points (P, 2) m and height m -> (P,) mass/m^3.

    Sum over live filaments of puff_mass / (2 pi r^2)^(3/2) exp(-d^2 / (2 r^2)),
    d the 3-D distance from the filament centre to (north, east, height);
    height defaults to cfg.source_height. Work is split into chunks of at most
    chunk_elements point x filament pairs (at least one point by one filament),
    so memory stays bounded for any P and M. Exponents are floored at -600
    (a pair contributes < 1e-260 of its peak, against 0 exactly), which keeps
    exp off its slow underflow path.
    """
    p = _as_points(points)
    out = np.zeros(p.shape[0])
    n_live = state.n_active
    if n_live == 0 or p.shape[0] == 0:
        return out
    if chunk_elements < 1:
        raise ValueError(f"chunk_elements: must be >= 1, got {chunk_elements!r}")
    z = cfg.source_height if height is None else float(height)

    ref = _source3(cfg)
    f_t, weights = _filament_terms(state, cfg, ref)
    n_f = f_t.shape[1]
    p_aug = np.empty((p.shape[0], 5))
    p_aug[:, :2] = p - ref[:2]
    p_aug[:, 2] = z - ref[2]
    p_aug[:, 3] = np.einsum("ij,ij->i", p_aug[:, :3], p_aug[:, :3])
    p_aug[:, 4] = 1.0

    n_p = p.shape[0]
    f_step = min(n_f, chunk_elements)
    p_step = min(n_p, max(1, chunk_elements // f_step))
    # One work buffer reused by every chunk: a fresh multi-megabyte array per
    # chunk costs page faults comparable to the arithmetic.
    work = np.empty(p_step * f_step)
    for j0 in range(0, n_f, f_step):
        f_j = f_t[:, j0 : j0 + f_step]
        w_j = weights[j0 : j0 + f_step]
        for i0 in range(0, n_p, p_step):
            p_i = p_aug[i0 : i0 + p_step]
            arg = work[: p_i.shape[0] * f_j.shape[1]].reshape(p_i.shape[0], f_j.shape[1])
            np.matmul(p_i, f_j, out=arg)
            # Far pairs have exponents of -1e3 .. -1e6, and numpy's exp takes a
            # slow path (~5x) on underflow: floor them at _EXP_FLOOR, whose exp
            # (~1e-261) changes no sum. Rounding can leave ~+1e-12 at d = 0: harmless.
            np.maximum(arg, _EXP_FLOOR, out=arg)
            np.exp(arg, out=arg)
            out[i0 : i0 + p_step] += arg @ w_j
    return out


# ------------------------------------------------------------------------- sensor


def sense(
    true_concentration: np.ndarray,
    true_wind: np.ndarray,
    cfg: SensorConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sensor model with the paper's multiplicative and additive disturbances.

    true_concentration: (P,) mass/m^3; true_wind: (2,) or (P, 2) m/s.
    Returns (reading (P,) = max(0, c (1 + N(0, multiplicative_noise_std))
    + N(0, additive_noise_std)), detected (P,) bool = reading > threshold,
    wind (P, 2) = true wind + N(0, wind_noise_std) per component). Always draws
    4 P normals (multiplicative, additive, wind), so the stream does not depend
    on which noises are zero.
    """
    c = np.asarray(true_concentration, dtype=float).reshape(-1)
    n = c.shape[0]
    tw = np.asarray(true_wind, dtype=float)
    if tw.shape not in ((2,), (n, 2)):
        raise ValueError(f"true_wind: expected shape (2,) or ({n}, 2), got {tw.shape}")
    mult = rng.normal(0.0, cfg.multiplicative_noise_std, n)
    add = rng.normal(0.0, cfg.additive_noise_std, n)
    wind_noise = rng.normal(0.0, cfg.wind_noise_std, (n, 2))
    reading = np.maximum(0.0, c * (1.0 + mult) + add)
    return reading, reading > cfg.threshold, np.broadcast_to(tw, (n, 2)) + wind_noise


# -------------------------------------------------------------------- mean plume


def _downwind_frame(
    points: np.ndarray, cfg: PlumeConfig, wind_direction: float, height: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """(x downwind, rho^2 = y^2 + z^2 crosswind), m and m^2, relative to the source."""
    p = _as_points(points) - np.asarray(cfg.source, dtype=float)
    c, s = math.cos(wind_direction), math.sin(wind_direction)
    x = p[:, 0] * c + p[:, 1] * s
    y = -p[:, 0] * s + p[:, 1] * c
    dz = 0.0 if height is None else float(height) - cfg.source_height
    return x, y * y + dz * dz


def _check_speed(wind_speed: float) -> float:
    u = float(wind_speed)
    if not (math.isfinite(u) and u > 0.0):
        raise ConfigError(f"wind_speed: must be a finite speed > 0 m/s, got {wind_speed!r}")
    return u


def gaussian_plume(
    points: np.ndarray,
    cfg: PlumeConfig,
    wind_speed: float,
    wind_direction: float,
    *,
    height: float | None = None,
) -> np.ndarray:
    """Time-averaged Gaussian plume (docs/architecture.md, "Plume model"), points (P, 2) m
    -> (P,) mass/m^3.

    C = q / (2 pi U sy sz) exp(-y^2 / (2 sy^2)) exp(-dz^2 / (2 sz^2)),
    sy^2 = sz^2 = 2 K t + r0^2 + gamma t, t = x / U, x downwind and y crosswind
    of the source (wind_direction: rad, heading the wind blows toward, from
    north), dz = height - source_height (height defaults to the source height,
    the formula's own); 0 upwind (x <= 0).

    This is the slender-plume limit of the filament model's exact mean
    (``filament_mean_concentration``): exact on the centreline, off axis low by
    about 3 D / (8 U x') at y = sy, D = 2 K + gamma, x' = x + U r0^2 / D (see the
    module docstring). Along-wind spread is neglected, so it is 0 upwind where
    the filament model is not. It ignores max_age_s.
    """
    u = _check_speed(wind_speed)
    x, rho2 = _downwind_frame(points, cfg, wind_direction, height)
    t = np.maximum(x, 0.0) / u
    s2 = (2.0 * cfg.diffusivity + cfg.growth_rate) * t + cfg.initial_radius**2
    c = cfg.release_rate / (2.0 * math.pi * u * s2) * np.exp(-rho2 / (2.0 * s2))
    return np.where(x > 0.0, c, 0.0)


def filament_mean_concentration(
    points: np.ndarray,
    cfg: PlumeConfig,
    wind_speed: float,
    wind_direction: float,
    *,
    height: float | None = None,
) -> np.ndarray:
    """Exact time average of the filament model in a steady wind, (P, 2) m -> (P,) mass/m^3.

    C = q / (2 pi D R') exp(-U (R' - x') / D), D = 2 K + gamma,
    x' = x + U r0^2 / D, R' = sqrt(x'^2 + y^2 + dz^2): a continuous point source
    of diffusivity D / 2 at the virtual origin x = -U r0^2 / D (derivation in the
    module docstring). Valid further than about r0 + U r0^2 / D from the source
    and for x well short of U max_age_s; upwind it gives the (small) back-spread
    of young filaments. With D = 0 the filaments keep radius r0 and it reduces
    to the Gaussian plume.
    """
    u = _check_speed(wind_speed)
    d = 2.0 * cfg.diffusivity + cfg.growth_rate
    if d == 0.0:
        return gaussian_plume(points, cfg, u, wind_direction, height=height)
    x, rho2 = _downwind_frame(points, cfg, wind_direction, height)
    xp = x + u * cfg.initial_radius**2 / d
    r = np.maximum(np.sqrt(xp * xp + rho2), np.finfo(float).tiny)
    # R' - x' without cancellation: rho^2 / (R' + x') downwind of the virtual origin.
    excess = np.where(xp > 0.0, rho2 / np.maximum(r + xp, np.finfo(float).tiny), r - xp)
    return cfg.release_rate / (2.0 * math.pi * d * r) * np.exp(-u * excess / d)


__all__ = [
    "CAPACITY_MARGIN",
    "DEFAULT_CHUNK_ELEMENTS",
    "PlumeState",
    "WindState",
    "concentration",
    "filament_mean_concentration",
    "filament_radius_sq",
    "gaussian_plume",
    "initial_plume",
    "initial_wind",
    "plume_capacity",
    "puff_mass",
    "sense",
    "step_plume",
    "step_wind",
    "wind_at",
    "wind_velocity",
]
