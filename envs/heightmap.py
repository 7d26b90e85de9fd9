"""Device-side height map and its lookups (jnp, for use under jit and vmap).

Indices follow ``envs.terrain``: ``heights[ix, iy]``, sample (ix, iy) at world
``(ix*h - border_m, iy*h - border_m)``; ``terrain.to_heightmap`` builds one from a grid.
"""

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class HeightMap:
    """Device-side heightfield for lookups under jit/vmap."""

    heights: jax.Array  # [nx, ny] float32 metres
    edge_mask: jax.Array  # [nx, ny] bool
    h: float = struct.field(pytree_node=False)  # horizontal scale, m
    border_m: float = struct.field(pytree_node=False)


def _cells(hm: HeightMap, xy: jax.Array, op, hi_offset: int) -> tuple[jax.Array, jax.Array]:
    idx = op((jnp.asarray(xy) + hm.border_m) / hm.h).astype(jnp.int32)
    ix = jnp.clip(idx[..., 0], 0, hm.heights.shape[0] - 1 - hi_offset)
    iy = jnp.clip(idx[..., 1], 0, hm.heights.shape[1] - 1 - hi_offset)
    return ix, iy


def height_at(hm: HeightMap, xy: jax.Array) -> jax.Array:
    """Height of the nearest sample, indices clipped to the grid.

    Args:
        hm: height map.
        xy: [..., 2] world xy.

    Returns:
        [...] heights in metres.
    """
    ix, iy = _cells(hm, xy, jnp.round, 0)
    return hm.heights[ix, iy]


def scandot_heights(hm: HeightMap, xy: jax.Array) -> jax.Array:
    """Scandot terrain height of §8.3: floor index clipped to [0, size-2], min of 3 samples.

    Args:
        hm: height map.
        xy: [..., 2] world xy.

    Returns:
        [...] min of heights at (ix, iy), (ix+1, iy), (ix, iy+1).
    """
    ix, iy = _cells(hm, xy, jnp.floor, 1)
    h = hm.heights
    return jnp.minimum(jnp.minimum(h[ix, iy], h[ix + 1, iy]), h[ix, iy + 1])


def edge_at(hm: HeightMap, xy: jax.Array) -> jax.Array:
    """Edge mask at the rounded cell (clipped), [..., 2] world xy -> [...] bool."""
    ix, iy = _cells(hm, xy, jnp.round, 0)
    return hm.edge_mask[ix, iy]
