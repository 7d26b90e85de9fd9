"""The scanned trainer: `python -m mjx_parkour.train config=moe_dense.py [key=value ...]`.

One iteration = a rollout of `unroll_length` steps in every env + one PPO update; both sit in
`train_step`, a module-level pure function, and `iterations_per_chunk` of them run in one
jitted `lax.scan` per host call (`make_train_chunk`). The host loop only logs and checkpoints.
With several local devices the env axis is sharded over them (the same code runs on one).

``num_seeds=N`` trains N independent runs (seeds ``seed`` ... ``seed + N - 1``) at once: the
carry's params, optimizer states, env states and keys get a leading seed axis, and the chunk
vmaps ``train_step`` over it (``seeds_step``); seed k behaves as a run of that seed alone.
Each chunk writes one metrics row per seed (with ``seed``), TensorBoard events per seed under
``tb/seed_<S>``, and one console line of the mean and [min, max] over seeds. On several
devices the seed axis is split over as many as divide it, the env axis over the rest.

  python -m mjx_parkour.train config=smoke                  # CPU, minutes
  python -m mjx_parkour.train config=moe_dense env.num_envs=4096 seed=2
  python -m mjx_parkour.train config=moe_dense num_seeds=4      # seeds 1-4, one program
  python -m mjx_parkour.train resume=runs/moe_dense-20261213-120000 num_iterations=8000
  python -m mjx_parkour.train resume=RUN resume_step=500    # from an earlier checkpoint
  python -m mjx_parkour.train --help      # every key, the config's with its default

Every iteration checks, inside the compiled step, that its losses, params and optimizer states
are finite; a run that diverges stops there, and its latest checkpoint stays the last finite one.
Other libraries' log lines (orbax, asyncio) go to RUN/train.log, not the terminal.
Exit status: 0 done, 2 bad input or an unusable run directory or checkpoint, 3 diverged,
130 interrupted (Ctrl-C: the first stops after the running chunk and saves it).
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import math
import os
import shutil
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import NamedSharding, PartitionSpec

import mjx_parkour.quiet_mjx  # noqa: F401  (before envs: keeps MJX's warp message off stdout)
from agents import network_config, ppo
from agents import networks as networks_lib
from envs import observation, parkour_env, wrappers
from mjx_parkour import checkpoint, leaf_tree, metrics, rollout, stats
from mjx_parkour.config import TrainArgs, TrainConfig, cli, configlib, load

log = logging.getLogger("mjx_parkour.train")

METRICS_FILE = "metrics.jsonl"
LOG_FILE = "train.log"
FINITE_KEY = "train/finite"  # 1.0 when the iteration's losses, params and optimizer are finite
# Settings a resume cannot change: the saved state was built for them.
FIXED_ON_RESUME = {
    "seed": "the saved state holds the run's PRNG key",
    "num_seeds": "the saved state holds one state per seed",
    "env.num_envs": "the saved env state holds one state per env",
    "env.terrain.num_rows": "the saved env state indexes the terrain grid's tiles",
    "env.terrain.num_cols": "the saved env state indexes the terrain grid's tiles",
}
# A checkpoint is about 28 KB an env plus the agent; the free-space check wants two of them.
_BYTES_PER_ENV = 32 * 1024
_AGENT_BYTES = 32 * 1024 * 1024
# Loggers whose records go to the run's log file only (orbax logs hundreds of lines a save).
_NOISY_LOGGERS = ("absl", "orbax", "asyncio", "etils", "tensorstore", "py.unraisable")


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


@struct.dataclass
class Carry:
    """Everything a run needs to continue exactly: the checkpointed pytree."""

    agent: ppo.AgentState
    env_state: parkour_env.EnvState
    key: jax.Array
    iteration: jax.Array  # [] int32, completed iterations


# Where a checkpoint saved before items (one state: the whole Carry) keeps each item's leaves.
LEGACY_PREFIXES = {checkpoint.POLICY_ITEM: "agent.params.", checkpoint.TRAINING_ITEM: ""}


def checkpoint_items(carry: Carry) -> dict[str, checkpoint.PyTree]:
    """The carry as checkpoint items: the policy (the agent's params, what acting reads) and
    the training state (the rest of the carry, without the params)."""
    return {
        checkpoint.POLICY_ITEM: carry.agent.params,
        checkpoint.TRAINING_ITEM: carry.replace(agent=carry.agent.replace(params=None)),
    }


def restore_carry(run_dir: str | Path, target: Carry, step: int | None = None) -> tuple[int, Carry]:
    """``(step, carry)`` of checkpoint ``step`` (None: the newest complete one), restored into
    ``target``'s structure (``checkpoint.restore``); a step saved before items loads too."""
    step, items = checkpoint.restore(
        run_dir, checkpoint_items(target), step, legacy=LEGACY_PREFIXES
    )
    training = items[checkpoint.TRAINING_ITEM]
    params = items[checkpoint.POLICY_ITEM]
    return step, training.replace(agent=training.agent.replace(params=params))


def make_networks(cfg: TrainConfig) -> networks_lib.Networks:
    layout = network_config.ObsLayout(
        n_proprio=observation.N_PROPRIO,
        n_scan=observation.N_SCAN,
        n_priv_explicit=observation.N_PRIV_EXPLICIT,
        n_priv_latent=observation.N_PRIV_LATENT,
        history_len=observation.HISTORY_LEN,
    )
    return networks_lib.make_networks(cfg.network, layout, action_size=12)


# in_axes/out_axes of an N-seed Carry: one params, optimizer state, rate, env state and key per
# seed; the iteration and the update counter are shared, as every seed is at the same one (and
# DAgger's lax.cond on the counter stays a branch under vmap, not both branches).
SEED_AXES = Carry(
    agent=ppo.AgentState(
        params=0,
        actor_opt_state=0,
        critic_opt_state=0,
        estimator_opt_state=0,
        history_opt_state=0,
        learning_rate=0,
        num_updates=None,
    ),
    env_state=0,
    key=0,
    iteration=None,
)


def init_seed(
    env: parkour_env.ParkourEnv, networks: networks_lib.Networks, cfg: TrainConfig, key: jax.Array
) -> Carry:
    """One seed's carry at iteration 0, from the key ``jax.random.key(seed)``."""
    key, key_agent, key_env = jax.random.split(key, 3)
    agent = ppo.init_agent(networks, key_agent, cfg.ppo)
    env_state = jax.jit(lambda k: wrappers.reset(env, k, cfg.env.num_envs))(key_env)
    return Carry(agent=agent, env_state=env_state, key=key, iteration=jnp.zeros((), jnp.int32))


def init_carry(
    env: parkour_env.ParkourEnv, networks: networks_lib.Networks, cfg: TrainConfig
) -> Carry:
    """The carry at iteration 0: seed ``cfg.seed``'s, or with ``num_seeds > 1`` every seed's of
    ``cfg.seeds`` along the leading axis of ``SEED_AXES``, each as its own run starts."""
    if cfg.num_seeds == 1:
        return init_seed(env, networks, cfg, jax.random.key(cfg.seed))
    keys = jax.vmap(jax.random.key)(jnp.asarray(cfg.seeds))
    init = functools.partial(init_seed, env, networks, cfg)
    return jax.vmap(init, out_axes=SEED_AXES)(keys)


def all_finite(tree) -> jax.Array:
    """[] bool: every floating-point leaf of ``tree`` is free of NaN and inf."""
    leaves = [
        jnp.all(jnp.isfinite(x))
        for x in jax.tree.leaves(tree)
        if jnp.issubdtype(x.dtype, jnp.inexact)
    ]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


def train_step(
    env: parkour_env.ParkourEnv, networks: networks_lib.Networks, cfg: TrainConfig, carry: Carry
) -> tuple[Carry, stats.Stats]:
    """One iteration: DR switch, rollout, PPO update. Pure; jit it with the first three static.

    The stats' means carry ``FINITE_KEY``: whether the update's losses and the new agent state
    (params, and the optimizer states, which hold the gradients' moments) are finite.
    """
    key, key_unroll, key_update = jax.random.split(carry.key, 3)
    delay_on = carry.iteration >= cfg.dr_start_iteration
    dr_on = delay_on | (cfg.dr_schedule == "original")
    env_state = wrappers.set_domain_randomization(carry.env_state, dr_on, delay_on)
    env_state, batch, roll_stats = rollout.unroll(
        env,
        networks,
        carry.agent.params,
        env_state,
        key_unroll,
        cfg.unroll_length,
        estimates=cfg.ppo.rollout_estimates,
        history=ppo.use_history_latent(carry.agent.num_updates, cfg.ppo),
    )
    agent, update_metrics = ppo.update(networks, carry.agent, batch, key_update, cfg.ppo)
    means = {
        **roll_stats.means,
        **{f"loss/{k}" if "/" not in k else k: v for k, v in update_metrics.items()},
        "env/dr_on": dr_on.astype(jnp.float32),
        "env/delay_on": delay_on.astype(jnp.float32),
        FINITE_KEY: all_finite((update_metrics, agent)).astype(jnp.float32),
    }
    step_stats = roll_stats.replace(
        means=means, latest={"env/terrain_level": wrappers.terrain_level(env_state)}
    )
    new = Carry(agent=agent, env_state=env_state, key=key, iteration=carry.iteration + 1)
    return new, step_stats


def seeds_step(
    env: parkour_env.ParkourEnv, networks: networks_lib.Networks, cfg: TrainConfig, carry: Carry
) -> tuple[Carry, stats.Stats]:
    """``train_step`` of every seed of an N-seed carry (``SEED_AXES``) at once, vmapped; its
    stats are [num_seeds] each."""
    step = functools.partial(train_step, env, networks, cfg)
    return jax.vmap(step, in_axes=(SEED_AXES,), out_axes=(SEED_AXES, 0))(carry)


def mesh_shape(num_seeds: int, num_envs: int, num_devices: int) -> tuple[int, int]:
    """(devices along the seed axis, devices along the env axis): the seed axis is split over
    as many devices as divide it, each seed's envs over the rest.

    Raises:
        ValueError: ``num_envs`` does not divide over the env axis's devices.
    """
    seed_devices = math.gcd(num_seeds, num_devices)
    env_devices = num_devices // seed_devices
    if num_envs % env_devices:
        per_seed = f" (num_seeds={num_seeds} takes {seed_devices})" if num_seeds > 1 else ""
        raise ValueError(
            f"env.num_envs ({num_envs}) must divide over {env_devices} devices{per_seed}: "
            f"give a multiple of {env_devices}"
            + (f", or num_seeds a multiple of {num_devices}" if num_seeds > 1 else "")
        )
    return seed_devices, env_devices


def carry_sharding(carry: Carry, mesh: jax.sharding.Mesh, num_seeds: int = 1):
    """Env-state leaves are split over the mesh's 'envs' axis (and with ``num_seeds > 1`` the
    seed axis of every per-seed leaf over 'seeds'); the rest is replicated."""
    replicated = NamedSharding(mesh, PartitionSpec())
    if num_seeds == 1:
        envs = NamedSharding(mesh, PartitionSpec("envs"))
        return Carry(
            agent=jax.tree.map(lambda _: replicated, carry.agent),
            env_state=jax.tree.map(lambda _: envs, carry.env_state),
            key=replicated,
            iteration=replicated,
        )
    seeds = NamedSharding(mesh, PartitionSpec("seeds"))
    envs = NamedSharding(mesh, PartitionSpec("seeds", "envs"))
    agent = jax.tree.map(lambda _: seeds, carry.agent).replace(num_updates=replicated)
    return Carry(
        agent=agent,
        env_state=jax.tree.map(lambda _: envs, carry.env_state),
        key=seeds,
        iteration=replicated,
    )


def make_train_chunk(env, networks, cfg: TrainConfig, sharding=None, length: int | None = None):
    """jit of a lax.scan of `length` (default `iterations_per_chunk`) train steps (``seeds_step``
    with ``num_seeds > 1``: stats [length, num_seeds]); the carry is donated."""
    one_step = train_step if cfg.num_seeds == 1 else seeds_step
    step = functools.partial(one_step, env, networks, cfg)
    length = cfg.iterations_per_chunk if length is None else length

    def chunk(carry: Carry):
        return jax.lax.scan(lambda c, _: step(c), carry, None, length=length)

    if sharding is None:
        return jax.jit(chunk, donate_argnums=0)
    return jax.jit(chunk, donate_argnums=0, out_shardings=(sharding, None))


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


def _mesh(cfg: TrainConfig) -> jax.sharding.Mesh | None:
    n = jax.device_count()
    if n == 1:
        return None
    # Auto axes: XLA propagates the env-axis sharding through the vmapped env and the update.
    if cfg.num_seeds == 1:
        return jax.make_mesh((n,), ("envs",), axis_types=(jax.sharding.AxisType.Auto,))
    shape = mesh_shape(cfg.num_seeds, cfg.env.num_envs, n)
    return jax.make_mesh(shape, ("seeds", "envs"), axis_types=(jax.sharding.AxisType.Auto,) * 2)


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_changes(cfg: TrainConfig, run_dir: Path, step: int) -> dict[str, tuple]:
    """``{dotted key: (saved value, new value)}`` for the settings that differ from checkpoint
    ``step``'s (its stored config, else config.json); {} if neither can be read."""
    try:
        saved = checkpoint.read_config(run_dir, step)
    except (FileNotFoundError, checkpoint.CorruptCheckpointError):
        try:
            saved = checkpoint.read_config(run_dir)
        except (FileNotFoundError, ValueError):
            return {}
    try:
        saved_flat = _flat(configlib.to_dict(configlib.from_dict(TrainConfig, saved)))
    except configlib.ConfigError as e:
        log.warning("cannot compare the settings with the run's saved config: %s", e)
        return {}
    new_flat = _flat(configlib.to_dict(cfg))
    return {k: (saved_flat.get(k), v) for k, v in new_flat.items() if saved_flat.get(k) != v}


def check_run_dir(run_dir: Path, need_bytes: int) -> None:
    """Raises OSError (one line) unless ``run_dir`` can be created, written and has room for
    ``need_bytes``; called before the env is built."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / f".write_check-{os.getpid()}"
        probe.write_bytes(b"\0" * 4096)
        probe.unlink()
    except OSError as e:
        raise OSError(
            f"run directory {str(run_dir)!r} is not writable: {e.strerror or e}; "
            "give another run_dir= or fix its permissions"
        ) from e
    free = shutil.disk_usage(run_dir).free
    if free < need_bytes:
        raise OSError(
            f"not enough free space for run directory {str(run_dir)!r}: {free / 2**20:.0f} MiB "
            f"free, its checkpoints need about {need_bytes / 2**20:.0f} MiB (two of them); "
            "free some space or give another run_dir="
        )


def prepare_run(
    cfg: TrainConfig, run_dir: Path, resume: bool, resume_step: int | None = None
) -> int | None:
    """Everything that can fail before the env is built; returns the step to resume from.

    Returns:
        The complete checkpoint step to restore, or None to start at iteration 0 (a new run,
        or a resumed one that had saved no checkpoint yet).
    Raises:
        ValueError: a fresh run into a run directory that holds one, a resume at or past
            num_iterations, a setting a resume cannot change, no complete checkpoint, an
            unreadable metrics.jsonl line. OSError: the run directory is not writable or full.
    """
    step = None
    if not resume:
        existing = checkpoint.latest_step(run_dir)
        held = [
            n
            for n in (checkpoint.CONFIG_FILE, METRICS_FILE)
            if (run_dir / n).is_file() and (run_dir / n).stat().st_size
        ]
        if existing is not None or held:
            what = f"checkpoints (latest iteration {existing})" if existing is not None else held[0]
            raise ValueError(
                f"run_dir {str(run_dir)!r} already holds a run ({what}): "
                f"continue it with resume={run_dir}, or give another run_dir"
            )
    elif checkpoint.all_steps(run_dir) or resume_step is not None:
        step = checkpoint.select_step(run_dir, resume_step)
        _check_resume(cfg, run_dir, step)
    else:
        log.warning("%s has no checkpoint yet: it starts again at iteration 0", run_dir)
    if (run_dir / METRICS_FILE).exists():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a truncated last line is dropped on resume
            try:
                metrics.read_jsonl(run_dir / METRICS_FILE)
            except ValueError as e:
                raise ValueError(f"{e}; fix or delete that line, then run again") from None
    size = (
        checkpoint.directory_bytes(run_dir / checkpoint.CHECKPOINT_DIR / str(step))
        if step is not None
        else cfg.num_seeds * (cfg.env.num_envs * _BYTES_PER_ENV + _AGENT_BYTES)
    )
    check_run_dir(run_dir, 2 * size)
    return step


def _check_resume(cfg: TrainConfig, run_dir: Path, step: int) -> None:
    if step >= cfg.num_iterations:
        raise ValueError(
            f"{run_dir} is already at iteration {step} of num_iterations={cfg.num_iterations}: "
            f"nothing to train; pass num_iterations=N with N > {step} to continue it"
        )
    changes = config_changes(cfg, run_dir, step)
    for key, why in FIXED_ON_RESUME.items():
        if key in changes:
            old, new = changes[key]
            raise ValueError(
                f"{key} cannot change on resume ({old} -> {new}): {why}; start a new run for it"
            )
    if changes:
        log.info(
            "resuming at iteration %d with changed settings: %s",
            step,
            ", ".join(f"{k} {old} -> {new}" for k, (old, new) in changes.items()),
        )
        if "ppo.learning_rate" in changes and cfg.ppo.schedule != "fixed":
            log.info("the adaptive schedule goes on from the saved learning rate")
    if step % cfg.iterations_per_chunk:
        log.info(
            "iteration %d is not a multiple of iterations_per_chunk=%d: a first chunk of %d "
            "iterations realigns the schedule",
            step,
            cfg.iterations_per_chunk,
            cfg.iterations_per_chunk - step % cfg.iterations_per_chunk,
        )


def _restore(cfg: TrainConfig, run_dir: Path, carry: Carry, step: int, resume_step) -> Carry:
    try:
        _, carry = restore_carry(run_dir, carry, resume_step)
    except checkpoint.CorruptCheckpointError:
        raise
    except ValueError as e:
        if "_impl.contact" in str(e):
            raise ValueError(
                f"{e}. The env's contact slots differ from the run's: it was saved under another "
                f"env.robot.max_contacts than {cfg.env.robot.max_contacts} (runs saved before "
                "that key existed kept all 32 slots: add env.robot.max_contacts=0)"
            ) from e
        changes = config_changes(cfg, run_dir, step)
        if not changes:
            raise
        listed = ", ".join(f"{k} {old} -> {new}" for k, (old, new) in changes.items())
        raise ValueError(f"{e}. Settings changed since that checkpoint: {listed}") from e
    if cfg.ppo.schedule == "fixed":  # the rate is state; a resume may set another one
        lr = jnp.full_like(carry.agent.learning_rate, cfg.ppo.learning_rate, jnp.float32)
        carry = carry.replace(agent=carry.agent.replace(learning_rate=lr))
    return carry


def resume_records(run_dir: Path, start: int, batch_size: int) -> int:
    """Sets aside checkpoints after ``start`` and drops the metrics rows after it; returns the
    env steps done by iteration ``start`` (from its row, as batch sizes may have changed)."""
    later = [s for s in checkpoint.all_steps(run_dir) if s > start]
    aside = checkpoint.set_aside(run_dir, later)
    dropped = metrics.truncate_jsonl(run_dir / METRICS_FILE, start)
    if aside is not None:
        with (aside / METRICS_FILE).open("w") as f:
            f.writelines(json.dumps(r) + "\n" for r in dropped)
        log.warning(
            "resuming from iteration %d: checkpoints %s and their metrics rows moved to %s",
            start,
            ", ".join(map(str, later)),
            aside,
        )
    path = run_dir / METRICS_FILE
    rows = (
        [r for r in metrics.read_jsonl(path) if r.get("iteration") == start]
        if path.exists()
        else []
    )
    return int(rows[-1]["step"]) if rows and "step" in rows[-1] else start * batch_size


def train(
    cfg: TrainConfig,
    run_dir: str | Path,
    resume: bool = False,
    sinks: metrics.MetricsSink | None = None,
    resume_step: int | None = None,
) -> Carry:
    """Trains (or continues) the run in run_dir; returns the final carry.

    Args:
        cfg: the run's config.
        run_dir: the run directory (created for a new run).
        resume: continue the run in run_dir from its newest complete checkpoint.
        sinks: where metrics rows go; default: console, run_dir/metrics.jsonl, TensorBoard.
        resume_step: with resume, continue from this checkpoint; later ones are set aside.
    Raises:
        ValueError, OSError: see :func:`prepare_run`; nothing on disk has changed then.
        TrainingDiverged: an iteration was not finite; the latest checkpoint is the last finite.
        KeyboardInterrupt: after saving the last finished chunk if it had its metrics row.
    """
    run_dir = Path(run_dir)
    step = prepare_run(cfg, run_dir, resume, resume_step)
    mesh = _mesh(cfg)
    if mesh is not None and cfg.num_seeds == 1 and cfg.env.num_envs % mesh.size:
        raise ValueError(f"env.num_envs ({cfg.env.num_envs}) must divide over {mesh.size} devices")
    env = parkour_env.ParkourEnv(cfg.env)
    networks = make_networks(cfg)
    carry = init_carry(env, networks, cfg)
    if step is not None:
        carry = _restore(cfg, run_dir, carry, step, resume_step)
        log.info("resumed %s at iteration %d", run_dir, int(carry.iteration))
    start = int(carry.iteration)
    env_steps = resume_records(run_dir, start, cfg.batch_size) if resume else 0
    sharding = None if mesh is None else carry_sharding(carry, mesh, cfg.num_seeds)
    # Commit every leaf to its device(s): a restored carry is committed and a fresh one is not,
    # and jit would compile once more when the chunk's (committed) output comes back.
    carry = jax.device_put(carry, jax.devices()[0] if sharding is None else sharding)
    chunk_for = functools.cache(
        lambda length: make_train_chunk(env, networks, cfg, sharding, length)
    )
    sinks = sinks or metrics.MultiSink(
        metrics.ConsoleSink(
            total_env_steps=env_steps + (cfg.num_iterations - start) * cfg.batch_size,
            num_seeds=cfg.num_seeds,
        ),
        metrics.JsonlSink(run_dir / METRICS_FILE),
        metrics.TensorBoardSink(run_dir / "tb", purge_step=start + 1 if resume else None),
    )
    if start == 0:
        configlib.save_json(cfg, run_dir / checkpoint.CONFIG_FILE)
    ckpt = checkpoint.Checkpointer(run_dir, keep=cfg.keep_checkpoints)
    try:
        seeds = cfg.seeds if cfg.num_seeds > 1 else None
        return run_loop(cfg, carry, chunk_for, sinks, ckpt, env_steps, seeds=seeds)
    finally:
        ckpt.close()
        sinks.close()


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
    items: Callable[[Any], checkpoint.Items] = checkpoint_items,
    seeds: tuple[int, ...] | None = None,
) -> Any:
    """The host loop: chunks from ``carry.iteration`` to ``num_iterations``, rows, checkpoints.

    A chunk ends on a multiple of ``iterations_per_chunk`` (the first one is shorter after a
    resume from another multiple), so the checkpoint schedule is kept and the run ends exactly at
    ``num_iterations``. Each chunk's metrics row (one per seed) is written before its
    checkpoint; a chunk with a non-finite iteration (``FINITE_KEY``) stops the run there.

    Args:
        cfg: the run's config (saved with each checkpoint).
        carry: the run's state (``Carry``, ``depth_student.Carry``): a pytree with ``iteration``.
        chunk_for: length -> a jitted chunk of that many iterations (carry -> carry, Stats).
        env_steps: env steps done by ``carry.iteration`` (by each seed).
        items: carry -> its checkpoint items.
        seeds: an N-seed run's seeds (its Stats [length, num_seeds]); None for one seed.
    Raises:
        TrainingDiverged: nothing of the diverged chunk was saved; its row was written.
        KeyboardInterrupt: after saving the last finished chunk if it had its metrics row.
    """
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
                        summary["perf/env_steps_per_s"] = length * cfg.batch_size / seconds
                        summary["perf/chunk_s"] = seconds
                        sinks.write(env_steps, summary)
                    logged = iteration
                    problem = divergence(chunk_stats, first, seeds)
                    if problem is not None:
                        raise TrainingDiverged(_diverged_message(problem, ckpt, saved))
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


class _TerminalFilter(logging.Filter):
    """Our records; other libraries' warnings, except the noisy ones (those: log file only)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if getattr(record, "file_only", False):
            return False
        if record.name.startswith("mjx_parkour"):
            return True
        return record.levelno >= logging.WARNING and not record.name.startswith(_NOISY_LOGGERS)


def _log_unraisable(unraisable) -> None:
    # asyncio coroutines that orbax abandons on a failed read print "Exception ignored in"
    # blocks at exit; they go to the log file.
    logging.getLogger("py.unraisable").warning(
        "%s: %s",
        unraisable.err_msg or "Exception ignored in",
        unraisable.object,
        exc_info=(unraisable.exc_type, unraisable.exc_value, unraisable.exc_traceback),
    )


def setup_cli_logging() -> None:
    """Our own progress lines on the terminal, and other libraries' warnings except orbax's,
    absl's and asyncio's, which (with everyone's INFO) go only to a log file if one is
    attached (:func:`attach_log_file`).
    force: importing orbax installs a root handler, which would make basicConfig a no-op."""
    terminal = logging.StreamHandler(sys.stderr)
    terminal.setFormatter(logging.Formatter("%(message)s"))
    terminal.addFilter(_TerminalFilter())
    logging.basicConfig(level=logging.INFO, handlers=[terminal], force=True)
    sys.unraisablehook = _log_unraisable


def attach_log_file(path: Path) -> None:
    """Sends every log record at INFO and above to ``path`` too (appending).

    Raises:
        OSError: the file cannot be opened (one line, naming it).
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(path)
    except OSError as e:
        raise OSError(f"cannot write {str(path)!r}: {e.strerror or e}") from e
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.getLogger().addHandler(handler)


def _stopped_message(run_dir: Path, what: str) -> str:
    """What is left to continue: offers resume= only if a complete checkpoint exists."""
    complete = checkpoint.complete_steps(run_dir) if run_dir.is_dir() else []
    if not complete:
        return f"{what} before any checkpoint was saved in {run_dir}; nothing to continue"
    return f"{what}; continue with resume={run_dir} (from iteration {complete[-1]})"


def main(argv: list[str] | None = None) -> int:
    setup_cli_logging()
    argv = cli.argv_or_sys(argv)
    if cli.wants_help(argv):
        print(cli.help_text(TrainArgs, __doc__, config=TrainConfig()))
        return 0
    try:
        cfg, args = load(argv)
    except ValueError as e:
        return cli.fail(e)
    run_dir, resume = args.directory(cfg.runs_dir, cfg.name), args.resume is not None
    try:
        check_run_dir(run_dir, 0)
        attach_log_file(run_dir / LOG_FILE)
        log.info(
            "run directory: %s (%d devices: %s)", run_dir, jax.device_count(), jax.devices()[0]
        )
        train(cfg, run_dir, resume=resume, resume_step=args.resume_step)
    except TrainingDiverged as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    except (ValueError, OSError) as e:
        log.info("the error in full:", exc_info=True, extra={"file_only": True})
        print(f"error: {e}", file=sys.stderr)
        if isinstance(e, checkpoint.CheckpointWriteError):
            print(_stopped_message(run_dir, "stopped"), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(_stopped_message(run_dir, "interrupted"), file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
