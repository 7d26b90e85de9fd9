"""Float32 far from the world origin: a robot settles alike on every tile of a long grid."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import env_config, parkour_env, terrain

pytestmark = pytest.mark.slow


def test_a_robot_settles_to_the_same_local_pose_near_and_far_from_the_origin():
    # Ten 18 m rows of flat ground: the last tile's origin is 163 m out, the middle one's 91 m.
    cfg = terrain.TerrainConfig(
        num_rows=10, num_cols=2, types=("flat",), proportions=(1.0,), roughness_m=(0.0, 0.0)
    )
    grid = terrain.build_grid(cfg)
    grid = dataclasses.replace(grid, heights_m=np.zeros_like(grid.heights_m))
    env = parkour_env.ParkourEnv(env_config.EnvConfig(num_envs=3, terrain=cfg), grid)
    levels, cols = jnp.array([0, 5, 9]), jnp.array([0, 0, 1])

    @jax.jit
    def settle(key):
        state = jax.vmap(lambda level, col: env.reset_to(key, level, col))(levels, cols)

        def step(s, _):
            return jax.vmap(env.step)(s, jnp.zeros((3, 12))), None

        return jax.lax.scan(step, state, None, length=75)[0]  # 1.5 s from the spawn drop

    state = settle(jax.random.key(0))
    assert not bool(state.terminated.any())
    qpos = np.asarray(state.data.qpos)  # base xy relative to each tile's origin
    world = np.asarray(jax.vmap(env.world_qpos)(state))
    np.testing.assert_allclose(world[:, :2] - qpos[:, :2], env.origins[levels, cols, :2])
    assert float(world[2, 0]) > 160.0
    for far in (1, 2):
        np.testing.assert_allclose(qpos[far, :3], qpos[0, :3], atol=1e-4)  # metres
        np.testing.assert_allclose(qpos[far, 3:], qpos[0, 3:], atol=1e-4)  # quaternion, radians
