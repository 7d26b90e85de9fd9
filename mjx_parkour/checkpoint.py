"""Orbax checkpoints of named state items, with the resolved config beside them.

Layout of a run directory::

    RUN_DIR/config.json              resolved config, rewritten by every save
    RUN_DIR/checkpoints/<step>/      one orbax checkpoint per kept step, items:
        policy/                      what acting needs: the params (evaluate, render, export)
        training/                    the rest of what resuming needs: optimizer states, env
                                     state, key, iteration
        config/                      the config dict this step was saved with (if given)

The trainers name their items (``train.checkpoint_items``, ``depth_student.checkpoint_items``);
a reader restores only the items it asks for, so evaluation never reads the training state.
Each item is stored flat (``mjx_parkour.leaf_tree``), keyed by the dotted key path of each leaf
(``jax.tree_util.keystr(path, simple=True, separator=".")``, e.g. ``actor.Dense_0.kernel`` or
``agent.actor_opt_state.0.mu.w``), so the checkpoint does not depend on how orbax treats custom
pytree nodes (``flax.struct`` dataclasses, optax NamedTuples) and a mismatch can be reported leaf
by leaf. A run of ``num_seeds=N`` stores the same leaves with a leading seed axis of N (all but
the iteration and the update counter, which its seeds share); a one-seed run's have none.

Steps saved before items hold the whole state in one ``state`` item (``LEGACY_ITEM``); a reader
that passes ``legacy`` (each item's key prefix in that state) restores them as if they had
items, so old runs still evaluate and resume; their new steps are saved with items.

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
import re
import shutil
import threading
import time
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import orbax.checkpoint as ocp

from mjx_parkour import leaf_tree
from mjx_parkour.config import configlib

CHECKPOINT_DIR = "checkpoints"
CONFIG_FILE = "config.json"
POLICY_ITEM = "policy"  # what acting needs: the params
TRAINING_ITEM = "training"  # the rest of what resuming needs
LEGACY_ITEM = "state"  # a step saved before items: the whole state
CONFIG_ITEM = "config"
DEFAULT_KEEP = 3
MANIFEST_FILE = "mjx_parkour_manifest.json"
TRASH_PREFIX = ".deleting-"
# What orbax needs of each item to restore a step that has no manifest.
_ITEM_METADATA = "_METADATA"
_ITEM_NAME = re.compile(r"[a-z][a-z0-9_]*")
_TMP_SUFFIX = ".orbax-checkpoint-tmp"  # orbax's temporary step directories: <step><suffix>

PyTree = Any
Items = Mapping[str, PyTree]  # item name -> pytree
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
            # Retention is ours (_apply_retention): orbax deletes old steps in place. Items are
            # the caller's: orbax picks each one's handler from its save arguments.
            options=ocp.CheckpointManagerOptions(
                max_to_keep=None, enable_async_checkpointing=async_save, create=True
            ),
        )
        self._pending: list[int] = []  # saved steps not yet given a manifest
        self._saved_any = False
        self._closed = False
        _register_exit_hook()
        _OPEN.add(self)

    def save(
        self, step: int, items: Items, config_dict: Mapping[str, Any] | Any | None = None
    ) -> Path:
        """Saves ``items`` as checkpoint ``step`` and writes ``run_dir/config.json``.

        Args:
            step: a non-negative int greater than every step already saved in this run.
            items: item name (lower case, e.g. ``POLICY_ITEM``) -> pytree of jax/numpy arrays
                (typed PRNG keys allowed) and Python scalars.
            config_dict: resolved config, a JSON-compatible mapping or a config dataclass; written
                to ``run_dir/config.json`` and stored in the checkpoint. None skips both.
        Returns:
            The checkpoint's directory (complete once ``wait_until_finished`` returns).
        Raises:
            ValueError: bad step, step already saved or not after the latest step, a bad item
                name, or a leaf that cannot be stored. Nothing on disk is changed in that case.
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
        args = {name: ocp.args.StandardSave(tree) for name, tree in _storable(items).items()}
        config_json = None if config_dict is None else configlib.to_dict(config_dict)
        if config_json is not None:
            args[CONFIG_ITEM] = ocp.args.JsonSave(config_json)
        try:
            saved = self._manager.save(step, args=ocp.args.Composite(**args))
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
    items: Items,
    config_dict: Mapping[str, Any] | Any | None,
    *,
    keep: int | None = DEFAULT_KEEP,
) -> Path:
    """Saves ``items`` as ``run_dir/checkpoints/<step>`` synchronously.

    Same arguments and errors as :meth:`Checkpointer.save`; keeps the newest ``keep`` checkpoints.
    Returns the checkpoint directory, complete on return.
    """
    with Checkpointer(run_dir, keep=keep, async_save=False) as checkpointer:
        return checkpointer.save(step, items, config_dict)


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
        held = _held_items(step_dir)
        if not held:
            return f"{step_dir} holds no state item"
        for item in held:
            if not (step_dir / item / _ITEM_METADATA).is_file():
                return f"{step_dir / item / _ITEM_METADATA} is missing"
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


def stopped_message(run_dir: str | os.PathLike, what: str) -> str:
    """``what`` happened to the run in ``run_dir``, and what is left to continue: resume= only
    if a complete checkpoint exists."""
    run_dir = Path(run_dir)
    complete = complete_steps(run_dir) if run_dir.is_dir() else []
    if not complete:
        return f"{what} before any checkpoint was saved in {run_dir}; nothing to continue"
    return f"{what}; continue with resume={run_dir} (from iteration {complete[-1]})"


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
    run_dir: str | os.PathLike,
    targets: Items,
    step: int | None = None,
    partial: bool = False,
    legacy: Mapping[str, str] | None = None,
    ignore: tuple[str, ...] = (),
) -> tuple[int, dict[str, PyTree]]:
    """Restores items of a checkpoint into the structure, dtypes and shardings of ``targets``.

    Args:
        run_dir: the run directory given to :func:`save`.
        targets: item name -> a pytree like the saved one: concrete arrays, or
            ``jax.ShapeDtypeStruct`` leaves (e.g. from ``jax.eval_shape``; a struct without
            sharding restores onto the default device). Typed-key leaves come back as typed keys;
            numpy leaves as numpy; Python scalars as the same Python type. Dtypes are cast to the
            target's within one kind (float32 -> bfloat16); a change of kind (int -> float) is a
            mismatch. Items of the step not named here are not read.
        step: which step; None means the newest complete one: a newer step that fails
            :func:`verify` or cannot be read is skipped with a warning naming its path.
        partial: a target may hold only some of its item's saved leaves; the others are read
            but not returned.
        legacy: for a step saved before items (one ``LEGACY_ITEM``), each item's key prefix in
            that state (e.g. ``{"policy": "agent.params.", "training": ""}``); the leaves of the
            items not asked for are read but not returned. None: such a step raises.
        ignore: key prefixes (in the stored item) of saved leaves that a target may lack, e.g.
            state that newer versions no longer save; they are read but not returned.
    Returns:
        ``(step, {item: state})``.
    Raises:
        FileNotFoundError: ``run_dir`` does not exist or holds no checkpoints.
        ValueError: ``step`` is not on disk (lists the available steps), the step lacks an item
            (names the items it holds), or an item does not match its target (names the first
            mismatching leaves and their shapes).
        CorruptCheckpointError: ``step`` (for None: every step) is incomplete or unreadable.
    """
    run_dir = Path(run_dir)
    problems: list[str] = []
    for candidate in _steps_to_try(run_dir, step):
        problem = verify(run_dir, candidate)
        if problem is None:
            try:
                return candidate, _restore_step(
                    run_dir, targets, candidate, partial, legacy, ignore
                )
            except CorruptCheckpointError as e:
                problem = str(e)
        _skip(run_dir, candidate, problem, step, problems)
    raise _none_complete(run_dir, problems)


def held_items(run_dir: str | os.PathLike, step: int) -> list[str]:
    """The state items checkpoint ``step`` of ``run_dir`` holds (``LEGACY_ITEM`` for an old one)."""
    return _held_items(Path(run_dir) / CHECKPOINT_DIR / str(step))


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


def _restore_step(
    run_dir: Path,
    targets: Items,
    step: int,
    partial: bool,
    legacy: Mapping[str, str] | None,
    ignore: tuple[str, ...] = (),
) -> dict[str, PyTree]:
    step_dir = run_dir / CHECKPOINT_DIR / str(step)
    where = f"checkpoint step {step} in {str(run_dir)!r}"
    held = _held_items(step_dir)
    # Each target item's source: (stored item, key prefix of its leaves there).
    if all(item in held for item in targets):
        sources = {item: (item, "") for item in targets}
    elif LEGACY_ITEM in held and legacy is not None and set(targets) <= set(legacy):
        sources = {item: (LEGACY_ITEM, legacy[item]) for item in targets}
        partial = partial or set(targets) != set(legacy)  # the others' leaves are not unexpected
    else:
        raise ValueError(_missing_items(where, [i for i in targets if i not in held], held))
    flat = {item: leaf_tree.Target.of(tree) for item, tree in targets.items()}
    wanted: dict[str, dict[str, Any]] = {}  # stored item -> {stored name: abstract leaf}
    for item, (stored_item, prefix) in sources.items():
        wanted.setdefault(stored_item, {}).update(
            {prefix + name: leaf for name, leaf in flat[item].abstract.items()}
        )
    manager = _read_manager(run_dir / CHECKPOINT_DIR, held)
    try:
        args = {}
        for stored_item, abstract in wanted.items():
            try:
                metadata = manager.item_metadata(step)[stored_item]
                stored = dict(getattr(metadata, "tree", metadata))
            except Exception as e:
                raise CorruptCheckpointError(f"{step_dir}: {_first_line(e)}") from e
            what = where if stored_item == LEGACY_ITEM else f"item {stored_item!r} of {where}"
            leaf_tree.check_matches(stored, abstract, what, partial=partial, ignore=ignore)
            # Orbax restores whole trees: the leaves not asked for are read onto the host.
            rest = {n: np.empty(m.shape, m.dtype) for n, m in stored.items() if n not in abstract}
            args[stored_item] = ocp.args.StandardRestore({**abstract, **rest})
        try:
            restored = manager.restore(step, args=ocp.args.Composite(**args))
        except Exception as e:
            raise CorruptCheckpointError(f"{step_dir}: {_first_line(e)}") from e
    finally:
        manager.close()
    return {
        item: flat[item].rebuild(restored[stored_item], prefix)
        for item, (stored_item, prefix) in sources.items()
    }


def _missing_items(where: str, missing: list[str], held: list[str]) -> str:
    message = f"{where} has no {', '.join(map(repr, missing))} item (it holds: {', '.join(held)})"
    if held == [POLICY_ITEM]:
        return message + (
            "; a policy-only export (mjx_parkour.export) evaluates but cannot be resumed"
        )
    if LEGACY_ITEM in held:
        return message + "; it was saved before checkpoints had items, as one state"
    return message


def _storable(items: Items) -> dict[str, dict[str, Any]]:
    """Each item flattened for orbax; raises ValueError (nothing written) on a bad one."""
    if not isinstance(items, Mapping) or not items:
        raise ValueError(
            f"items must be a non-empty mapping of item name -> pytree, got {type(items).__name__}"
        )
    out = {}
    for name, tree in items.items():
        if not isinstance(name, str) or not _ITEM_NAME.fullmatch(name) or name == CONFIG_ITEM:
            raise ValueError(
                f"bad checkpoint item name {name!r}: lower-case letters, digits and _, "
                f"not {CONFIG_ITEM!r}"
            )
        out[name] = leaf_tree.to_storable(tree)
        if not out[name]:
            raise ValueError(f"checkpoint item {name!r} has no array to store")
    return out


def _held_items(step_dir: Path) -> list[str]:
    if not step_dir.is_dir():
        return []
    return sorted(
        p.name
        for p in step_dir.iterdir()
        if p.is_dir() and p.name != CONFIG_ITEM and _ITEM_NAME.fullmatch(p.name)
    )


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


def _read_manager(directory: Path, items: list[str] = ()) -> ocp.CheckpointManager:
    # create=False and no max_to_keep: reading never creates or deletes anything.
    handlers: dict[str, ocp.CheckpointHandler] = {
        item: ocp.StandardCheckpointHandler() for item in items
    }
    return ocp.CheckpointManager(
        directory.absolute(),
        options=ocp.CheckpointManagerOptions(create=False, enable_async_checkpointing=False),
        item_handlers={**handlers, CONFIG_ITEM: ocp.JsonCheckpointHandler()},
    )
