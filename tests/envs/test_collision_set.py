"""The original's collision set: shins, knees and belly hit the terrain, feet stumble on risers.

The A1 is held at standing height (base pose reset after every control step, joints under PD
towards the default pose) over hand-made terrain features, one per tile, all four in one vmapped,
compiled hold per robot variant. The feet-and-trunk variant is the control that shows each test
can fail: its legs pass through the bar and its trunk spheres miss the bump under the belly.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import a1, env_config, mjx_internal, parkour_env, terrain

pytestmark = pytest.mark.slow

STAND_Z = 0.31  # feet just clear of flat ground in the default pose
LOADED_Z = 0.29  # feet pressed into flat ground
HOLD_STEPS = 25  # 0.5 s
KNEES, BELLY, RISER, FLAT = range(4)


def _features(cfg: terrain.TerrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """Flat ground with one feature per tile; returns (heights [nx, ny], base xyz [4, 3])."""
    grid = terrain.build_grid(cfg)
    heights = np.zeros_like(grid.heights_m)
    h, border = cfg.horizontal_scale_m, cfg.border_m
    ix = lambda x: int(round((x + border) / h))  # noqa: E731
    base = []
    for j in range(4):
        ox, oy = grid.origins[0, j, :2]
        base.append((ox, oy, LOADED_Z if j == FLAT else STAND_Z))
        if j == KNEES:  # 0.22 m bar two samples wide at base x + 0.015 and + 0.065, full width
            bx = ox + 0.05
            base[-1] = (bx - 0.015, oy, STAND_Z)
            heights[ix(bx) : ix(bx) + 2, ix(oy - 1.5) : ix(oy + 1.5)] = 0.22
        elif j == BELLY:  # a 0.15 m x 0.1 m block 1.2 cm above the box's bottom, mid-belly
            heights[ix(ox + 0.05) : ix(ox + 0.15) + 1, ix(oy - 0.05) : ix(oy + 0.05) + 1] = 0.265
        elif j == RISER:  # a 0.1 m step whose face the front feet stand against
            heights[ix(ox + 0.2) :, ix(oy - 1.5) : ix(oy + 1.5)] = 0.1
    return heights, np.array(base, np.float32)


def _env(robot: a1.RobotConfig):
    cfg = env_config.EnvConfig(
        num_envs=4,
        robot=robot,
        terrain=terrain.TerrainConfig(num_rows=1, num_cols=4, seed=3, roughness_m=(0.0, 0.0)),
    )
    heights, base = _features(cfg.terrain)
    grid = dataclasses.replace(terrain.build_grid(cfg.terrain), heights_m=heights)
    return parkour_env.ParkourEnv(cfg, grid), base


def _hold(env: parkour_env.ParkourEnv, base: jax.Array):
    """Holds each robot [B] at base [B, 3]; returns the final data and per-step contacts."""
    q0 = jnp.asarray(a1.DEFAULT_POSE)

    def one(xyz):
        qpos = jnp.concatenate([xyz, jnp.array([1.0, 0.0, 0.0, 0.0]), q0])
        data = env._template.replace(qpos=qpos, qvel=jnp.zeros(18))

        def control(data, _):
            data, _ = env.physics(env.model, data, q0, env.cfg.kp, env.cfg.kd)
            data = data.replace(qpos=data.qpos.at[:7].set(qpos[:7]), qvel=data.qvel.at[:6].set(0))
            contact = env._contacts(env.model, data)
            return data, (contact["num_collisions"], contact["stumble"], contact["now"])

        return jax.lax.scan(control, data, None, length=HOLD_STEPS)

    return jax.jit(jax.vmap(one))(base)


def _max_leg_penetration(env: parkour_env.ParkourEnv, data, b: int) -> float:
    """Deepest point (m) of robot b's thigh and calf boxes below the terrain surface."""
    m = env.mj_model
    u = np.linspace(-1.0, 1.0, 9)
    face = np.stack(np.meshgrid(u, u, indexing="ij"), -1).reshape(-1, 2)
    points = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = np.insert(face, axis, sign, axis=1)
            points.append(p)
    unit = np.concatenate(points)  # box surface in units of the half sizes
    hmap = env.grid.heights_m
    h, border = env.grid.cfg.horizontal_scale_m, env.grid.cfg.border_m
    deepest = -np.inf
    for name in (*a1.THIGH_GEOMS, *a1.CALF_GEOMS):
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        pos = np.asarray(data.geom_xpos[b, g])
        mat = np.asarray(data.geom_xmat[b, g]).reshape(3, 3)
        world = pos + (unit * m.geom_size[g]) @ mat.T
        for x, y, z in world:
            deepest = max(deepest, _surface(hmap, h, border, x, y) - z)
    return deepest


def _surface(hmap: np.ndarray, h: float, border: float, x: float, y: float) -> float:
    """Height of the triangulated heightfield at (x, y), split as MuJoCo splits cells."""
    u, v = (x + border) / h, (y + border) / h
    i, j = int(np.floor(u)), int(np.floor(v))
    fu, fv = u - i, v - j
    z00, z10, z01, z11 = hmap[i, j], hmap[i + 1, j], hmap[i, j + 1], hmap[i + 1, j + 1]
    if fu >= fv:
        return float(z00 + fu * (z10 - z00) + fv * (z11 - z10))
    return float(z00 + fv * (z01 - z00) + fu * (z11 - z01))


def _leg_contacts(env: parkour_env.ParkourEnv, data, b: int) -> np.ndarray:
    c = jax.vmap(mjx_internal.contacts)(data)
    legs = [
        mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, n)
        for n in (*a1.THIGH_GEOMS, *a1.CALF_GEOMS)
    ]
    geom = np.asarray(c.geom[b]).max(axis=1)
    return np.asarray(c.dist[b])[np.isin(geom, legs)]


@pytest.fixture(scope="module")
def held():
    """(env, final data, num_collisions [B, T], stumble [B, T], feet in contact [B, T, 4])."""
    out = {}
    for name, robot in (
        ("original", a1.RobotConfig()),
        ("feet_trunk", dataclasses.replace(a1.RobotConfig(), **a1.FEET_AND_TRUNK)),
    ):
        env, base = _env(robot)
        data, (collisions, stumble, feet) = _hold(env, jnp.asarray(base))
        out[name] = (env, data, *map(np.asarray, (collisions, stumble, feet)))
    return out


def test_a_bar_under_the_knees_stops_the_legs(held):
    env, data, collisions, _, _ = held["original"]
    dist = _leg_contacts(env, data, KNEES)
    assert (dist < 0).any(), "no thigh or calf contact on the bar"
    assert collisions[KNEES, -1] >= 2  # both front legs are penalised bodies in contact
    assert _max_leg_penetration(env, data, KNEES) < 0.01

    # The control: legs that do not collide end well inside the bar.
    env, data, collisions, _, _ = held["feet_trunk"]
    assert _leg_contacts(env, data, KNEES).size == 0
    assert collisions[KNEES, -1] == 0
    assert _max_leg_penetration(env, data, KNEES) > 0.03


def test_a_block_under_the_middle_of_the_belly_touches_the_trunk(held):
    env, data, collisions, _, _ = held["original"]
    c = jax.vmap(mjx_internal.contacts)(data)
    trunk = env.trunk_geoms
    geom = np.asarray(c.geom[BELLY]).max(axis=1)
    assert (np.asarray(c.dist[BELLY])[np.isin(geom, trunk)] < 0).any()
    assert collisions[BELLY, -1] >= 1

    env, data, collisions, _, _ = held["feet_trunk"]  # the four spheres leave the belly open
    geom = np.asarray(jax.vmap(mjx_internal.contacts)(data).geom[BELLY]).max(axis=1)
    assert not (
        np.asarray(jax.vmap(mjx_internal.contacts)(data).dist[BELLY])[
            np.isin(geom, env.trunk_geoms)
        ]
        < 0
    ).any()


def test_feet_pushed_against_a_riser_stumble_and_feet_on_flat_ground_do_not(held):
    _, _, collisions, stumble, feet = held["original"]
    # The front feet press on the riser's one-cell ramp, which the original's mesh makes a wall.
    assert feet[RISER, -HOLD_STEPS // 2 :, :2].all()
    assert stumble[RISER, -HOLD_STEPS // 2 :].all()
    assert feet[FLAT, -HOLD_STEPS // 2 :].all()
    assert not stumble[FLAT].any()
    assert collisions[FLAT, -1] == 0  # standing on flat ground touches with the feet alone
