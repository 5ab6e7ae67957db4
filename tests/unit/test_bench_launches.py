"""`swarm bench launch`'s figures from launch summaries (pure parts)."""

from __future__ import annotations

import pytest

from swarm.bench.launches import build_parser, launch_row, settle_report


def _summary(stayed, error=0.2, covers=True):
    return {"located": stayed is not None, "stayed_within_radius_s": stayed,
            "time_to_locate_s": None if stayed is None else 180.0 - stayed,
            "estimate_error_m": error, "credible_radius_m": 0.4, "estimate_covers": covers,
            "estimate_time_s": 40.0}


def test_a_launch_settles_only_with_the_whole_window_within_the_radius():
    assert launch_row(0, _summary(61.0), 0, 90.0, 60.0)["settled"] is True
    assert launch_row(0, _summary(59.9), 0, 90.0, 60.0)["settled"] is False
    assert launch_row(0, _summary(None), 0, 90.0, 60.0)["settled"] is False
    # A launch that wrote no summary counts, as not settled.
    row = launch_row(3, None, 1, 5.0, 60.0)
    assert row["settled"] is False and row["exit"] == 1 and row["estimate_error_m"] is None


def test_the_settle_rate_has_its_interval_and_the_estimate_figures():
    rows = [launch_row(k, _summary(100.0, error=0.1 * (k + 1)), 0, 90.0, 60.0)
            for k in range(4)]
    rows.append(launch_row(4, _summary(20.0, error=3.0, covers=False), 0, 90.0, 60.0))
    report = settle_report(rows, 60.0)
    assert report["settled"] == 4 and report["launches"] == 5
    assert report["settle_rate"] == pytest.approx(0.8)
    lo, hi = report["settle_ci95"]
    assert lo < 0.8 < hi
    assert report["estimate_error_median_m"] == pytest.approx(0.3)
    assert report["estimate_error_max_m"] == pytest.approx(3.0)
    assert report["estimate_coverage"] == pytest.approx(0.8)


def test_the_defaults_are_the_main_jobs():
    ns = build_parser().parse_args([])
    assert ns.scenario is None and ns.time_scale == 2.0 and ns.window == 60.0
    assert ns.repeat == 5
