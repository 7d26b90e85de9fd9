"""A point robot with the interface ``course.run_course`` uses, for tests that compile in seconds.

Robot r starts at (1, 2 + 4 r) (lane r of 4 m tiles, the lanes of ``lanes``), 0.3 m over a
height map. A step moves it ``drift_m + speed_m * tanh(action[0])`` forward and
``side * action[1]`` sideways; it falls (terminated) at the ``fall_after[col]``-th step of an
episode (0: never). Its observation is a fixed function of the state, so any policy's actions
show in its path.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.heightmap import HeightMap
from mjx_parkour.evaluate import course


@struct.dataclass
class FakeState:
    qpos: jax.Array  # [7] world x, y, z, quaternion
    obs: jax.Array  # [O]: x, y, steps, delay_on, col, then features of x
    key: jax.Array
    level: jax.Array  # [] int32
    col: jax.Array  # [] int32
    goal_idx: jax.Array  # [] int32
    terminated: jax.Array  # [] bool
    delay_on: jax.Array  # [] float32
    steps: jax.Array  # [] int32 steps of the episode


class FakeEnv:
    num_goals = 1

    def __init__(self, obs_size, fall_after, speed_m=0.0, drift_m=0.0, side=1.0, heightmap=None):
        self.obs_size = obs_size
        self.fall_after = jnp.asarray(fall_after, jnp.int32)
        self.speed_m, self.drift_m, self.side = speed_m, drift_m, side
        if heightmap is None:
            heightmap = bumpy_heightmap(np.random.default_rng(0))
        self.heightmap = heightmap

    def _obs(self, qpos, steps, delay_on, col):
        col = jnp.asarray(col, jnp.float32)
        head = jnp.stack([qpos[0], qpos[1], steps.astype(jnp.float32), delay_on, col])
        features = jnp.sin(qpos[0] * jnp.arange(1, self.obs_size - 4))
        return jnp.concatenate([head, features])

    def reset_to(self, key, level, col, dr_on=0.0, delay_on=None):
        col = jnp.asarray(col, jnp.int32)
        delay_on = jnp.asarray(dr_on if delay_on is None else delay_on, jnp.float32)
        qpos = jnp.array([1.0, 2.0, 0.3, 1.0, 0.0, 0.0, 0.0]).at[1].add(4.0 * col)
        steps = jnp.zeros((), jnp.int32)
        return FakeState(
            qpos=qpos,
            obs=self._obs(qpos, steps, delay_on, col),
            key=key,
            level=jnp.asarray(level, jnp.int32),
            col=col,
            goal_idx=jnp.zeros((), jnp.int32),
            terminated=jnp.zeros((), bool),
            delay_on=delay_on,
            steps=steps,
        )

    def step(self, state, action):
        forward = self.drift_m + self.speed_m * jnp.tanh(action[0])
        qpos = state.qpos.at[0].add(forward).at[1].add(self.side * action[1])
        steps = state.steps + 1
        fell = steps == self.fall_after[state.col]
        obs = self._obs(qpos, steps, state.delay_on, state.col)
        key = jax.random.fold_in(state.key, 7)
        return state.replace(qpos=qpos, obs=obs, key=key, terminated=fell, steps=steps)

    def world_qpos(self, state):
        return state.qpos


def bumpy_heightmap(rng: np.random.Generator) -> HeightMap:
    """20 x 14 m at 0.05 m (border 0.5 m) of smooth bumps up to 0.2 m, so frames differ."""
    x, y = np.meshgrid(np.arange(400) * 0.05, np.arange(280) * 0.05, indexing="ij")
    heights = np.zeros_like(x)
    for cx, cy, r in rng.uniform((0.0, 0.0, 0.2), (20.0, 14.0, 0.6), (120, 3)):
        heights += 0.2 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / r**2)
    return HeightMap(
        heights=jnp.asarray(np.minimum(heights, 0.2), jnp.float32),
        edge_mask=jnp.zeros(heights.shape, bool),
        h=0.05,
        border_m=0.5,
    )


def lanes(num_robots: int) -> course.Lanes:
    """Lane r from (1, 2 + 4 r) to 12 m ahead, on the 4 m tile [4 r, 4 r + 4]."""
    r = jnp.arange(num_robots, dtype=jnp.float32)
    return course.Lanes(
        start_xy=jnp.stack([jnp.ones_like(r), 2.0 + 4 * r], -1),
        goal_xy=jnp.stack([jnp.full_like(r, 13.0), 2.0 + 4 * r], -1),
        y_bounds=jnp.stack([4 * r, 4 * r + 4], -1),
    )
