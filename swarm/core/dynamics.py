"""Agent dynamics x_dot = f(x, t) + u + disturbance (paper eq:dynamics), 2-D.

The time-only terms (forcing cos(2 pi nu t) and the chirp disturbance
0.3 sin(pi^2 t^2)) are integrated exactly over each step (the chirp through
Fresnel integrals), so a step that cannot resolve the chirp's growing
frequency 2 pi^2 t still moves the vehicle by the right amount. The
state-dependent term 0.1 sin(x) is integrated by explicit Euler.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import fresnel

from swarm.core.config import DynamicsConfig

_SQRT_2PI = math.sqrt(2.0 * math.pi)


def drift(params: DynamicsConfig, x: np.ndarray, t: float) -> np.ndarray:
    """Paper's f(x, t) = 0.1 sin(x) + cos(2 pi t), elementwise; x: (N, 2) m -> (N, 2) m/s."""
    if params.drift == "zero":
        return np.zeros_like(x)
    forcing = params.forcing_amplitude * math.cos(2.0 * math.pi * params.forcing_frequency_hz * t)
    return params.drift_gain * np.sin(x) + forcing


def controller_drift(params: DynamicsConfig, x: np.ndarray, t: float) -> np.ndarray:
    """The controller's model of f: exact, or zero (robustness test)."""
    if params.controller_drift == "zero":
        return np.zeros_like(x)
    return drift(params, x, t)


def controller_drift_one(params: DynamicsConfig, north: float, east: float,
                         t: float) -> tuple[float, float]:
    """`controller_drift` for one agent at (north, east) m, in Python floats (m/s): one
    agent's two axes are too few for numpy to pay, in a process that wakes per tick."""
    if params.controller_drift == "zero" or params.drift == "zero":
        return 0.0, 0.0
    forcing = params.forcing_amplitude * math.cos(2.0 * math.pi * params.forcing_frequency_hz * t)
    return (params.drift_gain * math.sin(north) + forcing,
            params.drift_gain * math.sin(east) + forcing)


def disturbance(params: DynamicsConfig, t: float) -> float:
    """Paper's disturbance varsigma(t) = 0.3 sin(pi^2 t^2), m/s, same on both axes."""
    if params.disturbance == "zero":
        return 0.0
    return params.disturbance_amplitude * math.sin(math.pi**2 * t * t)


def _chirp_integral(t0: float, t1: float) -> float:
    """Integral of sin(pi^2 t^2) dt from t0 to t1 (Fresnel S with u = t sqrt(2 pi))."""
    s1, _ = fresnel(t1 * _SQRT_2PI)
    s0, _ = fresnel(t0 * _SQRT_2PI)
    return float(s1 - s0) / _SQRT_2PI


def time_terms_increment(params: DynamicsConfig, t0: float, dt: float) -> float:
    """Exact integral over [t0, t0+dt] of the forcing plus the disturbance, metres."""
    inc = 0.0
    if params.drift == "paper" and params.forcing_amplitude != 0.0:
        om = 2.0 * math.pi * params.forcing_frequency_hz
        inc += params.forcing_amplitude * (math.sin(om * (t0 + dt)) - math.sin(om * t0)) / om
    if params.disturbance == "paper" and params.disturbance_amplitude != 0.0:
        inc += params.disturbance_amplitude * _chirp_integral(t0, t0 + dt)
    return inc


def time_terms_increments(params: DynamicsConfig, t0: float, dt: float, steps: int) -> np.ndarray:
    """`time_terms_increment` for `steps` consecutive steps from t0, vectorised: (steps,) m.

    One Fresnel evaluation per step boundary instead of two per step: the
    vehicles of one process share their clock, so this is paid once for all.
    """
    edges = t0 + dt * np.arange(steps + 1)
    inc = np.zeros(steps)
    if params.drift == "paper" and params.forcing_amplitude != 0.0:
        om = 2.0 * math.pi * params.forcing_frequency_hz
        inc += params.forcing_amplitude * np.diff(np.sin(om * edges)) / om
    if params.disturbance == "paper" and params.disturbance_amplitude != 0.0:
        s, _ = fresnel(edges * _SQRT_2PI)
        inc += params.disturbance_amplitude * np.diff(s) / _SQRT_2PI
    return inc


def limit_norm(v: np.ndarray, max_norm: float | np.ndarray | None) -> np.ndarray:
    """Scale rows of v (N, 2) down to at most max_norm, keeping each row's direction.

    max_norm: a scalar, or (N, 1) per row (np.inf = no limit on that row)."""
    if max_norm is None:
        return v
    norms = np.linalg.norm(v, axis=-1, keepdims=True)
    scale = np.minimum(1.0, max_norm / np.maximum(norms, 1e-300))
    return v * scale


def actuate(
    params: DynamicsConfig, v: np.ndarray, u_cmd: np.ndarray, dt: float,
    max_accel: np.ndarray | None = None,
) -> np.ndarray:
    """Vehicle velocity after dt given command u_cmd: first-order lag, accel and speed limits.

    v, u_cmd: (N, 2) m/s. With no lag and no limits the vehicle follows u_cmd exactly.
    max_accel: (N, 1) m/s^2 per row (np.inf = none), in place of params.vehicle_max_accel.
    """
    target = limit_norm(u_cmd, params.vehicle_max_speed)
    if params.velocity_lag_s > 0.0:
        alpha = 1.0 - math.exp(-dt / params.velocity_lag_s)
        dv = alpha * (target - v)
    else:
        dv = target - v
    if max_accel is not None:
        dv = limit_norm(dv, max_accel * dt)
    elif params.vehicle_max_accel is not None:
        dv = limit_norm(dv, params.vehicle_max_accel * dt)
    return v + dv


def step(
    params: DynamicsConfig, x: np.ndarray, v: np.ndarray, u_cmd: np.ndarray, t: float, dt: float,
    *, max_accel: np.ndarray | None = None, time_increment: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One physics step. x, v, u_cmd: (N, 2). Returns (x_next, v_next).

    max_accel: per-row acceleration limits (see `actuate`); time_increment: the
    step's `time_terms_increment`, when the caller has it already (m)."""
    v_next = actuate(params, v, u_cmd, dt, max_accel)
    state_drift = params.drift_gain * np.sin(x) if params.drift == "paper" else 0.0
    if time_increment is None:
        time_increment = time_terms_increment(params, t, dt)
    x_next = x + dt * (state_drift + v_next) + time_increment
    return x_next, v_next


__all__ = [
    "actuate",
    "controller_drift",
    "controller_drift_one",
    "disturbance",
    "drift",
    "limit_norm",
    "step",
    "time_terms_increment",
    "time_terms_increments",
]
