"""End-to-end training throughput: env steps/s of rollout + PPO update, compile excluded.

For each (config, num_envs): the jitted training chunk of `--iterations` scanned iterations is
compiled (first call), warmed up twice, and the next call is timed. In the same process, the raw
env throughput (`env_throughput.parkour`) and optionally Brax PPO on Playground's
Go1JoystickRoughTerrain (impl="jax") give the ratios. --split adds, per row, the rollout and the
PPO update timed apart (where an iteration's time goes).

  python benchmarks/train_throughput.py --configs baseline_modified moe_dense --envs 2048 8192 \
      --raw --brax --out benchmarks/results/train_throughput.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from agents import ppo  # noqa: E402
from benchmarks import common, env_throughput  # noqa: E402
from envs import parkour_env  # noqa: E402
from mjx_parkour.train import rollout, train_step  # noqa: E402


def _config(name: str, num_envs: int, iterations: int, rows: int, cols: int):
    """`name` is a config, optionally followed by ':key=value,key=value' overrides."""
    cfg = common.load_config(name)
    return dataclasses.replace(
        cfg,
        env=dataclasses.replace(
            cfg.env,
            num_envs=num_envs,
            terrain=dataclasses.replace(cfg.env.terrain, num_rows=rows, num_cols=cols),
        ),
        iterations_per_chunk=iterations,
        num_iterations=iterations,
        checkpoint_every=iterations,
    )


def _setup(name: str, num_envs: int, iterations: int, rows: int, cols: int, env=None):
    """(cfg, env, networks, carry) of a config at a size; `env` reuses one already built."""
    cfg = _config(name, num_envs, iterations, rows, cols)
    env = env or parkour_env.ParkourEnv(cfg.env)
    networks = train_step.make_networks(cfg)
    carry = jax.device_put(train_step.init_carry(env, networks, cfg), jax.devices()[0])
    return cfg, env, networks, carry


def parkour_train(name: str, num_envs: int, iterations: int, rows: int, cols: int):
    """(row, env): the fused training chunk's throughput, and the env it built."""
    cfg, env, networks, carry = _setup(name, num_envs, iterations, rows, cols)
    chunk = train_step.make_train_chunk(env, networks, cfg)
    compile_s, per_call, retraced, out = common.time_jitted(chunk, carry)
    losses = {k: float(jnp.mean(v)) for k, v in out[1].means.items() if k.startswith("loss/")}
    sps = iterations * cfg.batch_size / per_call
    row = common.row(
        "a1_parkour_train",
        **common.train_fields(name, cfg),
        iterations=iterations,
        env_steps_per_s=round(sps),
        iteration_s=round(per_call / iterations, 4),
        compile_s=round(compile_s, 2),
        retraced=retraced,
        peak_mem_gb=common.peak_memory_gb(),
        finite_losses=all(v == v for v in losses.values()),
    )
    return row, env


def parkour_train_split(name: str, num_envs: int, rows: int, cols: int, env=None) -> dict:
    """The two halves of one training iteration, each jitted and timed alone: the rollout
    (policy sampling, values and env steps of `unroll_length` steps) and the PPO update on
    that rollout's batch. Their sum less iteration_s is what fusing them under one jit saves."""
    cfg, env, networks, carry = _setup(name, num_envs, 1, rows, cols, env)

    def roll(state, key, params):
        state, batch, _ = rollout.unroll(
            env,
            networks,
            params,
            state,
            key,
            cfg.unroll_length,
            estimates=cfg.ppo.rollout_estimates,
        )
        return state, jax.random.fold_in(key, 1), params, batch

    def upd(agent, key, batch):
        agent, metrics = ppo.update(networks, agent, batch, key, cfg.ppo)
        return agent, jax.random.fold_in(key, 1), batch, metrics

    roll_jit = jax.jit(roll, donate_argnums=0)
    roll_compile, roll_s, roll_retraced, out = common.time_jitted(
        roll_jit, carry.env_state, carry.key, carry.agent.params
    )
    batch = out[3]
    upd_compile, upd_s, upd_retraced, _ = common.time_jitted(
        jax.jit(upd), carry.agent, jax.random.key(1), batch
    )
    return common.row(
        "a1_parkour_train_split",
        **common.train_fields(name, cfg),
        rollout_s=round(roll_s, 4),
        update_s=round(upd_s, 4),
        rollout_compile_s=round(roll_compile, 2),
        update_compile_s=round(upd_compile, 2),
        retraced=roll_retraced or upd_retraced,
    )


def _shim_device_put_replicated() -> None:
    """Brax 0.14.2 calls jax.device_put_replicated, which jax 0.11 removed."""
    if hasattr(jax, "device_put_replicated"):
        return

    def device_put_replicated(x, devices):
        n = len(devices)
        return jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * n), x)

    jax.device_put_replicated = device_put_replicated


def _wall_sps(marks: list[tuple[int, float]]) -> list[int]:
    """Env steps per second between consecutive progress calls, from the wall clock."""
    pairs = zip(marks[:-1], marks[1:], strict=True)
    return [round((s1 - s0) / (t1 - t0)) for (s0, t0), (s1, t1) in pairs]


def brax_ppo_go1(num_envs: int, impl: str = "jax") -> dict:
    """Brax PPO on Playground's Go1 rough under ``impl`` (env_throughput.GO1_IMPLS), timed by
    the wall clock between its progress calls."""
    _shim_device_put_replicated()
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train
    from mujoco_playground import wrapper
    from mujoco_playground.config import locomotion_params

    name = "Go1JoystickRoughTerrain"
    env = env_throughput.load_go1(impl)
    params = locomotion_params.brax_ppo_config(name, env_throughput.playground_impl(impl))
    params = params.to_dict()
    net = dict(params.pop("network_factory"))
    params.pop("num_timesteps", None)
    params.pop("num_evals", None)
    # Keep Playground's sequences per update (batch_size x num_minibatches = num_envs).
    params["batch_size"] = num_envs // params["num_minibatches"]
    params["num_envs"] = num_envs
    per_step = params["batch_size"] * params["num_minibatches"] * params["unroll_length"]
    sps, marks = [], []  # Brax's own sps; (env steps, wall clock) at each progress call

    def progress(step, metrics):
        marks.append((int(step), time.perf_counter()))
        if "training/sps" in metrics:
            sps.append(float(metrics["training/sps"]))
        # a cut call's log then shows how far Brax got, and how long its compile took
        print(
            f"brax impl={impl}: {int(step):,} env steps at {marks[-1][1] - t0:.0f} s",
            file=sys.stderr,
        )

    t0 = time.perf_counter()
    print(f"brax impl={impl}: training {num_envs:,} envs", file=sys.stderr)
    ppo_train.train(
        environment=env,
        num_timesteps=per_step * 10 * 3,
        num_evals=4,
        run_evals=False,
        wrap_env_fn=wrapper.wrap_for_brax_training,
        network_factory=lambda *a, **k: ppo_networks.make_ppo_networks(*a, **k, **net),
        progress_fn=progress,
        **params,
    )
    wall = _wall_sps(marks)
    return common.row(
        "brax_ppo_go1_rough",
        num_envs=num_envs,
        impl=env_throughput.go1_engine(impl),
        # Timed from outside Brax: env steps between consecutive progress calls over the wall
        # clock between them (the last interval; progress comes after each eval period, and
        # the compile is in the first period, before any interval). Brax 0.14.2's own
        # training/sps divides the steps of all num_resets_per_eval sub-epochs of a period by
        # the time of one of them, so with Playground's 10 for Go1 rough it reads 10x high.
        env_steps_per_s=wall[-1] if wall else None,
        wall_sps_per_epoch=wall,
        brax_sps_per_epoch=[round(s) for s in sps],
        num_resets_per_eval=params.get("num_resets_per_eval", 0),
        wall_s=round(time.perf_counter() - t0, 1),
        unroll=params["unroll_length"],
        minibatches=params["num_minibatches"],
        epochs=params["num_updates_per_batch"],
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument(
        "--configs",
        nargs="*",
        default=["baseline_modified", "moe_dense"],
        help="config names, each optionally with overrides: "
        "baseline_modified:network.matmul_precision=BF16_BF16_F32 (none: only --raw, --brax)",
    )
    p.add_argument("--envs", type=int, nargs="+", default=[2048, 8192])
    p.add_argument("--iterations", type=int, default=4)
    p.add_argument("--rows", type=int, default=10)
    p.add_argument("--cols", type=int, default=40)
    p.add_argument("--raw", action="store_true", help="also time the raw env at the same sizes")
    p.add_argument("--brax", action="store_true", help="also run Brax PPO on Playground Go1 rough")
    p.add_argument("--brax-envs", type=int, default=8192)
    p.add_argument(
        "--brax-impl",
        nargs="+",
        default=["jax"],
        choices=env_throughput.GO1_IMPLS,
        help="Go1's engines (warp-quiet: MuJoCo Warp with its overflow warnings off)",
    )
    p.add_argument(
        "--split", action="store_true", help="also time rollout and update apart (per config)"
    )
    p.add_argument("--out", default=None)
    args = p.parse_args()
    # Brax PPO comes after the first size, so that a time limit cuts the least useful rows.
    for i, n in enumerate(args.envs):
        if args.raw:
            common.emit(env_throughput.parkour(n, "default", 24, args.rows, args.cols), args.out)
        for name in args.configs:
            row, env = parkour_train(name, n, args.iterations, args.rows, args.cols)
            common.emit(row, args.out)
            if args.split:  # the same env config: its terrain and model are reused
                common.emit(parkour_train_split(name, n, args.rows, args.cols, env), args.out)
        for impl in args.brax_impl if args.brax and i == 0 else ():
            common.emit(brax_ppo_go1(args.brax_envs, impl), args.out)


if __name__ == "__main__":
    main()
