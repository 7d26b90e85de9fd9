"""PPO properties on tiny networks: GAE, loss gradients, stored noise, update, adaptive rate."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from agents import losses, ppo, ppo_config

T, B = 4, 8


def _x64():
    """float64 context on jax 0.10 (jax.enable_x64) and older releases (jax.experimental)."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64  # type: ignore[attr-defined]  # jax < 0.10

    return enable_x64()


def _minibatch(tiny, actor, key, batch=32, log_prob_shift=0.1):
    """Acts on random observations; stored log-probs are shifted so ratios lie in ~(0.9, 1.1)."""
    net, params = tiny.canonical(actor), tiny.params(actor)
    key_obs, key_act, key_adv, key_shift = jax.random.split(key, 4)
    obs = tiny.obs(key_obs, batch)
    action, info = tiny.act(net)(params, obs, key_act)
    shift = jax.random.uniform(key_shift, (batch,), minval=-log_prob_shift, maxval=log_prob_shift)
    return losses.Minibatch(
        obs=obs,
        action=action,
        log_prob=info.log_prob + shift,
        value=info.value,
        gate_noise=info.gate_noise,
        advantage=jax.random.normal(key_adv, (batch,)),
        target=info.value + 1.0,
        ref_topk=jax.jit(net.policy)(params, obs, info.gate_noise).topk_mask,
        hist_latent=jax.jit(net.history_latent)(params, obs),
    )


def _rollout(tiny, net, params, key):
    key_obs, key_act, key_rew, key_term, key_trunc = jax.random.split(key, 5)
    obs = tiny.obs(key_obs, T * B)
    action, info = tiny.act(net)(params, obs, key_act)

    def tm(x):
        return x.reshape((T, B) + x.shape[1:])

    return ppo.Transition(
        obs=tm(obs),
        action=tm(action),
        log_prob=tm(info.log_prob),
        value=tm(info.value),
        next_value=tm(jnp.roll(info.value, -B)),
        reward=jax.random.normal(key_rew, (T, B)),
        terminated=jax.random.bernoulli(key_term, 0.1, (T, B)),
        truncated=jax.random.bernoulli(key_trunc, 0.1, (T, B)),
        gate_noise=tm(info.gate_noise),
    )


def test_gae_matches_python_loop():
    rng = np.random.default_rng(0)
    t, b, gamma, lam = 9, 3, 0.9, 0.8
    rewards, values, next_values = (rng.normal(size=(t, b)).astype(np.float32) for _ in range(3))
    terminated = rng.random((t, b)) < 0.2
    truncated = (rng.random((t, b)) < 0.2) & ~terminated
    terminated[4, 0], truncated[6, 1] = True, True
    expected = np.zeros((t, b))
    for j in range(b):
        next_adv = 0.0
        for i in reversed(range(t)):
            if terminated[i, j]:  # no bootstrap, no continuation
                adv = rewards[i, j] - values[i, j]
            elif truncated[i, j]:  # bootstrap from V(terminal obs), no continuation
                adv = rewards[i, j] + gamma * next_values[i, j] - values[i, j]
            else:
                delta = rewards[i, j] + gamma * next_values[i, j] - values[i, j]
                adv = delta + gamma * lam * next_adv
            expected[i, j] = next_adv = adv
    advantages, returns = ppo.compute_gae(
        jnp.asarray(rewards),
        jnp.asarray(values),
        jnp.asarray(next_values),
        jnp.asarray(terminated),
        jnp.asarray(truncated),
        gamma,
        lam,
    )
    np.testing.assert_allclose(advantages, expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(returns, expected + values, rtol=1e-5, atol=1e-6)
    # Rewards after an episode end never reach the steps before it.
    bumped = rewards.copy()
    bumped[5:, 0] += 100.0
    adv_bumped, _ = ppo.compute_gae(
        jnp.asarray(bumped),
        jnp.asarray(values),
        jnp.asarray(next_values),
        jnp.asarray(terminated),
        jnp.asarray(truncated),
        gamma,
        lam,
    )
    np.testing.assert_array_equal(adv_bumped[:5, 0], advantages[:5, 0])


def test_dual_clip_bounds_negative_advantage_terms():
    log_prob = jnp.log(jnp.array([10.0, 10.0, 1.1]))
    old, adv = jnp.zeros(3), jnp.array([-1.0, 1.0, -1.0])
    plain, _ = losses.clipped_surrogate(log_prob, old, adv, ppo_config.PPOConfig())
    dual, _ = losses.clipped_surrogate(log_prob, old, adv, ppo_config.PPOConfig(dual_clip=3.0))
    # Objectives: A<0, r=10: -10 (plain) or -3 (dual); A>0, r=10: 1.2; A<0, r=1.1: -1.1.
    assert float(plain) == pytest.approx(-(-10.0 + 1.2 - 1.1) / 3, rel=1e-5)
    assert float(dual) == pytest.approx(-(-3.0 + 1.2 - 1.1) / 3, rel=1e-5)


def test_ppo_loss_gradient_matches_finite_differences(tiny):
    # Dense MoE (no top-k switches under FD): covers mixture log-prob, entropy estimate,
    # importance, value clipping, dual clip and priv-reg terms in one float64 check.
    net = tiny.net(actor="moe", importance_coef=0.1)
    mb = _minibatch(tiny, "moe", jax.random.PRNGKey(1))
    cfg = ppo_config.PPOConfig(clip_value_loss=True, dual_clip=3.0)
    with _x64():

        def to64(tree):
            return jax.tree.map(
                lambda x: x.astype(jnp.float64) if x.dtype == jnp.float32 else x, tree
            )

        params, mb = to64(tiny.params("moe")), to64(mb)
        # Rebase the stored log-probs on the dense net, then shift them so that every ratio
        # lies in [0.905, 1.105]: at least 0.09 away from the clip edges 0.8 and 1.2.
        shift = jax.random.uniform(jax.random.PRNGKey(2), mb.log_prob.shape, jnp.float64, -0.1, 0.1)
        log_prob = jax.jit(net.policy)(params, mb.obs, mb.gate_noise).log_prob(mb.action)
        mb = mb.replace(log_prob=log_prob - shift, hist_latent=net.history_latent(params, mb.obs))
        trainable = {"actor": params["actor"], "critic": params["critic"]}

        @jax.jit
        def loss(trainable):
            full = {**params, **trainable}
            return losses.ppo_loss(net, full, mb, jax.random.PRNGKey(3), cfg, jnp.float64(0.1))[0]

        check_grads(loss, (trainable,), order=1, modes=("rev",), atol=1e-5, rtol=1e-5)


@functools.cache
def _loss_grad(net):
    """Jitted (loss, metrics), grads of ppo_loss w.r.t. actor and critic; no entropy bonus."""
    cfg = ppo_config.PPOConfig(entropy_coef=0.0)

    def loss(trainable, params, mb):
        full = {**params, **trainable}
        return losses.ppo_loss(net, full, mb, jax.random.PRNGKey(4), cfg, jnp.float32(0.0))

    @jax.jit
    def loss_grad(params, mb):
        trainable = {"actor": params["actor"], "critic": params["critic"]}
        return jax.value_and_grad(loss, has_aux=True)(trainable, params, mb)

    return loss_grad


def _no_balancing(tiny, actor):
    """Same params as the canonical net, but no importance/load loss: PPO terms only."""
    if actor == "mlp":
        return tiny.canonical("mlp")
    return tiny.net(actor="moe", top_k=2, importance_coef=0.0)


@pytest.mark.parametrize("actor", ["mlp", "moe"])
def test_zero_advantages_give_no_policy_gradient(tiny, actor):
    params = tiny.params(actor)
    mb = _minibatch(tiny, actor, jax.random.PRNGKey(3))
    mb = mb.replace(advantage=jnp.zeros_like(mb.advantage))
    _, grads = _loss_grad(_no_balancing(tiny, actor))(params, mb)
    assert all(bool(jnp.all(g == 0.0)) for g in jax.tree.leaves(grads["actor"]))
    assert max(float(jnp.max(jnp.abs(g))) for g in jax.tree.leaves(grads["critic"])) > 0


def test_stored_gate_noise_gives_unit_ratio_before_update(tiny):
    params = tiny.params("moe")
    mb = _minibatch(tiny, "moe", jax.random.PRNGKey(5), log_prob_shift=0.0)
    loss_grad = _loss_grad(_no_balancing(tiny, "moe"))
    (_, metrics), _ = loss_grad(params, mb)
    assert float(metrics["kl"]) < 1e-9
    assert float(metrics["clip_fraction"]) == 0.0
    # Redrawing the noise in the update (option B) would not give ratio 1.
    redrawn = mb.replace(gate_noise=jax.random.normal(jax.random.PRNGKey(7), mb.gate_noise.shape))
    (_, metrics), _ = loss_grad(params, redrawn)
    assert float(metrics["kl"]) > 1e-3


def test_update_runs_with_finite_metrics_and_stable_carry(tiny):
    net = tiny.canonical("moe")
    cfg = ppo_config.PPOConfig(
        num_epochs=2,
        num_minibatches=2,
        schedule="adaptive",
        dual_clip=3.0,
        clip_value_loss=True,
        dagger_every=2,
        priv_reg_start_update=0,
        priv_reg_ramp_updates=1,
    )
    state = ppo.init_agent(net, jax.random.PRNGKey(8), cfg)
    batch = _rollout(tiny, net, state.params, jax.random.PRNGKey(9))
    update = jax.jit(ppo.update, static_argnums=(0, 4))
    state1, metrics = update(net, state, batch, jax.random.PRNGKey(10), cfg)
    state2, _ = update(net, state1, batch, jax.random.PRNGKey(11), cfg)

    expected = {"surrogate", "value_loss", "entropy", "kl", "lr", "clip_fraction"}
    expected |= {"ratio_outliers", "importance_loss", "estimator_loss", "history_loss"}
    expected |= {"priv_reg", "gate/min_mean_weight", "gate/max_mean_weight", "gate/entropy"}
    expected |= {"gate/topk_changed"} | {f"gate/mean_weight_e{i}" for i in range(5)}
    assert expected <= set(metrics)
    assert all(v.shape == () and v.dtype == jnp.float32 for v in metrics.values())
    assert all(bool(jnp.isfinite(v)) for v in metrics.values())
    assert [int(state1.num_updates), int(state2.num_updates)] == [1, 2]
    # KL of a tiny step is far below desired_kl / 2, so the rate grows.
    assert float(state1.learning_rate) > cfg.learning_rate

    def moved(a, b, key):
        return any(
            bool(jnp.any(x != y))
            for x, y in zip(
                jax.tree.leaves(a.params[key]), jax.tree.leaves(b.params[key]), strict=True
            )
        )

    assert moved(state, state1, "actor") and moved(state, state1, "estimator")
    assert moved(state, state1, "history_encoder")  # update 0 is a DAgger iteration
    assert not moved(state1, state2, "history_encoder")  # update 1 is not
    assert moved(state1, state2, "critic")

    # The trainer scans update: carry dtypes, shapes and weak types must round-trip.
    def scan_updates(s):
        return jax.lax.scan(
            lambda c, k: update(net, c, batch, k, cfg),
            s,
            jax.random.split(jax.random.PRNGKey(0), 2),
        )

    jax.eval_shape(scan_updates, state)


def test_history_loss_is_reported_on_iterations_without_dagger(tiny):
    """Off DAgger iterations the loss comes from the PPO loss's priv-reg distance: with one
    minibatch step it must equal the DAgger loss at the starting params."""
    net = tiny.canonical("mlp")
    cfg = ppo_config.PPOConfig(num_epochs=1, num_minibatches=1, dagger_every=2)
    state = ppo.init_agent(net, jax.random.PRNGKey(15), cfg)
    state = state.replace(num_updates=jnp.ones((), jnp.int32))  # 1 % 2: no DAgger
    batch = _rollout(tiny, net, state.params, jax.random.PRNGKey(16))
    _, metrics = jax.jit(ppo.update, static_argnums=(0, 4))(
        net, state, batch, jax.random.PRNGKey(17), cfg
    )
    obs = batch.obs.reshape((-1, batch.obs.shape[-1]))
    z_priv = net.priv_latent(state.params, obs)
    want = losses.history_loss(state.params["history_encoder"], net, state.params, obs, z_priv)
    assert float(want) > 0.0
    np.testing.assert_allclose(metrics["history_loss"], want, rtol=1e-5)
    assert float(metrics["dagger"]) == 0.0


def test_dagger_update_follows_the_ppo_update(tiny):
    """As in Extreme Parkour, the DAgger update comes after the PPO update: the PPO steps are
    the same with or without it, and the history encoder then steps towards the priv latent of
    the updated actor."""
    net = tiny.canonical("mlp")
    cfgs = [ppo_config.PPOConfig(num_epochs=1, num_minibatches=1, dagger_every=d) for d in (1, 2)]
    state = ppo.init_agent(net, jax.random.PRNGKey(18), cfgs[0])
    state = state.replace(num_updates=jnp.ones((), jnp.int32))  # DAgger under 1, not under 2
    batch = _rollout(tiny, net, state.params, jax.random.PRNGKey(19))
    update = jax.jit(ppo.update, static_argnums=(0, 4))
    (with_dagger, m1), (without, m2) = (
        update(net, state, batch, jax.random.PRNGKey(20), c) for c in cfgs
    )
    assert float(m1["dagger"]) == 1.0 and float(m2["dagger"]) == 0.0
    for part in ("actor", "critic", "estimator"):
        jax.tree.map(np.testing.assert_array_equal, with_dagger.params[part], without.params[part])
    jax.tree.map(
        np.testing.assert_array_equal,
        without.params["history_encoder"],
        state.params["history_encoder"],
    )

    # One DAgger step on the whole batch (one minibatch: a permutation, the loss a mean).
    obs = batch.obs.reshape((-1, batch.obs.shape[-1]))
    z_priv = net.priv_latent(without.params, obs)
    loss, grads = jax.value_and_grad(losses.history_loss)(
        state.params["history_encoder"], net, without.params, obs, z_priv
    )
    want, _ = ppo._apply(
        ppo._optimizer(cfgs[0]),
        grads,
        state.history_opt_state,
        state.params["history_encoder"],
        cfgs[0].history_learning_rate,
    )
    jax.tree.map(
        functools.partial(np.testing.assert_allclose, rtol=1e-5, atol=1e-7),
        with_dagger.params["history_encoder"],
        want,
    )
    np.testing.assert_allclose(m1["history_loss"], loss, rtol=1e-5)


def test_adaptive_rate_shrinks_when_kl_exceeds_target(tiny):
    net = tiny.canonical("mlp")
    cfg = ppo_config.PPOConfig(
        num_epochs=2, num_minibatches=2, schedule="adaptive", desired_kl=1e-9, learning_rate=1e-3
    )
    state = ppo.init_agent(net, jax.random.PRNGKey(12), cfg)
    batch = _rollout(tiny, net, state.params, jax.random.PRNGKey(13))
    state, metrics = jax.jit(ppo.update, static_argnums=(0, 4))(
        net, state, batch, jax.random.PRNGKey(14), cfg
    )
    assert float(metrics["kl"]) > 2 * cfg.desired_kl
    assert 1e-5 <= float(state.learning_rate) < cfg.learning_rate
    assert ppo._adapt_lr(
        jnp.float32(1e-3), jnp.float32(1.0), ppo_config.PPOConfig()
    ) == jnp.float32(1e-3)


@pytest.mark.parametrize("joint", [True, False])
def test_joint_grad_clip_is_one_optimizer_over_actor_and_critic(joint):
    """joint_grad_clip: two Adam states behind one joint clip step exactly as rsl_rl's single
    clipped Adam over both trees; without it the larger part no longer shrinks the other."""
    cfg = ppo_config.PPOConfig(joint_grad_clip=joint)
    keys = iter(jax.random.split(jax.random.PRNGKey(20), 8))
    params = {
        "actor": {"w": jax.random.normal(next(keys), (3, 4))},
        "critic": {"w": jax.random.normal(next(keys), (5,))},
    }
    tx = ppo._optimizer(cfg)
    actor_opt, critic_opt = tx.init(params["actor"]), tx.init(params["critic"])
    ref, ref_opt = params, tx.init(params)
    for scale in (0.1, 30.0, 300.0):  # below and far above max_grad_norm
        grads = {
            "actor": {"w": jax.random.normal(next(keys), (3, 4))},
            "critic": {"w": scale * jax.random.normal(next(keys), (5,))},
        }
        actor, critic, actor_opt, critic_opt = ppo.step_actor_critic(
            cfg, grads, actor_opt, critic_opt, params, 1e-3, 1e-3
        )
        params = {"actor": actor, "critic": critic}
        ref, ref_opt = ppo._apply(tx, grads, ref_opt, ref, 1e-3)
    same = all(
        np.allclose(a, b, rtol=1e-6, atol=1e-7)
        for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(ref), strict=True)
    )
    assert same == joint


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(schedule="cosine"), r"schedule must be one of \('fixed', 'adaptive'\)"),
        (dict(num_minibatches=0), r"num_minibatches must be an int >= 1"),
        (dict(gamma=1.5), r"gamma must be in \[0, 1\]"),
        (dict(clip_eps=0.0), r"clip_eps must be > 0"),
        (dict(dual_clip=0.5), r"dual_clip must be None \(off\) or > 1"),
        (dict(entropy_coef=-0.1), r"entropy_coef must be >= 0"),
    ],
)
def test_ppo_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ppo_config.PPOConfig(**kwargs).validate()
