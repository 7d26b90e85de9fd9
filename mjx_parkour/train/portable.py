"""A portable training state: what training needs to go on on another machine, without env physics.

A full checkpoint resumes bitwise (``resume=RUN_DIR``) but holds every env's physics state (about
28 KB an env) and wants the same number of envs and devices. Training goes on from much less: the
agent (params and optimizer states), its learning rate and update counter, the iteration, the
PRNG key, and each env's curriculum level and terrain column. That is a portable state::

    python -m mjx_parkour.export checkpoint=RUN_DIR out=DIR training=true    writes it
    python -m mjx_parkour.train continue_from=DIR [run_dir=NEW] [env.num_envs=N]   goes on

DIR is a policy export (``config.json`` and ``checkpoints/<step>/policy``, which evaluate and
render read) with, beside it:

    training_state.npz    the rest of the agent (optimizer states, rate, update counter), the PRNG
                          key's data, the iteration and each env's level and column, each leaf
                          named by its dotted key path as checkpoints name them
    training_state.json   what it is: format, step, env steps, envs and seeds, the level histogram
                          per column, the run it came from, the npz's size and SHA-256
    metrics.jsonl         the run's rows through the step: the curve a continuation extends

``continue_from=`` writes a new run directory at the state's iteration (:func:`start_run`): its
config, whose ``continued_from`` says where it came from, the rows and their TensorBoard events,
and a checkpoint whose env states are new, drawn at the saved levels and columns for any number
of envs (``wrappers.resample_levels``); the trainer then resumes that directory, so the iteration,
the DR schedule and the curves go on. It is not bitwise, as ``resume=`` of the full run is: the
envs' physics, episode clocks and DR draws are new. With ``num_seeds=N`` every per-seed leaf has
the seed axis and each seed's levels are resampled on their own.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

import mjx_parkour.quiet_mjx  # noqa: F401  (before envs: keeps MJX's warp message off stdout)
from agents import ppo
from envs import parkour_env, wrappers
from mjx_parkour import checkpoint, leaf_tree
from mjx_parkour.config import TrainConfig, configlib
from mjx_parkour.train import metrics, train_step

STATE_FILE = "training_state.npz"
INFO_FILE = "training_state.json"
ROWS_FILE = "metrics.jsonl"  # a run directory's rows, as mjx_parkour.train writes them
TB_DIR = "tb"  # a run directory's TensorBoard events, likewise
FORMAT = 1
# Settings a continuation cannot change: the state was made for them.
FIXED = {
    "seed": "the state holds the run's PRNG key",
    "num_seeds": "the state holds one agent per seed",
    "env.terrain.num_rows": "the saved levels and columns index the terrain grid",
    "env.terrain.num_cols": "the saved levels and columns index the terrain grid",
}
# Folded into the saved key for the new env states, so that the run's own key goes on unchanged.
_ENV_KEY = 1

log = logging.getLogger("mjx_parkour.train")


@struct.dataclass
class PortableState:
    """What training needs to go on elsewhere. With num_seeds > 1 each leaf has a leading seed
    axis, but the iteration and the update counter, which the seeds share (``SEED_AXES``)."""

    agent: ppo.AgentState  # params None in the npz: the export's policy item holds them
    key: jax.Array  # the run's PRNG key
    iteration: jax.Array  # [] int32, completed iterations
    level: jax.Array  # [num_envs] int32, each env's curriculum row
    col: jax.Array  # [num_envs] int32, each env's terrain column


def target(cfg: TrainConfig, num_envs: int) -> PortableState:
    """The state's shapes and dtypes (``jax.ShapeDtypeStruct`` leaves) for ``cfg``'s networks,
    optimizers and seeds and ``num_envs`` envs; nothing is run."""
    networks = train_step.make_networks(cfg)

    def init(key):
        return ppo.init_agent(networks, key, cfg.ppo)

    seeds = () if cfg.num_seeds == 1 else (cfg.num_seeds,)
    if seeds:
        keys = jax.eval_shape(lambda: jax.vmap(jax.random.key)(jnp.arange(cfg.num_seeds)))
        agent = jax.eval_shape(jax.vmap(init, out_axes=train_step.SEED_AXES.agent), keys)
    else:
        keys = jax.eval_shape(lambda: jax.random.key(0))
        agent = jax.eval_shape(init, keys)
    tiles = jax.ShapeDtypeStruct((*seeds, num_envs), jnp.int32)
    iteration = jax.ShapeDtypeStruct((), jnp.int32)
    return PortableState(agent=agent, key=keys, iteration=iteration, level=tiles, col=tiles)


def from_run(
    run_dir: str | Path, cfg: TrainConfig, step: int, legacy: dict[str, str] | None = None
) -> PortableState:
    """The portable state of checkpoint ``step`` of a run of ``cfg``, without the params: the
    training item's agent, key and iteration and its env states' levels and columns.

    Args:
        legacy: ``checkpoint.restore``'s, for a step saved before checkpoints had items.
    Raises:
        ValueError: the step holds no training item (a policy-only export), or it does not match
            ``cfg`` (names the leaves).
    """
    t = target(cfg, cfg.env.num_envs)
    # The leaves of train.checkpoint_items' training item that a portable state keeps.
    kept = {
        "agent": t.agent.replace(params=None),
        "env_state": {"level": t.level, "col": t.col},
        "key": t.key,
        "iteration": t.iteration,
    }
    _, items = checkpoint.restore(
        run_dir, {checkpoint.TRAINING_ITEM: kept}, step, partial=True, legacy=legacy
    )
    got = items[checkpoint.TRAINING_ITEM]
    return PortableState(
        agent=got["agent"],
        key=got["key"],
        iteration=got["iteration"],
        level=got["env_state"]["level"],
        col=got["env_state"]["col"],
    )


def select_seed(state: PortableState, index: int) -> PortableState:
    """Seed ``index`` of an N-seed state, as a one-seed state."""
    agent = jax.tree.map(lambda x: x[index], state.agent.replace(num_updates=None))
    return state.replace(
        agent=agent.replace(num_updates=state.agent.num_updates),
        key=state.key[index],
        level=state.level[index],
        col=state.col[index],
    )


def write(
    out_dir: str | Path,
    state: PortableState,
    cfg: TrainConfig,
    source: dict[str, Any],
    rows: list[dict],
) -> dict[str, Any]:
    """Writes ``state`` (params None: the policy export beside it holds them), its info and the
    run's ``rows`` through its iteration into ``out_dir``; returns the info.

    Args:
        cfg: the config the state is for (the export's config.json).
        source: where the state came from (the run directory, its ``continued_from``).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    step = int(state.iteration)
    state = state.replace(agent=state.agent.replace(params=None))
    flat = {k: np.asarray(v) for k, v in leaf_tree.to_storable(state).items()}
    path = out_dir / STATE_FILE
    _atomic(path, lambda f: np.savez(f, **flat))
    rows = [r for r in rows if r.get(metrics.ITERATION_KEY, 0) <= step]
    at_step = [r["step"] for r in rows if r.get(metrics.ITERATION_KEY) == step and "step" in r]
    _atomic(out_dir / ROWS_FILE, lambda f: f.write("".join(json.dumps(r) + "\n" for r in rows)))
    info = {
        "format": FORMAT,
        "about": "a portable training state of mjx_parkour; go on from it with python -m "
        "mjx_parkour.train continue_from=DIR (new env states at these levels: not bitwise)",
        "step": step,
        "env_steps": int(at_step[-1]) if at_step else step * cfg.batch_size,
        "num_envs": int(state.level.shape[-1]),
        "seeds": list(cfg.seeds),
        "levels_per_column": _histogram(state, cfg).tolist(),
        "source": source,
        "files": {STATE_FILE: {"bytes": path.stat().st_size, "sha256": _sha256(path)}},
    }
    text = json.dumps(info, indent=2) + "\n"
    _atomic(out_dir / INFO_FILE, lambda f: f.write(text))
    return info


def _histogram(state: PortableState, cfg: TrainConfig) -> np.ndarray:
    """[(num_seeds,) num_cols, num_rows] env counts of each (column, level)."""
    rows, cols = cfg.env.terrain.num_rows, cfg.env.terrain.num_cols
    level = np.asarray(state.level).reshape(-1, state.level.shape[-1])
    col = np.asarray(state.col).reshape(level.shape)
    cells = [c * rows + lv for lv, c in zip(level, col, strict=True)]
    counts = np.stack([np.bincount(x, minlength=cols * rows) for x in cells])
    counts = counts.reshape(-1, cols, rows)
    return counts[0] if cfg.num_seeds == 1 else counts


def is_state(directory: str | Path) -> bool:
    """Whether ``directory`` holds a portable training state."""
    return (Path(directory) / INFO_FILE).is_file()


def read_info(state_dir: str | Path) -> dict[str, Any]:
    """The info of the portable state in ``state_dir``.

    Raises:
        ValueError: there is none (says what the directory is instead), or its format is not this
            version's.
    """
    state_dir = Path(state_dir)
    if not is_state(state_dir):
        steps = checkpoint.complete_steps(state_dir) if state_dir.is_dir() else []
        held = checkpoint.held_items(state_dir, steps[-1]) if steps else []
        if checkpoint.TRAINING_ITEM in held or checkpoint.LEGACY_ITEM in held:
            what = f"a run directory: resume it with resume={state_dir} (bitwise), or export"
        elif held:
            what = "a policy-only export, which evaluates but cannot train on; export"
        else:
            what = "not an export; export"
        raise ValueError(
            f"{state_dir} holds no portable training state (no {INFO_FILE}): it is {what} one "
            f"with python -m mjx_parkour.export checkpoint=RUN_DIR out=DIR training=true"
        )
    info = json.loads((state_dir / INFO_FILE).read_text())
    if info.get("format") != FORMAT:
        raise ValueError(
            f"{state_dir / INFO_FILE} is of format {info.get('format')!r}; this version reads "
            f"format {FORMAT}: export it again with this version"
        )
    return info


def read(
    state_dir: str | Path, cfg: TrainConfig, info: dict[str, Any] | None = None
) -> PortableState:
    """The portable state in ``state_dir`` for a run of ``cfg``, its params (the policy item)
    included; ``info``: :func:`read_info`'s, read again if None.

    Raises:
        ValueError: no state, a damaged file (its SHA-256 differs), or leaves that do not match
            ``cfg`` (names them).
    """
    state_dir = Path(state_dir)
    info = read_info(state_dir) if info is None else info
    path = state_dir / STATE_FILE
    want = info["files"][STATE_FILE]["sha256"]
    if not path.is_file() or _sha256(path) != want:
        problem = "is missing" if not path.is_file() else "differs from its SHA-256 in " + INFO_FILE
        raise ValueError(f"{path} {problem}: the copy is incomplete or damaged; copy it again")
    with np.load(path) as stored_file:
        stored = {name: stored_file[name] for name in stored_file.files}
    t = target(cfg, int(info["num_envs"]))
    state = _rebuild(t.replace(agent=t.agent.replace(params=None)), stored, str(path))
    _, items = checkpoint.restore(state_dir, {checkpoint.POLICY_ITEM: t.agent.params}, info["step"])
    return state.replace(agent=state.agent.replace(params=items[checkpoint.POLICY_ITEM]))


def _rebuild(abstract_state: PortableState, stored: dict[str, np.ndarray], what: str):
    target = leaf_tree.Target.of(abstract_state)
    leaf_tree.check_matches(stored, target.abstract, what)
    return target.rebuild({name: jnp.asarray(value) for name, value in stored.items()})


def check_continuation(cfg: TrainConfig, state_dir: str | Path, info: dict[str, Any]) -> dict:
    """``{dotted key: (saved, new)}`` of the settings ``cfg`` changes from the state's config.

    Raises:
        ValueError: a setting of ``FIXED`` or of the network changed, or the state is at or past
            ``cfg.num_iterations``.
    """
    saved = configlib.load_json(TrainConfig, Path(state_dir) / checkpoint.CONFIG_FILE)
    old, new = configlib.dotted(configlib.to_dict(saved)), configlib.dotted(configlib.to_dict(cfg))
    changes = {
        k: (old.get(k), v) for k, v in new.items() if old.get(k) != v and k != "continued_from"
    }
    for key, why in FIXED.items():
        if key in changes:
            before, after = changes[key]
            raise ValueError(
                f"{key} cannot change when continuing a training state ({before} -> {after}): "
                f"{why}; start a new run for it"
            )
    network = [f"{k} {a} -> {b}" for k, (a, b) in changes.items() if k.startswith("network.")]
    if network:
        raise ValueError(
            f"the network cannot change when continuing a training state ({', '.join(network)}): "
            "the saved params and optimizer states were made for it; start a new run for it"
        )
    step = int(info["step"])
    if step >= cfg.num_iterations:
        raise ValueError(
            f"{state_dir} is at iteration {step} of num_iterations={cfg.num_iterations}: nothing "
            f"to train; pass num_iterations=N with N > {step} to go on"
        )
    return changes


def start_carry(
    env: parkour_env.ParkourEnv, cfg: TrainConfig, state: PortableState
) -> train_step.Carry:
    """The carry at the state's iteration: its agent and key, and ``cfg.env.num_envs`` new env
    states at its levels and columns (``wrappers.resample_levels``, each seed's on its own),
    drawn with a key folded from the saved one."""
    cols = wrappers.columns(cfg.env.num_envs, env.num_cols)

    def levels(saved_levels, saved_cols):
        return wrappers.resample_levels(
            saved_levels, saved_cols, cfg.env.num_envs, env.num_cols, cfg.env.init_level_cap
        )

    def reset(key, seed_levels):
        return wrappers.reset_at(env, jax.random.fold_in(key, _ENV_KEY), seed_levels, cols)

    saved_levels, saved_cols = np.asarray(state.level), np.asarray(state.col)
    if cfg.num_seeds == 1:
        env_state = jax.jit(reset)(state.key, levels(saved_levels, saved_cols))
    else:
        new = np.stack([levels(lv, c) for lv, c in zip(saved_levels, saved_cols, strict=True)])
        env_state = jax.jit(jax.vmap(reset))(state.key, new)
    return train_step.Carry(
        agent=state.agent, env_state=env_state, key=state.key, iteration=state.iteration
    )


def start_run(
    cfg: TrainConfig,
    state_dir: str | Path,
    run_dir: str | Path,
    *,
    items: Callable[[train_step.Carry], checkpoint.Items],
) -> TrainConfig:
    """Writes ``run_dir`` as a run at the iteration of the portable state in ``state_dir``, for
    ``train.train(cfg, run_dir, resume=True)`` to go on with: the rows through that iteration
    and their TensorBoard events, and a checkpoint of :func:`start_carry`'s carry with its
    config (config.json), whose ``continued_from`` names the state.

    Args:
        cfg: the new run's config: the state's, with overrides (``env.num_envs`` may differ).
        items: carry -> its checkpoint items (``train.checkpoint_items``).
    Returns:
        ``cfg`` with ``continued_from`` set: the config to train with.
    Raises:
        ValueError: no state in ``state_dir``, a setting it cannot change (``check_continuation``),
            leaves that do not match (the settings that changed are listed), or a ``run_dir``
            that holds a run already. Nothing is written then.
    """
    state_dir, run_dir = Path(state_dir), Path(run_dir)
    info = read_info(state_dir)
    changes = check_continuation(cfg, state_dir, info)
    _check_new(run_dir)
    try:
        state = read(state_dir, cfg, info)
    except ValueError as e:
        listed = ", ".join(f"{k} {old} -> {new}" for k, (old, new) in changes.items())
        raise ValueError(f"{e}. Settings changed: {listed}" if changes else str(e)) from e
    step = int(state.iteration)
    source = info.get("source", {}).get("run_dir", "?")
    cfg = dataclasses.replace(
        cfg, continued_from=f"{state_dir.resolve()} (iteration {step} of {source})"
    )
    log.info(
        "continuing the training state %s at iteration %d (exported from %s, %d envs) with %d "
        "envs in a new run directory: new env states at its levels and columns, so the run "
        "goes on as training does, not bitwise as resume= of the full run would",
        state_dir,
        step,
        source,
        info["num_envs"],
        cfg.env.num_envs,
    )
    if changes:
        listed = ", ".join(f"{k} {a} -> {b}" for k, (a, b) in changes.items())
        log.info("changed settings: %s", listed)
    carry = start_carry(parkour_env.ParkourEnv(cfg.env), cfg, state)
    rows = metrics.read_jsonl(state_dir / ROWS_FILE) if (state_dir / ROWS_FILE).is_file() else []
    run_dir.mkdir(parents=True, exist_ok=True)
    _atomic(run_dir / ROWS_FILE, lambda f: f.write("".join(json.dumps(r) + "\n" for r in rows)))
    if rows:
        _write_events(run_dir / TB_DIR, rows)
    checkpoint.save(run_dir, step, items(carry), cfg)
    return cfg


def _check_new(run_dir: Path) -> None:
    held = [
        n
        for n in (checkpoint.CONFIG_FILE, ROWS_FILE)
        if (run_dir / n).is_file() and (run_dir / n).stat().st_size
    ]
    if checkpoint.all_steps(run_dir) or held:
        raise ValueError(
            f"run_dir {str(run_dir)!r} already holds a run: a continuation starts a new run "
            "directory; give another run_dir"
        )


def _write_events(logdir: Path, rows: list[dict]) -> None:
    sink = metrics.TensorBoardSink(logdir)
    try:
        for row in rows:
            values = {k: v for k, v in row.items() if k not in ("step", "wall_time")}
            sink.write(row.get("step", 0), values)
    finally:
        sink.close()


def _atomic(path: Path, write_to: Callable[[Any], None]) -> None:
    """Writes ``path`` through a temporary file beside it, renamed when complete."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    binary = path.suffix == ".npz"
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write_to(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()
