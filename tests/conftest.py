"""Shared fixtures: one tiny A1 parkour env compiled once per test session."""

import dataclasses

import jax
import pytest

from envs import parkour_env, terrain, wrappers

NUM_ENVS = 5


@dataclasses.dataclass
class CompiledEnv:
    env: parkour_env.ParkourEnv
    reset: object  # jit(key) -> EnvState [NUM_ENVS]
    step: object  # jit(state, action) -> (EnvState, StepInfo)


def tiny_env_config(**overrides) -> parkour_env.EnvConfig:
    cfg = parkour_env.EnvConfig(
        num_envs=NUM_ENVS, terrain=terrain.TerrainConfig(num_rows=2, num_cols=5, seed=3)
    )
    return dataclasses.replace(cfg, **overrides)


@pytest.fixture(scope="session")
def compiled_env() -> CompiledEnv:
    env = parkour_env.ParkourEnv(tiny_env_config())
    reset = jax.jit(lambda key: wrappers.reset(env, key, NUM_ENVS, randomize_episode_step=False))
    step = jax.jit(lambda state, action: wrappers.step(env, state, action))
    return CompiledEnv(env=env, reset=reset, step=step)
