"""Extreme Parkour networks with an MLP or mixture-of-experts actor, as pure init/apply functions.

Modules (ELU everywhere, PyTorch-default kernel init U(+-1/sqrt(fan_in)), zero biases):

- scan encoder 132 -> 128 -> 64 -> 32 (Tanh), priv encoder 29 -> 64 -> 20 (ELU),
- history encoder: per step Linear 53 -> 30, Conv1d 30 -> 20 (k4, s2), Conv1d 20 -> 10 (k2, s1),
  flatten 30 -> 20 (each Conv1d one matmul over its stacked windows, with nn.Conv's params),
- actor on 114 = proprio 53 + scan latent 32 + priv_explicit 9 + latent 20,
- critic on the full 753 observation, estimator 53 -> 128 -> 64 -> 9.

The MoE actor's gate is an MLP on the same 114-value input with zero-initialised logit and noise
heads. Noisy logits are H = q + eps * s with eps drawn by the caller at acting time, stored with
the transition and reused in every update pass (moe_policy.md 3.4, option A); eps = 0 at
evaluation. MoE maths (top-k, losses, entropy, metrics) lives in ``agents.moe``.
"""

import contextlib
import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from agents import moe, network_config

Params = dict[str, Any]

_kernel_init = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")


@jax.custom_vjp
def elu(x: jax.Array) -> jax.Array:
    """ELU (alpha 1), as ``jax.nn.elu``, whose gradient is computed from its output alone.

    elu'(x) = 1 where x > 0, else exp(x) = elu(x) + 1 (JAX's own derivative rule for expm1, so
    the gradients are the same floats), and elu(x) > 0 exactly where x > 0. The output is kept
    for the backward pass anyway (the next layer's kernel gradient reads it), so the backward
    needs nothing else: autodiff of ``jax.nn.elu`` keeps its input and the exponential as well,
    and each is an extra [batch, width] buffer written and read again.
    """
    return jax.nn.elu(x)


def _elu_fwd(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    y = jax.nn.elu(x)
    return y, y


def _elu_bwd(y: jax.Array, g: jax.Array) -> tuple[jax.Array]:
    return (g * jnp.where(y > 0, 1.0, y + 1.0).astype(g.dtype),)


elu.defvjp(_elu_fwd, _elu_bwd)


def activation_dtype(cfg: network_config.NetworkConfig) -> Any:
    """The layers' compute dtype: bfloat16, or None for that of the inputs and params (float32;
    float64 under jax's x64 mode, as the gradient checks run)."""
    return jnp.bfloat16 if cfg.activation_dtype == "bfloat16" else None


def _output_dtype(dtype: Any) -> Any:
    """A network's output layer computes in float32 under bf16 activations: bf16 keeps 8
    significant bits, so a value near 1.6 (a step reward of 0.016 over gamma = 0.99's horizon)
    would round by up to 0.004, a quarter of that reward. These layers are narrow, so float32
    costs little there."""
    return None if dtype is None else jnp.float32


class _MLP(nn.Module):
    """Dense stack with ELU between layers; ``final`` is 'none', 'elu' or 'tanh'. The last
    layer computes in float32 under bf16 activations unless ``hidden_out`` (its output feeds
    more layers of the same network)."""

    features: tuple[int, ...]
    final: str = "none"
    dtype: Any = None
    hidden_out: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        last = len(self.features) - 1
        for i, size in enumerate(self.features):
            dtype = self.dtype if i < last or self.hidden_out else _output_dtype(self.dtype)
            x = nn.Dense(size, kernel_init=_kernel_init, dtype=dtype, name=f"dense_{i}")(x)
            if i < last or self.final == "elu":
                x = elu(x)
            elif self.final == "tanh":
                x = jnp.tanh(x)
        return x


class _Gate(nn.Module):
    """Gating MLP: clean logits q(x) and noise std s(x), both heads zero-initialised."""

    num_experts: int
    hidden: tuple[int, ...]
    noise: str
    noise_floor: float
    dtype: Any = None

    @nn.compact
    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = _MLP(self.hidden, final="elu", dtype=self.dtype, hidden_out=True, name="hidden")(x)
        zeros = nn.initializers.zeros
        dtype = _output_dtype(self.dtype)  # the logits, top-k and softmax in float32
        head = functools.partial(nn.Dense, self.num_experts, kernel_init=zeros, dtype=dtype)
        logits = head(name="logits")(h)
        if self.noise == "linear":
            raw = head(name="noise")(h)
        elif self.noise == "param":
            raw = jnp.broadcast_to(self.param("noise", zeros, (self.num_experts,)), logits.shape)
        else:
            return logits, jnp.zeros_like(logits)
        return logits, jax.nn.softplus(raw) + self.noise_floor


class _Actor(nn.Module):
    """Scan and priv encoders plus an MLP backbone or a gated set of stacked experts."""

    cfg: network_config.NetworkConfig
    layout: network_config.ObsLayout
    action_size: int

    def setup(self):
        cfg = self.cfg
        dtype = activation_dtype(cfg)
        mlp = functools.partial(_MLP, dtype=dtype)
        self.scan_encoder = mlp(cfg.scan_hidden + (cfg.scan_latent_size,), final="tanh")
        self.priv_encoder = mlp(cfg.priv_hidden + (cfg.latent_size,), final="elu")
        features = cfg.actor_hidden + (self.action_size,)
        log_std_init = nn.initializers.constant(math.log(cfg.init_std))
        if cfg.actor == "mlp":
            self.backbone = mlp(features)
            self.log_std = self.param("log_std", log_std_init, (self.action_size,))
            return
        self.gate = _Gate(
            cfg.num_experts, cfg.gate_hidden, cfg.gate_noise, cfg.gate_noise_floor, dtype
        )
        stacked = nn.vmap(
            _MLP,
            in_axes=None,  # every expert sees the same input
            out_axes=1,  # [B, N, A]
            variable_axes={"params": 0},  # kernels [N, in, out]
            split_rngs={"params": True},  # independent initialisation per expert
            axis_size=cfg.num_experts,
        )
        self.experts = stacked(features, dtype=dtype)
        self.log_std = self.param("log_std", log_std_init, (cfg.num_experts, self.action_size))

    def encode_priv(self, obs: jax.Array) -> jax.Array:
        return self.priv_encoder(obs[..., self.layout.priv_latent])

    def __call__(
        self,
        obs: jax.Array,
        gate_noise: jax.Array | None,
        latent: jax.Array | None,
        priv_explicit: jax.Array | None,
        scan_latent: jax.Array | None = None,
    ) -> moe.PolicyOutput:
        lay = self.layout
        if latent is None:
            latent = self.encode_priv(obs)
        if priv_explicit is None:
            priv_explicit = obs[..., lay.priv_explicit]
        if scan_latent is None:
            scan_latent = self.scan_encoder(obs[..., lay.scan])
        x = jnp.concatenate([obs[..., lay.proprio], scan_latent, priv_explicit, latent], axis=-1)
        if self.cfg.actor == "mlp":
            loc = self.backbone(x)[:, None, :]
            ones = jnp.ones(loc.shape[:2], loc.dtype)
            zeros = jnp.zeros_like(ones)
            return moe.PolicyOutput(
                loc=loc,
                scale=jnp.broadcast_to(jnp.exp(self.log_std), loc.shape),
                log_weights=zeros,
                gate=ones,
                clean_logits=zeros,
                noisy_logits=zeros,
                noise_std=zeros,
                topk_mask=ones > 0,
                is_mixture=False,
            )
        clean, noise_std = self.gate(x)
        noisy = clean
        if gate_noise is not None and self.cfg.gate_noise != "none":
            noisy = clean + gate_noise * noise_std
        masked, mask = moe.keep_top_k(noisy, self.cfg.top_k)
        loc = self.experts(x)
        return moe.PolicyOutput(
            loc=loc,
            scale=jnp.broadcast_to(jnp.exp(self.log_std), loc.shape),
            log_weights=jax.nn.log_softmax(masked, axis=-1),
            gate=jax.nn.softmax(masked, axis=-1),
            clean_logits=clean,
            noisy_logits=noisy,
            noise_std=noise_std,
            topk_mask=mask,
            is_mixture=True,
            top_k=self.cfg.top_k,
        )


class _Conv1d(nn.Module):
    """nn.Conv(features, (k,), (s,), padding="VALID") on [..., L, C] as one matmul over
    stacked windows, with nn.Conv's params (kernel [k, C, features], bias [features]) and
    initial values. A matmul spares these tiny convolutions the layout conversions that cuDNN
    puts around them on a GPU, and keeps less for the backward pass.
    """

    features: int
    kernel_size: tuple[int]
    strides: tuple[int]
    dtype: Any = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        (k,), (s,) = self.kernel_size, self.strides
        length, channels = x.shape[-2:]
        kernel = self.param("kernel", _kernel_init, (k, channels, self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        starts = range(0, length - k + 1, s)
        windows = jnp.stack([x[..., i : i + k, :] for i in starts], axis=-3)  # [..., P, k, C]
        windows = windows.reshape(windows.shape[:-2] + (k * channels,))
        w = kernel.reshape(k * channels, self.features)
        if self.dtype is not None:
            windows, w, bias = (a.astype(self.dtype) for a in (windows, w, bias))
        return windows @ w + bias


class _HistoryEncoder(nn.Module):
    """Per-step Linear, two valid Conv1d layers over time, flatten, Linear; all ELU."""

    layout: network_config.ObsLayout
    step_size: int
    channels: tuple[int, int]
    latent_size: int
    dtype: Any = None

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        lay = self.layout
        h = obs[..., lay.history].reshape(obs.shape[:-1] + (lay.history_len, lay.n_proprio))
        dense = functools.partial(nn.Dense, kernel_init=_kernel_init, dtype=self.dtype)
        h = elu(dense(self.step_size, name="step")(h))
        conv = functools.partial(_Conv1d, dtype=self.dtype)
        h = elu(conv(self.channels[0], (4,), (2,), name="conv_0")(h))  # length (L - 4) // 2 + 1
        h = elu(conv(self.channels[1], (2,), (1,), name="conv_1")(h))  # one shorter
        h = h.reshape(obs.shape[:-1] + (-1,))
        return elu(dense(self.latent_size, dtype=_output_dtype(self.dtype), name="out")(h))


@dataclasses.dataclass(frozen=True, eq=False)
class Networks:
    """Pure functions over a params dict {'actor', 'critic', 'estimator', 'history_encoder'}.

    Hashable by identity, so it can be a static argument of ``jax.jit``.

    Attributes:
        init: key -> params.
        policy: (params, obs [B, O], gate_noise [B, N] | None, *, latent [B, L] | None,
            priv_explicit [B, 9] | None, scan_latent [B, 32] | None) -> moe.PolicyOutput. ``latent``
            replaces the priv-encoder latent (e.g. with ``history_latent``), ``priv_explicit``
            the observed slice (e.g. with ``estimate``), ``scan_latent`` the scan encoder's
            output (e.g. with a depth student's latent). gate_noise None means eps = 0.
        value: (params, obs [B, O]) -> [B].
        estimate: (params, proprio [B, n_proprio]) -> [B, n_priv_explicit].
        history_latent, priv_latent: (params, obs [B, O]) -> [B, latent_size].
        deterministic_action: (params, obs, *, latent, priv_explicit, scan_latent) -> [B, A],
            eps = 0.
        num_gate_noise: N for a MoE actor with gate noise, else 0.
    """

    cfg: network_config.NetworkConfig
    layout: network_config.ObsLayout
    action_size: int
    num_gate_noise: int
    init: Callable[[jax.Array], Params]
    policy: Callable[..., moe.PolicyOutput]
    value: Callable[[Params, jax.Array], jax.Array]
    estimate: Callable[[Params, jax.Array], jax.Array]
    history_latent: Callable[[Params, jax.Array], jax.Array]
    priv_latent: Callable[[Params, jax.Array], jax.Array]
    deterministic_action: Callable[..., jax.Array]


def make_networks(
    cfg: network_config.NetworkConfig, layout: network_config.ObsLayout, action_size: int = 12
) -> Networks:
    """Builds the actor, critic, estimator and history encoder as pure functions.

    Args:
        cfg: network configuration (validated here).
        layout: observation block sizes.
        action_size: number of actions (12 joints on the A1).

    Returns:
        A Networks container.
    """
    cfg.validate()
    if layout.history_len < 6:
        raise ValueError(f"history_len must be >= 6 for the two Conv1d layers, got {layout}")
    actor = _Actor(cfg, layout, action_size)
    dtype = activation_dtype(cfg)
    critic = _MLP(cfg.critic_hidden + (1,), dtype=dtype)
    estimator = _MLP(cfg.estimator_hidden + (layout.n_priv_explicit,), dtype=dtype)
    history = _HistoryEncoder(
        layout, cfg.history_step_size, cfg.history_channels, cfg.latent_size, dtype
    )
    num_gate_noise = cfg.num_experts if cfg.actor == "moe" and cfg.gate_noise != "none" else 0

    @jax.jit  # one compile instead of hundreds of eager initialiser ops
    def init(key: jax.Array) -> Params:
        key_actor, key_critic, key_estimator, key_history = jax.random.split(key, 4)
        obs = jnp.zeros((1, layout.obs_size), jnp.float32)
        noise = jnp.zeros((1, num_gate_noise), jnp.float32)
        proprio = obs[:, layout.proprio]
        return {
            "actor": actor.init(key_actor, obs, noise, None, None)["params"],
            "critic": critic.init(key_critic, obs)["params"],
            "estimator": estimator.init(key_estimator, proprio)["params"],
            "history_encoder": history.init(key_history, obs)["params"],
        }

    def precision():  # read when each dot is traced; its backward pass keeps it
        if cfg.matmul_precision == "default":
            return contextlib.nullcontext()
        return jax.default_matmul_precision(cfg.matmul_precision)

    def apply(module, module_params, *args, **kwargs):
        with precision():  # outputs are float32 whatever the activations (_output_dtype)
            return module.apply({"params": module_params}, *args, **kwargs)

    def policy(params, obs, gate_noise=None, *, latent=None, priv_explicit=None, scan_latent=None):
        return apply(actor, params["actor"], obs, gate_noise, latent, priv_explicit, scan_latent)

    def value(params, obs):
        return apply(critic, params["critic"], obs)[..., 0]

    def estimate(params, proprio):
        return apply(estimator, params["estimator"], proprio)

    def history_latent(params, obs):
        return apply(history, params["history_encoder"], obs)

    def priv_latent(params, obs):
        return apply(actor, params["actor"], obs, method=_Actor.encode_priv)

    def deterministic_action(params, obs, *, latent=None, priv_explicit=None, scan_latent=None):
        out = policy(
            params, obs, None, latent=latent, priv_explicit=priv_explicit, scan_latent=scan_latent
        )
        return out.top_action() if cfg.eval_action == "top" else out.mean_action()

    return Networks(
        cfg=cfg,
        layout=layout,
        action_size=action_size,
        num_gate_noise=num_gate_noise,
        init=init,
        policy=policy,
        value=value,
        estimate=estimate,
        history_latent=history_latent,
        priv_latent=priv_latent,
        deterministic_action=deterministic_action,
    )


def sample_gate_noise(key: jax.Array, batch: int, networks: Networks) -> jax.Array:
    """Standard-normal gate noise eps [batch, num_gate_noise] (width 0 when there is none)."""
    return jax.random.normal(key, (batch, networks.num_gate_noise), jnp.float32)


def entropy(out: moe.PolicyOutput, key: jax.Array) -> jax.Array:
    """Per-state policy entropy [B]: exact for the MLP, unbiased estimate for the MoE."""
    return out.entropy(key)


def importance_loss(out: moe.PolicyOutput, cfg: network_config.NetworkConfig) -> jax.Array:
    """w_importance * CV(sum_batch G)^2 with ``cfg.importance_ddof``; zero for the MLP."""
    if not out.is_mixture:
        return jnp.zeros((), jnp.float32)
    return cfg.importance_coef * moe.importance_cv2(out.gate, cfg.importance_ddof)


def load_loss(out: moe.PolicyOutput, cfg: network_config.NetworkConfig) -> jax.Array:
    """w_load * CV(sum_batch P(x, i))^2 (smooth estimator); zero when dense, noiseless or MLP."""
    if not cfg.has_load_loss or cfg.load_coef == 0:
        return jnp.zeros((), jnp.float32)
    assert cfg.top_k is not None  # has_load_loss implies a sparse gate
    load = moe.smooth_load(
        out.clean_logits, out.noisy_logits, out.noise_std, out.topk_mask, cfg.top_k
    )
    return cfg.load_coef * moe.cv_squared(jnp.sum(load, axis=0), cfg.importance_ddof)


def gate_metrics(out: moe.PolicyOutput, cfg: network_config.NetworkConfig) -> dict[str, jax.Array]:
    """Expert-usage metrics of a batch (see ``moe.gate_metrics``); empty for the MLP."""
    if not out.is_mixture:
        return {}
    return moe.gate_metrics(out.gate, out.topk_mask, cfg.importance_ddof)
