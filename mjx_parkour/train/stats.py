"""Training statistics typed by how they combine over steps, iterations and chunks.

A rollout step's statistics, an iteration's and a chunk's are one ``Stats`` pytree; a scan stacks
them along a leading axis and :func:`reduce` combines that axis by each field's rule, so no
metric's name decides how it is reduced. :func:`summarize` gives a chunk's logged row: the keys of
``means``, ``counts`` and ``latest`` as they are, and the finished episodes as ``episode/count``
and the per-episode means ``episode/reward``, ``episode/length`` and ``episode/<name>`` of each
of their ``sums``.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from flax import struct

from mjx_parkour.train import metrics

Metrics = dict[str, jax.Array]
EPISODE_COUNT_KEY = "episode/count"


@struct.dataclass
class Episodes:
    """The episodes that finished: summed, and logged per episode."""

    count: jax.Array  # [] finished episodes
    return_sum: jax.Array  # [] the sum of their returns
    length_sum: jax.Array  # [] the sum of their lengths in control steps
    # Other per-episode values summed over them (end causes, the curriculum's distance signal).
    sums: Metrics = struct.field(default_factory=dict)


@struct.dataclass
class Stats:
    """Statistics by how they combine; every leaf gains a leading axis when stacked."""

    means: Metrics  # averaged: per-step env means, losses, rates, flags
    counts: Metrics  # events, summed: NaN resets (in all and per terrain column)
    latest: Metrics  # a state's value, the last one kept: the curriculum's terrain level
    episodes: Episodes


def reduce(stats: Stats) -> Stats:
    """Combines the leading (stacked) axis of every leaf by its field's rule: means averaged,
    counts and episodes summed, the latest value kept. Works on jax (traced too) and numpy."""
    return Stats(
        means={k: v.mean(0) for k, v in stats.means.items()},
        counts={k: v.sum(0) for k, v in stats.counts.items()},
        latest={k: v[-1] for k, v in stats.latest.items()},
        episodes=jax.tree.map(lambda v: v.sum(0), stats.episodes),
    )


def summarize(chunk: Stats) -> dict[str, float]:
    """The logged row of a chunk's stats (leaves [iterations]), reduced on the host."""
    s = reduce(jax.tree.map(np.asarray, jax.device_get(chunk)))
    row = {k: float(v) for part in (s.means, s.counts, s.latest) for k, v in part.items()}
    count = float(s.episodes.count)
    row[EPISODE_COUNT_KEY] = count
    if count > 0:
        row[metrics.REWARD_KEY] = float(s.episodes.return_sum) / count
        row[metrics.EPISODE_LENGTH_KEY] = float(s.episodes.length_sum) / count
        for k, v in s.episodes.sums.items():
            row[f"episode/{k}"] = float(v) / count
    return row


def named(stats: Stats) -> dict[str, Any]:
    """Every leaf under its name (the episodes' sums as ``episode/<field>``), for messages."""
    episodes = {
        EPISODE_COUNT_KEY: stats.episodes.count,
        "episode/return_sum": stats.episodes.return_sum,
        "episode/length_sum": stats.episodes.length_sum,
        **{f"episode/{k}_sum": v for k, v in stats.episodes.sums.items()},
    }
    return {**stats.means, **stats.counts, **stats.latest, **episodes}
