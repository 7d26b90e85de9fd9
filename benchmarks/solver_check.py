"""How far the Newton solver budget moves the A1's physics: iterations 1 and 2 against 8.

The robot starts at each env's reset pose on a small grid, then follows one fixed, smooth
action sequence (a trot-like sine on every joint) for `--seconds`; nothing random after the
reset, so every solver budget sees the same commands. Prints one JSON line per budget: the base
position's largest distance from the 8-iteration run, the deepest contact penetration, and the
mean base height. Physics, not speed: env_throughput's iter2 variant times 2 iterations against
the default's 1.

  python benchmarks/solver_check.py --envs 16 --seconds 1.5 \
      --out benchmarks/results/solver_check.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks import common  # noqa: E402
from envs import env_config, mjx_internal, parkour_env, terrain, wrappers  # noqa: E402

BUDGETS = ((8, 10), (2, 6), (1, 5))  # (iterations, ls_iterations); the first is the reference


def run(num_envs: int, steps: int, iterations: int, ls_iterations: int, grid=None):
    cfg = env_config.EnvConfig(
        num_envs=num_envs, terrain=terrain.TerrainConfig(num_rows=2, num_cols=5, seed=3)
    )
    robot = dataclasses.replace(
        cfg.robot, solver_iterations=iterations, ls_iterations=ls_iterations
    )
    env = parkour_env.ParkourEnv(dataclasses.replace(cfg, robot=robot), grid=grid)
    state = wrappers.reset(env, jax.random.key(0), num_envs, randomize_episode_step=False)
    phase = jnp.asarray([0.0, 0.0, 0.0, np.pi, np.pi, np.pi] * 2)  # diagonal legs in phase

    def one(s):
        model = env.model_for(s)

        def control(d, t):
            action = 0.5 * jnp.sin(2 * np.pi * 2.0 * t * env.cfg.ctrl_dt + phase)
            target = env.default_pose + env.cfg.action_scale * action
            d = env.physics(model, d, target, env.cfg.kp, env.cfg.kd)[0]
            dist = mjx_internal.contacts(d).dist
            depth = jnp.min(jnp.where(dist < 0, dist, 0.0))
            return d, (d.qpos[:3], depth)

        return jax.lax.scan(control, s.data, jnp.arange(steps))[1]

    base, depth = jax.jit(jax.vmap(one))(state)
    return env.grid, np.asarray(base), np.asarray(depth)  # [B, T, 3], [B, T]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--seconds", type=float, default=1.5)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    steps = int(round(args.seconds / env_config.EnvConfig().ctrl_dt))
    grid, ref = None, None
    for iterations, ls in BUDGETS:
        grid, base, depth = run(args.envs, steps, iterations, ls, grid)
        ref = base if ref is None else ref
        gap = np.linalg.norm(base - ref, axis=-1)  # [B, T]
        common.emit(
            common.row(
                "solver_check",
                solver_iterations=iterations,
                ls_iterations=ls,
                num_envs=args.envs,
                seconds=args.seconds,
                reference="solver_iterations=8, ls_iterations=10",
                base_gap_max_m=round(float(gap.max()), 5),
                base_gap_mean_end_m=round(float(gap[:, -1].mean()), 5),
                deepest_penetration_m=round(float(-depth.min()), 5),
                mean_penetration_m=round(float(-depth.mean()), 5),
                mean_base_z_m=round(float(base[..., 2].mean()), 4),
                finite=bool(np.isfinite(base).all()),
            ),
            args.out,
        )


if __name__ == "__main__":
    main()
