"""Plane geometry the search patterns share (pure): unit rows, left turns, sweep legs."""

from __future__ import annotations

import numpy as np


def unit_rows(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """Rows of v (N, 2) scaled to unit length; near-zero rows take fallback (default north)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    fb = np.array([1.0, 0.0]) if fallback is None else fallback
    return np.where(n > 1e-9, v / np.maximum(n, 1e-300), fb)


def left_of(u: np.ndarray) -> np.ndarray:
    """Rows of u (N, 2) rotated by +90 degrees in the (north, east) plane."""
    return np.column_stack([-u[:, 1], u[:, 0]])

def sweep_point(origin, axis, along, leg, side, initial, growth, max_half, shift):
    """End of cast leg `leg` (N,): origin + (+-) half-width * axis + shift * leg * along."""
    half = np.minimum(initial * growth ** leg.astype(float), max_half)
    sign = side * np.where(leg % 2 == 0, 1.0, -1.0)
    return origin + (sign * half)[:, None] * axis + (shift * leg)[:, None] * along


__all__ = ["left_of", "sweep_point", "unit_rows"]
