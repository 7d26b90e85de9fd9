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


def surface_at(hm: HeightMap, xy: jax.Array) -> jax.Array:
    """Height of the triangulated surface that MuJoCo collides with: each cell split along its
    (ix, iy)-(ix+1, iy+1) diagonal, as the heightfield's triangles are.

    Args:
        hm: height map.
        xy: [..., 2] world xy (clipped to the grid).

    Returns:
        [...] heights in metres.
    """
    u = jnp.asarray(xy) / hm.h + hm.border_m / hm.h
    i = jnp.clip(jnp.floor(u[..., 0]).astype(jnp.int32), 0, hm.heights.shape[0] - 2)
    j = jnp.clip(jnp.floor(u[..., 1]).astype(jnp.int32), 0, hm.heights.shape[1] - 2)
    fu = jnp.clip(u[..., 0] - i, 0.0, 1.0)
    fv = jnp.clip(u[..., 1] - j, 0.0, 1.0)
    z = hm.heights
    z00, z10, z01, z11 = z[i, j], z[i + 1, j], z[i, j + 1], z[i + 1, j + 1]
    lower = z00 + fu * (z10 - z00) + fv * (z11 - z10)
    upper = z00 + fv * (z01 - z00) + fu * (z11 - z01)
    return jnp.where(fu >= fv, lower, upper)


def box_depth(hm: HeightMap, pos: jax.Array, mat: jax.Array, half: jax.Array, n: int = 9):
    """How deep the deepest of n x n points on each face of a box lies below the triangulated
    surface (m; negative where the box is clear of it).

    Args:
        hm: height map.
        pos: [3] box centre; mat: [3, 3] or [9] box axes as columns; half: [3] half sizes.
        n: points per face side, corners included.
    """
    u = jnp.linspace(-1.0, 1.0, n)
    face = jnp.stack(jnp.meshgrid(u, u, indexing="ij"), -1).reshape(-1, 2)
    ones = jnp.ones((face.shape[0], 1))
    unit = jnp.concatenate(
        [jnp.insert(face, axis, s * ones[:, 0], axis=1) for axis in range(3) for s in (-1, 1)]
    )
    world = pos + (unit * half) @ jnp.reshape(mat, (3, 3)).T
    return jnp.max(surface_at(hm, world[:, :2]) - world[:, 2])
