"""Figures of a run as PNG (the paper's figures 2-6). Shell module: writes files."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (backend must be chosen first)
import numpy as np  # noqa: E402

from swarm.sim.simulator import RunResult  # noqa: E402


def _agent_colors(n: int):
    cmap = plt.get_cmap("tab10" if n <= 10 else "viridis")
    return [cmap(i % 10) if n <= 10 else cmap(i / max(1, n - 1)) for i in range(n)]


def _plume_field(result: RunResult, extent):
    """Concentration on a grid from the final filaments (for the background)."""
    from swarm.core import plume

    sc = result.scenario
    if sc.mode != "plume" or result.final_filaments.size == 0:
        return None
    xs = np.linspace(extent[0], extent[1], 160)
    ys = np.linspace(extent[2], extent[3], 160)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    # Rebuild a state from the saved filament centres (ages unknown: use the
    # analytic plume for a smooth, honest time-averaged background instead).
    c = plume.gaussian_plume(pts, sc.plume, sc.wind.speed, np.deg2rad(sc.wind.direction_deg))
    return xs, ys, c.reshape(gx.shape)


def trajectories(result: RunResult, path: Path) -> None:
    """Fig. 2/3: paths in the (east, north) plane over the plume, start o, end x."""
    pos = result.positions
    n = pos.shape[1]
    cols = _agent_colors(n)
    fig, ax = plt.subplots(figsize=(7, 6))
    allpts = np.concatenate([pos.reshape(-1, 2), result.source[None]], axis=0)
    # An agent never heard (a member that did not start) has NaN rows: skip them.
    allpts = allpts[np.isfinite(allpts).all(axis=1)]
    lo, hi = allpts.min(axis=0) - 5, allpts.max(axis=0) + 5
    field = _plume_field(result, (lo[0], hi[0], lo[1], hi[1]))
    if field is not None:
        xs, ys, c = field
        ax.pcolormesh(ys, xs, c, cmap="Greys", shading="auto",
                      vmax=np.percentile(c[c > 0], 99) if np.any(c > 0) else 1.0)
        f = result.final_filaments
        ax.scatter(f[:, 1], f[:, 0], s=1, c="tab:olive", alpha=0.3, label="filaments (end)")
    for i in range(n):
        ax.plot(pos[:, i, 1], pos[:, i, 0], color=cols[i], lw=1.2,
                label=f"agent {i + 1}" if n <= 10 else None)
        ax.plot(pos[0, i, 1], pos[0, i, 0], "o", color=cols[i], mfc="none")
        ax.plot(pos[-1, i, 1], pos[-1, i, 0], "x", color=cols[i])
    label = "source" if result.scenario.mode == "plume" else "reference"
    ax.plot(result.source[1], result.source[0], "*", ms=16, color="red", label=label)
    if result.scenario.mode == "plume":
        circ = plt.Circle((result.source[1], result.source[0]),
                          result.scenario.success_radius_m, color="red", fill=False, ls="--")
        ax.add_patch(circ)
    ax.set_xlim(lo[1], hi[1])
    ax.set_ylim(lo[0], hi[0])
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.set_title(f"{result.scenario.name}: trajectories")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _per_agent(result: RunResult, series: np.ndarray, ylabel: str, title: str, path: Path,
               log: bool = False, from_zero: bool = False) -> None:
    n = series.shape[1]
    cols = _agent_colors(n)
    comps = 1 if series.ndim == 2 else series.shape[2]
    fig, axes = plt.subplots(comps, 1, figsize=(7, 2.6 * comps + 0.6), sharex=True, squeeze=False)
    names = ["north", "east"]
    for c in range(comps):
        ax = axes[c, 0]
        for i in range(n):
            y = series[:, i] if comps == 1 else series[:, i, c]
            ax.plot(result.times, y, color=cols[i], lw=0.9,
                    label=f"agent {i + 1}" if (n <= 10 and c == 0) else None)
        if log:
            ax.set_yscale("log")
        if from_zero:  # a held altitude: metres from the ground, not its micrometre noise
            top = float(np.nanmax(series)) if np.isfinite(series).any() else 1.0
            ax.set_ylim(0.0, max(1.0, 1.2 * top))
        ax.set_ylabel(ylabel if comps == 1 else f"{ylabel} ({names[c]})")
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("time (s)")
    if n <= 10:
        axes[0, 0].legend(fontsize=8, ncol=min(n, 5))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_all(result: RunResult, out_dir: Path) -> list[Path]:
    """Write the five figures (six with the altitude of a run flown by vehicles); returns
    their paths."""
    out_dir = Path(out_dir)
    tracking = np.linalg.norm(result.positions - result.references - result.offsets[None], axis=-1)
    paths = {
        "trajectories.png": None,
        "tracking_error.png": (np.maximum(tracking, 1e-9), "||e_i|| (m)", "Norm of tracking errors",
                               True),
        "control.png": (result.u, "u_i (m/s)", "Control signals", False),
        "sliding_surface.png": (result.s, "s_i", "Sliding manifolds", False),
        "topological_error.png": (result.eps, "eps_i (m)", "Topological errors", False),
    }
    if result.altitude is not None:
        paths["altitude.png"] = (result.altitude, "altitude (m)",
                                 "Altitude above each vehicle's home", False)
    written = []
    for name, spec in paths.items():
        p = out_dir / name
        if spec is None:
            trajectories(result, p)
        else:
            _per_agent(result, spec[0], spec[1], f"{result.scenario.name}: {spec[2]}", p, spec[3],
                       from_zero=name == "altitude.png")
        written.append(p)
    return written


__all__ = ["trajectories", "write_all"]
