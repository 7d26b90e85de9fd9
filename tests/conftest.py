"""Shared fixtures: one tiny A1 parkour env compiled once per test session.

Speed knobs for a suite that is compile-bound on a 2-core CPU, each only where the environment
does not set it already, and inherited by the subprocesses and notebook kernels of the tests:
- XLA_FLAGS: the CPU backend's LLVM optimisation off (FAST_XLA_CPU). It shortens compiles
  more than it slows the tiny runs. Fast-math stays off (XLA's CPU default), and every
  bitwise check compares two runs under the same flags.
- JAX_COMPILATION_CACHE_DIR: a persistent compilation cache in a fresh temporary directory,
  removed at exit, so tests and subprocesses that compile the same program (the trainer's
  chunk for one config, say) compile it once a session. Traces still count: ``_cache_size``
  checks of compile-once are unaffected.
"""

import atexit
import dataclasses
import os
import shutil
import tempfile

FAST_XLA_CPU = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
os.environ.setdefault("XLA_FLAGS", FAST_XLA_CPU)
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="mjx_parkour_jax_cache_")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], True)

import jax  # noqa: E402  (after the environment above)
import pytest  # noqa: E402

from envs import env_config, parkour_env, terrain, wrappers  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])

NUM_ENVS = 5


@dataclasses.dataclass
class CompiledEnv:
    env: parkour_env.ParkourEnv
    reset: object  # jit(key) -> EnvState [NUM_ENVS]
    step: object  # jit(state, action) -> (EnvState, StepInfo)


def tiny_env_config(**overrides) -> env_config.EnvConfig:
    cfg = env_config.EnvConfig(
        num_envs=NUM_ENVS, terrain=terrain.TerrainConfig(num_rows=2, num_cols=5, seed=3)
    )
    return dataclasses.replace(cfg, **overrides)


@pytest.fixture(scope="session")
def compiled_env() -> CompiledEnv:
    env = parkour_env.ParkourEnv(tiny_env_config())
    reset = jax.jit(lambda key: wrappers.reset(env, key, NUM_ENVS, randomize_episode_step=False))
    step = jax.jit(lambda state, action: wrappers.step(env, state, action))
    return CompiledEnv(env=env, reset=reset, step=step)


def pytest_collection_modifyitems(items):
    """The notebooks first: the longest test file, it then runs beside the rest (pytest -n)."""
    items.sort(key=lambda item: not item.nodeid.startswith("tests/test_notebooks.py"))
