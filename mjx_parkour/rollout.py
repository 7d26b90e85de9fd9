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
    *,
    estimates: bool = False,
    history: jax.Array | bool = False,
) -> tuple[parkour_env.EnvState, ppo.Transition, dict[str, jax.Array]]:
    """Runs `length` steps of the stochastic policy with auto-reset.

    Args:
        estimates: act as Extreme Parkour's rollouts do (``ppo.rollout_estimates``): on the
            estimator's priv_explicit and, where `history` is true, on the history latent
            instead of the priv latent. The update recomputes log-probs with the true values, so
            the first importance ratio then differs from 1 (shared/reference §16.7). False: the
            true values here as in the update.
        history: [] bool, traced: this iteration is a DAgger iteration.

    Returns:
        (env_state after the rollout, Transition [T, B, ...], rollout metrics: means of the
        per-step env metrics and sums over finished episodes).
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
        return next_state, (transition, step_metrics(next_state, step_info, env.num_cols))

    env_state, (batch, per_step) = jax.lax.scan(step, env_state, jax.random.split(key, length))
    metrics = reduce_metrics(per_step)
    metrics["reward/step_mean"] = jnp.mean(batch.reward)
    return env_state, batch, metrics


def _estimated_inputs(networks, params, obs, history) -> dict[str, jax.Array]:
    proprio = obs[..., networks.layout.proprio]
    latent = jnp.where(
        history, networks.history_latent(params, obs), networks.priv_latent(params, obs)
    )
    return {"priv_explicit": networks.estimate(params, proprio), "latent": latent}


_SUMMED = ("env/nan_resets", "episode/count", "episode/return_sum", "episode/length_sum")
NAN_BY_COL = "env/nan_resets/col"


def step_metrics(
    next_state: parkour_env.EnvState, step_info: wrappers.StepInfo, num_cols: int = 0
) -> dict[str, jax.Array]:
    """One batched step's metrics: env means, NaN resets (in all and, given num_cols, per terrain
    column, to show any that grow with the distance from the world origin) and finished-episode
    sums."""
    per_step = {k: jnp.mean(v) for k, v in next_state.metrics.items()}
    nan = next_state.metrics["env/nan_resets"]
    per_step["env/nan_resets"] = jnp.sum(nan)
    by_col = jax.ops.segment_sum(nan, next_state.col, num_segments=num_cols) if num_cols else []
    for j, count in enumerate(by_col):
        per_step[f"{NAN_BY_COL}{j:02d}"] = count
    per_step["episode/count"] = jnp.sum(step_info.done.astype(jnp.float32))
    per_step["episode/return_sum"] = jnp.sum(step_info.episode_return)
    per_step["episode/length_sum"] = jnp.sum(step_info.episode_length.astype(jnp.float32))
    per_step["env/terminated"] = jnp.mean(next_state.terminated.astype(jnp.float32))
    return per_step


def reduce_metrics(per_step: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """A rollout's metrics from stacked ``step_metrics``: sums of counts, means of the rest."""
    return {
        k: (jnp.sum(v) if k in _SUMMED or k.startswith(NAN_BY_COL) else jnp.mean(v))
        for k, v in per_step.items()
    }
