"""Distributed sliding-mode consensus / formation control (paper section IV-C).

Per agent i, in 2-D (each axis handled elementwise, as the paper writes it):

    e_i   = x_i - psi_i - o_i                      tracking error (o_i: formation offset)
    eps_i = sum_j H_ij e_j                         eq:topological error, H = L + B
    s_i   = lambda1 tanh(lambda2 eps_i)            eq:surface
    s_dot = -mu asinh(m + w |s_i|) sign(s_i)       eq:sdot (reaching law)
    Gamma = 1 - tanh^2(lambda2 eps_i)              floored at gamma_floor
    u_i   = -[(Lambda H)^-1 mu asinh(m + w|s|) sign(s) Gamma^-1 + f(x_i) - psi_dot]   eq:usm

(Lambda H)^-1 acts on the stacked vector r = mu asinh(...) sign(s) / Gamma of
all agents. Three forms:
- "centralised": v = (Lambda H)^-1 r exactly (needs every agent's r: batch only);
- "local":       v_i = r_i / (Lambda (d_i + b_i)), the diagonal of H alone;
- "distributed": agent i solves (d_i + b_i) v_i - sum_j a_ij v_j = r_i / Lambda
                 with its in-neighbours' last published v_j (one Jacobi sweep per
                 tick; exact after depth-many ticks on a DAG).
The command is then saturated to max_speed, keeping its direction.

Saturation. Scaling each agent's command on its own (gains.saturation =
"command") changes the ratios between agents' commands, so H u is no longer
-r / Lambda: the decoupling that (Lambda H)^-1 buys is lost exactly when errors
are large, and on a directed cycle the errors can then grow instead of shrink
(the benchmark's default-039: followers fly off at max_speed). With saturation =
"switching" the switching term is bounded instead, per axis, |r_i| <= r_max
(``switching_limit``), with r_max small enough that v = (Lambda H)^-1 r never
exceeds SPEED_SHARE * max_speed: no command is scaled (the final limit remains as
a guard), e_dot = -v + d and eps_dot = -r_sat / Lambda + H d keep the decoupled
form, and each s_i still moves toward zero as long as the bounded reaching rate
beats the disturbance; this is a saturated reaching law (a bounded switching
gain, as in bounded-input sliding-mode designs), not a scaled command. With
the distributed Jacobi sweep the bound holds at every tick from v = 0 (the
iterates of a nonsingular M-matrix rise monotonically to the fixed point).
With saturation = "common" (batch simulator only) r is clipped at ``common_cap``
and every agent's v is scaled by one factor (``common_scale``): H (k v) = k r /
Lambda keeps the decoupling exactly, at the price of slowing everyone while any
one command would saturate (docs/benchmarks.md, issue 11).
With saturation = "guarded" each command is scaled on its own, as with "command",
and one more rule bounds the tracking error of a saturated agent: if its scaled
command would carry it farther from its own reference while it is already more
than ``guard_radius_m`` from it (a . e_i > 0, a = u + f - psi_dot the tracking
velocity under the drift model, |e_i| > R), the agent flies straight home at
max_speed instead (``guard_outward``). The runaway of per-agent scaling on a
directed cycle is every agent flying at max_speed away from a fixed reference;
under the rule no saturated agent's |e_i| grows past max(R, its value when the
rule first applies), so that state cannot persist. Inside R, and whenever the
command is not scaled, the paper's command is kept exactly: there the coupling
legitimately moves an agent away from its own reference to keep with its
neighbours (with R = 0 the rule fights that coupling: agents stall at the guard,
docs/benchmarks.md). It needs only the agent's own e_i and command, so it flies
over processes unchanged. It is a bounded-error safety rule in the spirit of the
invariant-region arguments for bounded consensus laws (Lin, Francis and
Maggiore, SIAM J. Control Optim. 46(1), 2007), not a proof that the saturated
sliding mode converges: the benchmark measures that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from swarm.core import agent_law
from swarm.core.config import GainsConfig
from swarm.core.dynamics import limit_norm
from swarm.core.graph import Graph


@dataclass(frozen=True)
class ControlOutput:
    """Command and diagnostics; every array is (N, 2) except `saturated` (N,)."""

    u: np.ndarray
    eps: np.ndarray
    s: np.ndarray
    gamma: np.ndarray
    jacobi_term: np.ndarray
    saturated: np.ndarray


def sliding_surface(eps: np.ndarray, gains: GainsConfig) -> np.ndarray:
    """s = lambda1 tanh(lambda2 eps)."""
    return gains.lambda1 * np.tanh(gains.lambda2 * eps)


def reaching_law(s: np.ndarray, gains: GainsConfig) -> np.ndarray:
    """Desired s_dot = -mu asinh(m + w |s|) sign(s)."""
    return -gains.mu * np.arcsinh(gains.m + gains.w * np.abs(s)) * np.sign(s)


def gamma(eps: np.ndarray, gains: GainsConfig) -> np.ndarray:
    """Gamma = 1 - tanh^2(lambda2 eps), floored at gains.gamma_floor (0 = paper-exact)."""
    g = 1.0 - np.tanh(gains.lambda2 * eps) ** 2
    return np.maximum(g, gains.gamma_floor)


def switching_term(
    eps: np.ndarray, gains: GainsConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """r = mu asinh(m + w|s|) sign(s) / Gamma, with s and Gamma. All (N, 2).

    With gamma_floor = 0 and |eps| of a few metres, Gamma underflows to 0 and r
    is inf (numpy warns); that is the paper-exact behaviour the floor exists for.
    """
    s = sliding_surface(eps, gains)
    g = gamma(eps, gains)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        r = -reaching_law(s, gains) / g
    return r, s, g


#: Share of max_speed the bounded switching term may use; the rest cancels the drift
#: model f and the reference rate.
SPEED_SHARE = 0.8


def switching_limit(graph: Graph, gains: GainsConfig) -> float | None:
    """r_max per axis for gains.saturation = "switching" (None: no bound applies).

    |v_i| per axis <= ||(Lambda H)^-1||_inf r_max (``local``: max 1 / (Lambda h_ii));
    two axes cost sqrt(2) in the norm, so r_max = Lambda SPEED_SHARE max_speed /
    (sqrt(2) ||H^-1||_inf) keeps ||v_i|| <= SPEED_SHARE max_speed for every agent.
    """
    if gains.saturation != "switching" or gains.max_speed is None:
        return None
    lam = gains.lambda1 * gains.lambda2
    if gains.inverse == "local":
        gain = float(np.max(1.0 / graph.h_diagonal))
    else:
        gain = graph.inverse_norm_inf
    return lam * SPEED_SHARE * gains.max_speed / (math.sqrt(2.0) * gain)


class CentralisedInverse:
    """Applies H^-1 with a factorisation computed once (batch simulator only)."""

    # Below this size an explicit inverse and one matmul beat an LU solve per
    # tick (LAPACK call overhead dominates for the paper's 4x4).
    _DENSE_MAX = 256

    def __init__(self, graph: Graph) -> None:
        graph.require_leader_reaches_all()
        if graph.n <= self._DENSE_MAX:
            self._inverse = np.linalg.inv(graph.h_matrix)
            self._lu = None
        else:
            self._inverse = None
            self._lu = scipy.linalg.lu_factor(graph.h_matrix)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """H^-1 rhs for rhs (N, 2)."""
        if self._inverse is not None:
            return self._inverse @ rhs
        return scipy.linalg.lu_solve(self._lu, rhs, check_finite=False)


def swarm_control(
    graph: Graph,
    gains: GainsConfig,
    x: np.ndarray,
    reference: np.ndarray,
    offsets: np.ndarray,
    drift_model: np.ndarray,
    reference_rate: np.ndarray | None = None,
    previous_jacobi: np.ndarray | None = None,
    inverse: CentralisedInverse | None = None,
) -> ControlOutput:
    """Control of all N agents at once (batch simulator).

    x, reference, offsets, drift_model (the controller's f(x, t)), reference_rate
    (psi_dot), previous_jacobi (last published v): (N, 2). For the distributed
    form each agent only uses its in-neighbours' previous_jacobi rows, exactly as
    over the network (see `agent_control`).
    """
    e = x - reference - offsets
    eps = graph.h_operator @ e
    r, s, g = switching_term(eps, gains)
    r = _finite(r)
    r_max = switching_limit(graph, gains)
    if r_max is not None:
        r = np.clip(r, -r_max, r_max)
    lam = gains.lambda1 * gains.lambda2
    if gains.saturation == "common" and gains.max_speed is not None:
        cap = common_cap(gains)
        r = np.clip(r, -cap, cap)
    diag = graph.h_diagonal[:, None]
    if gains.inverse == "centralised":
        inv = inverse or CentralisedInverse(graph)
        v = inv.solve(r / lam)
    elif gains.inverse == "local":
        v = r / (lam * diag)
    else:
        prev = np.zeros_like(r) if previous_jacobi is None else previous_jacobi
        v = prev
        for _ in range(gains.jacobi_sweeps):
            v = (r / lam + graph.adjacency_operator @ v) / diag
    return _finish(gains, v, drift_model, reference_rate, eps, s, g, e)


def agent_control(
    gains: GainsConfig,
    h_ii: float,
    own_error: np.ndarray,
    neighbour_weights: np.ndarray,
    neighbour_errors: np.ndarray,
    neighbour_jacobi: np.ndarray,
    drift_model: np.ndarray,
    reference_rate: np.ndarray | None = None,
    switching_max: float | None = None,
) -> ControlOutput:
    """Control of one agent from its own and its in-neighbours' published terms.

    own_error e_i: (2,); neighbour_weights a_ij: (K,); neighbour_errors e_j and
    neighbour_jacobi v_j: (K, 2); drift_model f(x_i, t): (2,). The "centralised"
    form is not available to a single agent; "local" ignores neighbour_jacobi.
    switching_max: r_max of ``switching_limit`` for the swarm's graph (None: unbounded).
    Returns a ControlOutput whose arrays are (1, 2).

    The same equations as `swarm_control`, in Python floats (``swarm.core.agent_law``,
    which the agent's tick calls directly): one agent's two axes are too few for numpy
    to pay. gains.saturation = "common" raises ValueError (it needs every agent).
    """
    w = [float(a) for a in (neighbour_weights.reshape(-1).tolist()
                            if isinstance(neighbour_weights, np.ndarray) else neighbour_weights)]
    ne, nv = _pairs(neighbour_errors), _pairs(neighbour_jacobi)
    e, f = _pair(own_error), _pair(drift_model)
    if len(ne) != len(w) or len(nv) != len(w):
        raise ValueError(f"agent_control: {len(w)} weights, {len(ne)} errors, "
                         f"{len(nv)} Jacobi terms")
    rate = None if reference_rate is None else _pair(np.asarray(reference_rate, float))
    ax = ay = bx = by = 0.0
    for wj, ej, vj in zip(w, ne, nv, strict=True):
        ax += wj * ej[0]
        ay += wj * ej[1]
        bx += wj * vj[0]
        by += wj * vj[1]
    law = agent_law.AgentLaw(gains, switching_max=switching_max)
    c = agent_law.sliding(law, float(h_ii), e[0], e[1], ax, ay, bx, by, f[0], f[1], rate)
    rows = np.array([[c.ux, c.uy], [c.eps_x, c.eps_y], [c.s_x, c.s_y],
                     [c.gamma_x, c.gamma_y], [c.v_x, c.v_y]])  # one array; outputs its rows
    return ControlOutput(u=rows[0:1], eps=rows[1:2], s=rows[2:3], gamma=rows[3:4],
                         jacobi_term=rows[4:5], saturated=np.array([c.limited]))


def _pair(x: Any) -> list[float]:
    """A (2,) vector as two Python floats (array, list or tuple)."""
    if isinstance(x, np.ndarray):
        return x.astype(float, copy=False).reshape(2).tolist()
    a, b = x
    return [float(a), float(b)]


def _pairs(rows: Any) -> list[list[float]]:
    """(K, 2) rows (array, or a sequence of pairs) as lists of two Python floats."""
    if isinstance(rows, np.ndarray):
        return rows.astype(float, copy=False).reshape(-1, 2).tolist()
    return [_pair(r) for r in rows]


def _finite(r: np.ndarray) -> np.ndarray:
    """Clamp an overflowed switching term to +-1e150: still astronomically large
    (the paper-exact agents still fly off without a speed bound) but finite, so
    the (Lambda H)^-1 solve keeps the direction and saturation can use it."""
    return np.nan_to_num(r, nan=0.0, posinf=_HUGE, neginf=-_HUGE)


_HUGE = 1e150


def common_cap(gains: GainsConfig) -> float:
    """|r_i| per axis for saturation = "common": Lambda max_speed / sqrt(2), what an
    agent on its own (h_ii = 1) turns into max_speed. Without it r ~ 1 / Gamma grows
    exponentially with |eps|, and one agent's huge term would shrink everyone's
    common factor to a crawl; clipping r keeps each eps_i's sign law."""
    return gains.lambda1 * gains.lambda2 * gains.max_speed / math.sqrt(2.0)


def common_scale(v: np.ndarray, rest: np.ndarray, max_speed: float) -> float:
    """The largest k in [0, 1] with ||-(k v_i + rest_i)|| <= max_speed for every agent.

    v, rest: (N, 2). One k for the whole swarm keeps H (k v) = k r / Lambda, so the
    decoupling holds and only the time scale of the reaching phase changes. An agent
    whose rest alone exceeds max_speed gives 0 (the final norm limit then applies).
    """
    vnorm = np.linalg.norm(v, axis=-1)
    moving = vnorm > 1e-300
    if not moving.any():
        return 1.0
    unit = v[moving] / vnorm[moving, None]
    c = rest[moving]
    along = np.einsum("ij,ij->i", c, unit)
    spare = along * along - (np.einsum("ij,ij->i", c, c) - max_speed * max_speed)
    # ||t unit + c|| = max_speed at t = -along + sqrt(spare), the root >= 0 when the
    # rest fits; a rest that does not fit leaves no room.
    fits = np.einsum("ij,ij->i", c, c) <= max_speed * max_speed
    t = np.where(fits, -along + np.sqrt(np.maximum(spare, 0.0)), 0.0)
    return float(min(1.0, np.min(t / vnorm[moving])))


def guard_outward(u: np.ndarray, rest: np.ndarray, error: np.ndarray,
                  scaled: np.ndarray, max_speed: float, radius: float) -> np.ndarray:
    """Commands of saturation = "guarded": a scaled command that would carry its agent
    farther from its own reference, beyond `radius`, is replaced by one straight home.

    u: (N, 2) commands already limited to max_speed; rest: (N, 2) f - psi_dot, so the
    tracking velocity under the drift model is a = u + rest; error: (N, 2) e_i, m;
    scaled: (N,) bool, the rows the limit changed; radius: m. A row that was scaled,
    has |e_i| > radius and a . e_i > 0 becomes -(max_speed e_i / |e_i| + rest), limited
    to max_speed (toward the reference, the drift still cancelled). Others are
    returned unchanged.
    """
    norm = np.linalg.norm(error, axis=-1)
    outward = np.einsum("ij,ij->i", u + rest, error)
    cut = scaled & (norm > radius) & (outward > 0.0)
    if not cut.any():
        return u
    guarded = u.copy()
    unit = error[cut] / norm[cut, None]
    guarded[cut] = limit_norm(-max_speed * unit - rest[cut], max_speed)
    return guarded


def _finish(gains, v, drift_model, reference_rate, eps, s, g, e) -> ControlOutput:
    rest = drift_model if reference_rate is None else drift_model - reference_rate
    if gains.saturation == "common" and gains.max_speed is not None:
        v_used = common_scale(v, rest, gains.max_speed) * v
    else:
        v_used = v
    u = -(v_used + rest)
    if gains.max_speed is not None:
        saturated = np.linalg.norm(u, axis=-1) > gains.max_speed * (1 + 1e-12)
        u = limit_norm(u, gains.max_speed)
        if gains.saturation == "guarded":
            u = guard_outward(u, rest, e, saturated, gains.max_speed, gains.guard_radius_m)
    else:
        saturated = np.zeros(u.shape[0], dtype=bool)
    return ControlOutput(u=u, eps=eps, s=s, gamma=g, jacobi_term=v, saturated=saturated)


__all__ = [
    "SPEED_SHARE",
    "CentralisedInverse",
    "ControlOutput",
    "agent_control",
    "common_cap",
    "common_scale",
    "gamma",
    "guard_outward",
    "reaching_law",
    "sliding_surface",
    "swarm_control",
    "switching_limit",
    "switching_term",
]
