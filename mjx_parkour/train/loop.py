"""The host loop of a run: chunks, their metrics rows, checkpoints, Ctrl-C and divergence.

``run_loop`` calls a jitted chunk (``mjx_parkour.train.train_step``'s, or distillation's) until
``num_iterations``, writes each chunk's row (one per seed) and then its checkpoint, stops a run at
its first non-finite iteration (``TrainingDiverged``, with which iteration and what; that chunk
writes no row, its numbers go to the log) and turns
Ctrl-C into a stop after the running chunk. It serves ``mjx_parkour.train`` and
``mjx_parkour.distill`` alike: the carry, its checkpoint items and the config are theirs.
"""

from __future__ import annotations

import contextlib
import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import jax
import numpy as np

from mjx_parkour import checkpoint, leaf_tree
from mjx_parkour.config import configlib
from mjx_parkour.train import metrics, stats
from mjx_parkour.train.train_step import FINITE_KEY

log = logging.getLogger("mjx_parkour.train")


class TrainingDiverged(RuntimeError):
    """An iteration's losses, params or optimizer state were not finite; nothing was saved."""


class _Interrupts:
    """SIGINT as a stop request: the first asks to stop after the running chunk; a second stops
    at once, except inside ``critical()`` (a metrics row and its checkpoint), which it waits
    for, so no checkpoint is ever without its row."""

    def __init__(self) -> None:
        self.stop = threading.Event()
        self._critical = 0
        self._pending = False

    def handler(self, signum, frame) -> None:
        if not self.stop.is_set():
            self.stop.set()
            print("stopping after this chunk (Ctrl-C again to stop now)", file=sys.stderr)
        elif self._critical:
            self._pending = True
            print("stopping once this metrics row and checkpoint are written", file=sys.stderr)
        else:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def critical(self):
        self._critical += 1
        try:
            yield
        finally:
            self._critical -= 1
        if self._pending and not self._critical:
            self._pending = False
            raise KeyboardInterrupt


_CTRL_C_BEFORE_LOOP = threading.Event()


def _remembered_ctrl_c(signum, frame) -> None:
    _CTRL_C_BEFORE_LOOP.set()
    raise KeyboardInterrupt


@contextlib.contextmanager
def ctrl_c_remembered():
    """Until the loop: Ctrl-C raises KeyboardInterrupt, as by default, and is remembered, so that
    ``run_loop`` stops before its first chunk if a library's code swallowed the exception (jax's
    compile path, for one, can: jax issue 18246)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _CTRL_C_BEFORE_LOOP.clear()
    previous = signal.signal(signal.SIGINT, _remembered_ctrl_c)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _CTRL_C_BEFORE_LOOP.clear()


@contextlib.contextmanager
def _sigint_handling():
    interrupts = _Interrupts()
    if threading.current_thread() is not threading.main_thread():
        yield interrupts
        return
    previous = signal.signal(signal.SIGINT, interrupts.handler)
    try:
        yield interrupts
    finally:
        signal.signal(signal.SIGINT, previous)


def seed_summaries(chunk: stats.Stats, seeds: tuple[int, ...]) -> list[dict]:
    """``stats.summarize`` of each seed of an N-seed chunk (stats [length, num_seeds]), in the
    order of ``seeds``, each row with its ``metrics.SEED_KEY``."""
    chunk = jax.device_get(chunk)
    return [
        {metrics.SEED_KEY: seed, **stats.summarize(jax.tree.map(lambda v, i=i: v[:, i], chunk))}
        for i, seed in enumerate(seeds)
    ]


def divergence(
    chunk: stats.Stats, first_iteration: int, seeds: tuple[int, ...] | None = None
) -> str | None:
    """None if every iteration of the chunk was finite, else which one was not and how.

    Args:
        chunk: a chunk's stats, [length] each (with ``seeds``: [length, num_seeds]), with
            ``FINITE_KEY`` among the means.
        first_iteration: the iteration number of the chunk's first step.
        seeds: an N-seed chunk's seeds; the message names the seed that diverged first.
    """
    m = {k: np.asarray(v) for k, v in stats.named(jax.device_get(chunk)).items()}
    if seeds is None:
        found = _first_not_finite(m)
        return None if found is None else _diverged_at(first_iteration + found[0], found[1])
    per_seed = [
        (_first_not_finite({k: v[:, j] for k, v in m.items()}), s) for j, s in enumerate(seeds)
    ]
    bad = sorted((found[0], s, found[1]) for found, s in per_seed if found is not None)
    if not bad:
        return None
    i, seed, what = bad[0]
    others = [s for _, s, _ in bad[1:]]
    also = f"; seed {', '.join(map(str, others))} diverged too" if others else ""
    return _diverged_at(first_iteration + i, what, f" in seed {seed}") + also


def _first_not_finite(m: dict[str, np.ndarray]) -> tuple[int, str] | None:
    """(chunk index, what) of a seed's first non-finite iteration; metrics [length] each."""
    bad = np.flatnonzero(m[FINITE_KEY] < 1)
    if not bad.size:
        return None
    i = int(bad[0])
    # The update's losses first: a diverged update makes the next rollout's metrics NaN too.
    keys = sorted((k for k in m if k != FINITE_KEY), key=lambda k: (not k.startswith("loss/"), k))
    named = [k for k in keys if not np.all(np.isfinite(m[k][i]))]
    what = (
        f"{named[0]} is {float(np.ravel(m[named[0]][i])[0])}"
        if named
        else "the params or optimizer state are not finite (the losses were)"
    )
    return i, what


def _diverged_at(iteration: int, what: str, where: str = "") -> str:
    return f"training diverged at iteration {iteration}{where}: {what}"


class LoopConfig(Protocol):
    """What the host loop reads of a run's config (a TrainConfig's or a DistillConfig's)."""

    num_iterations: int
    iterations_per_chunk: int
    checkpoint_every: int

    @property
    def batch_size(self) -> int: ...


def run_loop(
    cfg: LoopConfig,
    carry: Any,
    chunk_for: Callable[[int], Callable],
    sinks: metrics.MetricsSink,
    ckpt: checkpoint.Checkpointer,
    env_steps: int,
    *,
    items: Callable[[Any], checkpoint.Items],
    seeds: tuple[int, ...] | None = None,
) -> Any:
    """The host loop: chunks from ``carry.iteration`` to ``num_iterations``, rows, checkpoints.

    A chunk ends on a multiple of ``iterations_per_chunk`` (the first one is shorter after a
    resume from another multiple), so the checkpoint schedule is kept and the run ends exactly at
    ``num_iterations``. Each chunk's metrics row (one per seed) is written before its
    checkpoint; a chunk with a non-finite iteration (``FINITE_KEY``) stops the run there, with
    no row.

    Args:
        cfg: the run's config (saved with each checkpoint).
        carry: the run's state (``train_step.Carry``, ``depth_student.Carry``): a pytree with
            ``iteration``.
        chunk_for: length -> a jitted chunk of that many iterations (carry -> carry, Stats).
        env_steps: env steps done by ``carry.iteration`` (by each seed).
        items: carry -> its checkpoint items (``train.checkpoint_items``,
            ``depth_student.checkpoint_items``).
        seeds: an N-seed run's seeds (its Stats [length, num_seeds]); None for one seed.
    Raises:
        TrainingDiverged: nothing of the diverged chunk was saved, nor its row written to
            ``sinks`` (the log has it, at INFO).
        KeyboardInterrupt: after saving the last finished chunk if it had its metrics row.
    """
    if _CTRL_C_BEFORE_LOOP.is_set():
        raise KeyboardInterrupt  # pressed while the run was set up, and swallowed on the way
    config_dict = configlib.to_dict(cfg)
    iteration = logged = saved = int(carry.iteration)
    with _sigint_handling() as interrupts:
        try:
            while iteration < cfg.num_iterations:
                length = cfg.iterations_per_chunk - iteration % cfg.iterations_per_chunk
                t0 = time.perf_counter()
                carry, chunk_stats = chunk_for(length)(carry)
                rows = (
                    [stats.summarize(chunk_stats)]
                    if seeds is None
                    else seed_summaries(chunk_stats, seeds)
                )
                seconds = time.perf_counter() - t0
                with interrupts.critical():
                    first, iteration = iteration + 1, int(carry.iteration)
                    env_steps += length * cfg.batch_size
                    for summary in rows:  # per seed: its env steps, and its steps/s
                        summary[metrics.ITERATION_KEY] = iteration
                        summary[metrics.STEPS_PER_S_KEY] = length * cfg.batch_size / seconds
                        summary[metrics.CHUNK_S_KEY] = seconds
                    problem = divergence(chunk_stats, first, seeds)
                    if problem is not None:
                        # No row without its checkpoint in the sinks; the log keeps the numbers.
                        log.info(
                            "the diverged chunk's rows, left out of the metrics: %s",
                            json.dumps(rows, default=float),
                            extra={"file_only": True},
                        )
                        raise TrainingDiverged(_diverged_message(problem, ckpt, saved))
                    for summary in rows:
                        sinks.write(env_steps, summary)
                    logged = iteration
                    if iteration % cfg.checkpoint_every == 0 or iteration >= cfg.num_iterations:
                        ckpt.save(iteration, items(carry), config_dict)
                        saved = iteration
                if interrupts.stop.is_set() and iteration < cfg.num_iterations:
                    raise KeyboardInterrupt
        except KeyboardInterrupt:
            # Keep the last finished chunk (off the schedule too), if it has its row.
            if logged > saved and _ready_iteration(carry) == logged:
                with interrupts.critical():
                    log.info("interrupted: saving iteration %d", logged)
                    ckpt.save(logged, items(carry), config_dict)
            raise
    return carry


def _ready_iteration(carry: Any) -> int | None:
    """The carry's iteration if all of it is on hand; None if donated to a chunk still running."""
    try:
        leaves = [
            jax.random.key_data(x) if leaf_tree.is_key(x) else x
            for x in jax.tree.leaves(carry)
            if isinstance(x, jax.Array)
        ]
        if any(x.is_deleted() for x in leaves) or not all(x.is_ready() for x in leaves):
            return None
        return int(carry.iteration)
    except RuntimeError:  # a donated (deleted) buffer
        return None


def _diverged_message(problem: str, ckpt: checkpoint.Checkpointer, saved: int) -> str:
    run = ckpt.run_dir
    if not checkpoint.all_steps(run):
        return f"{problem}; no checkpoint was saved before it"
    return (
        f"{problem}; nothing after iteration {saved} was saved: the latest checkpoint is the "
        f"last finite state; continue from it with resume={run} and, e.g., a smaller "
        "learning rate"
    )
