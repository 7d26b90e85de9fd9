"""Mixture-of-experts maths (top-k, balancing losses, entropy, gate metrics) and PolicyOutput.

Pure functions on arrays; nothing here knows about Flax modules or configs. The gate is kept in
logit space end to end: excluded experts carry a logit of -inf, never a probability of exactly
zero passed through a log (``distrax.Categorical(probs=...)`` with zeros gives NaN gradients).
"""

import math

import distrax
import jax
import jax.numpy as jnp
from flax import struct

_LOG_2PI = math.log(2.0 * math.pi)


def top_k_mask(logits: jax.Array, k: int) -> jax.Array:
    """Boolean mask of the k largest entries per row, built from top-k indices.

    A threshold mask (``logits >= kth value``) keeps every tied entry; with a zero-initialised
    gate and no noise all logits tie, so only an index mask keeps exactly k experts.

    Args:
        logits: [..., N].
        k: number of entries to keep, 1 <= k <= N.

    Returns:
        [..., N] bool with exactly k True entries per row.
    """
    _, idx = jax.lax.top_k(logits, k)
    return jnp.sum(jax.nn.one_hot(idx, logits.shape[-1], dtype=jnp.int32), axis=-2) > 0


def keep_top_k(logits: jax.Array, k: int | None) -> tuple[jax.Array, jax.Array]:
    """Shazeer's KeepTopK: entries outside the top k become -inf.

    Args:
        logits: [..., N] noisy gate logits H.
        k: experts kept per row; None keeps all (dense).

    Returns:
        (masked_logits [..., N], mask [..., N] bool).
    """
    if k is None:
        return logits, jnp.ones(logits.shape, dtype=bool)
    mask = top_k_mask(logits, k)
    return jnp.where(mask, logits, -jnp.inf), mask


def cv_squared(x: jax.Array, ddof: int) -> jax.Array:
    """Squared coefficient of variation, var(x, ddof) / mean(x)^2, over the last axis.

    ddof=0 is the population variance (TF, jnp.var); ddof=1 the unbiased one (torch.var's
    default). At one-hot collapse over N entries CV^2 is N-1 (ddof 0) or N (ddof 1).
    """
    n = x.shape[-1]
    if n <= ddof:
        return jnp.zeros(x.shape[:-1], x.dtype)
    mean = jnp.mean(x, axis=-1)
    var = jnp.sum((x - mean[..., None]) ** 2, axis=-1) / (n - ddof)
    return var / (mean**2 + 1e-10)


def importance_cv2(gate: jax.Array, ddof: int) -> jax.Array:
    """CV^2 of Importance(X) = sum over the batch of the gate weights; gate [B, N] -> []."""
    return cv_squared(jnp.sum(gate, axis=0), ddof)


def smooth_load(
    clean_logits: jax.Array, noisy_logits: jax.Array, noise_std: jax.Array, mask: jax.Array, k: int
) -> jax.Array:
    """Shazeer's smooth load estimator P(x, i) (Appendix A).

    P(x, i) = Phi((q_i - kth_excluding(H, k, i)) / s_i): the probability that expert i stays in
    the top k when only its own noise is redrawn. The threshold is the (k+1)-th largest noisy
    logit for a kept expert and the k-th largest for an excluded one. Needs k < N and s > 0.

    Args:
        clean_logits, noisy_logits, noise_std: [B, N].
        mask: [B, N] bool, the current top-k set (from indices).
        k: experts kept per state.

    Returns:
        [B, N] probabilities in [0, 1].
    """
    top_values, _ = jax.lax.top_k(noisy_logits, k + 1)
    threshold_if_in = top_values[:, k : k + 1]
    threshold_if_out = top_values[:, k - 1 : k]
    prob_if_in = jax.scipy.stats.norm.cdf((clean_logits - threshold_if_in) / noise_std)
    prob_if_out = jax.scipy.stats.norm.cdf((clean_logits - threshold_if_out) / noise_std)
    return jnp.where(mask, prob_if_in, prob_if_out)


def mixture(log_weights: jax.Array, loc: jax.Array, scale: jax.Array) -> distrax.Distribution:
    """Gaussian mixture from masked log-weights [B, N], loc and scale [B, N, A]."""
    return distrax.MixtureSameFamily(
        mixture_distribution=distrax.Categorical(logits=log_weights),
        components_distribution=distrax.MultivariateNormalDiag(loc=loc, scale_diag=scale),
    )


def gaussian_entropy(scale: jax.Array) -> jax.Array:
    """Exact entropy of a diagonal Gaussian; scale [..., A] -> [...]."""
    a = scale.shape[-1]
    return 0.5 * a * (1.0 + _LOG_2PI) + jnp.sum(jnp.log(scale), axis=-1)


def mixture_entropy_estimate(
    log_weights: jax.Array, loc: jax.Array, scale: jax.Array, key: jax.Array
) -> jax.Array:
    """Rao-Blackwellised entropy estimate of a Gaussian mixture (moe_policy.md 3.2 d).

    One reparameterised sample per component, a_j = mu_j + sigma_j * eps_j, and
    H_hat = -sum_j G_j log pi(a_j). Unbiased; exact in G and pathwise in mu, sigma. Costs N^2
    Gaussian densities per state. Excluded experts (G_j = 0) contribute exactly zero.

    Args:
        log_weights: [B, N] masked log gate weights (-inf off the top k).
        loc, scale: [B, N, A].
        key: PRNG key for the per-component samples.

    Returns:
        [B] entropy estimates.
    """
    eps = jax.random.normal(key, loc.shape, loc.dtype)
    samples = loc + scale * eps  # [B, N, A]
    log_pi = mixture(log_weights, loc, scale).log_prob(jnp.swapaxes(samples, 0, 1))  # [N, B]
    gate = jax.nn.softmax(log_weights, axis=-1)
    return -jnp.sum(gate * log_pi.T, axis=-1)


def mixture_entropy_bounds(log_weights: jax.Array, scale: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Lower bound sum_i G_i H(N_i) and upper bound lower + H(G); each [B]."""
    gate = jax.nn.softmax(log_weights, axis=-1)
    lower = jnp.sum(gate * gaussian_entropy(scale), axis=-1)
    return lower, lower + categorical_entropy(gate)


def categorical_entropy(probs: jax.Array) -> jax.Array:
    """Entropy of rows of probabilities with exact zeros allowed; [..., N] -> [...].

    For logging only: the gradient at an exact zero probability is not finite.
    """
    return jnp.sum(jax.scipy.special.entr(probs), axis=-1)


def gate_metrics(gate: jax.Array, mask: jax.Array, ddof: int) -> dict[str, jax.Array]:
    """Expert-usage metrics over a batch of gate weights (moe_policy.md section 6).

    Args:
        gate: [B, N] gate weights, rows summing to 1.
        mask: [B, N] bool top-k sets (all True for the dense gate).
        ddof: variance convention for the importance CV^2.

    Returns:
        Scalars: ``gate/mean_weight_e{i}``, ``gate/min_mean_weight``, ``gate/max_mean_weight``
        (the report's Table 2), ``gate/entropy`` (mean per-state entropy), ``gate/usage_entropy``
        (entropy of the mean gate), ``gate/mutual_information`` (their difference),
        ``gate/importance_cv2`` and ``gate/max_load`` (largest fraction of states that keep an
        expert).
    """
    gate = jax.lax.stop_gradient(gate).astype(jnp.float32)
    mean_weight = jnp.mean(gate, axis=0)
    state_entropy = jnp.mean(categorical_entropy(gate))
    usage_entropy = categorical_entropy(mean_weight)
    metrics = {f"gate/mean_weight_e{i}": mean_weight[i] for i in range(gate.shape[-1])}
    metrics.update(
        {
            "gate/min_mean_weight": jnp.min(mean_weight),
            "gate/max_mean_weight": jnp.max(mean_weight),
            "gate/entropy": state_entropy,
            "gate/usage_entropy": usage_entropy,
            "gate/mutual_information": usage_entropy - state_entropy,
            "gate/importance_cv2": importance_cv2(gate, ddof),
            "gate/max_load": jnp.max(jnp.mean(mask.astype(jnp.float32), axis=0)),
        }
    )
    return metrics


@struct.dataclass
class PolicyOutput:
    """Everything the PPO loss needs from one actor pass. The MLP actor is stored as N = 1."""

    loc: jax.Array  # [B, N, A] component means
    scale: jax.Array  # [B, N, A] component stds
    log_weights: jax.Array  # [B, N] log gate weights, -inf off the top k
    gate: jax.Array  # [B, N] gate weights G, exact zeros off the top k, rows sum to 1
    clean_logits: jax.Array  # [B, N] q(x)
    noisy_logits: jax.Array  # [B, N] H = q + eps * s
    noise_std: jax.Array  # [B, N] s(x) (zeros for gate_noise="none")
    topk_mask: jax.Array  # [B, N] bool, True for kept experts
    is_mixture: bool = struct.field(pytree_node=False, default=True)
    top_k: int | None = struct.field(pytree_node=False, default=None)

    def distribution(self) -> distrax.Distribution:
        """MixtureSameFamily(Categorical(logits), MultivariateNormalDiag), or one Gaussian."""
        if not self.is_mixture:
            return distrax.MultivariateNormalDiag(self.loc[:, 0], self.scale[:, 0])
        return mixture(self.log_weights, self.loc, self.scale)

    def log_prob(self, action: jax.Array) -> jax.Array:
        """Log-probability log pi(a | x, eps) of actions [B, A]; [B]."""
        return self.distribution().log_prob(action)

    def mean_action(self) -> jax.Array:
        """Gate-weighted mean of the expert means, sum_i G_i mu_i; [B, A]."""
        return jnp.einsum("bn,bna->ba", self.gate, self.loc)

    def top_action(self) -> jax.Array:
        """Mean of the expert with the largest gate weight; [B, A]."""
        top = jnp.argmax(self.gate, axis=-1)
        return jnp.take_along_axis(self.loc, top[:, None, None], axis=1)[:, 0]

    def entropy(self, key: jax.Array) -> jax.Array:
        """Exact Gaussian entropy (MLP) or the per-expert reparameterised estimate (MoE); [B]."""
        if not self.is_mixture:
            return gaussian_entropy(self.scale[:, 0])
        return mixture_entropy_estimate(self.log_weights, self.loc, self.scale, key)
