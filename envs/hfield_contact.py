"""A faster sphere-heightfield collider for MJX: the sphere against the surface's triangles.

MJX (3.17) collides a sphere with a heightfield by building, for every cell of the sub-grid under
the sphere, two triangular prisms (six vertices, five faces, their normals) and running the
general sphere-convex test on each. A heightfield's surface is exactly the union of the prisms'
top triangles, so for a sphere whose centre is above the surface the nearest point of the solid
is the nearest point of one of those triangles. This collider computes that directly: one
contiguous block of (nx + 1) x (ny + 1) heights is read, and each triangle gets a closest-point
test (Ericson, Real-Time Collision Detection, 5.1.5). A centre below the surface (penetration
deeper than the radius) is pushed out along the normal of the triangle under it.

Contacts then follow MJX's own rule: the candidates within 1 mm of the deepest one, reduced to
4 manifold points, duplicates masked; same sub-grid, same 4 slots per pair, same contact
frames. The deepest contact matches MJX's (tests/envs/test_hfield_contact.py); the secondary
ones can differ, since MJX tests whole prisms, whose inner side walls are not surface. The
parkour env patches this collider in only while tracing its own physics (`patched`), so other
MJX models in the process (the Playground peer in benchmarks) keep MJX's collider.
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
from mujoco.mjx._src import collision_convex, collision_driver, math
from mujoco.mjx._src.types import GeomType


def _dot(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.sum(a * b, axis=-1)


def _normalize(v: jax.Array) -> tuple[jax.Array, jax.Array]:
    norm = jnp.linalg.norm(v, axis=-1)
    return v / jnp.maximum(norm, 1e-12)[..., None], norm


def closest_on_triangles(p: jax.Array, a: jax.Array, b: jax.Array, c: jax.Array) -> jax.Array:
    """Closest point to p [3] on each triangle (a, b, c) [T, 3] (Ericson 5.1.5, branch-free)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2

    def safe(x):
        return jnp.where(jnp.abs(x) > 1e-12, x, 1e-12)

    denom = 1.0 / safe(va + vb + vc)
    out = a + ab * (vb * denom)[:, None] + ac * (vc * denom)[:, None]  # inside the face
    w_bc = (d4 - d3) / safe((d4 - d3) + (d5 - d6))
    out = jnp.where(
        ((va <= 0) & (d4 >= d3) & (d5 >= d6))[:, None], b + w_bc[:, None] * (c - b), out
    )
    out = jnp.where(
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0))[:, None], a + (d2 / safe(d2 - d6))[:, None] * ac, out
    )
    out = jnp.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    out = jnp.where(
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0))[:, None], a + (d1 / safe(d1 - d3))[:, None] * ab, out
    )
    out = jnp.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    return jnp.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)


def _triangles(h, center: jax.Array, radius: jax.Array, subgrid_size: tuple[int, int]):
    """The surface triangles under a sphere, in the heightfield frame: vertices a, b, c [T, 3]."""
    nx, ny = subgrid_size
    if nx + 1 > h.ncol or ny + 1 > h.nrow:
        raise ValueError(
            f"heightfield of {h.nrow} x {h.ncol} samples is smaller than a sphere's "
            f"{ny + 1} x {nx + 1} block; use robot.sphere_collider='mjx' for it"
        )
    dx = 2.0 * h.size[0] / (h.ncol - 1)
    dy = 2.0 * h.size[1] / (h.nrow - 1)
    cmin = jnp.floor((center[0] - radius + h.size[0]) / dx).astype(jnp.int32)
    rmin = jnp.floor((center[1] - radius + h.size[1]) / dy).astype(jnp.int32)
    c0 = jnp.clip(cmin, 0, h.ncol - 1 - nx)
    r0 = jnp.clip(rmin, 0, h.nrow - 1 - ny)
    z = jax.lax.dynamic_slice(h.data, (c0, r0), (nx + 1, ny + 1)) * h.size[2]  # [nx+1, ny+1]
    x = dx * (c0 + jnp.arange(nx + 1)) - h.size[0]
    y = dy * (r0 + jnp.arange(ny + 1)) - h.size[1]
    xx, yy = jnp.meshgrid(x, y, indexing="ij")
    v = jnp.stack([xx, yy, z], axis=-1)  # [nx+1, ny+1, 3]
    p00, p10 = v[:-1, :-1], v[1:, :-1]
    p01, p11 = v[:-1, 1:], v[1:, 1:]
    # The same split as MJX's prisms: (p00, p11, p01) and (p00, p10, p11), normals up.
    a = jnp.concatenate([p00, p00]).reshape(-1, 3)
    b = jnp.concatenate([p11, p10]).reshape(-1, 3)
    c = jnp.concatenate([p01, p11]).reshape(-1, 3)
    return a, b, c


def sphere_contacts(h, center: jax.Array, radius: jax.Array, subgrid_size: tuple[int, int]):
    """Per-triangle contact candidates of a sphere (hfield frame): dist [T], pos [T, 3], n [T, 3].

    n points from the terrain to the sphere; dist < 0 is penetration.
    """
    a, b, c = _triangles(h, center, radius, subgrid_size)
    nf, _ = _normalize(jnp.cross(b - a, c - a))  # [T, 3], z > 0
    q = closest_on_triangles(center, a, b, c)
    n_out, e = _normalize(center - q)
    n_out = jnp.where((e < 1e-9)[..., None], nf, n_out)
    s = _dot(center - a, nf)  # signed distance to each triangle's plane

    # Is the centre's xy inside the triangle (barycentric signs of the xy projection)?
    def edge(p, q_):
        return (q_[:, 0] - p[:, 0]) * (center[1] - p[:, 1]) - (q_[:, 1] - p[:, 1]) * (
            center[0] - p[:, 0]
        )

    e1, e2, e3 = edge(a, b), edge(b, c), edge(c, a)
    over = ((e1 >= 0) & (e2 >= 0) & (e3 >= 0)) | ((e1 <= 0) & (e2 <= 0) & (e3 <= 0))
    below = jnp.any(over & (s < 0))  # centre inside the solid: penetration deeper than radius
    dist = jnp.where(below, jnp.where(over, s - radius, 1.0), e - radius)
    n = jnp.where(below, nf, n_out)
    surface = jnp.where(below, center - s[:, None] * nf, q)
    pos = 0.5 * (surface + center - n * radius)
    return dist, pos, n


def _hfield_sphere(h, s, subgrid_size: tuple[int, int]):
    """Drop-in for mujoco.mjx's hfield_sphere: same slots, candidates and manifold rule."""
    center = h.mat.T @ (s.pos - h.pos)
    radius = s.size[0]
    dist, pos, n = sphere_contacts(h, center, radius, subgrid_size)
    n_mean = jnp.mean(n, axis=0)
    mask = dist < jnp.minimum(0, dist.min() + 1e-3)
    idx = collision_convex._manifold_points(pos, mask, n_mean)
    dist, pos, n = dist[idx], pos[idx], n[idx]
    unique = jnp.tril(idx == idx[:, None]).sum(axis=1) == 1
    dist = jnp.where(unique, dist, 1.0)
    pos = jax.vmap(lambda p: h.mat @ p + h.pos)(pos)
    n = jax.vmap(lambda v: h.mat @ v)(n)
    return dist, pos, jax.vmap(math.make_frame)(n)


hfield_sphere = collision_convex.collider(ncon=4)(_hfield_sphere)
_KEY = (GeomType.HFIELD, GeomType.SPHERE)


@contextlib.contextmanager
def patched(enabled: bool = True):
    """While tracing inside this context, MJX collides spheres with heightfields by this module.

    MJX picks collision functions when it traces, from a module-level table; the patch swaps
    one entry for the duration of the trace and puts MJX's back after (also on an error).
    """
    table = collision_driver._COLLISION_FUNC
    old = table[_KEY]
    if enabled:
        table[_KEY] = hfield_sphere
    try:
        yield
    finally:
        table[_KEY] = old
