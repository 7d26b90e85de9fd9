"""Host-side summaries of an evaluation: the result row's aggregates, the Wilson interval, the
per-type table of the training grid, the per-seed and across-seed figures of an N-seed run and
the terminal table, for ``evaluate``'s and ``student_eval``'s rows."""

from __future__ import annotations

import math
from typing import Any

import jax
import numpy as np

from envs import terrain
from mjx_parkour.evaluate.course import Course, Outcome
from mjx_parkour.train import metrics

_Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% for the default z); n = 0 -> (0, 1)."""
    if n == 0:
        return 0.0, 1.0
    p, z2 = successes / n, z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    # Exact ends at 0/n and n/n, where centre -/+ half cancel up to rounding.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


SEED_CI_METHOD = (
    "Student t over the per-seed success rates (n - 1 degrees of freedom, clipped to [0, 1]); "
    "the seeds are the independent units, a seed's robots are not"
)


def summarize(outcome: Outcome, course: Course) -> dict[str, Any]:
    """Host-side aggregates of an Outcome: counts, success rate, Wilson 95% interval, means.

    The outcome's arrays may hold the course's robots several times over (the seeds of a run,
    concatenated): the lanes and tiles repeat with them.
    """
    o = jax.tree.map(np.asarray, jax.device_get(outcome))
    n, k = int(o.success.size), int(o.success.sum())
    lo, hi = wilson_interval(k, n)
    first = int((o.success & (o.falls == 0) & (o.exits == 0)).sum())
    lengths = np.linalg.norm(np.asarray(course.lanes.goal_xy - course.lanes.start_xy), axis=-1)
    repeats = n // lengths.size
    lengths = np.tile(lengths, repeats)
    row: dict[str, Any] = {
        "num_robots": n,
        "successes": k,
        "success_rate": k / n,
        "ci95": [lo, hi],
        # Stricter: reached the goal on the first attempt (no fall, no exit before it).
        "first_try_successes": first,
        "first_try_ci95": list(wilson_interval(first, n)),
        "mean_time_to_goal_s": float(o.time_to_goal_s[o.success].mean()) if k else None,
        "falls_per_robot": float(o.falls.mean()),
        "robots_fallen": int((o.falls > 0).sum()),
        "exits_per_robot": float(o.exits.mean()),
        "mean_progress_m": float(o.progress_m.mean()),
        "course_length_m": float(lengths.mean()),
    }
    if course.tiles.field_extent_m is None:  # the training grid
        progress = np.clip(o.progress_m / np.maximum(lengths, 1e-6), 0.0, 1.0)
        tile_ij = np.tile(np.asarray(course.tile_ij), (repeats, 1))
        row["by_type"] = per_type_level(o.success, course.tiles, tile_ij, progress)
    return row


_PER_SEED_KEYS = (
    "successes",
    "success_rate",
    "ci95",
    "first_try_successes",
    "mean_time_to_goal_s",
    "falls_per_robot",
    "mean_progress_m",
)


def summarize_seeds(outcomes: list[Outcome], course: Course, seeds: tuple[int, ...]) -> dict:
    """An N-seed run's row: the pooled aggregates of all its robots (:func:`summarize`, Wilson
    interval), each seed's (``per_seed``) and the mean over seeds with its interval.

    Args:
        outcomes: one Outcome per seed, [num_robots] arrays, the same robots for every seed.
        seeds: the seeds, in the order of ``outcomes``.
    """
    per_seed = [
        {
            metrics.SEED_KEY: seed,
            **{k: v for k, v in summarize(o, course).items() if k in _PER_SEED_KEYS},
        }
        for o, seed in zip(outcomes, seeds, strict=True)
    ]
    pooled = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]), *outcomes)
    rates = [s["success_rate"] for s in per_seed]
    mean, lo, hi = metrics.seed_interval(rates)
    return {
        **summarize(pooled, course),
        "num_seeds": len(seeds),
        "robots_per_seed": int(np.asarray(outcomes[0].success).size),
        "per_seed": per_seed,
        "seed_mean_success_rate": mean,
        "seed_std_success_rate": float(np.std(rates, ddof=1)),
        "seed_ci95": [max(lo, 0.0), min(hi, 1.0)],
        "seed_ci_method": SEED_CI_METHOD,
    }


def per_type_level(
    success: np.ndarray,
    tiles: terrain.TerrainGrid,
    tile_ij: np.ndarray,
    progress: np.ndarray | None = None,
) -> dict[str, dict[str, list]]:
    """Success rate (and mean progress) per terrain type and level (tile row) on the training grid.

    Args:
        success: [R] bool.
        tiles: the grid the robots ran on.
        tile_ij: [R, 2] tile (row, col) of each robot.
        progress: optional [R] best progress as a fraction of the straight start-to-goal
            distance. It tells a robot that walks the course too slowly for the time limit
            (the long, zigzag flat and hurdle courses) from one that fails an obstacle.
    Returns:
        {type name: {"levels": [...], "success_rate": [...], "num_robots": [...]}} (and
        "progress": [...] when given), types in column order, levels ascending, only cells
        that had robots.
    """
    names = np.asarray(tiles.col_names)[tile_ij[:, 1]]
    out = {}
    for name in dict.fromkeys(names.tolist()):
        levels = np.unique(tile_ij[names == name, 0])
        cells = [(names == name) & (tile_ij[:, 0] == lv) for lv in levels]
        out[name] = {
            "levels": levels.tolist(),
            "success_rate": [float(success[c].mean()) for c in cells],
            "num_robots": [int(c.sum()) for c in cells],
        }
        if progress is not None:
            out[name]["progress"] = [float(progress[c].mean()) for c in cells]
    return out


def format_table(row: dict[str, Any]) -> str:
    """A short terminal table of a result row."""
    head = f"{row['benchmark']} / {row['protocol']}  {row['checkpoint']}  step {row['step']}"
    lo, hi = row["ci95"]
    t = row["mean_time_to_goal_s"]
    lines = [
        head,
        f"{'robots':>7} {'success':>8} {'95% CI':>15} {'1st try':>8} {'to goal':>8} "
        f"{'falls/robot':>11} {'progress':>14}",
        f"{row['num_robots']:>7} {100 * row['success_rate']:>7.1f}% "
        f"{f'[{100 * lo:.1f}, {100 * hi:.1f}]%':>15} "
        f"{100 * row['first_try_successes'] / row['num_robots']:>7.1f}% "
        f"{'-' if t is None else f'{t:.1f} s':>8} "
        f"{row['falls_per_robot']:>11.2f} "
        f"{row['mean_progress_m']:>6.1f} / {row['course_length_m']:.1f} m",
    ]
    if "per_seed" in row:
        lo, hi = row["seed_ci95"]
        lines[0] += f"  ({row['num_seeds']} seeds x {row['robots_per_seed']} robots, pooled)"
        lines.append(
            f"over {row['num_seeds']} seeds: mean {100 * row['seed_mean_success_rate']:.1f}% "
            f"[{100 * lo:.1f}, {100 * hi:.1f}]% (t interval); per seed: "
            + ", ".join(f"{s['seed']}: {100 * s['success_rate']:.1f}%" for s in row["per_seed"])
        )
    by_type = row.get("by_type")
    if by_type:
        levels = sorted({lv for v in by_type.values() for lv in v["levels"]})
        for key, title in (("success_rate", "success"), ("progress", "mean progress")):
            if not all(key in v for v in by_type.values()):
                continue
            lines.append(f"{title} % per type (rows) and level (columns)")
            lines.append(f"{'':>8}" + "".join(f"{lv:>6}" for lv in levels))
            for name, v in by_type.items():
                cells = dict(zip(v["levels"], v[key], strict=True))
                lines.append(
                    f"{name:>8}"
                    + "".join(
                        f"{100 * cells[lv]:>6.0f}" if lv in cells else f"{'':>6}" for lv in levels
                    )
                )
    return "\n".join(lines)


def json_safe(x: Any) -> Any:
    """``x`` with non-finite floats as None, through dicts and lists (JSON has no NaN)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x
