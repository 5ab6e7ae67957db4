"""Test helpers for the simulated vehicle's model (not a test module)."""

from __future__ import annotations


def airborne(model, altitude: float = 5.0) -> None:
    """Put the vehicle in the air at altitude m, as if it had taken off (take-off and
    landing are tested in test_vehicle_flight; the tests that use this are about flight
    aloft)."""
    model.z = -altitude
    model.touchdown_t = float("nan")
    model.landed = False
    model._took_off = True
