"""The one door to MuJoCo MJX's private internals (``mujoco.mjx._src``, ``mjx.Data._impl``).

The env needs three things MJX keeps private: the contact slots of a step (geoms, distances,
frames, forces), a place in MJX's collision table for its own heightfield colliders, and MJX's
helpers for writing one (the collider wrapper, the manifold rule, contact frames); the warp
check reads MuJoCo Warp's contacts too, and the benchmarks turn its overflow printing off.
Everything reaches them through this module, which refuses an MJX other than the pinned one at
import; tests/envs/test_mjx_internal.py is the canary for each thing relied on here.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
from collections.abc import Callable, Iterator, Mapping

import jax
from flax import struct
from mujoco import mjx

PINNED_MJX = "3.17"
_version = importlib.metadata.version("mujoco-mjx")
if not (_version == PINNED_MJX or _version.startswith(PINNED_MJX + ".")):
    raise ImportError(
        f"mjx_parkour reaches into MJX {PINNED_MJX}.x's private modules (envs/mjx_internal.py), "
        f"but mujoco-mjx {_version} is installed: pip install 'mujoco-mjx=={PINNED_MJX}.0' "
        f"'mujoco=={PINNED_MJX}.0', or port envs/mjx_internal.py and run "
        "tests/envs/test_mjx_internal.py"
    )

from mujoco.mjx._src import (  # noqa: E402  (after the version check)
    collision_convex,
    collision_driver,
    math,
    mesh,
    support,
)
from mujoco.mjx._src.types import GeomType  # noqa: E402

HFIELD_SPHERE = (GeomType.HFIELD, GeomType.SPHERE)
HFIELD_BOX = (GeomType.HFIELD, GeomType.BOX)

collider = collision_convex.collider  # wraps fn(hfield_info, geom_info, subgrid_size) for MJX
manifold_points = collision_convex._manifold_points  # 4 spread points of a contact polygon
make_frame = math.make_frame  # contact frame [3, 3] whose first row is the normal
hfield_info = mesh.hfield  # (model, hfield id) -> the HFieldInfo a collider receives


@struct.dataclass
class Contacts:
    """The contact slots of one env's step (MJX fills a fixed number every step)."""

    dist: jax.Array  # [C] signed distance; < 0 is penetration (an active contact)
    geom: jax.Array  # [C, 2] geom ids, the lower first
    pos: jax.Array  # [C, 3] world position
    frame: jax.Array  # [C, 3, 3] rows are the contact axes, the normal first


def contacts(data: mjx.Data) -> Contacts:
    c = data._impl.contact
    return Contacts(dist=c.dist, geom=c.geom, pos=c.pos, frame=c.frame)


@struct.dataclass
class WarpContacts:
    """MuJoCo Warp's contacts of a batch of envs: one buffer for all, the first ``count`` used."""

    count: jax.Array  # [] contacts in use
    world: jax.Array  # [N] the env of each
    dist: jax.Array  # [N] signed distance; < 0 is penetration
    geom: jax.Array  # [N, 2] geom ids
    frame: jax.Array  # [N, 3, 3] rows are the contact axes, the normal first


def warp_contacts(data: mjx.Data) -> WarpContacts:
    """The contacts of a vmapped MuJoCo Warp data (``impl="warp"``)."""
    i = data._impl
    frame = i.contact__frame.reshape(-1, 3, 3)
    return WarpContacts(
        count=i.nacon.reshape(-1)[0],
        world=i.contact__worldid,
        dist=i.contact__dist,
        geom=i.contact__geom,
        frame=frame,
    )


def warp_overflow_warnings_off(model: mjx.Model) -> mjx.Model:
    """``model`` (``impl="warp"``) without MuJoCo Warp's overflow warnings: by default each
    world prints one from inside the solver's kernel at every step whose solve ran out of
    iterations, which at 1 iteration (Playground's Go1, ours) is most steps."""
    impl = model.opt._impl
    return model.replace(opt=model.opt.replace(_impl=impl.replace(warn_overflow=0)))


def num_contact_slots(data: mjx.Data) -> int:
    """Contact slots of a model's data (after robot.max_contacts' cap)."""
    return int(data._impl.contact.dist.shape[0])


def contact_forces(model: mjx.Model, data: mjx.Data) -> jax.Array:
    """Forces [C, 3] of every slot in its contact frame (normal first); all slots have condim 3."""
    local, _ = support.contact_force_dim(model, data, 3)
    return local[:, :3]


@contextlib.contextmanager
def colliders(table: Mapping[tuple, Callable]) -> Iterator[None]:
    """While tracing inside this context, MJX collides the given geom-type pairs with the given
    functions; MJX's own are back after (also on an error). MJX picks a pair's function from a
    module-level table when it traces, so the swap lasts only for the trace it wraps, and other
    MJX models in the process (the Playground peer of the benchmarks) keep MJX's colliders."""
    mjx_table = collision_driver._COLLISION_FUNC
    old = {key: mjx_table[key] for key in table}
    mjx_table.update(table)
    try:
        yield
    finally:
        mjx_table.update(old)


def hfield_pair_groups(m) -> dict[tuple, list[int]]:
    """MJX's grouping of heightfield pairs, as it compiles them: ((geom types), (nx, ny) terrain
    cells a pair's block spans) -> the ids of the other geoms in that group."""
    out: dict[tuple, list[int]] = {}
    for key, pairs in collision_driver._geom_groups(m).items():
        if key.types[0] == GeomType.HFIELD:
            out.setdefault((key.types, tuple(key.subgrid_size)), []).extend(
                g2 for _, g2, _ in pairs
            )
    return out


def collider_for(pair: tuple) -> Callable:
    """The function MJX would use for a geom-type pair now."""
    return collision_driver._COLLISION_FUNC[pair]
