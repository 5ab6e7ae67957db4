"""One agent's control law, per tick, in Python floats (paper section IV-C, eq:usm).

The same equations as ``controller.swarm_control`` (see ``swarm.core.controller`` for
the law, its three forms of (Lambda H)^-1 and the saturation rules), written for one
agent's row: its own tracking error e_i, the weighted sums of its fresh in-neighbours'
published e_j and v_j, and the controller's drift model f(x_i, t). An agent process
wakes for every tick with its caches cold; two axes are far too few for numpy to pay
for its call overhead, and each module a tick touches costs tens of microseconds
there, so this module has the whole law, the drift model and the waypoint follower,
in floats, and nothing else on the tick path. The batch simulator stays numpy and
vectorised; tests/unit/test_agent_law_properties.py holds the two equal.

Forms available to one agent: "local" (v_i = r_i / (Lambda h_ii)) and "distributed"
(one Jacobi sweep on the in-neighbours' last published v_j); "centralised" needs every
agent's term and "common" saturation every agent's command, so neither flies here.

Units: positions and errors m, velocities m/s, t sim s. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from swarm.core.config import DynamicsConfig, GainsConfig

#: A switching term that overflowed (Gamma underflowed to 0 with gamma_floor = 0) is
#: clamped here, as ``controller._finite`` does for the batch: still huge, but finite.
_HUGE = 1e150
_INF = math.inf


class AgentLaw:
    """The constants of one agent's law, taken once from the configs as floats.

    gains: the agent's GainsConfig (inverse "local", else the one-sweep "distributed"
    form, which is what "centralised" becomes for one agent: exact after the graph's
    depth in ticks); dynamics: the scenario's DynamicsConfig (the controller's drift
    model f; None: f = 0); switching_max: r_max per axis of
    ``controller.switching_limit`` (None: unbounded); follower_gain: 1/s, k of the
    waypoint follower k (w - x). Raises ValueError for gains.saturation = "common",
    which needs every agent's command at once.
    """

    __slots__ = ("lambda1", "lambda2", "mu", "m", "w", "gamma_floor", "lam", "local",
                 "switching_max", "max_speed", "saturated_above", "guarded", "guard_radius",
                 "drifts", "drift_gain", "forcing_amplitude", "forcing_omega",
                 "follower_gain")

    def __init__(self, gains: GainsConfig, dynamics: DynamicsConfig | None = None, *,
                 switching_max: float | None = None, follower_gain: float = 1.0) -> None:
        if gains.saturation == "common":
            raise ValueError(
                "AgentLaw: gains.saturation 'common' scales every agent's term by one "
                "factor computed from all of them at once, which one agent cannot (use "
                "'command', 'switching' or 'guarded')")
        self.lambda1 = float(gains.lambda1)
        self.lambda2 = float(gains.lambda2)
        self.mu = float(gains.mu)
        self.m = float(gains.m)
        self.w = float(gains.w)
        self.gamma_floor = float(gains.gamma_floor)
        self.lam = self.lambda1 * self.lambda2
        self.local = gains.inverse == "local"
        self.switching_max = None if switching_max is None else float(switching_max)
        self.max_speed = None if gains.max_speed is None else float(gains.max_speed)
        # What counts as saturated: beyond max_speed by more than rounding.
        self.saturated_above = None if self.max_speed is None else self.max_speed * (1 + 1e-12)
        self.guarded = gains.saturation == "guarded"
        self.guard_radius = float(gains.guard_radius_m)
        self.drifts = (dynamics is not None and dynamics.controller_drift != "zero"
                       and dynamics.drift != "zero")
        self.drift_gain = 0.0 if dynamics is None else float(dynamics.drift_gain)
        self.forcing_amplitude = 0.0 if dynamics is None else float(dynamics.forcing_amplitude)
        self.forcing_omega = (0.0 if dynamics is None
                              else 2.0 * math.pi * float(dynamics.forcing_frequency_hz))
        self.follower_gain = float(follower_gain)

    def drift(self, north: float, east: float, t: float) -> tuple[float, float]:
        """The controller's model f(x_i, t) = drift_gain sin(x) + A cos(2 pi nu t), m/s
        (``dynamics.controller_drift`` for one agent at (north, east) m, sim s t)."""
        if not self.drifts:
            return 0.0, 0.0
        forcing = self.forcing_amplitude * math.cos(self.forcing_omega * t)
        return (self.drift_gain * math.sin(north) + forcing,
                self.drift_gain * math.sin(east) + forcing)


class Command:
    """One agent's command and its diagnostics, per axis (north _x, east _y), floats.

    ux, uy: m/s, the velocity command; eps_*: the topological error eps_i; s_*: the
    sliding surface s_i; gamma_*: Gamma; v_*: the Jacobi term v_i this agent publishes;
    limited: the command was scaled down to max_speed. The properties ``u``, ``eps``,
    ``s``, ``gamma``, ``jacobi_term`` (1, 2) and ``saturated`` (1,) give the same as
    ``controller.ControlOutput``'s rows, built on demand (numpy) for callers that index
    them; the tick reads the floats.
    """

    __slots__ = ("ux", "uy", "eps_x", "eps_y", "s_x", "s_y", "gamma_x", "gamma_y",
                 "v_x", "v_y", "limited")

    def __init__(self, ux: float, uy: float, eps_x: float, eps_y: float, s_x: float,
                 s_y: float, gamma_x: float, gamma_y: float, v_x: float, v_y: float,
                 limited: bool) -> None:
        self.ux, self.uy = ux, uy
        self.eps_x, self.eps_y = eps_x, eps_y
        self.s_x, self.s_y = s_x, s_y
        self.gamma_x, self.gamma_y = gamma_x, gamma_y
        self.v_x, self.v_y = v_x, v_y
        self.limited = limited

    def __repr__(self) -> str:
        return (f"Command(u=({self.ux!r}, {self.uy!r}), eps=({self.eps_x!r}, "
                f"{self.eps_y!r}), v=({self.v_x!r}, {self.v_y!r}), limited={self.limited})")

    @property
    def velocity(self) -> tuple[float, float]:
        """(ux, uy), m/s."""
        return self.ux, self.uy

    @property
    def u(self) -> Any:
        return _row(self.ux, self.uy)

    @property
    def eps(self) -> Any:
        return _row(self.eps_x, self.eps_y)

    @property
    def s(self) -> Any:
        return _row(self.s_x, self.s_y)

    @property
    def gamma(self) -> Any:
        return _row(self.gamma_x, self.gamma_y)

    @property
    def jacobi_term(self) -> Any:
        return _row(self.v_x, self.v_y)

    @property
    def saturated(self) -> Any:
        import numpy as np

        return np.array([self.limited])


def _row(a: float, b: float) -> Any:
    """A (1, 2) float array of a and b."""
    import numpy as np

    return np.array([[a, b]])


def _switching(law: AgentLaw, eps: float) -> tuple[float, float, float]:
    """(s, Gamma, r) on one axis: s = lambda1 tanh(lambda2 eps), Gamma = 1 - tanh^2
    floored, r = mu asinh(m + w |s|) sign(s) / Gamma clamped finite (and to r_max)."""
    th = math.tanh(law.lambda2 * eps)
    s = law.lambda1 * th
    g = 1.0 - th * th
    if g < law.gamma_floor:
        g = law.gamma_floor
    sign = (s > 0.0) - (s < 0.0)
    push = law.mu * math.asinh(law.m + law.w * abs(s)) * sign  # minus the reaching law
    if g != 0.0:
        r = push / g
    else:  # Gamma underflowed (gamma_floor = 0): what numpy's division gives
        r = math.copysign(_INF, push) if push else 0.0
    if r != r:  # a NaN error (never a finite one) commands nothing on this axis
        r = 0.0
    elif r > _HUGE:
        r = _HUGE
    elif r < -_HUGE:
        r = -_HUGE
    r_max = law.switching_max
    if r_max is not None:
        if r > r_max:
            r = r_max
        elif r < -r_max:
            r = -r_max
    return s, g, r


def sliding(law: AgentLaw, h_ii: float, ex: float, ey: float, ax: float, ay: float,
            bx: float, by: float, fx: float, fy: float,
            rate: tuple[float, float] | None = None) -> Command:
    """The sliding-mode command of one agent (eq:usm), one Jacobi sweep.

    h_ii = d_i + b_i; (ex, ey) = e_i, m; (ax, ay) = sum_j a_ij e_j and (bx, by) = sum_j
    a_ij v_j over its fresh in-neighbours (m, m/s; a missing neighbour adds nothing: on
    target); (fx, fy) = f(x_i, t), m/s; rate: psi_dot, m/s (None: a fixed reference).
    """
    lam = law.lam
    eps_x = h_ii * ex - ax
    eps_y = h_ii * ey - ay
    s_x, g_x, r_x = _switching(law, eps_x)
    s_y, g_y, r_y = _switching(law, eps_y)
    if law.local:
        v_x = r_x / (lam * h_ii)
        v_y = r_y / (lam * h_ii)
    else:
        v_x = (r_x / lam + bx) / h_ii
        v_y = (r_y / lam + by) / h_ii
    ux = -(v_x + fx)
    uy = -(v_y + fy)
    if rate is not None:
        ux += rate[0]
        uy += rate[1]
    limited = False
    max_speed = law.max_speed
    if max_speed is not None:
        norm = math.hypot(ux, uy)
        limited = norm > law.saturated_above
        scale = max_speed / (norm if norm > 1e-300 else 1e-300)
        if scale < 1.0:
            ux *= scale
            uy *= scale
        if limited and law.guarded:
            ux, uy = _guard_outward(law, ux, uy, ex, ey, fx, fy, rate)
    return Command(ux, uy, eps_x, eps_y, s_x, s_y, g_x, g_y, v_x, v_y, limited)


def _guard_outward(law: AgentLaw, ux: float, uy: float, ex: float, ey: float, fx: float,
                   fy: float, rate: tuple[float, float] | None) -> tuple[float, float]:
    """``controller.guard_outward`` for one agent whose command was scaled: beyond the
    guard radius, a command carrying it farther from its reference becomes one home."""
    norm_e = math.hypot(ex, ey)
    rx = fx if rate is None else fx - rate[0]
    ry = fy if rate is None else fy - rate[1]
    if norm_e <= law.guard_radius or (ux + rx) * ex + (uy + ry) * ey <= 0.0:
        return ux, uy
    max_speed = law.max_speed
    gx = -max_speed * ex / norm_e - rx
    gy = -max_speed * ey / norm_e - ry
    norm = math.hypot(gx, gy)
    k = max_speed / (norm if norm > 1e-300 else 1e-300)
    if k < 1.0:
        return gx * k, gy * k
    return gx, gy


def follow(law: AgentLaw, px: float, py: float, wx: float, wy: float, cruise: float,
           fx: float, fy: float) -> tuple[float, float]:
    """The waypoint follower's command (``policy.base.follow`` for one agent), m/s: k (w -
    x) capped at cruise (m/s; inf: no cap), less the drift model (fx, fy), then limited
    to max_speed. (px, py) the position, (wx, wy) the waypoint, m."""
    dx = law.follower_gain * (wx - px)
    dy = law.follower_gain * (wy - py)
    norm = math.hypot(dx, dy)
    scale = cruise / (norm if norm > 1e-300 else 1e-300)
    if scale < 1.0:
        dx *= scale
        dy *= scale
    cx, cy = dx - fx, dy - fy
    max_speed = law.max_speed
    if max_speed is not None:
        norm = math.hypot(cx, cy)
        k = max_speed / (norm if norm > 1e-300 else 1e-300)
        if k < 1.0:
            cx *= k
            cy *= k
    return cx, cy


__all__ = ["AgentLaw", "Command", "follow", "sliding"]
