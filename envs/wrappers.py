"""Batching, auto-reset and the terrain curriculum around `ParkourEnv`.

What auto-reset does, per env, when a step ends an episode (terminated or truncated):
- the curriculum moves the env's level from the episode just ended (§6): up when the robot got
  further than 0.8 * v_cmd * episode_length_s from its origin (or, with env.promote_on_finish,
  reached the last waypoint), down when it got less than 0.4 * v_cmd * episode_length_s; past
  the top level a random level;
- a fresh episode starts at the origin of the new tile; the column, the DR switches `dr_on` and
  `delay_on`, and the NaN counter survive;
- the state's `reward`, `terminated` and `truncated` stay those of the step just taken, and
  `terminal_obs` (returned beside the state) is the observation that step produced, before the
  reset, so PPO can bootstrap from V(terminal_obs) on truncation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.parkour_env import EnvState, ParkourEnv


@struct.dataclass
class StepInfo:
    """Per-env results of a step that the state alone no longer shows after auto-reset."""

    terminal_obs: jax.Array  # [B, 753] observation before auto-reset
    episode_return: jax.Array  # [B] return of the episode that ended here (0 where none ended)
    episode_length: jax.Array  # [B] length in steps of the episode that ended here
    done: jax.Array  # [B] bool
    # The curriculum's signal at the end of the episode (0 where none ended):
    end_distance: jax.Array  # [B] m from the tile's origin
    promoted: jax.Array  # [B] bool: further than the promotion distance
    demoted: jax.Array  # [B] bool: short of the demotion distance


def distance_signal(env: ParkourEnv, state: EnvState) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(distance from the tile's origin, past the promotion distance, short of the demotion
    distance): the curriculum's distance rule of §6 for the episode that `state` ends."""
    dist = jnp.linalg.norm(state.data.qpos[:2])  # the env's frame is its tile's origin
    threshold = state.v_cmd * env.cfg.episode_length_s
    return dist, dist > 0.8 * threshold, dist < 0.4 * threshold


def next_level(env: ParkourEnv, state: EnvState, key: jax.Array) -> jax.Array:
    """The curriculum's level for the episode after `state`'s (§6)."""
    cfg = env.cfg
    if not cfg.curriculum:
        return state.level
    _, far, short = distance_signal(env, state)
    finished = (state.goal_idx >= env.num_goals) & cfg.promote_on_finish
    up = far | finished
    down = short & ~finished
    level = state.level + up.astype(jnp.int32) - down.astype(jnp.int32)
    random_level = jax.random.randint(key, (), 0, env.num_rows)
    return jnp.where(level >= env.num_rows, random_level, jnp.maximum(level, 0))


def _step_one(env: ParkourEnv, state: EnvState, action: jax.Array):
    stepped = env.step(state, action)
    done = stepped.terminated | stepped.truncated
    key, key_level, key_reset = jax.random.split(stepped.key, 3)
    stepped = stepped.replace(key=key)
    level = next_level(env, stepped, key_level)
    # The fresh episode's first observation (privileged latent) already sees the DR in force.
    fresh = env.reset_to(key_reset, level, stepped.col, stepped.dr_on, stepped.delay_on)
    fresh = fresh.replace(
        reward=stepped.reward,
        terminated=stepped.terminated,
        truncated=stepped.truncated,
        metrics=stepped.metrics,
    )
    new = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, stepped)
    dist, far, short = distance_signal(env, stepped)
    info = StepInfo(
        terminal_obs=stepped.obs,
        episode_return=jnp.where(done, stepped.episode_return, 0.0),
        episode_length=jnp.where(done, stepped.episode_steps, 0),
        done=done,
        end_distance=jnp.where(done, dist, 0.0),
        promoted=done & far,
        demoted=done & short,
    )
    return new, info


def step(env: ParkourEnv, state: EnvState, action: jax.Array) -> tuple[EnvState, StepInfo]:
    """Batched step with auto-reset. state: [B]-leading EnvState; action: [B, 12]."""
    return jax.vmap(lambda s, a: _step_one(env, s, a))(state, action)


def columns(num_envs: int, num_cols: int) -> np.ndarray:
    """[num_envs] int32: env i's terrain column, i * num_cols // num_envs (fixed for a run)."""
    return ((np.arange(num_envs) * num_cols) // num_envs).astype(np.int32)


def reset(
    env: ParkourEnv, key: jax.Array, num_envs: int, randomize_episode_step: bool = True
) -> EnvState:
    """Resets num_envs envs: env i gets column i * num_cols // num_envs (fixed for the run) and a
    level uniform in [0, cfg.init_level_cap]; episode counters start uniformly in [0, max steps) so
    that time-outs do not arrive all at once (rsl_rl's init_at_random_ep_len); the reported
    episode lengths count the steps actually taken.
    """
    key_levels, key_steps, key_envs = jax.random.split(key, 3)
    cols = jnp.asarray(columns(num_envs, env.num_cols))
    levels = jax.random.randint(key_levels, (num_envs,), 0, env.cfg.init_level_cap + 1)
    return _start(env, key_steps, key_envs, levels, cols, randomize_episode_step)


def reset_at(
    env: ParkourEnv,
    key: jax.Array,
    levels: jax.Array,
    cols: jax.Array,
    randomize_episode_step: bool = True,
) -> EnvState:
    """Resets one env per entry of ``levels`` and ``cols`` ([num_envs] int32 each) at that tile,
    episode counters as :func:`reset` starts them (a run continued from a portable state)."""
    key_steps, key_envs = jax.random.split(key)
    return _start(env, key_steps, key_envs, levels, cols, randomize_episode_step)


def _start(env, key_steps, key_envs, levels, cols, randomize_episode_step: bool) -> EnvState:
    num_envs = levels.shape[0]
    state = jax.vmap(env.reset_to)(jax.random.split(key_envs, num_envs), levels, cols)
    if randomize_episode_step:
        steps = jax.random.randint(key_steps, (num_envs,), 0, env.cfg.max_episode_steps)
        state = state.replace(step_count=steps.astype(jnp.int32))
    return state


def resample_levels(
    levels: np.ndarray, cols: np.ndarray, num_envs: int, num_cols: int, init_level_cap: int
) -> np.ndarray:
    """Levels for ``num_envs`` envs in :func:`columns`' columns, from the (level, column) of each
    env of a run with another number of envs: the same envs in the same columns keep their levels.

    Otherwise each column's new envs take the quantiles of that column's saved levels, a
    stratified draw from its distribution: each level's share of the column stays within one env
    of the saved share. A column no saved env was in gets levels spread evenly over
    [0, init_level_cap], as a fresh run draws them.

    Args:
        levels, cols: [n] int, the saved envs' curriculum rows and terrain columns.
    Returns:
        [num_envs] int32.
    """
    levels, cols = np.asarray(levels), np.asarray(cols)
    new_cols = columns(num_envs, num_cols)
    if levels.shape == new_cols.shape and np.array_equal(cols, new_cols):
        return levels.astype(np.int32)
    out = np.empty(num_envs, np.int32)
    for c in range(num_cols):
        envs = np.flatnonzero(new_cols == c)
        saved = np.sort(levels[cols == c])
        if saved.size:
            out[envs] = saved[((np.arange(envs.size) + 0.5) * saved.size / envs.size).astype(int)]
        else:
            out[envs] = (np.arange(envs.size) * (init_level_cap + 1)) // max(envs.size, 1)
    return out


def set_domain_randomization(
    state: EnvState, on: jax.Array, delay_on: jax.Array | None = None
) -> EnvState:
    """Switches physics DR and pushes (`on`) and the action delay (`delay_on`, `on` when None)
    for every env; traced, so it never recompiles."""
    delay_on = on if delay_on is None else delay_on
    shape = state.dr_on.shape
    return state.replace(
        dr_on=jnp.broadcast_to(jnp.asarray(on, jnp.float32), shape),
        delay_on=jnp.broadcast_to(jnp.asarray(delay_on, jnp.float32), shape),
    )


def terrain_level(state: EnvState) -> jax.Array:
    """Mean terrain level over all envs (the `mean terrain level` metric)."""
    return jnp.mean(state.level.astype(jnp.float32))
