"""Orbax checkpoints of a training-state pytree, with the resolved config beside them.

Layout of a run directory::

    RUN_DIR/config.json              resolved config, rewritten by every save
    RUN_DIR/checkpoints/<step>/      one orbax checkpoint per kept step, items:
        state/                       the pytree, flattened to {"path.to.leaf": array}
        config/                      the config dict this step was saved with (if given)

The state is stored flat (``mjx_parkour.leaf_tree``), keyed by the dotted key path of each leaf
(``jax.tree_util.keystr(path, simple=True, separator=".")``, e.g. ``params.actor.Dense_0.kernel``
or ``opt_state.0.mu.w``), so the checkpoint does not depend on how orbax treats custom pytree nodes
(``flax.struct`` dataclasses, optax NamedTuples) and a mismatch can be reported leaf by leaf.

Typed PRNG keys (``jax.random.key``) are stored as their raw ``uint32`` ``key_data``; a typed key in
the restore target is rebuilt with ``wrap_key_data`` and the target's key implementation. Raw
``uint32`` keys (``jax.random.PRNGKey``) are ordinary arrays. A checkpoint written from one form
restores into the other as long as the ``key_data`` shapes agree.

Orbax writes each step to a temporary directory and renames it when complete, so an interrupted
save never leaves a half-written ``<step>``. Orbax silently skips saves whose step is not greater
than the latest one; :meth:`Checkpointer.save` raises instead, and never overwrites a step.
"""

from __future__ import annotations

import atexit
import json
import os
import threading
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from mjx_parkour import configlib, leaf_tree

CHECKPOINT_DIR = "checkpoints"
CONFIG_FILE = "config.json"
STATE_ITEM = "state"
CONFIG_ITEM = "config"
DEFAULT_KEEP = 3

PyTree = Any


class Checkpointer:
    """One orbax ``CheckpointManager`` for one run directory; use as a context manager.

    By default ``save`` is synchronous: the checkpoint is complete on disk when it returns, so no
    exit path can lose it. With ``async_save=True``, ``save`` returns once the arrays are on the
    host and orbax writes the files on background threads; the caller must then ``close()`` (or
    use ``with``) before the process ends. An exit hook closes open checkpointers, which rescues
    the last async save on Python 3.11, but on Python 3.12+ no new thread can start once the
    interpreter begins shutting down, so orbax cannot finish it there. Either way, a save that
    does not finish leaves only an orbax temporary directory; earlier steps stay intact.
    """

    def __init__(
        self,
        run_dir: str | os.PathLike,
        *,
        keep: int | None = DEFAULT_KEEP,
        async_save: bool = False,
    ) -> None:
        """Opens (creating if needed) ``run_dir/checkpoints``.

        Args:
            run_dir: the run directory.
            keep: how many of the newest checkpoints to keep; None keeps all. Older ones, including
                ones already on disk from an earlier process, are deleted after the next save.
            async_save: write checkpoints on background threads; see the class docstring.
        """
        if keep is not None and keep < 1:
            raise ValueError(f"keep must be >= 1 or None, got {keep}")
        self.run_dir = Path(run_dir)
        self._manager = ocp.CheckpointManager(
            (self.run_dir / CHECKPOINT_DIR).absolute(),
            options=ocp.CheckpointManagerOptions(
                max_to_keep=keep, enable_async_checkpointing=async_save, create=True
            ),
            item_handlers=_item_handlers(),
        )
        self._closed = False
        _register_exit_hook()
        _OPEN.add(self)

    def save(
        self, step: int, state: PyTree, config_dict: Mapping[str, Any] | Any | None = None
    ) -> Path:
        """Saves ``state`` as checkpoint ``step`` and writes ``run_dir/config.json``.

        Args:
            step: a non-negative int greater than every step already saved in this run.
            state: pytree of jax/numpy arrays (typed PRNG keys allowed) and Python scalars.
            config_dict: resolved config, a JSON-compatible mapping or a config dataclass; written
                to ``run_dir/config.json`` and stored in the checkpoint. None skips both.
        Returns:
            The checkpoint's directory (complete once ``wait_until_finished`` returns).
        Raises:
            ValueError: bad step, step already saved or not after the latest step, or a leaf that
                cannot be stored. Nothing on disk is changed in that case.
        """
        if self._closed:
            raise ValueError(f"Checkpointer for {str(self.run_dir)!r} is closed")
        if isinstance(step, bool) or not isinstance(step, int | np.integer) or step < 0:
            raise ValueError(f"step must be a non-negative int, got {step!r}")
        step = int(step)
        steps = self.all_steps()
        if step in steps:
            raise ValueError(
                f"checkpoint step {step} already exists in {str(self.checkpoint_dir)!r}; "
                "refusing to overwrite it"
            )
        if steps and step < steps[-1]:
            raise ValueError(
                f"cannot save step {step}: it is before the latest checkpoint {steps[-1]} in "
                f"{str(self.checkpoint_dir)!r} (orbax only saves increasing steps)"
            )
        items: dict[str, Any] = {STATE_ITEM: ocp.args.StandardSave(leaf_tree.to_storable(state))}
        config_json = None if config_dict is None else configlib.to_dict(config_dict)
        if config_json is not None:
            items[CONFIG_ITEM] = ocp.args.JsonSave(config_json)
        if not self._manager.save(step, args=ocp.args.Composite(**items)):
            raise ValueError(f"orbax declined to save step {step} in {str(self.checkpoint_dir)!r}")
        if config_json is not None:
            configlib.save_json(config_json, self.run_dir / CONFIG_FILE)
        return self.checkpoint_dir / str(step)

    @property
    def checkpoint_dir(self) -> Path:
        """``run_dir/checkpoints``."""
        return self.run_dir / CHECKPOINT_DIR

    def all_steps(self) -> list[int]:
        """Completed steps on disk, ascending (includes a save still being written)."""
        return sorted(self._manager.all_steps())

    def latest_step(self) -> int | None:
        """Newest step, or None if there are no checkpoints."""
        steps = self.all_steps()
        return steps[-1] if steps else None

    def wait_until_finished(self) -> None:
        """Blocks until every pending asynchronous save is on disk."""
        self._manager.wait_until_finished()

    def close(self) -> None:
        """Waits for pending saves and releases the manager; further saves raise."""
        if self._closed:
            return
        self._closed = True
        try:
            self._manager.wait_until_finished()
        finally:
            self._manager.close()
            _OPEN.discard(self)

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def save(
    run_dir: str | os.PathLike,
    step: int,
    state: PyTree,
    config_dict: Mapping[str, Any] | Any | None,
    *,
    keep: int | None = DEFAULT_KEEP,
) -> Path:
    """Saves ``state`` as ``run_dir/checkpoints/<step>`` synchronously.

    Same arguments and errors as :meth:`Checkpointer.save`; keeps the newest ``keep`` checkpoints.
    Returns the checkpoint directory, complete on return.
    """
    with Checkpointer(run_dir, keep=keep, async_save=False) as checkpointer:
        return checkpointer.save(step, state, config_dict)


def all_steps(run_dir: str | os.PathLike) -> list[int]:
    """Completed checkpoint steps in ``run_dir``, ascending; [] if it has none or does not exist."""
    directory = Path(run_dir) / CHECKPOINT_DIR
    if not directory.is_dir():
        return []
    manager = _read_manager(directory)
    try:
        return sorted(manager.all_steps())
    finally:
        manager.close()


def latest_step(run_dir: str | os.PathLike) -> int | None:
    """Newest checkpoint step in ``run_dir``, or None if there is none."""
    steps = all_steps(run_dir)
    return steps[-1] if steps else None


def restore(
    run_dir: str | os.PathLike, target: PyTree, step: int | None = None, partial: bool = False
) -> tuple[int, PyTree]:
    """Restores a checkpoint into the structure, dtypes and shardings of ``target``.

    Args:
        run_dir: the run directory given to :func:`save`.
        target: a pytree like the saved one: concrete arrays, or ``jax.ShapeDtypeStruct`` leaves
            (e.g. from ``jax.eval_shape``; a struct without sharding restores onto the default
            device). Typed-key leaves come back as typed keys; numpy leaves as numpy; Python
            scalars as the same Python type. Dtypes are cast to the target's within one kind
            (float32 -> bfloat16); a change of kind (int -> float) is a mismatch.
        step: which step; None means the latest.
        partial: ``target`` may hold only some of the saved leaves (e.g. a ``Carry`` whose
            ``env_state`` is None, to read the params of a run saved under another env
            config); the others are read but not returned.
    Returns:
        ``(step, state)``.
    Raises:
        FileNotFoundError: ``run_dir`` does not exist or holds no checkpoints.
        ValueError: ``step`` is not on disk (lists the available steps), or the checkpoint does
            not match ``target`` (names the first mismatching leaves and their shapes).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory {str(run_dir)!r} does not exist")
    steps = all_steps(run_dir)
    if not steps:
        raise FileNotFoundError(f"no checkpoints in {str(run_dir / CHECKPOINT_DIR)!r}")
    if step is None:
        step = steps[-1]
    elif step not in steps:
        raise ValueError(
            f"no checkpoint step {step} in {str(run_dir / CHECKPOINT_DIR)!r}; "
            f"available steps: {', '.join(map(str, steps))}"
        )
    leaves, treedef = jax.tree_util.tree_flatten_with_path(target)
    names = leaf_tree.leaf_names(leaves)
    abstract = {
        name: leaf_tree.abstract(leaf)
        for name, (_, leaf) in zip(names, leaves, strict=True)
        if not leaf_tree.is_empty(leaf)
    }
    manager = _read_manager(run_dir / CHECKPOINT_DIR)
    try:
        metadata = manager.item_metadata(step)[STATE_ITEM]
        stored = getattr(metadata, "tree", metadata)
        leaf_tree.check_matches(
            stored, abstract, f"checkpoint step {step} in {str(run_dir)!r}", partial=partial
        )
        # Orbax restores whole trees: the leaves not asked for are read onto the host.
        rest = {n: np.empty(m.shape, m.dtype) for n, m in stored.items() if n not in abstract}
        restored = manager.restore(
            step,
            args=ocp.args.Composite(**{STATE_ITEM: ocp.args.StandardRestore({**abstract, **rest})}),
        )[STATE_ITEM]
    finally:
        manager.close()
    out = [
        leaf_tree.empty_like(leaf)
        if leaf_tree.is_empty(leaf)
        else leaf_tree.from_stored(restored[name], leaf)
        for name, (_, leaf) in zip(names, leaves, strict=True)
    ]
    return step, jax.tree_util.tree_unflatten(treedef, out)


def read_config(run_dir: str | os.PathLike, step: int | None = None) -> dict[str, Any]:
    """The config dict of a run: ``run_dir/config.json``, or the one stored with ``step``.

    Raises:
        FileNotFoundError: no such file, or that step was saved without a config.
    """
    run_dir = Path(run_dir)
    if step is None:
        path = run_dir / CONFIG_FILE
        if not path.is_file():
            raise FileNotFoundError(f"no {CONFIG_FILE} in {str(run_dir)!r}")
        return json.loads(path.read_text())
    if not (run_dir / CHECKPOINT_DIR / str(step) / CONFIG_ITEM).is_dir():
        raise FileNotFoundError(f"checkpoint step {step} in {str(run_dir)!r} has no stored config")
    manager = _read_manager(run_dir / CHECKPOINT_DIR)
    try:
        args = ocp.args.Composite(**{CONFIG_ITEM: ocp.args.JsonRestore()})
        return manager.restore(step, args=args)[CONFIG_ITEM]
    finally:
        manager.close()


_OPEN: weakref.WeakSet[Checkpointer] = weakref.WeakSet()
_exit_hook_registered = False


def _close_open_checkpointers() -> None:
    for checkpointer in list(_OPEN):
        checkpointer.close()


def _register_exit_hook() -> None:
    # Orbax finishes async saves on concurrent.futures threads, which stop in threading._shutdown,
    # before atexit handlers run. threading's own exit hooks run last-registered first, so this
    # one runs before that. It cannot help on Python 3.12+, which refuses new threads by then.
    global _exit_hook_registered
    if _exit_hook_registered:
        return
    _exit_hook_registered = True
    register = getattr(threading, "_register_atexit", None)  # private, present in 3.9-3.13
    if register is not None:
        register(_close_open_checkpointers)
    atexit.register(_close_open_checkpointers)


def _item_handlers() -> dict[str, ocp.CheckpointHandler]:
    return {STATE_ITEM: ocp.StandardCheckpointHandler(), CONFIG_ITEM: ocp.JsonCheckpointHandler()}


def _read_manager(directory: Path) -> ocp.CheckpointManager:
    # create=False and no max_to_keep: reading never creates or deletes anything.
    return ocp.CheckpointManager(
        directory.absolute(),
        options=ocp.CheckpointManagerOptions(create=False, enable_async_checkpointing=False),
        item_handlers=_item_handlers(),
    )
