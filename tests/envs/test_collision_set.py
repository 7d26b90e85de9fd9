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

from envs import a1, heightmap, mjx_internal, parkour_env, probes
from envs.probes import BELLY, FLAT, HOLD_STEPS, KNEES, RISER

pytestmark = pytest.mark.slow


def _hold(env: parkour_env.ParkourEnv, base: jax.Array):
    """Holds each robot [B] at base [B, 3]; returns the final data and per-step contacts."""

    def one(qpos):
        control = probes.hold_control(env, env.model, qpos)

        def step(data, _):
            data = control(data)
            contact = env._contacts(env.model, data)
            return data, (contact["num_collisions"], contact["stumble"], contact["now"])

        data = env.at_rest(qpos)
        return jax.lax.scan(step, data, None, length=probes.HOLD_STEPS)

    return jax.jit(jax.vmap(one))(probes.held_qpos(base))


def _max_leg_penetration(env: parkour_env.ParkourEnv, data, b: int) -> float:
    """Deepest point (m) of robot b's thigh and calf boxes below the terrain surface."""
    m = env.mj_model
    legs = [
        mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in (*a1.THIGH_GEOMS, *a1.CALF_GEOMS)
    ]
    return max(
        float(
            heightmap.box_depth(
                env.heightmap, data.geom_xpos[b, g], data.geom_xmat[b, g], m.geom_size[g]
            )
        )
        for g in legs
    )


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
        env, base = probes.probe_env(robot)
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
