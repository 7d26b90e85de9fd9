"""The pure, jit-able training step: the carry, one iteration, its N-seed vmap and the chunk.

One iteration = a rollout of `unroll_length` steps in every env + one PPO update, both in
``train_step``, a module-level pure function; ``make_train_chunk`` jits a ``lax.scan`` of
``iterations_per_chunk`` of them, one host call. ``num_seeds=N`` stacks N seeds' carries along a
leading axis (``SEED_AXES``) and ``seeds_step`` vmaps the step over it. With several local devices
the carry is sharded (``carry_sharding``, ``mesh_shape``): the same code runs on one. Nothing here
logs, writes files or checkpoints: that is the host loop's (``mjx_parkour.train.loop``).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from flax import struct
from jax.sharding import NamedSharding, PartitionSpec

import mjx_parkour.quiet_mjx  # noqa: F401  (before envs: keeps MJX's warp message off stdout)
from agents import network_config, ppo
from agents import networks as networks_lib
from envs import observation, parkour_env, wrappers
from mjx_parkour.config import TrainConfig
from mjx_parkour.train import rollout, stats

FINITE_KEY = "train/finite"  # 1.0 when the iteration's losses, params and optimizer are finite


@struct.dataclass
class Carry:
    """Everything a run needs to continue exactly: the checkpointed pytree."""

    agent: ppo.AgentState
    env_state: parkour_env.EnvState
    key: jax.Array
    iteration: jax.Array  # [] int32, completed iterations


def make_networks(cfg: TrainConfig) -> networks_lib.Networks:
    layout = network_config.ObsLayout(
        n_proprio=observation.N_PROPRIO,
        n_scan=observation.N_SCAN,
        n_priv_explicit=observation.N_PRIV_EXPLICIT,
        n_priv_latent=observation.N_PRIV_LATENT,
        history_len=observation.HISTORY_LEN,
    )
    return networks_lib.make_networks(cfg.network, layout, action_size=12)


# in_axes/out_axes of an N-seed Carry: one params, optimizer state, rate, env state and key per
# seed; the iteration and the update counter are shared, as every seed is at the same one (and
# DAgger's lax.cond on the counter stays a branch under vmap, not both branches).
SEED_AXES = Carry(
    agent=ppo.AgentState(
        params=0,
        actor_opt_state=0,
        critic_opt_state=0,
        estimator_opt_state=0,
        history_opt_state=0,
        learning_rate=0,
        num_updates=None,
    ),
    env_state=0,
    key=0,
    iteration=None,
)


def init_seed(
    env: parkour_env.ParkourEnv, networks: networks_lib.Networks, cfg: TrainConfig, key: jax.Array
) -> Carry:
    """One seed's carry at iteration 0, from the key ``jax.random.key(seed)``."""
    key, key_agent, key_env = jax.random.split(key, 3)
    agent = ppo.init_agent(networks, key_agent, cfg.ppo)
    env_state = jax.jit(lambda k: wrappers.reset(env, k, cfg.env.num_envs))(key_env)
    return Carry(agent=agent, env_state=env_state, key=key, iteration=jnp.zeros((), jnp.int32))


def init_carry(
    env: parkour_env.ParkourEnv, networks: networks_lib.Networks, cfg: TrainConfig
) -> Carry:
    """The carry at iteration 0: seed ``cfg.seed``'s, or with ``num_seeds > 1`` every seed's of
    ``cfg.seeds`` along the leading axis of ``SEED_AXES``, each as its own run starts."""
    if cfg.num_seeds == 1:
        return init_seed(env, networks, cfg, jax.random.key(cfg.seed))
    keys = jax.vmap(jax.random.key)(jnp.asarray(cfg.seeds))
    init = functools.partial(init_seed, env, networks, cfg)
    return jax.vmap(init, out_axes=SEED_AXES)(keys)


def all_finite(tree) -> jax.Array:
    """[] bool: every floating-point leaf of ``tree`` is free of NaN and inf."""
    leaves = [
        jnp.all(jnp.isfinite(x))
        for x in jax.tree.leaves(tree)
        if jnp.issubdtype(x.dtype, jnp.inexact)
    ]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


def train_step(
    env: parkour_env.ParkourEnv, networks: networks_lib.Networks, cfg: TrainConfig, carry: Carry
) -> tuple[Carry, stats.Stats]:
    """One iteration: DR switch, rollout, PPO update. Pure; jit it with the first three static.

    The stats' means carry ``FINITE_KEY``: whether the update's losses and the new agent state
    (params, and the optimizer states, which hold the gradients' moments) are finite.
    """
    key, key_unroll, key_update = jax.random.split(carry.key, 3)
    delay_on = carry.iteration >= cfg.dr_start_iteration
    dr_on = delay_on | (cfg.dr_schedule == "original")
    env_state = wrappers.set_domain_randomization(carry.env_state, dr_on, delay_on)
    env_state, batch, roll_stats = rollout.unroll(
        env,
        networks,
        carry.agent.params,
        env_state,
        key_unroll,
        cfg.unroll_length,
        estimates=cfg.ppo.rollout_estimates,
        history=ppo.use_history_latent(carry.agent.num_updates, cfg.ppo),
    )
    agent, update_metrics = ppo.update(networks, carry.agent, batch, key_update, cfg.ppo)
    means = {
        **roll_stats.means,
        **{f"loss/{k}" if "/" not in k else k: v for k, v in update_metrics.items()},
        "env/dr_on": dr_on.astype(jnp.float32),
        "env/delay_on": delay_on.astype(jnp.float32),
        FINITE_KEY: all_finite((update_metrics, agent)).astype(jnp.float32),
    }
    step_stats = roll_stats.replace(
        means=means, latest={"env/terrain_level": wrappers.terrain_level(env_state)}
    )
    new = Carry(agent=agent, env_state=env_state, key=key, iteration=carry.iteration + 1)
    return new, step_stats


def seeds_step(
    env: parkour_env.ParkourEnv, networks: networks_lib.Networks, cfg: TrainConfig, carry: Carry
) -> tuple[Carry, stats.Stats]:
    """``train_step`` of every seed of an N-seed carry (``SEED_AXES``) at once, vmapped; its
    stats are [num_seeds] each."""
    step = functools.partial(train_step, env, networks, cfg)
    return jax.vmap(step, in_axes=(SEED_AXES,), out_axes=(SEED_AXES, 0))(carry)


def mesh_shape(num_seeds: int, num_envs: int, num_devices: int) -> tuple[int, int]:
    """(devices along the seed axis, devices along the env axis): the seed axis is split over
    as many devices as divide it, each seed's envs over the rest.

    Raises:
        ValueError: ``num_envs`` does not divide over the env axis's devices.
    """
    seed_devices = math.gcd(num_seeds, num_devices)
    env_devices = num_devices // seed_devices
    if num_envs % env_devices:
        per_seed = f" (num_seeds={num_seeds} takes {seed_devices})" if num_seeds > 1 else ""
        raise ValueError(
            f"env.num_envs ({num_envs}) must divide over {env_devices} devices{per_seed}: "
            f"give a multiple of {env_devices}"
            + (f", or num_seeds a multiple of {num_devices}" if num_seeds > 1 else "")
        )
    return seed_devices, env_devices


def carry_sharding(carry: Carry, mesh: jax.sharding.Mesh, num_seeds: int = 1):
    """Env-state leaves are split over the mesh's 'envs' axis (and with ``num_seeds > 1`` the
    seed axis of every per-seed leaf over 'seeds'); the rest is replicated."""
    replicated = NamedSharding(mesh, PartitionSpec())
    if num_seeds == 1:
        envs = NamedSharding(mesh, PartitionSpec("envs"))
        return Carry(
            agent=jax.tree.map(lambda _: replicated, carry.agent),
            env_state=jax.tree.map(lambda _: envs, carry.env_state),
            key=replicated,
            iteration=replicated,
        )
    seeds = NamedSharding(mesh, PartitionSpec("seeds"))
    envs = NamedSharding(mesh, PartitionSpec("seeds", "envs"))
    agent = jax.tree.map(lambda _: seeds, carry.agent).replace(num_updates=replicated)
    return Carry(
        agent=agent,
        env_state=jax.tree.map(lambda _: envs, carry.env_state),
        key=seeds,
        iteration=replicated,
    )


def make_train_chunk(env, networks, cfg: TrainConfig, sharding=None, length: int | None = None):
    """jit of a lax.scan of `length` (default `iterations_per_chunk`) train steps (``seeds_step``
    with ``num_seeds > 1``: stats [length, num_seeds]); the carry is donated."""
    one_step = train_step if cfg.num_seeds == 1 else seeds_step
    step = functools.partial(one_step, env, networks, cfg)
    length = cfg.iterations_per_chunk if length is None else length

    def chunk(carry: Carry):
        return jax.lax.scan(lambda c, _: step(c), carry, None, length=length)

    if sharding is None:
        return jax.jit(chunk, donate_argnums=0)
    return jax.jit(chunk, donate_argnums=0, out_shardings=(sharding, None))
