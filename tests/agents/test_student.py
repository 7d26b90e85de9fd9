"""agents.student: initialised as the teacher, GRU carry and reset, loss and update."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agents import network_config
from agents import networks as nw
from agents import student as st
from tests.agents.tiny_agents import SMALL

LAYOUT = network_config.ObsLayout(
    n_proprio=10, n_scan=8, n_priv_explicit=3, n_priv_latent=4, history_len=6
)
IMAGE = (12, 16)
CFG = st.StudentConfig(
    conv_channels=(4, 4), backbone_hidden=8, backbone_out=4, combination_hidden=8, gru_size=6
)


@functools.cache
def _setup(actor: str):
    networks = nw.make_networks(
        network_config.NetworkConfig(actor=actor, num_experts=3, **SMALL), LAYOUT, 4
    )
    teacher = networks.init(jax.random.key(0))
    student = st.make_student(CFG, networks, IMAGE)
    return networks, teacher, student, student.init(jax.random.key(1), teacher)


def _obs(key, batch=5):
    obs = jax.random.normal(key, (batch, LAYOUT.obs_size))
    return obs.at[:, 6].set(jnp.linspace(-1.0, 1.0, batch))  # headings both sides of 0.6


@pytest.mark.parametrize("actor", ["mlp", "moe"])
def test_student_starts_as_the_teacher(actor):
    networks, teacher, student, params = _setup(actor)
    for k in st.ACTOR_KEYS:
        assert jax.tree.all(jax.tree.map(jnp.array_equal, params[k], teacher[k]))
    obs = _obs(jax.random.key(2))
    scan_encoder = nw._MLP(SMALL["scan_hidden"] + (SMALL["scan_latent_size"],), final="tanh")
    scan_latent = scan_encoder.apply(
        {"params": teacher["actor"]["scan_encoder"]}, obs[:, LAYOUT.scan]
    )
    # With the teacher's scan latent and the observed headings, the copy acts as the teacher.
    got = st.act(student, params, obs, scan_latent, obs[:, 6:8])
    np.testing.assert_allclose(got, st.teacher_action(networks, teacher, obs), atol=1e-6)
    # Other headings change the action only where the observed heading is below 0.6.
    moved = st.act(student, params, obs, scan_latent, obs[:, 6:8] + 0.3)
    changed = np.any(np.abs(np.asarray(moved - got)) > 1e-6, axis=1)
    np.testing.assert_array_equal(changed, np.asarray(obs[:, 6] < 0.6))


def test_encode_sequence_carries_the_state_and_zeroes_it_where_fresh():
    _, _, student, params = _setup("mlp")
    key_f, key_p, key_h = jax.random.split(jax.random.key(3), 3)
    frames = jax.random.uniform(key_f, (4, 2, *IMAGE), minval=-0.5, maxval=0.5)
    proprio = jax.random.normal(key_p, (4, 2, LAYOUT.n_proprio))
    h0 = jax.random.normal(key_h, (2, CFG.gru_size))
    fresh = jnp.zeros((4, 2), bool).at[2, 0].set(True)  # env 0 starts an episode at step 2
    h_end, latents, yaws = st.encode_sequence(student, params, h0, frames, proprio, fresh)
    assert latents.shape == (4, 2, SMALL["scan_latent_size"]) and yaws.shape == (4, 2, 2)
    h = h0  # the same steps one at a time: env 1 carries h0 throughout, env 0 restarts
    for t in range(4):
        if t == 2:
            h = h.at[0].set(0.0)
        h, latent, yaw = student.encode(params, h, frames[t], proprio[t])
        np.testing.assert_allclose(latents[t], latent, atol=1e-6)
        np.testing.assert_allclose(yaws[t], yaw, atol=1e-6)
    np.testing.assert_allclose(h_end, h, atol=1e-6)
    # The state carries information: without the restart env 0 ends elsewhere, env 1 the same.
    h_carried, _, _ = st.encode_sequence(student, params, h0, frames, proprio, fresh & False)
    assert not np.allclose(h_carried[0], h_end[0]) and np.allclose(h_carried[1], h_end[1])
    assert float(jnp.max(jnp.abs(yaws))) <= CFG.yaw_scale
    # The heading slots of proprio do not reach the encoder (the original zeroes them).
    shifted = proprio.at[..., 6:8].add(5.0)
    _, latents2, _ = st.encode_sequence(student, params, h0, frames, shifted, fresh)
    np.testing.assert_allclose(latents2, latents, atol=1e-6)


def _batch(networks, teacher, key, frames_per_iteration=3, steps_per_frame=2, batch=4):
    key_f, key_o = jax.random.split(key)
    obs = _obs(key_o, frames_per_iteration * steps_per_frame * batch)
    obs = obs.reshape(frames_per_iteration, steps_per_frame, batch, -1)
    action = st.teacher_action(networks, teacher, obs.reshape(-1, LAYOUT.obs_size))
    return st.Batch(
        hidden=jnp.zeros((batch, CFG.gru_size)),
        frames=jax.random.uniform(key_f, (frames_per_iteration, batch, *IMAGE)) - 0.5,
        fresh=jnp.zeros((frames_per_iteration, batch), bool).at[0].set(True),
        obs=obs,
        teacher_action=action.reshape(frames_per_iteration, steps_per_frame, batch, -1),
    )


def test_loss_is_the_mean_l2_action_and_heading_errors():
    networks, teacher, student, params = _setup("moe")
    batch = _batch(networks, teacher, jax.random.key(4))
    total, metrics = st.loss(student, params, batch)
    proprio = batch.obs[:, 0, :, : LAYOUT.n_proprio]
    _, latents, yaws = st.encode_sequence(
        student, params, batch.hidden, batch.frames, proprio, batch.fresh
    )
    errors, heading = [], []
    for f in range(3):
        for k in range(2):
            a = st.act(student, params, batch.obs[f, k], latents[f], yaws[f])
            errors.append(np.linalg.norm(np.asarray(batch.teacher_action[f, k] - a), axis=-1))
        heading.append(np.linalg.norm(np.asarray(proprio[f, :, 6:8] - yaws[f]), axis=-1))
    np.testing.assert_allclose(metrics["loss/action"], np.mean(errors), rtol=1e-5)
    np.testing.assert_allclose(metrics["loss/yaw"], np.mean(heading), rtol=1e-5)
    np.testing.assert_allclose(total, np.mean(errors) + np.mean(heading), rtol=1e-5)
    want_ok = np.mean(np.asarray(batch.obs[..., 6]) < 0.6)
    np.testing.assert_allclose(metrics["loss/delta_yaw_ok"], want_ok, rtol=1e-6)


def test_update_clips_the_actor_gradient_and_reduces_the_loss():
    networks, teacher, student, _ = _setup("mlp")
    state = st.init_state(student, jax.random.key(1), teacher)
    batch = _batch(networks, teacher, jax.random.key(5))
    # Perturb the copied actor so that the action loss has a gradient to follow.
    noisy = jax.tree.map(lambda p: p + 0.3, state.params["actor"])
    state = state.replace(params={**state.params, "actor": noisy})
    first, _ = st.loss(student, state.params, batch)
    update = jax.jit(functools.partial(st.update, student))
    grads = jax.grad(lambda p: st.loss(student, p, batch)[0])(state.params)
    actor_norm = float(nw_norm({k: grads[k] for k in st.ACTOR_KEYS}))
    assert actor_norm > CFG.max_grad_norm  # so the clip is exercised
    new, metrics = update(state, batch)
    np.testing.assert_allclose(metrics["loss/actor_grad_norm"], actor_norm, rtol=1e-4)
    assert float(metrics["loss/encoder_grad_norm"]) > 0
    # Adam's first step moves every parameter with a gradient by about the learning rate.
    step = jax.tree.map(lambda a, b: jnp.max(jnp.abs(a - b)), new.params, state.params)
    assert float(jax.tree.reduce(jnp.maximum, step)) <= 1.01 * CFG.learning_rate
    losses = []
    for _ in range(30):
        new, metrics = update(new, batch)
        losses.append(float(metrics["loss/total"]))
    assert losses[-1] < 0.9 * float(first)


def nw_norm(tree):
    return jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree.leaves(tree)))


def test_heading_head_gets_no_gradient_from_the_actions():
    _, _, student, params = _setup("mlp")
    obs = _obs(jax.random.key(6))
    latent = jnp.zeros((obs.shape[0], SMALL["scan_latent_size"]))
    grad = jax.grad(lambda y: jnp.sum(st.act(student, params, obs, latent, y)))(obs[:, 6:8])
    np.testing.assert_array_equal(np.asarray(grad), 0.0)


def test_config_errors():
    with pytest.raises(ValueError, match="learning_rate"):
        st.StudentConfig(learning_rate=0.0).validate()
    with pytest.raises(ValueError, match="positive"):
        st.StudentConfig(gru_size=0).validate()
