"""The scanned trainer: `python -m mjx_parkour.train config=moe_dense.py [key=value ...]`.

One iteration = a rollout of `unroll_length` steps in every env + one PPO update; both sit in
`train_step`, a module-level pure function, and `iterations_per_chunk` of them run in one
jitted `lax.scan` per host call (`make_train_chunk`). The host loop only logs and checkpoints.
With several local devices the env axis is sharded over them (the same code runs on one).

  python -m mjx_parkour.train config=smoke                  # CPU, minutes
  python -m mjx_parkour.train config=moe_dense env.num_envs=4096 seed=2
  python -m mjx_parkour.train resume=runs/moe_dense-20261213-120000 num_iterations=8000
"""

from __future__ import annotations

import contextlib
import functools
import logging
import signal
import sys
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import NamedSharding, PartitionSpec

from agents import network_config, ppo
from agents import networks as networks_lib
from envs import observation, parkour_env, wrappers
from mjx_parkour import checkpoint, configlib, metrics, rollout
from mjx_parkour.config import TrainConfig, load

log = logging.getLogger("mjx_parkour.train")


@contextlib.contextmanager
def _graceful_sigint():
    """Turns the first SIGINT into a request to stop after the running chunk.

    A chunk donates its carry: an interrupt inside it would lose the last finished iteration.
    So the first Ctrl-C (or a scheduler's SIGINT) only sets the flag this yields; the loop
    saves and stops once the chunk is back. A second one interrupts at once.
    """
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum, frame):
        if stop.is_set():
            signal.signal(signal.SIGINT, signal.default_int_handler)
            raise KeyboardInterrupt
        stop.set()
        print("stopping after this chunk (Ctrl-C again to stop now)", file=sys.stderr)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


@struct.dataclass
class Carry:
    """Everything a run needs to continue exactly: the checkpointed pytree."""

    agent: ppo.AgentState
    env_state: parkour_env.EnvState
    key: jax.Array
    iteration: jax.Array  # [] int32, completed iterations


def make_networks(cfg: TrainConfig) -> networks_lib.Networks:
    layout = network_config.ObsLayout(
        n_proprio=observation.N_PROPRIO,
        n_scan=observation.N_SCAN,
        n_priv_explicit=observation.N_PRIV_EXPLICIT,
        n_priv_latent=observation.N_PRIV_LATENT,
        history_len=observation.HISTORY_LEN,
    )
    return networks_lib.make_networks(cfg.network, layout, action_size=12)


def init_carry(
    env: parkour_env.ParkourEnv, networks: networks_lib.Networks, cfg: TrainConfig
) -> Carry:
    key = jax.random.key(cfg.seed)
    key, key_agent, key_env = jax.random.split(key, 3)
    agent = ppo.init_agent(networks, key_agent, cfg.ppo)
    env_state = jax.jit(lambda k: wrappers.reset(env, k, cfg.env.num_envs))(key_env)
    return Carry(agent=agent, env_state=env_state, key=key, iteration=jnp.zeros((), jnp.int32))


def train_step(
    env: parkour_env.ParkourEnv, networks: networks_lib.Networks, cfg: TrainConfig, carry: Carry
) -> tuple[Carry, dict[str, jax.Array]]:
    """One iteration: DR switch, rollout, PPO update. Pure; jit it with the first three static."""
    key, key_unroll, key_update = jax.random.split(carry.key, 3)
    dr_on = carry.iteration >= cfg.dr_start_iteration
    env_state = wrappers.set_domain_randomization(carry.env_state, dr_on)
    env_state, batch, roll_metrics = rollout.unroll(
        env, networks, carry.agent.params, env_state, key_unroll, cfg.unroll_length
    )
    agent, update_metrics = ppo.update(networks, carry.agent, batch, key_update, cfg.ppo)
    step_metrics = {
        **roll_metrics,
        **{f"loss/{k}" if "/" not in k else k: v for k, v in update_metrics.items()},
        "env/terrain_level": wrappers.terrain_level(env_state),
        "env/dr_on": dr_on.astype(jnp.float32),
    }
    new = Carry(agent=agent, env_state=env_state, key=key, iteration=carry.iteration + 1)
    return new, step_metrics


def carry_sharding(carry: Carry, mesh: jax.sharding.Mesh):
    """Env-state leaves are split over the mesh's 'envs' axis; everything else is replicated."""
    replicated = NamedSharding(mesh, PartitionSpec())
    envs = NamedSharding(mesh, PartitionSpec("envs"))
    return Carry(
        agent=jax.tree.map(lambda _: replicated, carry.agent),
        env_state=jax.tree.map(lambda _: envs, carry.env_state),
        key=replicated,
        iteration=replicated,
    )


def make_train_chunk(env, networks, cfg: TrainConfig, sharding=None):
    """jit of a lax.scan of `iterations_per_chunk` train steps; the carry is donated."""
    step = functools.partial(train_step, env, networks, cfg)

    def chunk(carry: Carry):
        return jax.lax.scan(lambda c, _: step(c), carry, None, length=cfg.iterations_per_chunk)

    if sharding is None:
        return jax.jit(chunk, donate_argnums=0)
    return jax.jit(chunk, donate_argnums=0, out_shardings=(sharding, None))


def summarize(chunk_metrics: dict[str, jax.Array]) -> dict[str, float]:
    """Host-side means over a chunk; episode statistics are averaged over finished episodes."""
    m = {k: np.asarray(v) for k, v in jax.device_get(chunk_metrics).items()}
    count = float(m.pop("episode/count").sum())
    ret, length = float(m.pop("episode/return_sum").sum()), float(m.pop("episode/length_sum").sum())
    out = {k: float(v.mean()) for k, v in m.items()}
    out["env/nan_resets"] = float(m["env/nan_resets"].sum())
    out["env/terrain_level"] = float(m["env/terrain_level"][-1])
    out["episode/count"] = count
    if count > 0:
        out[metrics.REWARD_KEY] = ret / count
        out[metrics.EPISODE_LENGTH_KEY] = length / count
    return out


def _mesh() -> jax.sharding.Mesh | None:
    n = jax.device_count()
    # Auto axes: XLA propagates the env-axis sharding through the vmapped env and the update.
    auto = (jax.sharding.AxisType.Auto,)
    return None if n == 1 else jax.make_mesh((n,), ("envs",), axis_types=auto)


def train(
    cfg: TrainConfig,
    run_dir: str | Path,
    resume: bool = False,
    sinks: metrics.MetricsSink | None = None,
) -> Carry:
    """Trains (or continues) the run in run_dir; returns the final carry."""
    run_dir = Path(run_dir)
    existing = None if resume else checkpoint.latest_step(run_dir)
    if existing is not None:
        raise ValueError(
            f"run_dir {str(run_dir)!r} already holds checkpoints (latest iteration {existing}): "
            f"continue it with resume={run_dir}, or give another run_dir"
        )
    mesh = _mesh()
    if mesh is not None and cfg.env.num_envs % mesh.size:
        raise ValueError(f"env.num_envs ({cfg.env.num_envs}) must divide over {mesh.size} devices")
    env = parkour_env.ParkourEnv(cfg.env)
    networks = make_networks(cfg)
    carry = init_carry(env, networks, cfg)
    if resume:
        try:
            step, carry = checkpoint.restore(run_dir, carry)
        except ValueError as e:
            if "_impl.contact" not in str(e):
                raise
            raise ValueError(
                f"{e}. The env's contact slots differ from the run's: it was saved under another "
                f"env.robot.max_contacts than {cfg.env.robot.max_contacts} (runs saved before "
                "that key existed kept all 32 slots: add env.robot.max_contacts=0)"
            ) from e
        log.info("resumed %s at iteration %d", run_dir, step)
    sharding = None if mesh is None else carry_sharding(carry, mesh)
    # Commit every leaf to its device(s): a restored carry is committed and a fresh one is not,
    # and jit would compile once more when the chunk's (committed) output comes back.
    carry = jax.device_put(carry, jax.devices()[0] if sharding is None else sharding)
    chunk_fn = make_train_chunk(env, networks, cfg, sharding)
    total_steps = cfg.num_iterations * cfg.batch_size
    saved = int(carry.iteration)  # the restored checkpoint, if any, is already on disk
    sinks = sinks or metrics.MultiSink(
        metrics.ConsoleSink(total_env_steps=total_steps),
        metrics.JsonlSink(run_dir / "metrics.jsonl", keep_until=saved * cfg.batch_size),
        metrics.TensorBoardSink(run_dir / "tb"),
    )
    ckpt = checkpoint.Checkpointer(run_dir, keep=cfg.keep_checkpoints)
    config_dict = configlib.to_dict(cfg)
    try:
        with _graceful_sigint() as stop:
            iteration = saved
            if iteration == 0:
                configlib.save_json(cfg, run_dir / "config.json")
            while iteration < cfg.num_iterations:
                t0 = time.perf_counter()
                carry, chunk_metrics = chunk_fn(carry)
                summary = summarize(chunk_metrics)
                iteration = int(carry.iteration)
                seconds = time.perf_counter() - t0
                summary.update(
                    {
                        metrics.ITERATION_KEY: iteration,
                        "perf/env_steps_per_s": cfg.iterations_per_chunk * cfg.batch_size / seconds,
                        "perf/chunk_s": seconds,
                    }
                )
                sinks.write(iteration * cfg.batch_size, summary)
                if iteration % cfg.checkpoint_every == 0 or iteration >= cfg.num_iterations:
                    ckpt.save(iteration, carry, config_dict)
                    saved = iteration
                if stop.is_set() and iteration < cfg.num_iterations:
                    raise KeyboardInterrupt
    except KeyboardInterrupt:
        # Keep the last finished chunk, off the checkpoint schedule too.
        try:
            iteration = int(carry.iteration)
        except RuntimeError:  # a second Ctrl-C inside the call that donated the carry
            iteration = saved
        if iteration > saved:
            log.info("interrupted: saving iteration %d", iteration)
            ckpt.save(iteration, carry, config_dict)
        raise
    finally:
        ckpt.close()
        sinks.close()
    return carry


def setup_cli_logging() -> None:
    """Our own progress lines on the terminal, and only other libraries' warnings: the root logger
    at WARNING (at INFO, orbax printed 96 lines around the smoke run's two checkpoints),
    ``mjx_parkour`` at INFO.
    force: importing orbax installs a root handler, which would make basicConfig a no-op."""
    logging.basicConfig(level=logging.WARNING, format="%(message)s", force=True)
    logging.getLogger("mjx_parkour").setLevel(logging.INFO)


def main(argv: list[str] | None = None) -> int:
    setup_cli_logging()
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    try:
        cfg, extra = load(argv)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if "resume" in extra:
        run_dir, resume = Path(extra["resume"]), True
        if not run_dir.is_dir():
            print(f"error: resume directory {str(run_dir)!r} does not exist", file=sys.stderr)
            return 2
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        run_dir = Path(extra.get("run_dir") or Path(cfg.runs_dir) / f"{cfg.name}-{stamp}")
        resume = False
    log.info("run directory: %s (%d devices: %s)", run_dir, jax.device_count(), jax.devices()[0])
    try:
        train(cfg, run_dir, resume=resume)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted; continue with resume={run_dir}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
