"""The top-down picture of an evaluation course (matplotlib): heights, starts, goals, paths.

``mjx_parkour.render`` writes it beside its videos (``png=``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from envs import terrain


def robot_colors(num_robots: int) -> np.ndarray:
    """[R, 4] RGBA per robot (matplotlib's tab10, repeating)."""
    from matplotlib import colormaps

    return np.asarray([colormaps["tab10"](r % 10) for r in range(num_robots)], np.float32)


def broken_paths(xy: np.ndarray) -> np.ndarray:
    """[T, R, 2] -> a copy with NaN at each step after a reset (a jump > 0.5 m): lines break."""
    xy = np.array(xy, np.float64)
    jump = np.linalg.norm(np.diff(xy, axis=0), axis=-1) > 0.5
    xy[1:][jump] = np.nan
    return xy


def course_png(
    tiles: terrain.TerrainGrid,
    start_xy: np.ndarray,
    goal_xy: np.ndarray,
    path: str | Path,
    *,
    trajectories_xy: np.ndarray | None = None,
    time_to_goal_s: np.ndarray | None = None,
    goal_radius_m: float = 0.0,
    dpi: int = 150,
) -> None:
    """Top-down picture of the course with starts, goals and trajectories.

    Args:
        tiles: the course grid (heights, and the rock fields' extents if any).
        start_xy, goal_xy: [R, 2] lane starts and final goals.
        path: output PNG.
        trajectories_xy: [T, R, 2] base positions; lines break where a robot was reset.
        time_to_goal_s: [R], inf where not reached (legend text).
        goal_radius_m: drawn around each goal when > 0.
        dpi: resolution.
    """
    from matplotlib import patches
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cfg = tiles.cfg
    nx, ny = tiles.heights_m.shape
    h, border = cfg.horizontal_scale_m, cfg.border_m
    rows, cols = tiles.origins.shape[:2]
    x1, y1 = rows * cfg.tile_length_m, cols * cfg.tile_width_m
    extent = (-border, (nx - 1) * h - border, -border, (ny - 1) * h - border)
    fig = Figure(figsize=(10.0, max(2.5, 10.0 * y1 / x1) + 0.8))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    image = ax.imshow(tiles.heights_m.T, origin="lower", extent=extent, cmap="terrain")
    fig.colorbar(image, ax=ax, label="height [m]", fraction=0.03)
    if tiles.field_extent_m is not None:
        for fx0, fx1, fy0, fy1 in tiles.field_extent_m.reshape(-1, 4):
            ax.add_patch(
                patches.Rectangle(
                    (fx0, fy0), fx1 - fx0, fy1 - fy0, fill=False, ec="k", ls="--", lw=0.8
                )
            )
    colors = robot_colors(len(start_xy))
    for r, (start, goal) in enumerate(zip(start_xy, goal_xy, strict=True)):
        label = None
        if time_to_goal_s is not None and len(start_xy) <= 10:
            t = time_to_goal_s[r]
            label = f"robot {r}: " + (f"goal in {t:.1f} s" if np.isfinite(t) else "no goal")
        if trajectories_xy is not None:
            line = broken_paths(trajectories_xy[:, r])
            ax.plot(line[:, 0], line[:, 1], "-", color=colors[r], lw=1.0, label=label)
        ax.plot(*start, "o", color=colors[r], ms=4, mec="k", mew=0.5)
        ax.plot(*goal, "*", color=colors[r], ms=9, mec="k", mew=0.5)
        if goal_radius_m > 0:
            ax.add_patch(patches.Circle(goal, goal_radius_m, fill=False, ec=colors[r], lw=0.8))
    ax.set_xlim(-0.5, x1 + 0.5)
    ax.set_ylim(-0.5, y1 + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]  (o start, * goal, dashed: rock field)")
    ax.set_ylabel("y [m]")
    if ax.get_legend_handles_labels()[1]:
        ax.legend(loc="upper left", fontsize=6, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
