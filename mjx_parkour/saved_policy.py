"""A trained agent as a run directory keeps it: the run's config and a checkpoint's policy item.

Evaluation, rendering, export and distillation's ``teacher=`` read a run of ``mjx_parkour.train``
here, without its training state: only the policy item (the agent's params) is read, into a
target built from the config's networks by ``jax.eval_shape``, so nothing is compiled and a run
saved under another env (e.g. another contact budget) reads too. A checkpoint saved before items
(one state: the whole ``train_step.Carry``) reads the same way, from its ``agent.params``.

A run of ``num_seeds=N`` keeps one agent per seed, leaves [N, ...]: :func:`restore_params`
picks one (``seed=``), :func:`restore_seed_params` gives them all. :func:`save` writes a
policy-only run directory (``mjx_parkour.export``), which reads like the run but cannot resume.
"""

from __future__ import annotations

from pathlib import Path

import jax

from agents import networks as networks_lib
from mjx_parkour import checkpoint
from mjx_parkour.config import TrainConfig, configlib
from mjx_parkour.train import train, train_step


def load_config(run_dir: str | Path, step: int | None = None) -> tuple[TrainConfig, int]:
    """The run's TrainConfig (stored with the step, else config.json) and the resolved step.

    The step is ``step`` or, for None, the newest complete one (see ``checkpoint.select_step``).

    Raises:
        FileNotFoundError: no run directory, no checkpoints, or no config.
        ValueError: the step is not on disk, or the config is invalid.
        checkpoint.CorruptCheckpointError: the step (for None: every step) is damaged.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"checkpoint directory {str(run_dir)!r} does not exist")
    if not checkpoint.all_steps(run_dir):
        raise FileNotFoundError(
            f"no checkpoints in {str(run_dir / checkpoint.CHECKPOINT_DIR)!r}; "
            "checkpoint= must be a run directory written by mjx_parkour.train"
        )
    # A damaged newest step is skipped with a warning naming it; a damaged step= raises.
    step = checkpoint.select_step(run_dir, step)
    try:
        config_dict = checkpoint.read_config(run_dir, step)
    except FileNotFoundError:
        config_dict = checkpoint.read_config(run_dir)
    cfg = configlib.from_dict(TrainConfig, config_dict)
    configlib.validate_tree(cfg)
    return cfg, step


def check_seed(run_dir: str | Path, config: TrainConfig, seed: int | None) -> None:
    """Raises ValueError unless ``seed`` picks one agent of the run (None: its only one)."""
    seeds = ", ".join(map(str, config.seeds))
    if seed is None and config.num_seeds > 1:
        raise ValueError(
            f"{run_dir} holds the agents of {config.num_seeds} seeds ({seeds}); pick one: "
            f"python -m mjx_parkour.export checkpoint={run_dir} seed=S out=DIR writes seed S "
            "alone to DIR"
        )
    if seed is not None and seed not in config.seeds:
        raise ValueError(f"seed {seed} is not a seed of {run_dir}; its seeds: {seeds}")


def params_target(config: TrainConfig) -> networks_lib.Params:
    """The policy item's shapes and dtypes (``jax.ShapeDtypeStruct`` leaves, with the seed axis
    of a ``num_seeds > 1`` run), from the config's networks; nothing is run."""
    params = jax.eval_shape(train_step.make_networks(config).init, jax.random.key(0))
    if config.num_seeds == 1:
        return params
    return jax.tree.map(
        lambda x: jax.ShapeDtypeStruct((config.num_seeds, *x.shape), x.dtype), params
    )


def restore_seed_params(run_dir: str | Path, config: TrainConfig, step: int) -> networks_lib.Params:
    """The params of every seed of the run: leaves [num_seeds, ...] (a one-seed run: its own,
    without a seed axis).

    Raises:
        ValueError: the checkpoint was saved with another network (names the mismatching
            leaves), or holds no policy.
    """
    target = {checkpoint.POLICY_ITEM: params_target(config)}
    _, items = checkpoint.restore(run_dir, target, step, legacy=train.LEGACY_PREFIXES)
    return items[checkpoint.POLICY_ITEM]


def restore_params(
    run_dir: str | Path, config: TrainConfig, step: int, seed: int | None = None
) -> networks_lib.Params:
    """One agent's params of checkpoint ``step``: the run's, or seed ``seed``'s of a
    ``num_seeds > 1`` run (one of ``config.seeds``), which without it raises a ValueError that
    says how to export one seed."""
    check_seed(run_dir, config, seed)
    params = restore_seed_params(run_dir, config, step)
    if config.num_seeds == 1:
        return params
    return jax.tree.map(lambda x: x[config.seeds.index(seed)], params)


def load(
    run_dir: str | Path, step: int | None = None, seed: int | None = None
) -> tuple[TrainConfig, int, networks_lib.Params]:
    """``(config, step, params)`` of one agent of a run (see :func:`load_config` and
    :func:`restore_params`); ``step`` None: the newest complete one."""
    config, step = load_config(run_dir, step)
    return config, step, restore_params(run_dir, config, step, seed)


def save(out_dir: str | Path, step: int, params: networks_lib.Params, config: TrainConfig) -> Path:
    """Writes a policy-only run directory: checkpoint ``step`` holding ``params`` as its policy
    item, and ``config``; it reads like a run of ``mjx_parkour.train`` and cannot resume."""
    return checkpoint.save(out_dir, step, {checkpoint.POLICY_ITEM: params}, config)
