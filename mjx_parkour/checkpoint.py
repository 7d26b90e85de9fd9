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
A run of ``num_seeds=N`` stores the same leaves with a leading seed axis of N (all but the
iteration and the update counter, which its seeds share); a one-seed run's have none.

Typed PRNG keys (``jax.random.key``) are stored as their raw ``uint32`` ``key_data``; a typed key in
the restore target is rebuilt with ``wrap_key_data`` and the target's key implementation. Raw
``uint32`` keys (``jax.random.PRNGKey``) are ordinary arrays. A checkpoint written from one form
restores into the other as long as the ``key_data`` shapes agree.

Orbax writes each step to a temporary directory and renames it when complete, so an interrupted
save never leaves a half-written ``<step>``; a failed save removes its temporary directory and
raises :class:`CheckpointWriteError`. Orbax silently skips saves whose step is not greater than the
latest one; :meth:`Checkpointer.save` raises instead, and never overwrites a step.

Each finished step gets ``<step>/mjx_parkour_manifest.json`` (size and SHA-256 of every file), so
:func:`verify` finds a truncated, deleted or altered file before a restore reads it; a step without
one (saved before manifests, or killed between orbax's rename and the manifest) is checked for the
files orbax needs. :func:`restore` of the latest step skips, with a warning naming the path, a step
that fails verification or reading, and uses the newest complete one. Old steps are deleted
crash-safely: renamed to ``.deleting-<step>`` first (no longer a step), then removed; a leftover
is removed when the next Checkpointer opens.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import logging
import os
import shutil
import threading
import time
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
MANIFEST_FILE = "mjx_parkour_manifest.json"
TRASH_PREFIX = ".deleting-"
# What orbax needs to restore a step that has no manifest (its own step metadata is optional).
_REQUIRED_FILES = (f"{STATE_ITEM}/_METADATA",)
_TMP_SUFFIX = ".orbax-checkpoint-tmp"  # orbax's temporary step directories: <step><suffix>

PyTree = Any
log = logging.getLogger("mjx_parkour.checkpoint")


class CorruptCheckpointError(ValueError):
    """A checkpoint step is incomplete or damaged; the message names the step's path."""


class CheckpointWriteError(OSError):
    """A checkpoint could not be written (disk full, read-only); nothing older was touched."""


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
        self.keep = keep
        _remove_leftovers(self.checkpoint_dir)
        self._manager = ocp.CheckpointManager(
            self.checkpoint_dir.absolute(),
            # Retention is ours (_apply_retention): orbax deletes old steps in place.
            options=ocp.CheckpointManagerOptions(
                max_to_keep=None, enable_async_checkpointing=async_save, create=True
            ),
            item_handlers=_item_handlers(),
        )
        self._pending: list[int] = []  # saved steps not yet given a manifest
        self._saved_any = False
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
            CheckpointWriteError: the files could not be written (its temporary directory is
                removed; earlier steps are intact).
        """
        if self._closed:
            raise ValueError(f"Checkpointer for {str(self.run_dir)!r} is closed")
        if isinstance(step, bool) or not isinstance(step, int | np.integer) or step < 0:
            raise ValueError(f"step must be a non-negative int, got {step!r}")
        step = int(step)
        self._finish_pending()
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
        try:
            saved = self._manager.save(step, args=ocp.args.Composite(**items))
            if saved:
                self._pending.append(step)
                self._saved_any = True
                self._finish_pending(wait=False)
        except Exception as e:
            _remove_tmp_dirs(self.checkpoint_dir, step)
            raise CheckpointWriteError(
                f"could not write checkpoint {step} to {str(self.checkpoint_dir)!r}: "
                f"{_first_line(e)}"
            ) from e
        if not saved:
            raise ValueError(f"orbax declined to save step {step} in {str(self.checkpoint_dir)!r}")
        if config_json is not None:
            configlib.save_json(config_json, self.run_dir / CONFIG_FILE)
        return self.checkpoint_dir / str(step)

    @property
    def checkpoint_dir(self) -> Path:
        """``run_dir/checkpoints``."""
        return self.run_dir / CHECKPOINT_DIR

    def all_steps(self) -> list[int]:
        """Steps on disk, ascending, complete or not (an async save counts once finished)."""
        return _step_dirs(self.checkpoint_dir)

    def latest_step(self) -> int | None:
        """Newest step, or None if there are no checkpoints."""
        steps = self.all_steps()
        return steps[-1] if steps else None

    def wait_until_finished(self) -> None:
        """Blocks until every pending asynchronous save is on disk (with its manifest)."""
        self._finish_pending()

    def close(self) -> None:
        """Waits for pending saves and releases the manager; further saves raise."""
        if self._closed:
            return
        self._closed = True
        try:
            self._finish_pending()
        finally:
            self._manager.close()
            _OPEN.discard(self)

    def _finish_pending(self, wait: bool = True) -> None:
        # A step is finalized (renamed) once orbax has finished it: only then the manifest.
        if wait:
            self._manager.wait_until_finished()
        elif self._manager.is_saving_in_progress():
            return
        while self._pending:
            step = self._pending.pop(0)
            _write_manifest(self.checkpoint_dir / str(step))
        self._apply_retention()

    def _apply_retention(self) -> None:
        if self.keep is None or not self._saved_any:
            return
        steps = _step_dirs(self.checkpoint_dir)
        for step in steps[: max(len(steps) - self.keep, 0)]:
            _remove_step(self.checkpoint_dir, step)
        if hasattr(self._manager, "reload"):
            self._manager.reload()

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
    """Checkpoint steps in ``run_dir``, ascending, complete or not; [] if none or no directory."""
    return _step_dirs(Path(run_dir) / CHECKPOINT_DIR)


def latest_step(run_dir: str | os.PathLike) -> int | None:
    """Newest checkpoint step in ``run_dir`` (complete or not), or None if there is none."""
    steps = all_steps(run_dir)
    return steps[-1] if steps else None


def verify(run_dir: str | os.PathLike, step: int) -> str | None:
    """Checks checkpoint ``step`` of ``run_dir`` without reading its arrays.

    With a manifest, every listed file must exist with its size and SHA-256; without one, the
    files orbax needs must exist.

    Returns:
        None if the step is complete, else what is wrong, naming the file.
    """
    step_dir = Path(run_dir) / CHECKPOINT_DIR / str(step)
    if not step_dir.is_dir():
        return f"{step_dir} does not exist"
    manifest = step_dir / MANIFEST_FILE
    if not manifest.is_file():
        for name in _REQUIRED_FILES:
            if not (step_dir / name).is_file():
                return f"{step_dir / name} is missing"
        return None
    try:
        entries = json.loads(manifest.read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        return f"{manifest} is unreadable ({_first_line(e)})"
    for name, (size, digest) in sorted(entries.items()):
        path = step_dir / name
        if not path.is_file():
            return f"{path} is missing"
        actual = path.stat().st_size
        if actual != size:
            return f"{path} has {actual} bytes, {size} when saved (truncated or overwritten)"
        if _sha256(path) != digest:
            return f"{path} does not match the checksum it was saved with"
    return None


def complete_steps(run_dir: str | os.PathLike) -> list[int]:
    """The steps of ``run_dir`` that pass :func:`verify`, ascending."""
    return [s for s in all_steps(run_dir) if verify(run_dir, s) is None]


def select_step(run_dir: str | os.PathLike, step: int | None = None) -> int:
    """The step to read: ``step`` if it is complete, else (None) the newest complete step.

    Each newer step that fails :func:`verify` is skipped with a warning naming its path.

    Raises:
        FileNotFoundError: ``run_dir`` does not exist or holds no checkpoints.
        ValueError: ``step`` is not on disk (lists the steps there).
        CorruptCheckpointError: ``step`` (or, for None, every step) is incomplete or damaged.
    """
    run_dir = Path(run_dir)
    problems: list[str] = []
    for candidate in _steps_to_try(run_dir, step):
        problem = verify(run_dir, candidate)
        if problem is None:
            return candidate
        _skip(run_dir, candidate, problem, step, problems)
    raise _none_complete(run_dir, problems)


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
        step: which step; None means the newest complete one: a newer step that fails
            :func:`verify` or cannot be read is skipped with a warning naming its path.
        partial: ``target`` may hold only some of the saved leaves (e.g. a ``Carry`` whose
            ``env_state`` is None, to read the params of a run saved under another env
            config); the others are read but not returned.
    Returns:
        ``(step, state)``.
    Raises:
        FileNotFoundError: ``run_dir`` does not exist or holds no checkpoints.
        ValueError: ``step`` is not on disk (lists the available steps), or the checkpoint does
            not match ``target`` (names the first mismatching leaves and their shapes).
        CorruptCheckpointError: ``step`` (for None: every step) is incomplete or unreadable.
    """
    run_dir = Path(run_dir)
    problems: list[str] = []
    for candidate in _steps_to_try(run_dir, step):
        problem = verify(run_dir, candidate)
        if problem is None:
            try:
                return candidate, _restore_step(run_dir, target, candidate, partial)
            except CorruptCheckpointError as e:
                problem = str(e)
        _skip(run_dir, candidate, problem, step, problems)
    raise _none_complete(run_dir, problems)


def read_config(run_dir: str | os.PathLike, step: int | None = None) -> dict[str, Any]:
    """The config dict of a run: ``run_dir/config.json``, or the one stored with ``step``.

    Raises:
        FileNotFoundError: no such file, or that step was saved without a config.
        CorruptCheckpointError: the step's stored config cannot be read.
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
    except Exception as e:
        raise CorruptCheckpointError(
            f"cannot read the config stored in {run_dir / CHECKPOINT_DIR / str(step)}: "
            f"{_first_line(e)}"
        ) from e
    finally:
        manager.close()


def set_aside(run_dir: str | os.PathLike, steps: list[int]) -> Path | None:
    """Moves checkpoint ``steps`` to ``run_dir/set_aside/<time>/`` (kept, no longer steps).

    A run resumed from an earlier step would otherwise meet them when it saves the same steps.
    Returns the directory they went to, or None if ``steps`` is empty.
    """
    if not steps:
        return None
    target = Path(run_dir) / "set_aside" / time.strftime("%Y%m%d-%H%M%S")
    target.mkdir(parents=True, exist_ok=True)
    for step in steps:
        os.replace(Path(run_dir) / CHECKPOINT_DIR / str(step), target / str(step))
    return target


def directory_bytes(path: str | os.PathLike) -> int:
    """Total size of the files under ``path`` (0 if it does not exist)."""
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def _steps_to_try(run_dir: Path, step: int | None) -> list[int]:
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory {str(run_dir)!r} does not exist")
    steps = all_steps(run_dir)
    if not steps:
        raise FileNotFoundError(f"no checkpoints in {str(run_dir / CHECKPOINT_DIR)!r}")
    if step is None:
        return steps[::-1]
    if step not in steps:
        raise ValueError(
            f"no checkpoint step {step} in {str(run_dir / CHECKPOINT_DIR)!r}; "
            f"available steps: {', '.join(map(str, steps))}"
        )
    return [step]


def _skip(run_dir: Path, step: int, problem: str, asked: int | None, problems: list[str]) -> None:
    """Warns about a damaged step and goes on; raises instead if it was the step asked for."""
    if asked is not None:
        others = [s for s in all_steps(run_dir) if s != step and verify(run_dir, s) is None]
        hint = ", ".join(map(str, others)) or "none"
        raise CorruptCheckpointError(
            f"checkpoint step {step} is incomplete or damaged: {problem} (complete steps: {hint})"
        )
    log.warning("skipping damaged checkpoint %s: %s", run_dir / CHECKPOINT_DIR / str(step), problem)
    problems.append(problem)


def _none_complete(run_dir: Path, problems: list[str]) -> CorruptCheckpointError:
    return CorruptCheckpointError(
        f"no complete checkpoint in {str(run_dir / CHECKPOINT_DIR)!r}: " + "; ".join(problems)
    )


def _restore_step(run_dir: Path, target: PyTree, step: int, partial: bool) -> PyTree:
    leaves, treedef = jax.tree_util.tree_flatten_with_path(target)
    names = leaf_tree.leaf_names(leaves)
    abstract = {
        name: leaf_tree.abstract(leaf)
        for name, (_, leaf) in zip(names, leaves, strict=True)
        if not leaf_tree.is_empty(leaf)
    }
    step_dir = run_dir / CHECKPOINT_DIR / str(step)
    manager = _read_manager(run_dir / CHECKPOINT_DIR)
    try:
        try:
            metadata = manager.item_metadata(step)[STATE_ITEM]
            stored = dict(getattr(metadata, "tree", metadata))
        except Exception as e:
            raise CorruptCheckpointError(f"{step_dir}: {_first_line(e)}") from e
        leaf_tree.check_matches(
            stored, abstract, f"checkpoint step {step} in {str(run_dir)!r}", partial=partial
        )
        # Orbax restores whole trees: the leaves not asked for are read onto the host.
        rest = {n: np.empty(m.shape, m.dtype) for n, m in stored.items() if n not in abstract}
        args = ocp.args.Composite(**{STATE_ITEM: ocp.args.StandardRestore({**abstract, **rest})})
        try:
            restored = manager.restore(step, args=args)[STATE_ITEM]
        except Exception as e:
            raise CorruptCheckpointError(f"{step_dir}: {_first_line(e)}") from e
    finally:
        manager.close()
    out = [
        leaf_tree.empty_like(leaf)
        if leaf_tree.is_empty(leaf)
        else leaf_tree.from_stored(restored[name], leaf)
        for name, (_, leaf) in zip(names, leaves, strict=True)
    ]
    return jax.tree_util.tree_unflatten(treedef, out)


def _step_dirs(directory: Path) -> list[int]:
    if not directory.is_dir():
        return []
    return sorted(int(p.name) for p in directory.iterdir() if p.name.isdigit() and p.is_dir())


def _sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _write_manifest(step_dir: Path) -> None:
    files = {
        str(p.relative_to(step_dir)): [p.stat().st_size, _sha256(p)]
        for p in sorted(step_dir.rglob("*"))
        if p.is_file() and not p.name.startswith(MANIFEST_FILE)
    }
    tmp = step_dir / f"{MANIFEST_FILE}.tmp"
    tmp.write_text(json.dumps({"files": files}))
    os.replace(tmp, step_dir / MANIFEST_FILE)


def _remove_step(directory: Path, step: int) -> None:
    # Renamed first, atomically: from then on it is no step, however the deletion ends.
    trash = directory / f"{TRASH_PREFIX}{step}"
    if trash.exists():
        shutil.rmtree(trash)
    os.replace(directory / str(step), trash)
    shutil.rmtree(trash)


def _remove_leftovers(directory: Path) -> None:
    if not directory.is_dir():
        return
    for p in directory.iterdir():
        if p.name.startswith(TRASH_PREFIX) or _TMP_SUFFIX in p.name:
            shutil.rmtree(p, ignore_errors=True)


def _remove_tmp_dirs(directory: Path, step: int) -> None:
    if directory.is_dir():
        for p in directory.glob(f"{step}{_TMP_SUFFIX}*"):
            shutil.rmtree(p, ignore_errors=True)


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}".rstrip(": ")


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
