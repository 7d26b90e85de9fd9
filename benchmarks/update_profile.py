"""Where a PPO update's time goes, with no simulator: `ppo.update` on a synthetic rollout batch.

The batch has the config's shape (unroll_length x num_envs samples of the 753-value
observation, random values), so no MJX model is built and the script runs in seconds. Rows:
- `ppo_update`: one whole `ppo.update` (epochs x minibatches steps), jitted and timed after
  warm-up, under each `--precisions` value of jax.default_matmul_precision: "default" leaves
  it unset (TF32 on Hopper GPUs, full float32 on CPUs), the others name a dot algorithm
  (F32_F32_F32, TF32_TF32_F32, BF16_BF16_F32: operand types and accumulator). One the
  backend does not support gives a row with its error.
- `ppo_update_part` (with --parts): epochs x minibatches repeats, in one lax.scan, of a
  single piece of a minibatch step on one minibatch: the actor-critic loss's value and grad,
  the actor's log-prob and the critic's value loss apart (their gradients), the estimator's
  value and grad, the forward history latent (the priv-reg target: once per update, on the
  whole batch, in `ppo.update`), and the whole minibatch step (`ppo._minibatch_step`: the
  actor-critic and estimator steps; DAgger is a pass of its own) for reference.
- `ppo_update_flops`: XLA's FLOP count and bytes accessed of one minibatch step and of the
  whole update; `ppo_update_part_flops` the same for each of those pieces (with --parts or
  --flops-only).
--trace DIR writes a Perfetto trace (DIR/**/perfetto_trace.json.gz) of two default updates of
the first config, and its optimized HLO (DIR/update_hlo.txt).

  python benchmarks/update_profile.py --configs baseline_modified moe_dense --envs 8192 \
      --precisions default F32_F32_F32 BF16_BF16_F32 --parts \
      --out benchmarks/results/update_profile.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from agents import losses, ppo  # noqa: E402
from benchmarks import common  # noqa: E402
from mjx_parkour.train import train_step  # noqa: E402


def synthetic_batch(networks, num_envs: int, unroll: int, key: jax.Array) -> ppo.Transition:
    """A time-major rollout of the right shapes and plausible scales (normal obs and actions)."""
    keys = jax.random.split(key, 6)
    shape = (unroll, num_envs)
    return ppo.Transition(
        obs=jax.random.normal(keys[0], shape + (networks.layout.obs_size,)),
        action=jax.random.normal(keys[1], shape + (networks.action_size,)),
        log_prob=jnp.full(shape, -10.0),
        value=jax.random.normal(keys[2], shape),
        next_value=jax.random.normal(keys[3], shape),
        reward=jax.random.normal(keys[4], shape),
        terminated=jax.random.bernoulli(keys[5], 0.01, shape),
        truncated=jnp.zeros(shape, bool),
        gate_noise=jax.random.normal(keys[0], shape + (networks.num_gate_noise,)),
    )


def _setup(name: str, num_envs: int):
    cfg = common.load_config(name)  # a name may carry overrides, as in train_throughput
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, num_envs=num_envs))
    networks = train_step.make_networks(cfg)
    agent = ppo.init_agent(networks, jax.random.key(0), cfg.ppo)
    batch = synthetic_batch(networks, num_envs, cfg.unroll_length, jax.random.key(1))
    return cfg, networks, agent, batch


def _head(name: str, cfg) -> dict:
    return {**common.train_fields(name, cfg), "samples": cfg.env.num_envs * cfg.unroll_length}


def _first_minibatch(cfg, networks, agent, batch):
    """(minibatch, its size, the full priv-reg weight, a one-minibatch step fn(state, key) ->
    (state, metrics)): what the parts and the FLOP count run."""
    data, _ = ppo._flatten_batch(networks, agent.params, batch, cfg.ppo)
    size = data.obs.shape[0] // cfg.ppo.num_minibatches
    mb = jax.tree.map(lambda x: x[:size], data)
    priv_reg = jnp.asarray(cfg.ppo.priv_reg_coef, jnp.float32)

    def step(state, key):
        return ppo._minibatch_step(networks, cfg.ppo, priv_reg, state, (mb, key))

    return mb, size, priv_reg, step


def time_update(name: str, num_envs: int, precision: str, repeats: int) -> dict:
    cfg, networks, agent, batch = _setup(name, num_envs)

    def upd(agent, key, batch):
        agent, metrics = ppo.update(networks, agent, batch, key, cfg.ppo)
        return agent, jax.random.fold_in(key, 1), batch, metrics

    value = None if precision == "default" else precision
    with jax.default_matmul_precision(value):  # read when the first call traces
        compile_s, per_call, retraced, out = common.time_jitted(
            jax.jit(upd), agent, jax.random.key(2), batch, repeats=repeats
        )
    steps = cfg.ppo.num_epochs * cfg.ppo.num_minibatches
    return common.row(
        "ppo_update",
        **_head(name, cfg),
        precision=precision,
        update_s=round(per_call, 5),
        minibatch_step_ms=round(1e3 * per_call / steps, 3),
        sample_epochs_per_s=round(cfg.ppo.num_epochs * num_envs * cfg.unroll_length / per_call),
        compile_s=round(compile_s, 2),
        retraced=retraced,
        finite=bool(jnp.isfinite(out[3]["surrogate"])),
        peak_mem_gb=common.peak_memory_gb(),
    )


def _pieces(cfg, networks, agent, mb, priv_reg, step) -> list:
    """(name, fn(params, key) -> params) for each piece of a minibatch step on one minibatch."""

    def nudge(p, grads):  # a tiny step along the gradients keeps them live, as an update does
        return {**p, **jax.tree.map(lambda x, g: x - 1e-9 * g, {k: p[k] for k in grads}, grads)}

    def actor_critic(p, key):
        def loss(trainable):
            return losses.ppo_loss(networks, {**p, **trainable}, mb, key, cfg.ppo, priv_reg)[0]

        return nudge(p, jax.grad(loss)({"actor": p["actor"], "critic": p["critic"]}))

    def actor(p, key):  # the policy's log-prob alone: the actor's share of actor_critic
        def loss(a):
            out = networks.policy({**p, "actor": a}, mb.obs, mb.gate_noise)
            return jnp.mean(out.log_prob(mb.action))

        return nudge(p, {"actor": jax.grad(loss)(p["actor"])})

    def critic(p, key):  # the value loss alone: the critic's share
        def loss(c):
            return jnp.mean((networks.value({**p, "critic": c}, mb.obs) - mb.target) ** 2)

        return nudge(p, {"critic": jax.grad(loss)(p["critic"])})

    def estimator(p, key):
        g = jax.grad(losses.estimator_loss)(p["estimator"], networks, p, mb.obs)
        return nudge(p, {"estimator": g})

    def history_forward(p, key):
        z = networks.history_latent(p, mb.obs)
        return {
            **p,
            # The mean keeps every sample live (a single element would let XLA slice the rest).
            "history_encoder": jax.tree.map(lambda x: x + 1e-9 * jnp.mean(z), p["history_encoder"]),
        }

    def minibatch_step(p, key):
        return step(agent.replace(params=p), key)[0].params

    return [
        ("actor_critic_grad", actor_critic),
        ("actor_logprob_grad", actor),
        ("critic_value_grad", critic),
        ("estimator_grad", estimator),
        ("history_forward", history_forward),
        ("minibatch_step", minibatch_step),
    ]


def time_parts(name: str, num_envs: int, repeats: int) -> list[dict]:
    """Each piece of a minibatch step, repeated epochs x minibatches times on one minibatch."""
    cfg, networks, agent, batch = _setup(name, num_envs)
    mb, size, priv_reg, step = _first_minibatch(cfg, networks, agent, batch)
    steps = cfg.ppo.num_epochs * cfg.ppo.num_minibatches
    params = agent.params
    rows = []
    pieces = _pieces(cfg, networks, agent, mb, priv_reg, step)
    for part, fn in pieces:

        def run(p, key, fn=fn):
            def body(p, k):
                return fn(p, k), None

            p, _ = jax.lax.scan(body, p, jax.random.split(key, steps))
            return p, jax.random.fold_in(key, 1)

        _, per_call, retraced, _ = common.time_jitted(
            jax.jit(run), params, jax.random.key(3), repeats=repeats
        )
        rows.append(
            common.row(
                "ppo_update_part",
                **_head(name, cfg),
                part=part,
                minibatch=size,
                repeats_per_update=steps,
                part_s_per_update=round(per_call, 5),
                part_ms=round(1e3 * per_call / steps, 3),
                retraced=retraced,
            )
        )
    return rows


def _cost(fn, *args) -> tuple[float | None, float | None]:
    """XLA's (FLOPs, bytes accessed) of the compiled fn on this backend (its fusions)."""
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost  # a list on older jax
    cost = cost or {}
    flops, nbytes = cost.get("flops"), cost.get("bytes accessed")
    return (None if flops is None else float(flops)), (None if nbytes is None else float(nbytes))


def count_flops(name: str, num_envs: int, parts: bool) -> list[dict]:
    """XLA's FLOP count and bytes accessed of one minibatch step (DAgger off), compiled, not
    run; the update's are those times epochs x minibatches (XLA counts a loop body once, so the
    scanned update itself would be undercounted), plus the GAE and the shuffles, which are
    small. With ``parts``, the same counts for each piece of the step as well."""
    cfg, networks, agent, batch = _setup(name, num_envs)
    mb, size, priv_reg, step = _first_minibatch(cfg, networks, agent, batch)
    steps = cfg.ppo.num_epochs * cfg.ppo.num_minibatches
    key = jax.random.key(0)

    def cost_row(row_name, flops, nbytes, **extra):
        return common.row(
            row_name,
            **_head(name, cfg),
            **extra,
            minibatch=size,
            minibatch_step_gflop=None if flops is None else round(flops / 1e9, 2),
            update_tflop=None if flops is None else round(flops * steps / 1e12, 3),
            mflop_per_sample=None if flops is None else round(flops / size / 1e6, 3),
            # Memory traffic as XLA counts it for this backend's fusions (operands and results
            # of each fused kernel): at the GPU's bandwidth it bounds the time from below.
            minibatch_step_gb_accessed=None if nbytes is None else round(nbytes / 1e9, 3),
            update_gb_accessed=None if nbytes is None else round(nbytes * steps / 1e9, 1),
            flop_per_byte=None if not (flops and nbytes) else round(flops / nbytes, 1),
        )

    rows = [cost_row("ppo_update_flops", *_cost(step, agent, key))]
    for part, fn in _pieces(cfg, networks, agent, mb, priv_reg, step) if parts else []:
        rows.append(cost_row("ppo_update_part_flops", *_cost(fn, agent.params, key), part=part))
    return rows


def trace(name: str, num_envs: int, log_dir: str) -> None:
    cfg, networks, agent, batch = _setup(name, num_envs)
    upd = jax.jit(lambda a, k, b: ppo.update(networks, a, b, k, cfg.ppo))
    agent, _ = jax.block_until_ready(upd(agent, jax.random.key(2), batch))
    with jax.profiler.trace(log_dir, create_perfetto_trace=True):
        for i in range(2):
            agent, _ = jax.block_until_ready(upd(agent, jax.random.key(3 + i), batch))
    # The optimized HLO names the fusions that the trace's kernels come from.
    hlo = upd.lower(agent, jax.random.key(5), batch).compile().as_text()
    Path(log_dir, "update_hlo.txt").write_text(hlo)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--configs", nargs="+", default=["baseline_modified", "moe_dense"])
    p.add_argument("--envs", type=int, nargs="+", default=[8192])
    p.add_argument("--precisions", nargs="+", default=["default", "F32_F32_F32", "BF16_BF16_F32"])
    p.add_argument("--parts", action="store_true", help="also time the pieces of a minibatch step")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument(
        "--flops-only", action="store_true", help="only XLA's FLOP count per config (no timing)"
    )
    p.add_argument("--no-flops", action="store_true", help="skip the FLOP count (A/B runs)")
    p.add_argument("--trace", default=None, help="write a Perfetto trace of the first config here")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    if args.trace:  # first: a time limit should cut the rows, not the trace
        try:
            trace(args.configs[0], args.envs[0], args.trace)
        except Exception as e:  # a profiler failure must not cost the rows
            print(f"trace failed: {type(e).__name__}: {e}", file=sys.stderr)
    for n in args.envs:
        for name in args.configs:
            if not args.no_flops:
                for r in count_flops(name, n, parts=args.parts or args.flops_only):
                    common.emit(r, args.out)
            if args.flops_only:
                continue
            for precision in args.precisions:
                try:
                    r = time_update(name, n, precision, args.repeats)
                except Exception as e:  # e.g. TF32_TF32_F32 on a CPU
                    r = common.row(
                        "ppo_update",
                        config=name,
                        num_envs=n,
                        precision=precision,
                        error=f"{type(e).__name__}: {str(e)[:300]}",
                    )
                common.emit(r, args.out)
            if args.parts:
                for r in time_parts(name, n, args.repeats):
                    common.emit(r, args.out)


if __name__ == "__main__":
    main()
