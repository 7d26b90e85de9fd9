"""Extreme Parkour's depth student (§12.2-12.3): networks, distillation loss and update.

- Depth backbone: [58, 87] frame -> Conv 32 k5 -> MaxPool 2 -> ELU -> Conv 64 k3 -> ELU ->
  flatten -> Linear 128 -> ELU -> Linear 32 -> ELU.
- Recurrent depth encoder: (backbone 32, proprio with the heading slots zeroed) -> Linear 128
  -> ELU -> Linear 32 -> GRU 512 -> Linear 34 -> Tanh; out = depth latent (the scan latent's
  size) and 1.5 x the two remaining values, the predicted headings (delta yaws).
- Depth actor: the teacher's actor and history encoder (``agents.networks``), copied and fully
  trainable, acting with the depth latent in place of the scan latent, its own history latent,
  and the predicted headings written over the observed ones where the observed heading is
  below ``yaw_ok_below`` (the original's signed delta_yaw_ok).

The loss of one iteration is Extreme Parkour's: mean L2 action error to the teacher over every
control step plus mean L2 heading error over the frame steps, one Adam step, gradients clipped
to ``max_grad_norm`` over the depth actor's params only. It recomputes the encoder over the
iteration's frames from the GRU state the iteration started with (the rollout's own forward
pass, repeated under autodiff), so the rollout itself is never differentiated.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from agents import networks as networks_lib

Params = dict[str, Any]
ACTOR_KEYS = ("actor", "history_encoder")  # the teacher's params the student copies


@dataclasses.dataclass(frozen=True, kw_only=True)
class StudentConfig:
    """Sizes of the student's encoder and its optimiser (§12.2-12.3).

    Attributes:
        yaw_index: the two heading slots are proprio[yaw_index : yaw_index + 2].
        yaw_ok_below: the predicted headings replace the observed ones where the observed
            proprio[yaw_index] is below this (a signed comparison, as the original's).
        remat: recompute the encoder's activations in the backward pass, one frame step at a
            time, instead of keeping every step's (a 58 x 87 frame keeps some 1.4 MB).
    """

    conv_channels: tuple[int, int] = (32, 64)
    conv_kernels: tuple[int, int] = (5, 3)
    backbone_hidden: int = 128
    backbone_out: int = 32
    combination_hidden: int = 128
    combination_out: int = 32
    gru_size: int = 512
    yaw_scale: float = 1.5
    yaw_index: int = 6
    yaw_ok_below: float = 0.6
    learning_rate: float = 1e-3
    max_grad_norm: float = 1.0
    remat: bool = True

    def __post_init__(self):
        for name in ("conv_channels", "conv_kernels"):
            object.__setattr__(self, name, tuple(getattr(self, name)))

    def validate(self) -> None:
        sizes = (*self.conv_channels, *self.conv_kernels, self.backbone_hidden, self.gru_size)
        sizes += (self.backbone_out, self.combination_hidden, self.combination_out)
        if len(self.conv_channels) != 2 or len(self.conv_kernels) != 2 or min(sizes) < 1:
            raise ValueError("student sizes must be positive; conv_channels/kernels have two each")
        if self.learning_rate <= 0 or self.max_grad_norm <= 0 or self.yaw_index < 0:
            raise ValueError(
                "student.learning_rate and student.max_grad_norm must be > 0, yaw_index >= 0"
            )


class DepthBackbone(nn.Module):
    """DepthOnlyFCBackbone58x87: [B, H, W] frames -> [B, backbone_out]."""

    cfg: StudentConfig

    @nn.compact
    def __call__(self, frames: jax.Array) -> jax.Array:
        cfg = self.cfg
        init = networks_lib._kernel_init  # PyTorch's default U(+-1/sqrt(fan_in)), as the actor
        x = frames[..., None]  # NHWC, one channel
        k0, k1 = cfg.conv_kernels
        x = nn.Conv(cfg.conv_channels[0], (k0, k0), padding="VALID", kernel_init=init)(x)
        x = networks_lib.elu(nn.max_pool(x, (2, 2), strides=(2, 2)))
        x = nn.Conv(cfg.conv_channels[1], (k1, k1), padding="VALID", kernel_init=init)(x)
        x = networks_lib.elu(x).reshape(x.shape[0], -1)
        return networks_lib._MLP((cfg.backbone_hidden, cfg.backbone_out), final="elu")(x)


class RecurrentDepthEncoder(nn.Module):
    """One frame step: (hidden, frame, proprio) -> (hidden, depth latent, headings)."""

    cfg: StudentConfig
    latent_size: int

    @nn.compact
    def __call__(self, hidden: jax.Array, frame: jax.Array, proprio: jax.Array):
        cfg = self.cfg
        x = DepthBackbone(cfg, name="backbone")(frame)
        proprio = proprio.at[..., cfg.yaw_index : cfg.yaw_index + 2].set(0.0)
        x = jnp.concatenate([x, proprio], axis=-1)
        sizes = (cfg.combination_hidden, cfg.combination_out)
        x = networks_lib._MLP(sizes, name="combination")(x)
        hidden, x = nn.GRUCell(cfg.gru_size, name="gru")(hidden, x)
        out = networks_lib._MLP((self.latent_size + 2,), final="tanh", name="out")(x)
        return hidden, out[..., : self.latent_size], cfg.yaw_scale * out[..., self.latent_size :]


@struct.dataclass
class Batch:
    """One iteration's record for the loss; F frame steps of K control steps each."""

    hidden: jax.Array  # [B, gru_size] GRU state before the first frame step
    frames: jax.Array  # [F, B, H, W] the frame the encoder saw at each frame step
    fresh: jax.Array  # [F, B] bool: an episode began since the previous frame step
    obs: jax.Array  # [F, K, B, O] the observation of every control step
    teacher_action: jax.Array  # [F, K, B, A]


@struct.dataclass
class StudentState:
    params: Params  # {"actor", "history_encoder", "depth_encoder"}
    opt_state: optax.OptState


@dataclasses.dataclass(frozen=True, eq=False)
class Student:
    """Pure functions of the student; hashable by identity (a static jit argument).

    Attributes:
        networks: the teacher's networks; the student's actor is one of them.
        init: (key, teacher_params) -> params, the actor and history encoder copied.
        encode: (params, hidden [B, G], frame [B, H, W], proprio [B, P]) -> (hidden, latent
            [B, L], yaw [B, 2]).
    """

    cfg: StudentConfig
    networks: networks_lib.Networks
    image_shape: tuple[int, int]
    init: Callable[[jax.Array, Params], Params]
    encode: Callable[..., tuple[jax.Array, jax.Array, jax.Array]]

    def initial_hidden(self, batch: int) -> jax.Array:
        return jnp.zeros((batch, self.cfg.gru_size), jnp.float32)


def make_student(
    cfg: StudentConfig, networks: networks_lib.Networks, image_shape: tuple[int, int]
) -> Student:
    """The student of a teacher built by ``networks_lib.make_networks``.

    Args:
        cfg: student config (validated here).
        networks: the teacher's networks (their layout gives the proprio size).
        image_shape: (H, W) of the processed frames.
    """
    cfg.validate()
    encoder = RecurrentDepthEncoder(cfg, networks.cfg.scan_latent_size)
    n_proprio = networks.layout.n_proprio

    @jax.jit
    def init(key: jax.Array, teacher_params: Params) -> Params:
        hidden = jnp.zeros((1, cfg.gru_size), jnp.float32)
        frame = jnp.zeros((1, *image_shape), jnp.float32)
        proprio = jnp.zeros((1, n_proprio), jnp.float32)
        depth_encoder = encoder.init(key, hidden, frame, proprio)["params"]
        return {**{k: teacher_params[k] for k in ACTOR_KEYS}, "depth_encoder": depth_encoder}

    def encode(params, hidden, frame, proprio):
        return encoder.apply({"params": params["depth_encoder"]}, hidden, frame, proprio)

    return Student(cfg, networks, tuple(image_shape), init, encode)


def teacher_action(networks: networks_lib.Networks, params: Params, obs: jax.Array) -> jax.Array:
    """The teacher's action: scandots and the history latent (hist_encoding), eps = 0."""
    latent = networks.history_latent(params, obs)
    return networks.deterministic_action(params, obs, latent=latent)


def act(
    student: Student, params: Params, obs: jax.Array, latent: jax.Array, yaw: jax.Array
) -> jax.Array:
    """The student's action [B, A] from obs [B, O], depth latent [B, L] and headings [B, 2].

    The headings replace the observed ones where the observed heading is below yaw_ok_below;
    they enter without gradient (the heading head learns from the heading loss alone).
    """
    cfg = student.cfg
    slots = slice(cfg.yaw_index, cfg.yaw_index + 2)
    ok = obs[..., cfg.yaw_index] < cfg.yaw_ok_below
    yaw = jnp.where(ok[..., None], jax.lax.stop_gradient(yaw), obs[..., slots])
    obs = obs.at[..., slots].set(yaw)
    history = student.networks.history_latent(params, obs)
    return student.networks.deterministic_action(params, obs, latent=history, scan_latent=latent)


def encode_sequence(
    student: Student,
    params: Params,
    hidden: jax.Array,
    frames: jax.Array,
    proprio: jax.Array,
    fresh: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The encoder over F frame steps; the GRU state is zeroed where ``fresh``.

    Args:
        hidden: [B, G] state before the first step.
        frames: [F, B, H, W]; proprio: [F, B, P]; fresh: [F, B] bool.
    Returns:
        (hidden after the last step [B, G], latents [F, B, L], headings [F, B, 2]).
    """

    def step(h, xs):
        frame, prop, new = xs
        h = jnp.where(new[:, None], 0.0, h)
        h, latent, yaw = student.encode(params, h, frame, prop)
        return h, (latent, yaw)

    if student.cfg.remat:
        step = jax.checkpoint(step)
    hidden, (latents, yaws) = jax.lax.scan(step, hidden, (frames, proprio, fresh))
    return hidden, latents, yaws


def loss(student: Student, params: Params, batch: Batch) -> tuple[jax.Array, dict]:
    """Action error to the teacher over all steps plus heading error over the frame steps."""
    cfg = student.cfg
    n_proprio = student.networks.layout.n_proprio
    proprio = batch.obs[:, 0, :, :n_proprio]  # [F, B, P] at the frame steps
    _, latents, yaws = encode_sequence(
        student, params, batch.hidden, batch.frames, proprio, batch.fresh
    )
    f, k, b, o = batch.obs.shape
    held = lambda x: jnp.broadcast_to(x[:, None], (f, k, *x.shape[1:])).reshape(f * k * b, -1)  # noqa: E731
    action = act(student, params, batch.obs.reshape(-1, o), held(latents), held(yaws))
    target = batch.teacher_action.reshape(action.shape)
    action_loss = jnp.mean(jnp.linalg.norm(target - action, axis=-1))
    yaw_target = proprio[..., cfg.yaw_index : cfg.yaw_index + 2]
    yaw_loss = jnp.mean(jnp.linalg.norm(yaw_target - yaws, axis=-1))
    ok = batch.obs[..., cfg.yaw_index] < cfg.yaw_ok_below
    metrics = {
        "loss/action": action_loss,
        "loss/yaw": yaw_loss,
        "loss/delta_yaw_ok": jnp.mean(ok.astype(jnp.float32)),
    }
    return action_loss + yaw_loss, metrics


def _optimizer(cfg: StudentConfig) -> optax.GradientTransformation:
    return optax.adam(cfg.learning_rate)


def init_state(student: Student, key: jax.Array, teacher_params: Params) -> StudentState:
    """Student params (actor copied from the teacher) and a fresh Adam state."""
    params = student.init(key, teacher_params)
    return StudentState(params=params, opt_state=_optimizer(student.cfg).init(params))


def update(
    student: Student, state: StudentState, batch: Batch
) -> tuple[StudentState, dict[str, jax.Array]]:
    """One Adam step on the iteration's loss; the depth actor's gradients clipped by norm."""
    cfg = student.cfg
    grad_fn = jax.value_and_grad(lambda p: loss(student, p, batch), has_aux=True)
    (total, metrics), grads = grad_fn(state.params)
    actor_grads = {k: grads[k] for k in ACTOR_KEYS}
    norm = optax.tree.norm(actor_grads)
    scale = jnp.minimum(1.0, cfg.max_grad_norm / (norm + 1e-6))  # torch's clip_grad_norm_
    grads = {**grads, **jax.tree.map(lambda g: g * scale, actor_grads)}
    updates, opt_state = _optimizer(cfg).update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    metrics = {
        **metrics,
        "loss/total": total,
        "loss/actor_grad_norm": norm,
        "loss/encoder_grad_norm": optax.tree.norm(grads["depth_encoder"]),
    }
    return StudentState(params=params, opt_state=opt_state), metrics
