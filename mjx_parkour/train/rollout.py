"""Where envs meet agents: one time-major rollout of the policy in the batched env."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from agents import networks as networks_lib
from agents import ppo
from envs import parkour_env, wrappers
from mjx_parkour.train import stats as stats_lib


def unroll(
    env: parkour_env.ParkourEnv,
    networks: networks_lib.Networks,
    params: networks_lib.Params,
    env_state: parkour_env.EnvState,
    key: jax.Array,
    length: int,
    *,
    estimates: bool = False,
    history: jax.Array | bool = False,
) -> tuple[parkour_env.EnvState, ppo.Transition, stats_lib.Stats]:
    """Runs `length` steps of the stochastic policy with auto-reset.

    Args:
        estimates: act as Extreme Parkour's rollouts do (``ppo.rollout_estimates``): on the
            estimator's priv_explicit and, where `history` is true, on the history latent
            instead of the priv latent. The update recomputes log-probs with the true values, so
            the first importance ratio then differs from 1 (shared/reference §16.7). False: the
            true values here as in the update.
        history: [] bool, traced: this iteration is a DAgger iteration.

    Returns:
        (env_state after the rollout, Transition [T, B, ...], the rollout's Stats: per-step
        env means averaged, NaN resets and finished episodes summed over the steps).
    """

    def step(carry, key_step):
        state = carry
        overrides = _estimated_inputs(networks, params, state.obs, history) if estimates else {}
        action, info = ppo.act(networks, params, state.obs, key_step, **overrides)
        next_state, step_info = wrappers.step(env, state, action)
        transition = ppo.Transition(
            obs=state.obs,
            action=action,
            log_prob=info.log_prob,
            value=info.value,
            next_value=networks.value(params, step_info.terminal_obs),
            reward=next_state.reward,
            terminated=next_state.terminated,
            truncated=next_state.truncated,
            gate_noise=info.gate_noise,
        )
        return next_state, (transition, step_stats(next_state, step_info, env.num_cols))

    env_state, (batch, per_step) = jax.lax.scan(step, env_state, jax.random.split(key, length))
    stats = stats_lib.reduce(per_step)
    stats = stats.replace(means={**stats.means, "reward/step_mean": jnp.mean(batch.reward)})
    return env_state, batch, stats


def _estimated_inputs(networks, params, obs, history) -> dict[str, jax.Array]:
    proprio = obs[..., networks.layout.proprio]
    latent = jnp.where(
        history, networks.history_latent(params, obs), networks.priv_latent(params, obs)
    )
    return {"priv_explicit": networks.estimate(params, proprio), "latent": latent}


# The env's per-env NaN-reset indicator (``EnvState.metrics``): counted, not averaged.
NAN_RESETS = "env/nan_resets"
# Per-episode values of a finished episode, logged as their means over the finished episodes:
# the env's end causes (``END_CAUSES``, 1 on an episode's last step) and the curriculum's signal.
END_PREFIX = "end/"


def step_stats(
    next_state: parkour_env.EnvState, step_info: wrappers.StepInfo, num_cols: int = 0
) -> stats_lib.Stats:
    """One batched step's Stats: env means, NaN resets (in all and, given num_cols, per terrain
    column, to show any that grow with the distance from the world origin) and the episodes
    that finished, with their end causes and distances."""
    env_metrics = dict(next_state.metrics)
    nan = env_metrics.pop(NAN_RESETS)
    ends = {
        "end_" + k.removeprefix(END_PREFIX): jnp.sum(env_metrics.pop(k))
        for k in list(env_metrics)
        if k.startswith(END_PREFIX)
    }
    means = {k: jnp.mean(v) for k, v in env_metrics.items()}
    means["env/terminated"] = jnp.mean(next_state.terminated.astype(jnp.float32))
    counts = {NAN_RESETS: jnp.sum(nan)}
    by_col = jax.ops.segment_sum(nan, next_state.col, num_segments=num_cols) if num_cols else []
    for j, count in enumerate(by_col):
        counts[f"{NAN_RESETS}/col{j:02d}"] = count
    episodes = stats_lib.Episodes(
        count=jnp.sum(step_info.done.astype(jnp.float32)),
        return_sum=jnp.sum(step_info.episode_return),
        length_sum=jnp.sum(step_info.episode_length.astype(jnp.float32)),
        sums={
            **ends,
            "distance_m": jnp.sum(step_info.end_distance),
            "promoted": jnp.sum(step_info.promoted.astype(jnp.float32)),
            "demoted": jnp.sum(step_info.demoted.astype(jnp.float32)),
        },
    )
    return stats_lib.Stats(means=means, counts=counts, latest={}, episodes=episodes)
