"""PPO for the Extreme Parkour teacher: GAE, clipped surrogate, estimator and DAgger updates.

One ``update`` call is one PPO iteration on a time-major rollout batch: ``num_epochs`` passes
over ``num_minibatches`` minibatches (one permutation per epoch), all inside ``lax.scan``. Four
parameter groups have their own Adam state: actor (encoders, backbone or gate and experts,
log-std), critic, estimator and history encoder. Actor and critic take their step size from
``AgentState.learning_rate`` (data, so the adaptive KL schedule never recompiles).
"""

import jax
import jax.numpy as jnp
import optax
from flax import struct

from agents import losses, ppo_config
from agents import networks as networks_lib

Metrics = dict[str, jax.Array]

_LR_MIN, _LR_MAX = 1e-5, 1e-2


@struct.dataclass
class Transition:
    """One rollout, time-major.

    ``next_value`` is V of the observation after step t, taken before auto-reset (the terminal
    observation at episode ends); ``compute_gae`` bootstraps truncated steps from it.
    """

    obs: jax.Array  # [T, B, O] true privileged values
    action: jax.Array  # [T, B, A]
    log_prob: jax.Array  # [T, B] under the acting policy and the stored gate noise
    value: jax.Array  # [T, B]
    next_value: jax.Array  # [T, B]
    reward: jax.Array  # [T, B]
    terminated: jax.Array  # [T, B] bool
    truncated: jax.Array  # [T, B] bool: time limit only
    gate_noise: jax.Array  # [T, B, N], N = networks.num_gate_noise (may be 0)


@struct.dataclass
class AgentState:
    """Everything ``update`` carries: params, four optimizer states, rate and counter."""

    params: networks_lib.Params
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    estimator_opt_state: optax.OptState
    history_opt_state: optax.OptState
    learning_rate: jax.Array  # [] float32 actor step size (adaptive schedule)
    num_updates: jax.Array  # [] int32 completed update calls


@struct.dataclass
class ActInfo:
    """What ``act`` returns beside the action; store log_prob, value and gate_noise."""

    log_prob: jax.Array  # [B]
    value: jax.Array  # [B]
    gate_noise: jax.Array  # [B, N]
    gate: jax.Array  # [B, E] gate weights (ones [B, 1] for the MLP)


def _optimizer(cfg: ppo_config.PPOConfig) -> optax.GradientTransformation:
    """Clip then Adam direction; the caller scales by -lr so the rate can be data."""
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.scale_by_adam(eps=1e-8))


def init_agent(
    networks: networks_lib.Networks, key: jax.Array, cfg: ppo_config.PPOConfig
) -> AgentState:
    """Initial params and optimizer states; learning_rate starts at ``cfg.learning_rate``."""
    cfg.validate()
    params = networks.init(key)
    tx = _optimizer(cfg)
    return AgentState(
        params=params,
        actor_opt_state=tx.init(params["actor"]),
        critic_opt_state=tx.init(params["critic"]),
        estimator_opt_state=tx.init(params["estimator"]),
        history_opt_state=tx.init(params["history_encoder"]),
        learning_rate=jnp.asarray(cfg.learning_rate, jnp.float32),
        num_updates=jnp.zeros((), jnp.int32),
    )


def act(
    networks: networks_lib.Networks,
    params: networks_lib.Params,
    obs: jax.Array,
    key: jax.Array,
    *,
    latent: jax.Array | None = None,
    priv_explicit: jax.Array | None = None,
) -> tuple[jax.Array, ActInfo]:
    """Samples gate noise and an action.

    Args:
        networks, params: the agent.
        obs: [B, O].
        key: PRNG key.
        latent, priv_explicit: optional actor-input overrides (history latent, estimator
            output). The update recomputes log-probs from the stored observation with the priv
            latent and true priv_explicit, so overrides make the first ratio differ from 1.

    Returns:
        (action [B, A], ActInfo); store ``info.gate_noise`` in the Transition.
    """
    key_noise, key_action = jax.random.split(key)
    gate_noise = networks_lib.sample_gate_noise(key_noise, obs.shape[0], networks)
    out = networks.policy(params, obs, gate_noise, latent=latent, priv_explicit=priv_explicit)
    dist = out.distribution()
    action = dist.sample(seed=key_action)
    info = ActInfo(
        log_prob=dist.log_prob(action),
        value=networks.value(params, obs),
        gate_noise=gate_noise,
        gate=out.gate,
    )
    return action, info


def act_deterministic(
    networks: networks_lib.Networks, params: networks_lib.Params, obs: jax.Array, **overrides
) -> jax.Array:
    """Evaluation action [B, A] with eps = 0 (``NetworkConfig.eval_action`` picks mean or top)."""
    return networks.deterministic_action(params, obs, **overrides)


def use_history_latent(num_updates: jax.Array, cfg: ppo_config.PPOConfig) -> jax.Array:
    """True on DAgger iterations, where Extreme Parkour's rollout acts with the history latent."""
    return num_updates % cfg.dagger_every == 0


def compute_gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    gamma: float,
    lam: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimates, time-major.

    delta_t = r_t + gamma (1 - term_t) V(s'_t) - V(s_t);
    A_t = delta_t + gamma lam (1 - term_t)(1 - trunc_t) A_{t+1}, with A_T = 0.

    Args:
        rewards, values, next_values: [T, B]; next_values is V of the observation after step t.
        terminated, truncated: [T, B] bool.
        gamma, lam: discount and GAE lambda.

    Returns:
        (advantages, returns = advantages + values), each [T, B]; both stop-gradient.
    """
    # A truncated step still bootstraps from V(terminal obs); only termination zeroes it. Both
    # end the episode, so the recursion never crosses into the next one.
    not_term = 1.0 - terminated.astype(rewards.dtype)
    not_done = not_term * (1.0 - truncated.astype(rewards.dtype))
    deltas = rewards + gamma * not_term * next_values - values

    def step(next_adv, xs):
        delta, cont = xs
        adv = delta + gamma * lam * cont * next_adv
        return adv, adv

    _, advantages = jax.lax.scan(step, jnp.zeros_like(rewards[0]), (deltas, not_done), reverse=True)
    advantages = jax.lax.stop_gradient(advantages)
    return advantages, jax.lax.stop_gradient(advantages + values)


def _apply(tx, grads, opt_state, params, lr):
    updates, opt_state = tx.update(grads, opt_state, params)
    params = jax.tree.map(lambda p, u: p - (lr * u).astype(p.dtype), params, updates)
    return params, opt_state


def step_actor_critic(
    cfg: ppo_config.PPOConfig, grads, actor_opt, critic_opt, params, lr, critic_lr
):
    """One clipped Adam step of the actor and the critic: (actor, critic, both opt states)."""
    tx = _optimizer(cfg)
    if cfg.joint_grad_clip:  # the per-part clips in tx then change nothing
        grads, _ = optax.clip_by_global_norm(cfg.max_grad_norm).update(grads, optax.EmptyState())
    actor, actor_opt = _apply(tx, grads["actor"], actor_opt, params["actor"], lr)
    critic, critic_opt = _apply(tx, grads["critic"], critic_opt, params["critic"], critic_lr)
    return actor, critic, actor_opt, critic_opt


def _adapt_lr(lr: jax.Array, kl: jax.Array, cfg: ppo_config.PPOConfig) -> jax.Array:
    """rsl_rl rule: KL > 2d -> lr / 1.5 (floor 1e-5); 0 < KL < d / 2 -> lr * 1.5 (cap 1e-2)."""
    if cfg.schedule != "adaptive":
        return lr
    lr = jnp.where(kl > 2.0 * cfg.desired_kl, jnp.maximum(lr / 1.5, _LR_MIN), lr)
    lr = jnp.where((kl > 0.0) & (kl < 0.5 * cfg.desired_kl), jnp.minimum(lr * 1.5, _LR_MAX), lr)
    return lr.astype(jnp.float32)


def _minibatch_step(networks, cfg, priv_reg, state, xs):
    """One gradient step of the actor-critic and the estimator on one minibatch."""
    batch, key = xs
    params = state.params
    tx = _optimizer(cfg)

    def loss_fn(trainable):
        return losses.ppo_loss(networks, {**params, **trainable}, batch, key, cfg, priv_reg)

    trainable = {"actor": params["actor"], "critic": params["critic"]}
    (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(trainable)
    # As in rsl_rl, the KL of this minibatch (before its step) sets the rate of its own step.
    lr = _adapt_lr(state.learning_rate, metrics["kl"], cfg)
    critic_lr = cfg.critic_learning_rate
    if cfg.schedule == "adaptive":
        critic_lr = critic_lr * lr / cfg.learning_rate  # one schedule, as rsl_rl's single Adam
    actor, critic, actor_opt, critic_opt = step_actor_critic(
        cfg, grads, state.actor_opt_state, state.critic_opt_state, params, lr, critic_lr
    )

    est_loss, est_grads = jax.value_and_grad(losses.estimator_loss)(
        params["estimator"], networks, params, batch.obs
    )
    estimator, est_opt = _apply(
        tx, est_grads, state.estimator_opt_state, params["estimator"], cfg.estimator_learning_rate
    )
    state = state.replace(
        params={**params, "actor": actor, "critic": critic, "estimator": estimator},
        actor_opt_state=actor_opt,
        critic_opt_state=critic_opt,
        estimator_opt_state=est_opt,
        learning_rate=lr,
    )
    metrics["estimator_loss"] = est_loss.astype(jnp.float32)
    return state, metrics


def _minibatch_rows(key: jax.Array, num_samples: int, cfg: ppo_config.PPOConfig) -> jax.Array:
    """[epochs * minibatches, size] sample indices, step by step: one permutation per epoch."""
    keys = jax.random.split(key, cfg.num_epochs)
    perms = jax.vmap(lambda k: jax.random.permutation(k, num_samples))(keys)
    return perms.reshape((cfg.num_epochs * cfg.num_minibatches, -1))


def _dagger_update(networks, cfg, state, obs, key):
    """Extreme Parkour's DAgger update, after the PPO update: epochs x minibatches steps of the
    history encoder towards the (fixed) priv latent of the updated actor.

    Returns (history params, their Adam state, mean loss over the steps).
    """
    tx = _optimizer(cfg)
    params = state.params
    z_priv = jax.lax.stop_gradient(networks.priv_latent(params, obs))

    def step(carry, rows):
        history, opt = carry
        loss, grads = jax.value_and_grad(losses.history_loss)(
            history, networks, params, obs[rows], z_priv[rows]
        )
        history, opt = _apply(tx, grads, opt, history, cfg.history_learning_rate)
        return (history, opt), loss

    rows = _minibatch_rows(key, obs.shape[0], cfg)
    carry = (params["history_encoder"], state.history_opt_state)
    (history, opt), loss = jax.lax.scan(step, carry, rows)
    return history, opt, jnp.mean(loss).astype(jnp.float32)


def _flatten_batch(networks, params, batch, cfg):
    """Time-major rollout -> flat losses.Minibatch with (normalised) GAE advantages and returns."""
    t, b = batch.reward.shape
    advantages, returns = compute_gae(
        batch.reward,
        batch.value,
        batch.next_value,
        batch.terminated,
        batch.truncated,
        cfg.gamma,
        cfg.gae_lambda,
    )

    def flat(x):
        return x.reshape((t * b,) + x.shape[2:])

    advantages = flat(advantages)
    if cfg.normalize_advantage:
        advantages = (advantages - jnp.mean(advantages)) / (jnp.std(advantages) + 1e-8)
    obs, gate_noise = flat(batch.obs), flat(batch.gate_noise)
    ref = None
    ref_topk = jnp.ones((t * b, 1), bool)
    # The history encoder does not move during the PPO update (its DAgger update comes after),
    # so the priv-reg term's latent is computed once here, not in every minibatch step.
    hist_latent = jax.lax.stop_gradient(networks.history_latent(params, obs))
    if networks.cfg.actor == "moe":
        # Gate at the starting params with the stored noise: the rollout's gate whenever the
        # rollout acted with these params and the true actor inputs.
        ref = jax.lax.stop_gradient(networks.policy(params, obs, gate_noise))
        ref_topk = ref.topk_mask
    data = losses.Minibatch(
        obs=obs,
        action=flat(batch.action),
        log_prob=flat(batch.log_prob),
        value=flat(batch.value),
        gate_noise=gate_noise,
        advantage=advantages,
        target=flat(returns),
        ref_topk=ref_topk,
        hist_latent=hist_latent,
    )
    return data, ref


def update(
    networks: networks_lib.Networks,
    agent_state: AgentState,
    batch: Transition,
    key: jax.Array,
    cfg: ppo_config.PPOConfig,
) -> tuple[AgentState, Metrics]:
    """One PPO iteration: epochs x minibatches over the flattened T*B samples.

    Each minibatch takes one step of the actor and critic (PPO loss) and of the estimator (MSE
    on the true priv_explicit). Then, on DAgger iterations, as in Extreme Parkour, the history
    encoder takes its own epochs x minibatches steps on the same batch
    (mean ||stopgrad(z_priv) - z_hist||, z_priv from the updated actor). Jit with networks and
    cfg static.

    Args:
        networks: the agent's pure functions.
        agent_state: params, optimizer states, adaptive rate, update counter.
        batch: time-major rollout; T*B must be divisible by ``cfg.num_minibatches``.
        key: PRNG key (permutations and the MoE entropy estimate).
        cfg: PPO settings.

    Returns:
        (new agent_state with num_updates + 1, metrics of float32 scalars: means over all
        minibatch steps (``history_loss``: over the DAgger steps, else the priv-reg distance),
        except ``lr`` (final rate) and ``gate/*`` usage metrics, which
        describe the rollout batch at the starting params with the stored noise;
        ``gate/topk_changed`` is the mean over steps of the fraction of samples whose top-k set
        differs from the starting one).
    """
    cfg.validate()
    t, b = batch.reward.shape
    num_samples = t * b
    if num_samples % cfg.num_minibatches:
        raise ValueError(
            f"T*B = {num_samples} must be divisible by num_minibatches = {cfg.num_minibatches}"
        )
    data, ref = _flatten_batch(networks, agent_state.params, batch, cfg)
    priv_reg = losses.priv_reg_weight(agent_state.num_updates, cfg)
    do_dagger = use_history_latent(agent_state.num_updates, cfg)

    key_ppo, key_dagger = jax.random.split(key)

    def step(state, xs):
        rows, key_step = xs
        minibatch = jax.tree.map(lambda x: x[rows], data)
        return _minibatch_step(networks, cfg, priv_reg, state, (minibatch, key_step))

    # Each step gathers its own rows: a shuffled copy of the whole batch per epoch would be
    # written, then sliced (and copied again) minibatch by minibatch.
    key_rows, key_steps = jax.random.split(key_ppo)
    rows = _minibatch_rows(key_rows, num_samples, cfg)
    keys = jax.random.split(key_steps, rows.shape[0])
    state, metrics = jax.lax.scan(step, agent_state, (rows, keys))
    metrics = {k: jnp.mean(v) for k, v in metrics.items()}

    def dagger(state):
        return _dagger_update(networks, cfg, state, data.obs, key_dagger)

    def skip(state):
        # The DAgger loss at these params is the PPO loss's priv-reg distance, already computed.
        return state.params["history_encoder"], state.history_opt_state, metrics["priv_reg"]

    history, history_opt, metrics["history_loss"] = jax.lax.cond(do_dagger, dagger, skip, state)
    state = state.replace(
        params={**state.params, "history_encoder": history}, history_opt_state=history_opt
    )
    metrics["lr"] = state.learning_rate
    metrics["priv_reg_weight"] = priv_reg
    metrics["dagger"] = do_dagger.astype(jnp.float32)
    if ref is not None:
        metrics.update(networks_lib.gate_metrics(ref, networks.cfg))
    state = state.replace(num_updates=state.num_updates + jnp.ones((), jnp.int32))
    return state, metrics
