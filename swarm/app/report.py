"""What a person reads at the end of a run: the summary, named as in summary.json."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from swarm.core.metrics import ESTIMATE_WITHIN_M


def _time(v: float | None) -> str:
    return "never" if v is None else f"{v:.2f} s"


def _settled(summary: dict) -> str:
    if "settled" not in summary:
        return "unknown"
    stayed = summary["stayed_within_radius_s"]
    window = summary["settle_window_s"]
    if summary["settled"]:
        return f"yes: all within the radius for the last {stayed:.1f} s (window {window:g} s)"
    if stayed is not None:
        return f"no: all within the radius only for the last {stayed:.1f} s (< {window:g} s)"
    return "no: not all agents within the radius at the end"


def _landed(summary: dict) -> str:
    """How the vehicles ended: every one landed and disarmed, or which did not."""
    landed = summary["vehicles_landed_and_disarmed"]
    if summary.get("on_end") == "hold":
        return "holding in the air (--on-end hold)"
    not_down = sorted((int(i) for i, ok in landed.items() if not ok))
    failed = summary.get("flights_failed") or {}
    if not not_down:
        return f"every vehicle ({len(landed)}) landed and disarmed"
    why = "; ".join(f"{i}: {failed[str(i)]}" for i in not_down if str(i) in failed)
    return (f"not landed and disarmed: {not_down} of {len(landed)}"
            + (f" ({why})" if why else ""))


def _estimate(summary: dict) -> str:
    """The swarm's declared source estimate at the end: where, its error and credible
    radius, and since when its error stayed within metrics.ESTIMATE_WITHIN_M."""
    point = summary["source_estimate"]
    if point is None:
        return "none: no agent declared one"
    covers = "covers the source" if summary["estimate_covers"] else "misses the source"
    settled = summary["estimate_time_s"]
    within = (f"never stayed within {ESTIMATE_WITHIN_M:g} m" if settled is None
              else f"within {ESTIMATE_WITHIN_M:g} m from {settled:.2f} s to the end")
    return (f"[{point[0]:.2f}, {point[1]:.2f}] m: error {summary['estimate_error_m']:.2f} m, "
            f"credible radius {summary['credible_radius_m']:.2f} m ({covers}); {within}")


def summary_lines(summary: dict, out: Path, figures: bool) -> list[str]:
    """Lines for a run directory's summary (swarm.app.rundir.summary_of's keys)."""
    wrote = "summary.json, timeseries.npz/.csv" + (", figures" if figures else "")
    dists = ", ".join(f"{d:.2f}" for d in summary["final_distance_to_source_m"][:8])
    more = " ..." if len(summary["final_distance_to_source_m"]) > 8 else ""
    within = summary["time_to_within_s"].get("0.01")
    radius = summary["success_radius_m"]
    return [
        f"wrote {out}/ ({wrote})",
        f"  final_tracking_error_m          {summary['final_tracking_error_m']:.3g} "
        f"(steady rms {summary['steady_tracking_error_rms_m']:.3g})",
        f"  final_consensus_spread_m        {summary['final_consensus_spread_m']:.3g}",
        f"  time_to_consensus_s             {_time(summary['time_to_consensus_s'])} "
        f"(theta = {summary['theta_m']:g} m); within 0.01 m: {_time(within)}",
        f"  final_distance_to_source_m      [{dists}{more}]",
        f"  first_time_all_within_radius_s  {_time(summary['first_time_all_within_radius_s'])} "
        f"(all agents first within {radius:g} m of the source)",
        f"  time_to_locate_s                {_time(summary['time_to_locate_s'])} "
        f"(all within {radius:g} m from then to the end)",
        f"  settled                         {_settled(summary)}",
        *([f"  source_estimate                 {_estimate(summary)}"]
          if "source_estimate" in summary else []),
        *([f"  vehicles at the end             {_landed(summary)}"]
          if "vehicles_landed_and_disarmed" in summary else []),
        *(["  failed agents                   " + ", ".join(
            f"{i} at {t:.1f} s" for i, t in summary["failed_at_s"].items())
            + f" (figures above: survivors {summary['survivors']})"]
          if summary.get("failed_at_s") else []),
        *([f"  recording                       {summary['recording']}"]
          if summary.get("recording") else []),
        *([f"  clocks                          {summary['clock']}"]
          if summary.get("clock") else []),
    ]


def progress_bar(total: float, desc: str, **options: Any) -> tqdm:
    """A tqdm bar on stderr that also shows in a log file (updated every 5 s there)."""
    tty = sys.stderr.isatty()
    return tqdm(total=total, desc=desc, file=sys.stderr, disable=False,
                mininterval=0.1 if tty else 5.0, **options)


def print_summary(summary: dict, out: Path, figures: bool = True) -> None:
    print("\n".join(summary_lines(summary, out, figures)), flush=True)


__all__ = ["print_summary", "progress_bar", "summary_lines"]
