"""Properties of the actor, critic and MoE maths, on tiny networks."""

import functools
import math
import re

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agents import moe, network_config
from agents import networks as nw


def _policy(net, params, obs, noise):
    return jax.jit(net.policy)(params, obs, noise)


def _hand_log_prob(out: moe.PolicyOutput, action):
    """log sum_i G_i N(a; mu_i, sigma_i) over kept experts, in numpy float64."""
    loc, scale = np.asarray(out.loc, np.float64), np.asarray(out.scale, np.float64)
    logits = np.where(np.asarray(out.topk_mask), np.asarray(out.noisy_logits, np.float64), -np.inf)
    log_w = logits - np.max(logits, -1, keepdims=True)
    log_w = log_w - np.log(np.sum(np.exp(log_w), -1, keepdims=True))
    z = (np.asarray(action, np.float64)[:, None, :] - loc) / scale
    d = loc.shape[-1]
    log_n = -0.5 * np.sum(z**2, -1) - np.sum(np.log(scale), -1) - 0.5 * d * math.log(2 * math.pi)
    x = log_w + log_n
    m = np.max(x, -1, keepdims=True)
    return (m + np.log(np.sum(np.exp(x - m), -1, keepdims=True)))[:, 0]


def test_obs_layout_default_slices():
    lay = network_config.ObsLayout()
    assert lay.obs_size == 753
    assert (lay.proprio, lay.scan) == (slice(0, 53), slice(53, 185))
    assert (lay.priv_explicit, lay.priv_latent) == (slice(185, 194), slice(194, 223))
    assert lay.history == slice(223, 753)


def test_default_architecture_shapes():
    net = nw.make_networks(
        network_config.NetworkConfig(actor="moe", top_k=2), network_config.ObsLayout()
    )
    params = jax.eval_shape(net.init, jax.random.PRNGKey(0))
    actor = params["actor"]
    assert actor["experts"]["dense_0"]["kernel"].shape == (5, 114, 512)
    assert actor["experts"]["dense_3"]["kernel"].shape == (5, 128, 12)
    assert actor["log_std"].shape == (5, 12)
    assert actor["gate"]["hidden"]["dense_0"]["kernel"].shape == (114, 256)
    assert actor["gate"]["logits"]["kernel"].shape == (128, 5)
    assert actor["scan_encoder"]["dense_2"]["kernel"].shape == (64, 32)
    assert actor["priv_encoder"]["dense_1"]["kernel"].shape == (64, 20)
    assert params["critic"]["dense_0"]["kernel"].shape == (753, 512)
    assert params["estimator"]["dense_2"]["kernel"].shape == (64, 9)
    hist = params["history_encoder"]
    assert hist["conv_0"]["kernel"].shape == (4, 30, 20)
    assert hist["out"]["kernel"].shape == (30, 20)
    obs = jax.ShapeDtypeStruct((3, 753), jnp.float32)
    assert jax.eval_shape(net.history_latent, params, obs).shape == (3, 20)
    assert jax.eval_shape(net.value, params, obs).shape == (3,)
    assert jax.eval_shape(net.deterministic_action, params, obs).shape == (3, 12)
    assert net.num_gate_noise == 5
    mlp = nw.make_networks(network_config.NetworkConfig(), network_config.ObsLayout())
    mlp_params = jax.eval_shape(mlp.init, jax.random.PRNGKey(0))
    assert mlp_params["actor"]["backbone"]["dense_0"]["kernel"].shape == (114, 512)
    assert mlp_params["actor"]["log_std"].shape == (12,)
    assert mlp.num_gate_noise == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(actor="transformer"), r"actor must be one of \('mlp', 'moe'\)"),
        (dict(actor="moe", top_k=0), r"top_k must be None \(dense\) or in 1\.\.num_experts=5"),
        (dict(actor="moe", top_k=6), r"1\.\.num_experts=5"),
        (dict(gate_noise="gauss"), r"gate_noise must be one of \('linear', 'param', 'none'\)"),
        (dict(eval_action="mode"), r"eval_action must be one of \('mean', 'top'\)"),
        (dict(importance_ddof=2), r"importance_ddof must be one of \(0, 1\)"),
        (dict(init_std=0.0), r"init_std must be > 0"),
        (dict(actor="moe", load_coef=0.1), r"load_coef > 0 needs a sparse noisy gate"),
        (dict(actor_hidden=()), r"actor_hidden must be a non-empty tuple"),
        (
            dict(matmul_precision="bf16"),
            r"matmul_precision must be one of \('default', 'F32_F32_F32'",
        ),
        (
            dict(activation_dtype="float16"),
            r"activation_dtype must be one of \('float32', 'bfloat16'\)",
        ),
    ],
)
def test_network_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        network_config.NetworkConfig(**kwargs).validate()


def test_elu_matches_jax_elu_in_value_and_gradient():
    """The output-only backward gives jax.nn.elu's values and gradients, float for float: below
    zero, at zero (gradient 1 from both sides), above, far below (elu + 1 rounds to 0), -0.0,
    and many random values, eagerly and jitted."""
    x = jnp.array([-80.0, -20.0, -3.0, -1.0, -1e-6, -0.0, 0.0, 1e-6, 0.5, 3.0, 50.0])
    x = jnp.concatenate([x, 5.0 * jax.random.normal(jax.random.PRNGKey(2), (4096,))])
    np.testing.assert_array_equal(nw.elu(x), jax.nn.elu(x))
    for wrap in (lambda f: f, jax.jit):
        mine = wrap(jax.vmap(jax.grad(nw.elu)))(x)
        ref = wrap(jax.vmap(jax.grad(jax.nn.elu)))(x)
        np.testing.assert_array_equal(mine, ref)
    # Through a layer: the same gradient of a loss with respect to the weights.
    w = jax.random.normal(jax.random.PRNGKey(0), (7, 5))
    inp = jax.random.normal(jax.random.PRNGKey(1), (64, 7)) * 2.0

    def loss(act, w):
        return jnp.sum(act(inp @ w) ** 2)

    np.testing.assert_allclose(
        jax.grad(functools.partial(loss, nw.elu))(w),
        jax.grad(functools.partial(loss, jax.nn.elu))(w),
        rtol=1e-5,
    )


@pytest.mark.parametrize(("k", "s", "length"), [(4, 2, 10), (2, 1, 4), (3, 2, 8)])
def test_conv1d_as_one_matmul_is_flax_conv(k, s, length):
    """The history encoder's Conv1d (one matmul over stacked windows) has nn.Conv's params,
    initial values, outputs and gradients, with leading batch axes."""
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 3, length, 6))
    ref = nn.Conv(5, (k,), (s,), padding="VALID", kernel_init=nw._kernel_init)
    ours = nw._Conv1d(5, (k,), (s,))
    params = ref.init(jax.random.PRNGKey(1), x)
    jax.tree.map(np.testing.assert_array_equal, ours.init(jax.random.PRNGKey(1), x), params)
    params = jax.tree.map(lambda p: p + 0.1, params)  # a non-zero bias

    def loss(module, p, x):
        return jnp.sum(jnp.sin(module.apply(p, x)))

    np.testing.assert_allclose(ours.apply(params, x), ref.apply(params, x), rtol=1e-5, atol=1e-6)
    got = jax.grad(functools.partial(loss, ours), argnums=(0, 1))(params, x)
    want = jax.grad(functools.partial(loss, ref), argnums=(0, 1))(params, x)
    jax.tree.map(lambda g, w: np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-5), got, want)


@pytest.mark.parametrize("actor", ["mlp", "moe"])
def test_matmul_precision_reaches_every_dot_forward_and_backward(tiny, actor):
    """Every matmul and convolution of policy, value and history latent, and of their
    gradients, runs the configured algorithm; bf16 operands move the loss little."""
    ref = tiny.canonical(actor)
    bf16 = tiny.variant(actor, matmul_precision="BF16_BF16_F32")
    params = tiny.params(actor)
    obs = tiny.obs(jax.random.PRNGKey(1))
    noise = nw.sample_gate_noise(jax.random.PRNGKey(2), obs.shape[0], ref)

    def loss(net, p):
        out = net.policy(p, obs, noise)
        lp = out.log_prob(jnp.zeros((obs.shape[0], tiny.actions)))
        return (
            jnp.mean(lp) + jnp.mean(net.value(p, obs) ** 2) + jnp.mean(net.history_latent(p, obs))
        )

    def grad_jaxpr(net):
        return str(jax.make_jaxpr(jax.grad(functools.partial(loss, net)))(params))

    text = grad_jaxpr(bf16)
    ops = text.count("dot_general[") + text.count("conv_general_dilated[")
    assert ops > 0 and text.count("precision=BF16_BF16_F32") == ops
    assert "BF16_BF16_F32" not in grad_jaxpr(ref)
    np.testing.assert_allclose(loss(bf16, params), loss(ref, params), rtol=2e-2, atol=2e-2)


@pytest.mark.parametrize("actor", ["mlp", "moe"])
def test_bfloat16_activations_reach_hidden_layers_and_output_layers_stay_float32(tiny, actor):
    """activation_dtype="bfloat16": the hidden layers' matmuls and convolutions, forward and
    backward, yield bf16 and the output layers' float32. So the networks' outputs are float32
    and not rounded to bf16 (most values lie off its grid); they and the params' gradients
    are close to the float32 networks' on the same params."""
    ref = tiny.canonical(actor)
    bf16 = tiny.variant(actor, activation_dtype="bfloat16")
    params = tiny.params(actor)
    obs = tiny.obs(jax.random.PRNGKey(1))
    noise = nw.sample_gate_noise(jax.random.PRNGKey(2), obs.shape[0], ref)
    proprio = obs[:, tiny.layout.proprio]

    def outputs(net, p):
        out = net.policy(p, obs, noise)
        return (out.loc, out.scale, out.gate, out.log_weights, out.noisy_logits,
                net.value(p, obs), net.history_latent(p, obs), net.priv_latent(p, obs),
                net.estimate(p, proprio))  # fmt: skip

    def loss(net, p):
        return sum(jnp.mean(x) for x in outputs(net, p))

    def dot_dtypes(fn, *args):  # the result dtype of each matmul and convolution, in order
        text = str(jax.make_jaxpr(fn)(*args))
        lines = [ln.strip() for ln in text.splitlines() if re.search(r"= (dot|conv)_general", ln)]
        return [re.match(r"\w+:(\w+)\[", ln).group(1) for ln in lines]

    # Forward, each tiny net has one hidden layer (the history encoder three) and its output
    # layer; the MoE gate's hidden layer feeds two heads (logits, noise).
    pair = ["bf16", "f32"]
    policy_dots = pair * 3 if actor == "mlp" else pair * 2 + ["bf16", "f32", "f32"] + pair
    assert dot_dtypes(bf16.policy, params, obs, noise) == policy_dots
    assert dot_dtypes(bf16.value, params, obs) == pair
    assert dot_dtypes(bf16.estimate, params, proprio) == pair
    assert dot_dtypes(bf16.history_latent, params, obs) == ["bf16"] * 3 + ["f32"]
    backward = dot_dtypes(jax.grad(functools.partial(loss, bf16)), params)
    assert set(backward) == {"bf16", "f32"}, backward
    for got, want in zip(outputs(bf16, params), outputs(ref, params), strict=True):
        assert got.dtype == jnp.float32
        np.testing.assert_allclose(got, want, rtol=3e-2, atol=3e-2)
    # (the gate's logit heads start at zero, so their outputs say nothing here)
    heads = (bf16.policy(params, obs, noise).loc, bf16.value(params, obs),
             bf16.estimate(params, proprio), bf16.history_latent(params, obs))  # fmt: skip
    for got in heads:
        on_grid = got == got.astype(jnp.bfloat16).astype(jnp.float32)
        assert float(jnp.mean(on_grid)) < 0.5, got
    grads = jax.grad(functools.partial(loss, bf16))(params)
    want = jax.grad(functools.partial(loss, ref))(params)
    for g, w in zip(jax.tree.leaves(grads), jax.tree.leaves(want), strict=True):
        assert g.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(g)))
        np.testing.assert_allclose(g, w, rtol=5e-2, atol=5e-2)


def test_mixture_log_prob_matches_hand_computation(tiny):
    net = tiny.canonical("moe")  # top_k=2
    key_init, key_obs, key_noise, key_a = jax.random.split(jax.random.PRNGKey(0), 4)
    params = tiny.params("moe")
    params["actor"]["log_std"] = jax.random.normal(key_a, params["actor"]["log_std"].shape) * 0.3
    obs = tiny.obs(key_obs)
    out = _policy(net, params, obs, nw.sample_gate_noise(key_noise, obs.shape[0], net))
    action = jax.random.normal(key_a, (obs.shape[0], tiny.actions))
    np.testing.assert_allclose(out.log_prob(action), _hand_log_prob(out, action), rtol=1e-5)


def test_top_k_equal_to_num_experts_matches_dense(tiny):
    dense, full = tiny.net(actor="moe", top_k=None), tiny.net(actor="moe", top_k=5)
    params = tiny.params("moe")
    obs = tiny.obs(jax.random.PRNGKey(2))
    noise = nw.sample_gate_noise(jax.random.PRNGKey(3), obs.shape[0], dense)
    action = jax.random.normal(jax.random.PRNGKey(4), (obs.shape[0], tiny.actions))
    out_dense, out_full = _policy(dense, params, obs, noise), _policy(full, params, obs, noise)
    np.testing.assert_allclose(out_full.gate, out_dense.gate, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(out_full.log_prob(action), out_dense.log_prob(action), rtol=1e-6)
    assert bool(jnp.all(out_full.topk_mask))


@pytest.mark.parametrize("top_k", [None, 2])
def test_gate_rows_sum_to_one_with_k_nonzero(tiny, top_k):
    net = tiny.canonical("moe") if top_k == 2 else tiny.net(actor="moe", top_k=top_k)
    params = tiny.params("moe")
    obs = tiny.obs(jax.random.PRNGKey(6))
    noise = nw.sample_gate_noise(jax.random.PRNGKey(7), obs.shape[0], net)
    for eps in (noise, None):  # eps = None is evaluation: a zero-init gate ties every logit
        out = _policy(net, params, obs, eps)
        np.testing.assert_allclose(jnp.sum(out.gate, -1), 1.0, rtol=1e-6)
        kept = jnp.sum(out.gate > 0, -1)
        assert bool(jnp.all(kept == (top_k or 5)))
        assert bool(jnp.all(jnp.sum(out.topk_mask, -1) == (top_k or 5)))


def test_masked_experts_get_exactly_zero_gradient(tiny):
    net = tiny.net(actor="moe", top_k=2, gate_noise="none")
    params = tiny.params("moe", gate_noise="none")
    gate_bias = jnp.array([10.0, 9.0, -10.0, -10.0, -10.0])  # experts 2..4 never kept
    params["actor"]["gate"]["logits"]["bias"] = gate_bias
    obs = tiny.obs(jax.random.PRNGKey(9))
    action = jax.random.normal(jax.random.PRNGKey(10), (obs.shape[0], tiny.actions))

    def loss(actor_params):
        out = net.policy({**params, "actor": actor_params}, obs, None)
        entropy = nw.entropy(out, jax.random.PRNGKey(11))
        return (
            -jnp.mean(out.log_prob(action))
            - 0.1 * jnp.mean(entropy)
            + nw.importance_loss(out, net.cfg)
        )

    grads = jax.jit(jax.grad(loss))(params["actor"])
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))
    expert_leaves = jax.tree.leaves(grads["experts"]) + [grads["log_std"]]
    for g in expert_leaves:
        assert bool(jnp.all(g[2:] == 0.0))
    assert all(float(jnp.max(jnp.abs(g[:2]))) > 0 for g in expert_leaves)


def test_importance_cv2_at_one_hot_collapse():
    gate = jax.nn.one_hot(jnp.full((8,), 2), 5)
    np.testing.assert_allclose(moe.importance_cv2(gate, ddof=0), 4.0, rtol=1e-6)
    np.testing.assert_allclose(moe.importance_cv2(gate, ddof=1), 5.0, rtol=1e-6)
    np.testing.assert_allclose(moe.importance_cv2(jnp.full((8, 5), 0.2), ddof=1), 0.0, atol=1e-6)
    metrics = moe.gate_metrics(gate, gate > 0, ddof=1)
    assert float(metrics["gate/min_mean_weight"]) == 0.0
    assert float(metrics["gate/max_mean_weight"]) == 1.0
    assert float(metrics["gate/importance_cv2"]) == pytest.approx(5.0)
    assert float(metrics["gate/mutual_information"]) == pytest.approx(0.0, abs=1e-6)


def test_entropy_estimate_matches_exact_limits():
    key_loc, key_w, key_est = jax.random.split(jax.random.PRNGKey(15), 3)
    batch, n, a = 2048, 5, 6
    scale = jnp.full((batch, n, a), 0.5)
    log_w = jax.nn.log_softmax(jax.random.normal(key_w, (batch, n)), -1)
    same = jnp.zeros((batch, n, a))
    estimate = jax.jit(moe.mixture_entropy_estimate)
    est = estimate(log_w, same, scale, key_est)
    exact = moe.gaussian_entropy(scale[:, 0])
    assert float(jnp.mean(est)) == pytest.approx(float(exact[0]), abs=0.1)  # ~3.7 s.e.
    # Well-separated experts: the upper bound sum_i G_i H(N_i) + H(G) becomes tight.
    apart = 10.0 * jax.random.normal(key_loc, (batch, n, a))
    lower, upper = moe.mixture_entropy_bounds(log_w, scale)
    est = float(jnp.mean(estimate(log_w, apart, scale, key_est)))
    assert est > float(jnp.mean(lower)) + 0.5
    assert est == pytest.approx(float(jnp.mean(upper)), abs=0.1)  # ~3 standard errors


def test_mlp_entropy_is_exact_gaussian_entropy(tiny):
    net = tiny.canonical("mlp")  # init_std=0.7
    params = tiny.params("mlp")
    out = _policy(net, params, tiny.obs(jax.random.PRNGKey(17)), None)
    np.testing.assert_allclose(
        nw.entropy(out, jax.random.PRNGKey(0)), out.distribution().entropy(), rtol=1e-6
    )
    np.testing.assert_allclose(out.scale, 0.7, rtol=1e-6)


def test_smooth_load_gives_gradient_to_excluded_expert(tiny):
    clean = jnp.array([[2.0, 1.0, 0.0, -1.0, -3.0]])
    noise_std = jnp.full((1, 5), 0.7)
    noisy = clean + 0.1 * noise_std
    mask = moe.top_k_mask(noisy, 2)

    def load(c):
        return jnp.sum(moe.smooth_load(c, noisy, noise_std, mask, 2)[:, 4])

    assert float(jax.grad(load)(clean)[0, 4]) > 0.0
    net = tiny.canonical("moe")  # top_k=2, load_coef=0.01
    params = tiny.params("moe")
    obs = tiny.obs(jax.random.PRNGKey(19))
    out = _policy(net, params, obs, nw.sample_gate_noise(jax.random.PRNGKey(20), 16, net))
    assert float(nw.load_loss(out, net.cfg)) > 0.0
    dense = tiny.net(actor="moe", top_k=None)
    assert float(nw.load_loss(out, dense.cfg)) == 0.0


@pytest.mark.parametrize("eval_action", ["mean", "top"])
def test_deterministic_action_uses_zero_noise(tiny, eval_action):
    net = tiny.canonical("moe")  # top_k=2, eval_action="mean"
    if eval_action == "top":
        net = tiny.net(actor="moe", top_k=2, eval_action="top")
    params = tiny.params("moe")
    params["actor"]["gate"]["logits"]["bias"] = jnp.array([0.5, 2.0, 0.0, -1.0, 1.0])
    obs = tiny.obs(jax.random.PRNGKey(22))
    out = _policy(net, params, obs, None)
    expected = jnp.einsum("bn,bna->ba", out.gate, out.loc)
    if eval_action == "top":
        expected = out.loc[:, 1]  # expert 1 has the largest logit everywhere
    action = jax.jit(net.deterministic_action)(params, obs)
    np.testing.assert_allclose(action, expected, rtol=1e-5, atol=1e-6)
