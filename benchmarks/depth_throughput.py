"""Depth frames per second (envs.depth) and the distillation iteration's env steps per second.

Depth rows: `--envs` robots spread over the training grid (10 x 40 tiles by default), 0.3 m over
the terrain, random heading and tilt, each camera at its own pitch; the jitted batch of processed
frames is compiled, warmed up twice and timed (`--repeats` calls), once per `--unroll` (DDA steps
per compiled loop iteration). Distill rows: one jitted iteration of mjx_parkour.distill (120 env
steps, 24 frames, one Adam step) of a freshly initialised teacher of each `--distill-configs`
at `--distill-envs`; `--phase1` adds the same config's phase-1 training chunk at the same size
(benchmarks/train_throughput.py), so the two compare within one call.

  python benchmarks/depth_throughput.py --envs 1024 8192 --unroll 1 4 \
      --distill-configs baseline_modified moe_dense --distill-envs 1024 --phase1 \
      --out benchmarks/results/depth_throughput.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks import common, train_throughput  # noqa: E402
from envs import depth, heightmap, parkour_env, terrain  # noqa: E402
from mjx_parkour.distill import depth_student, distill  # noqa: E402


def _poses(grid: terrain.TerrainGrid, hm: heightmap.HeightMap, num_envs: int, key: jax.Array):
    """qpos [B, 7] over the grid's tiles, 0.3 m above the terrain, random yaw and tilt."""
    key_xy, key_rot = jax.random.split(key)
    cfg = grid.cfg
    hi = np.array([cfg.num_rows * cfg.tile_length_m, cfg.num_cols * cfg.tile_width_m])
    xy = jax.random.uniform(key_xy, (num_envs, 2)) * hi
    z = heightmap.height_at(hm, xy) + 0.3
    roll, pitch, yaw = (
        jax.random.uniform(k, (num_envs,), minval=-s, maxval=s)
        for k, s in zip(jax.random.split(key_rot, 3), (0.1, 0.1, math.pi), strict=True)
    )
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (roll, pitch, yaw) for f in (jnp.cos, jnp.sin))
    quat = jnp.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        -1,
    )
    return jnp.concatenate([xy, z[:, None], quat], -1)


def depth_frames(num_envs: int, unroll: int, rows: int, cols: int, repeats: int) -> dict:
    grid = terrain.build_grid(terrain.TerrainConfig(num_rows=rows, num_cols=cols))
    hm = terrain.to_heightmap(grid)
    cfg = depth.DepthConfig(march_unroll=unroll)
    key_pose, key_pitch = jax.random.split(jax.random.key(0))
    qpos = _poses(grid, hm, num_envs, key_pose)
    pitch = depth.sample_pitch(key_pitch, (num_envs,), cfg)
    fn = jax.jit(lambda q, p: (q, p, depth.frames(hm, q, p, cfg)))
    compile_s, per_call, retraced, out = common.time_jitted(fn, qpos, pitch, repeats=repeats)
    frames = np.asarray(out[2])
    rays = cfg.cropped_px[0] * cfg.cropped_px[1]
    norm = float(np.linalg.norm(depth.pixel_directions(cfg), axis=-1).max())
    return common.row(
        "depth_frames",
        num_envs=num_envs,
        unroll=unroll,
        grid=[rows, cols],
        frames_per_s=round(num_envs / per_call),
        rays_per_s=round(num_envs * rays / per_call),
        frame_batch_s=round(per_call, 5),
        march_steps=depth.march_steps(hm, norm, cfg.far_m),
        compile_s=round(compile_s, 2),
        retraced=retraced,
        peak_mem_gb=common.peak_memory_gb(),
        terrain_pixels=float(np.mean(frames < 0.5 - 1e-6)),  # pixels nearer than the far plane
    )


def distill_iteration(name: str, num_envs: int, rows: int, cols: int) -> dict:
    """One scanned distillation iteration from a fresh teacher of config `name`."""
    teacher_cfg = common.load_config(name)
    env_cfg = dataclasses.replace(
        teacher_cfg.env,
        num_envs=num_envs,
        terrain=dataclasses.replace(teacher_cfg.env.terrain, num_rows=rows, num_cols=cols),
    )
    cfg = depth_student.DistillConfig(
        env=env_cfg, num_iterations=1, iterations_per_chunk=1, checkpoint_every=1
    )
    env = parkour_env.ParkourEnv(cfg.env)
    student = depth_student.make_student(teacher_cfg, cfg)
    teacher = student.networks.init(jax.random.key(0))
    carry = distill.init_carry(env, student, teacher, cfg)
    chunk = distill.make_distill_chunk(env, student, cfg)
    compile_s, per_call, retraced, out = common.time_jitted(chunk, carry)
    losses = {k: float(jnp.mean(v)) for k, v in out[1].means.items() if k.startswith("loss/")}
    return common.row(
        "a1_parkour_distill",
        config=name,
        actor=teacher_cfg.network.actor,
        num_envs=num_envs,
        steps_per_iteration=cfg.steps_per_iteration,
        frames_per_iteration=cfg.frames_per_iteration,
        unroll=cfg.depth.march_unroll,
        env_steps_per_s=round(cfg.batch_size / per_call),
        iteration_s=round(per_call, 4),
        compile_s=round(compile_s, 2),
        retraced=retraced,
        peak_mem_gb=common.peak_memory_gb(),
        finite_losses=all(v == v for v in losses.values()),
        action_loss=losses.get("loss/action"),
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", type=int, nargs="*", default=[1024, 8192])
    p.add_argument("--unroll", type=int, nargs="+", default=[1])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--distill-configs", nargs="*", default=[])
    p.add_argument("--distill-envs", type=int, nargs="*", default=[1024])
    p.add_argument("--phase1", action="store_true", help="also time phase 1's training chunk")
    p.add_argument("--rows", type=int, default=10)
    p.add_argument("--cols", type=int, default=40)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    for n in args.envs:
        for unroll in args.unroll:
            common.emit(depth_frames(n, unroll, args.rows, args.cols, args.repeats), args.out)
    for n in args.distill_envs:
        for name in args.distill_configs:
            common.emit(distill_iteration(name, n, args.rows, args.cols), args.out)
            if args.phase1:
                row, _ = train_throughput.parkour_train(name, n, 2, args.rows, args.cols)
                common.emit(row, args.out)


if __name__ == "__main__":
    main()
