"""PPO losses: clipped surrogate, value, entropy and MoE terms, priv-reg, estimator, DAgger."""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
from flax import struct

from agents import networks as networks_lib

if TYPE_CHECKING:
    from agents.ppo_config import PPOConfig

Metrics = dict[str, jax.Array]


@struct.dataclass
class Minibatch:
    """Flattened samples with their advantage targets, as the loss sees them."""

    obs: jax.Array  # [M, O]
    action: jax.Array  # [M, A]
    log_prob: jax.Array  # [M]
    value: jax.Array  # [M]
    gate_noise: jax.Array  # [M, N]
    advantage: jax.Array  # [M]
    target: jax.Array  # [M] GAE returns
    ref_topk: jax.Array  # [M, E] bool top-k sets at the update's starting params
    hist_latent: jax.Array  # [M, L] history latent at the update's starting params (no grad)


def clipped_surrogate(
    log_prob: jax.Array, old_log_prob: jax.Array, advantage: jax.Array, cfg: PPOConfig
) -> tuple[jax.Array, jax.Array]:
    """PPO clipped surrogate loss (to minimise), with the optional dual clip of Ye et al.

    Returns:
        (loss [], ratio [M]).
    """
    ratio = jnp.exp(log_prob - old_log_prob)
    clipped = jnp.clip(ratio, 1.0 - cfg.clip_eps, 1.0 + cfg.clip_eps)
    objective = jnp.minimum(ratio * advantage, clipped * advantage)
    if cfg.dual_clip is not None:
        # For A < 0 the unclipped r*A is unbounded below when r >> 1 (a top-k switch).
        objective = jnp.where(
            advantage < 0, jnp.maximum(objective, cfg.dual_clip * advantage), objective
        )
    return -jnp.mean(objective), ratio


def safe_norm(x: jax.Array) -> jax.Array:
    """Euclidean norm over the last axis with a zero (not NaN) gradient at the origin."""
    sq = jnp.sum(x**2, axis=-1)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def priv_reg_weight(num_updates: jax.Array, cfg: PPOConfig) -> jax.Array:
    """lambda_priv ramps linearly from 0 to priv_reg_coef over the configured updates."""
    progress = (num_updates - cfg.priv_reg_start_update) / max(cfg.priv_reg_ramp_updates, 1)
    return cfg.priv_reg_coef * jnp.clip(progress, 0.0, 1.0).astype(jnp.float32)


def ppo_loss(
    networks: networks_lib.Networks,
    params: networks_lib.Params,
    batch: Minibatch,
    key: jax.Array,
    cfg: PPOConfig,
    priv_reg: jax.Array,
) -> tuple[jax.Array, Metrics]:
    """Actor-critic loss: surrogate + value - entropy + importance + load + priv-reg.

    Gradients reach only the actor (encoders included) and critic; the history latent in the
    priv-reg term is the batch's ``hist_latent``, a constant: as in Extreme Parkour, whose
    DAgger update comes after the PPO update, the history encoder does not move during it.

    Args:
        networks, params: the agent.
        batch: minibatch with normalised advantages.
        key: PRNG key for the MoE entropy estimate.
        cfg: PPO settings.
        priv_reg: [] weight of mean ||z_priv - stopgrad(z_hist)||.

    Returns:
        (loss [], metrics of scalars, all stop-gradient).
    """
    ncfg = networks.cfg
    out = networks.policy(params, batch.obs, batch.gate_noise)
    log_prob = out.log_prob(batch.action)
    surrogate, ratio = clipped_surrogate(log_prob, batch.log_prob, batch.advantage, cfg)

    value = networks.value(params, batch.obs)
    value_error = (value - batch.target) ** 2
    if cfg.clip_value_loss:
        value_clipped = batch.value + jnp.clip(value - batch.value, -cfg.clip_eps, cfg.clip_eps)
        value_error = jnp.maximum(value_error, (value_clipped - batch.target) ** 2)
    value_loss = jnp.mean(value_error)

    entropy = jnp.mean(networks_lib.entropy(out, key))
    importance = networks_lib.importance_loss(out, ncfg)
    load = networks_lib.load_loss(out, ncfg)
    z_priv = networks.priv_latent(params, batch.obs)
    priv_distance = jnp.mean(safe_norm(z_priv - jax.lax.stop_gradient(batch.hist_latent)))

    loss = (
        surrogate
        + cfg.value_coef * value_loss
        - cfg.entropy_coef * entropy
        + importance
        + load
        + priv_reg * priv_distance
    )
    log_ratio = log_prob - batch.log_prob
    outlier_c = cfg.dual_clip if cfg.dual_clip is not None else 3.0
    metrics = {
        "surrogate": surrogate,
        "value_loss": value_loss,
        "entropy": entropy,
        "kl": jnp.mean(ratio - 1.0 - log_ratio),  # k3, >= 0 per sample
        "clip_fraction": jnp.mean(jnp.abs(ratio - 1.0) > cfg.clip_eps),
        "ratio_outliers": jnp.mean((ratio > outlier_c) | (ratio < 1.0 / outlier_c)),
        "importance_loss": importance,
        "load_loss": load,
        "priv_reg": priv_distance,
    }
    if out.is_mixture:
        changed = jnp.any(out.topk_mask != batch.ref_topk, axis=-1)
        metrics["gate/topk_changed"] = jnp.mean(changed)
    metrics = {k: jax.lax.stop_gradient(v).astype(jnp.float32) for k, v in metrics.items()}
    return loss, metrics


def estimator_loss(estimator_params, networks, params, obs):
    """MSE of the estimator on the true priv_explicit; differentiate w.r.t. estimator_params."""
    lay = networks.layout
    pred = networks.estimate({**params, "estimator": estimator_params}, obs[..., lay.proprio])
    return jnp.mean((pred - obs[..., lay.priv_explicit]) ** 2)


def history_loss(history_params, networks, params, obs, z_priv):
    """DAgger loss mean ||stopgrad(z_priv) - z_hist||; differentiate w.r.t. history_params.

    ``z_priv`` [M, L] is the priv encoder's latent of ``obs`` (``networks.priv_latent``).
    """
    z_hist = networks.history_latent({**params, "history_encoder": history_params}, obs)
    return jnp.mean(safe_norm(jax.lax.stop_gradient(z_priv) - z_hist))
