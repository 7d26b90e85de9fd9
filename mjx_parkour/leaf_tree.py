"""A state pytree as the flat dict a checkpoint stores, and back (see ``mjx_parkour.checkpoint``).

Leaves are keyed by their dotted key path; typed PRNG keys travel as their ``key_data``; zero-size
leaves are not stored (the restore target supplies them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

PyTree = Any


def is_key(x: Any) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def nbytes(tree: PyTree) -> int:
    """Bytes of the arrays (or ``jax.ShapeDtypeStruct``s) of ``tree`` as a checkpoint stores
    them: typed PRNG keys as their key data."""
    leaves = [
        jax.eval_shape(jax.random.key_data, x) if is_key(x) else x for x in jax.tree.leaves(tree)
    ]
    return sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in leaves)


def leaf_names(leaves: list[tuple[Any, Any]]) -> list[str]:
    names = [jax.tree_util.keystr(path, simple=True, separator=".") or "_" for path, _ in leaves]
    if len(set(names)) != len(names):
        dupes = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"pytree leaf paths collide when flattened: {', '.join(dupes)}")
    return names


def is_empty(leaf: Any) -> bool:
    """Zero-size arrays (orbax cannot store them) carry no data: they come from the target."""
    shape = getattr(leaf, "shape", None)
    return shape is not None and 0 in tuple(shape)


def empty_like(leaf: Any) -> Any:
    if isinstance(leaf, jax.ShapeDtypeStruct):
        return jnp.zeros(leaf.shape, leaf.dtype)
    return leaf


def to_storable(state: PyTree) -> dict[str, Any]:
    leaves, _ = jax.tree_util.tree_flatten_with_path(state)
    names = leaf_names(leaves)
    flat = {}
    for name, (_, leaf) in zip(names, leaves, strict=True):
        if is_empty(leaf):
            continue
        if is_key(leaf):
            leaf = jax.random.key_data(leaf)
        elif isinstance(leaf, bool | int | float | np.generic):
            leaf = np.asarray(leaf)
        elif not isinstance(leaf, jax.Array | np.ndarray):
            raise ValueError(f"cannot checkpoint leaf {name!r} of type {type(leaf).__name__}")
        flat[name] = leaf
    return flat


def abstract(leaf: Any) -> Any:
    if isinstance(leaf, jax.ShapeDtypeStruct):
        # Without a sharding Orbax would take the saved one, which names the saving machine's
        # devices: a checkpoint written on a GPU would not restore on a CPU.
        sharding = leaf.sharding or jax.sharding.SingleDeviceSharding(jax.devices()[0])
        if is_key(leaf):
            data = jax.eval_shape(jax.random.key_data, leaf)
            return jax.ShapeDtypeStruct(data.shape, data.dtype, sharding=sharding)
        return jax.ShapeDtypeStruct(leaf.shape, leaf.dtype, sharding=sharding)
    if isinstance(leaf, jax.Array):
        data = jax.random.key_data(leaf) if is_key(leaf) else leaf
        return jax.ShapeDtypeStruct(data.shape, data.dtype, sharding=leaf.sharding)
    if isinstance(leaf, bool | int | float | np.generic | np.ndarray):
        return np.asarray(leaf)
    raise ValueError(f"cannot restore into a target leaf of type {type(leaf).__name__}")


def from_stored(value: Any, leaf: Any) -> Any:
    if is_key(leaf):
        # A ShapeDtypeStruct's key impl has no public accessor; a concrete key has key_impl().
        impl = (
            jax.random.key_impl(leaf) if isinstance(leaf, jax.Array) else leaf.dtype._impl  # type: ignore[attr-defined]  # private; see comment above
        )
        return jax.random.wrap_key_data(value, impl=impl)
    if isinstance(leaf, bool | int | float):
        return type(leaf)(np.asarray(value).item())
    if isinstance(leaf, np.generic):
        return np.asarray(value, dtype=leaf.dtype)[()]
    return value


class Target(NamedTuple):
    """A restore target, flattened: leaf names, the abstract stored leaves, how to rebuild it
    from stored leaves (keyed ``prefix + name``)."""

    names: list[str]
    leaves: list[Any]
    treedef: Any
    abstract: dict[str, Any]  # the stored (non-empty) leaves by name

    @classmethod
    def of(cls, tree: PyTree) -> Target:
        with_paths, treedef = jax.tree_util.tree_flatten_with_path(tree)
        names = leaf_names(with_paths)
        leaves = [leaf for _, leaf in with_paths]
        stored = {
            name: abstract(leaf)
            for name, leaf in zip(names, leaves, strict=True)
            if not is_empty(leaf)
        }
        return cls(names, leaves, treedef, stored)

    def rebuild(self, stored: Mapping[str, Any], prefix: str = "") -> PyTree:
        leaves = [
            from_stored(stored[prefix + name], leaf) if name in self.abstract else empty_like(leaf)
            for name, leaf in zip(self.names, self.leaves, strict=True)
        ]
        return jax.tree_util.tree_unflatten(self.treedef, leaves)


def check_matches(
    stored: Mapping[str, Any],
    abstract: Mapping[str, Any],
    what: str,
    partial: bool = False,
    ignore: tuple[str, ...] = (),
) -> None:
    """Raises ValueError naming the leaves that differ; stored leaves under an ``ignore``
    prefix may be absent from the target (so may all others, with ``partial``)."""
    stored = {k: v for k, v in stored.items() if k in abstract or not k.startswith(ignore)}
    problems = []
    for name, want in abstract.items():
        have = stored.get(name)
        if have is None:
            continue
        have_shape, want_shape = tuple(have.shape), tuple(want.shape)
        if have_shape != want_shape or _kind(have.dtype) != _kind(want.dtype):
            problems.append(
                f"leaf {name!r} is {have_shape} {np.dtype(have.dtype)} in the checkpoint but "
                f"{want_shape} {np.dtype(want.dtype)} in the target"
            )
    missing = sorted(set(abstract) - set(stored))
    unexpected = [] if partial else sorted(set(stored) - set(abstract))
    if not (problems or missing or unexpected):
        return
    parts = problems[:3]
    if len(problems) > 3:
        parts.append(f"{len(problems) - 3} more leaves differ in shape or dtype")
    if missing:
        parts.append(f"leaves missing from the checkpoint: {_first(missing)}")
    if unexpected:
        parts.append(f"leaves in the checkpoint but not in the target: {_first(unexpected)}")
    cause = "was it saved with a different network or config?"
    if missing and not (problems or unexpected):
        cause = (
            "it holds only part of the state: e.g. an agent-only export (mjx_parkour.export) "
            "of an older version, which evaluates but cannot be resumed"
        )
    raise ValueError(
        f"{what} does not match the target state built from the config ({cause}): "
        + "; ".join(parts)
    )


def _kind(dtype: Any) -> str:
    for kind in (jnp.bool_, jnp.unsignedinteger, jnp.signedinteger, jnp.floating):
        if jnp.issubdtype(dtype, kind):
            return kind.__name__
    return str(np.dtype(dtype))


def _first(names: list[str], n: int = 5) -> str:
    more = f" (+{len(names) - n} more)" if len(names) > n else ""
    return ", ".join(names[:n]) + more
