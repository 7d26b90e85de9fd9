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
  python -m mjx_parkour.train continue_from=STATE env.num_envs=4096   # a portable state, elsewhere
  python -m mjx_parkour.train --help      # every key, the config's with its default

``continue_from=DIR`` goes on from a portable training state (``mjx_parkour.export
training=true``: the agent, key, iteration and each env's level and column) on any machine and
number of envs, in a new run directory; not bitwise, as new env states are drawn at the saved
levels (``mjx_parkour.train.portable``). ``resume=`` stays the exact continuation of a full run.

Every iteration checks, inside the compiled step, that its losses, params and optimizer states
are finite; a run that diverges stops there, and its latest checkpoint stays the last finite one.
Other libraries' log lines (orbax, asyncio, tensorboardX) go to RUN/train.log, not the terminal.
Exit status: 0 done, 2 bad input, an unusable run directory or checkpoint, or a file that could
not be written (named, with how to continue), 3 diverged, 130 interrupted (Ctrl-C: the first
stops after the running chunk and saves it).
"""

from __future__ import annotations

import functools
import json
import logging
import os
import shutil
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp

import mjx_parkour.quiet_mjx  # noqa: F401  (before envs: keeps MJX's warp message off stdout)
from envs import parkour_env
from mjx_parkour import checkpoint, leaf_tree
from mjx_parkour.config import TrainArgs, TrainConfig, cli, configlib, load
from mjx_parkour.config.cli import attach_log_file, setup_cli_logging
from mjx_parkour.train import metrics, portable
from mjx_parkour.train.loop import TrainingDiverged, ctrl_c_remembered, run_loop
from mjx_parkour.train.train_step import (
    Carry,
    carry_sharding,
    init_carry,
    make_networks,
    make_train_chunk,
    mesh_shape,
)

log = logging.getLogger("mjx_parkour.train")

METRICS_FILE = "metrics.jsonl"
LOG_FILE = "train.log"
# Settings a resume cannot change: the saved state was built for them.
FIXED_ON_RESUME = {
    "seed": "the saved state holds the run's PRNG key",
    "num_seeds": "the saved state holds one state per seed",
    "env.num_envs": "the saved env state holds one state per env",
    "env.terrain.num_rows": "the saved env state indexes the terrain grid's tiles",
    "env.terrain.num_cols": "the saved env state indexes the terrain grid's tiles",
}


# Where a checkpoint saved before items (one state: the whole Carry) keeps each item's leaves.
LEGACY_PREFIXES = {checkpoint.POLICY_ITEM: "agent.params.", checkpoint.TRAINING_ITEM: ""}


# The env's per-step metrics are for logging only (no step reads them): checkpoints leave them
# out, so that a run saved before a metric existed resumes, and a restore takes the target's.
ENV_METRICS_PREFIX = "env_state.metrics."


def without_env_metrics(env_state: parkour_env.EnvState | None) -> parkour_env.EnvState | None:
    """``env_state`` without its metrics (None, a carry's stand-in without envs, stays None)."""
    return None if env_state is None else env_state.replace(metrics={})


def with_env_metrics(
    env_state: parkour_env.EnvState | None, target: parkour_env.EnvState | None
) -> parkour_env.EnvState | None:
    """``env_state`` with zero metrics shaped as ``target``'s (concrete or abstract)."""
    if env_state is None:
        return None
    zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), target.metrics)
    return env_state.replace(metrics=zeros)


def checkpoint_items(carry: Carry) -> dict[str, checkpoint.PyTree]:
    """The carry as checkpoint items: the policy (the agent's params, what acting reads) and
    the training state (the rest of the carry, without the params and the env's metrics)."""
    training = carry.replace(
        agent=carry.agent.replace(params=None), env_state=without_env_metrics(carry.env_state)
    )
    return {checkpoint.POLICY_ITEM: carry.agent.params, checkpoint.TRAINING_ITEM: training}


def restore_carry(run_dir: str | Path, target: Carry, step: int | None = None) -> tuple[int, Carry]:
    """``(step, carry)`` of checkpoint ``step`` (None: the newest complete one), restored into
    ``target``'s structure (``checkpoint.restore``); a step saved before items loads too."""
    step, items = checkpoint.restore(
        run_dir,
        checkpoint_items(target),
        step,
        legacy=LEGACY_PREFIXES,
        ignore=(ENV_METRICS_PREFIX,),
    )
    training = items[checkpoint.TRAINING_ITEM]
    params = items[checkpoint.POLICY_ITEM]
    env_state = with_env_metrics(training.env_state, target.env_state)
    return step, training.replace(agent=training.agent.replace(params=params), env_state=env_state)


def _mesh(cfg: TrainConfig) -> jax.sharding.Mesh | None:
    n = jax.device_count()
    if n == 1:
        return None
    # Auto axes: XLA propagates the env-axis sharding through the vmapped env and the update.
    if cfg.num_seeds == 1:
        return jax.make_mesh((n,), ("envs",), axis_types=(jax.sharding.AxisType.Auto,))
    shape = mesh_shape(cfg.num_seeds, cfg.env.num_envs, n)
    return jax.make_mesh(shape, ("seeds", "envs"), axis_types=(jax.sharding.AxisType.Auto,) * 2)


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
        saved_flat = configlib.dotted(configlib.to_dict(configlib.from_dict(TrainConfig, saved)))
    except configlib.ConfigError as e:
        log.warning("cannot compare the settings with the run's saved config: %s", e)
        return {}
    new_flat = configlib.dotted(configlib.to_dict(cfg))
    return {k: (saved_flat.get(k), v) for k, v in new_flat.items() if saved_flat.get(k) != v}


def check_run_dir(run_dir: Path, need_bytes: int) -> None:
    """Raises OSError (one line) unless ``run_dir`` can be created, written and has room for
    ``need_bytes``."""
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
            unreadable metrics.jsonl line. OSError: the run directory is not writable.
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
    check_run_dir(run_dir, 0)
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


def report_missing_rows(run_dir: Path, start: int, num_seeds: int) -> list[int]:
    """Warns of the checkpoints a resume from ``start`` keeps that have no metrics row (a gap
    in the curves: a row comes from its chunk's stats, which no checkpoint holds); the text of
    a cut-off last line, the usual cause, goes to the log file. Returns those iterations."""
    path = run_dir / METRICS_FILE
    cut = metrics.cut_last_line(path) if path.exists() else None
    if cut is not None:
        log.info("the cut-off last line of %s: %s", path, cut, extra={"file_only": True})
    kept = [s for s in checkpoint.all_steps(run_dir) if s <= start]
    missing = metrics.missing_rows(path, kept, num_seeds)
    if missing:
        why = f" (its last line was cut off mid-write; the line is in {LOG_FILE})" if cut else ""
        listed = ", ".join(map(str, missing))
        log.warning(
            "%s has no row for iteration %s, which the resume keeps as a checkpoint: the curves "
            "have a gap there%s",
            path,
            listed,
            why,
        )
    return missing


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
        ValueError, OSError: see :func:`prepare_run`, or too little free space for two
            checkpoints of the run; nothing on disk has changed then.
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
    # Orbax writes a checkpoint before it removes the last one: room for two. A new run's size
    # is its carry's, shapes only (eval_shape traces, it compiles nothing).
    size = (
        checkpoint.directory_bytes(run_dir / checkpoint.CHECKPOINT_DIR / str(step))
        if step is not None
        else leaf_tree.nbytes(jax.eval_shape(lambda: init_carry(env, networks, cfg)))
    )
    check_run_dir(run_dir, 2 * size)
    carry = init_carry(env, networks, cfg)
    if step is not None:
        carry = _restore(cfg, run_dir, carry, step, resume_step)
        log.info("resumed %s at iteration %d", run_dir, int(carry.iteration))
    start = int(carry.iteration)
    if resume:
        report_missing_rows(run_dir, start, cfg.num_seeds)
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
        carry = run_loop(
            cfg, carry, chunk_for, sinks, ckpt, env_steps, items=checkpoint_items, seeds=seeds
        )
    except BaseException:
        _close_after_error(ckpt, sinks)
        raise
    ckpt.close()
    sinks.close()
    return carry


def _close_after_error(*closables) -> None:
    """Closes each after the run stopped on an error; their own errors (a full disk again) go to
    the log file only, so that the first error is the one reported."""
    for closable in closables:
        try:
            closable.close()
        except Exception:  # noqa: BLE001 - the error in flight is the one to report
            log.info(
                "closing after the error failed too:", exc_info=True, extra={"file_only": True}
            )


def _remove_unused(run_dir: Path, log_file: logging.Handler | None) -> None:
    """Removes a run directory this command created if it holds nothing but its log (a refused
    run's), with the log file's handler."""
    if not run_dir.is_dir() or {p.name for p in run_dir.iterdir()} - {LOG_FILE}:
        return
    if log_file is not None:
        logging.getLogger().removeHandler(log_file)
        log_file.close()
    shutil.rmtree(run_dir, ignore_errors=True)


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
    created, log_file = not run_dir.exists(), None
    try:
        if resume and portable.is_state(run_dir):
            raise ValueError(
                f"{run_dir} is a portable training state, not a run: go on from it in a new run "
                f"directory with continue_from={run_dir}"
            )
        check_run_dir(run_dir, 0)
        log_file = attach_log_file(run_dir / LOG_FILE)
        log.info(
            "run directory: %s (%d devices: %s)", run_dir, jax.device_count(), jax.devices()[0]
        )
        with ctrl_c_remembered():
            if args.continue_from is not None:  # a new run at the state's iteration, resumed
                cfg = portable.start_run(cfg, args.continue_from, run_dir, items=checkpoint_items)
                resume = True
            train(cfg, run_dir, resume=resume, resume_step=args.resume_step)
    except TrainingDiverged as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    except (ValueError, OSError) as e:
        log.info("the error in full:", exc_info=True, extra={"file_only": True})
        print(f"error: {e}", file=sys.stderr)
        if isinstance(e, checkpoint.CheckpointWriteError | metrics.MetricsWriteError):
            print(checkpoint.stopped_message(run_dir, "stopped"), file=sys.stderr)
        elif created:
            _remove_unused(run_dir, log_file)
        return 2
    except KeyboardInterrupt as e:
        return cli.interrupted(e, checkpoint.stopped_message(run_dir, "interrupted"))
    return 0
