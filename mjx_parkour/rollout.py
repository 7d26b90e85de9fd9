"""Where envs meet agents: one time-major rollout of the policy in the batched env."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from agents import networks as networks_lib
from agents import ppo
from envs import parkour_env, wrappers


def unroll(
    env: parkour_env.ParkourEnv,
    networks: networks_lib.Networks,
    params: networks_lib.Params,
    env_state: parkour_env.EnvState,
    key: jax.Array,
    length: int,
) -> tuple[parkour_env.EnvState, ppo.Transition, dict[str, jax.Array]]:
    """Runs `length` steps of the stochastic policy with auto-reset.

    The actor sees the true privileged values (priv latent, priv_explicit) both here and in
    the update, so the importance ratio is exactly 1 before the first gradient step.
    (Extreme Parkour acts with the estimator's priv_explicit, and every 20th iteration with the
    history latent, while its update uses the true values; shared/reference §16.7.)

    Returns:
        (env_state after the rollout, Transition [T, B, ...], rollout metrics: means of the
        per-step env metrics and sums over finished episodes).
    """

    def step(carry, key_step):
        state = carry
        action, info = ppo.act(networks, params, state.obs, key_step)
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
        return next_state, (transition, step_metrics(next_state, step_info))

    env_state, (batch, per_step) = jax.lax.scan(step, env_state, jax.random.split(key, length))
    metrics = reduce_metrics(per_step)
    metrics["reward/step_mean"] = jnp.mean(batch.reward)
    return env_state, batch, metrics


_SUMMED = ("env/nan_resets", "episode/count", "episode/return_sum", "episode/length_sum")


def step_metrics(
    next_state: parkour_env.EnvState, step_info: wrappers.StepInfo
) -> dict[str, jax.Array]:
    """One batched step's metrics: env means, NaN resets and finished-episode sums."""
    per_step = {k: jnp.mean(v) for k, v in next_state.metrics.items()}
    per_step["env/nan_resets"] = jnp.sum(next_state.metrics["env/nan_resets"])
    per_step["episode/count"] = jnp.sum(step_info.done.astype(jnp.float32))
    per_step["episode/return_sum"] = jnp.sum(step_info.episode_return)
    per_step["episode/length_sum"] = jnp.sum(step_info.episode_length.astype(jnp.float32))
    per_step["env/terminated"] = jnp.mean(next_state.terminated.astype(jnp.float32))
    return per_step


def reduce_metrics(per_step: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """A rollout's metrics from stacked ``step_metrics``: sums of counts, means of the rest."""
    return {k: (jnp.sum(v) if k in _SUMMED else jnp.mean(v)) for k, v in per_step.items()}
