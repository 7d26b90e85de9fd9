"""Does our robot move under MuJoCo Warp as it does under our env's MJX physics?

MJX runs our box and sphere against heightfield colliders, MuJoCo Warp its own (MuJoCo's
convex-prism tests). Two JSON rows:
- warp_check: from the same spawn poses of the default env (reset), both engines hold the
  default pose by the env's PD control (zero actions) for --steps control steps; the base height
  under each at the last step (mean over envs), the largest difference of any generalized
  coordinate between them, and the share of envs whose base ends within 1 cm.
- warp_probe: the A1 held over the hand-made features of envs.probes (a bar under the knees, a
  block under the belly, a riser, flat ground) for 0.5 s under each engine; how deep the
  deepest thigh or calf point and the deepest trunk point end below the surface (m; under
  1 cm where the engine stops the legs on the bar, as ours does), and the largest sideways (y)
  component of the normals of leg contacts on the bar, which runs uniform along y.
Needs warp-lang (on a CPU, with its CPU compiler; on a GPU, with NVRTC).

  python benchmarks/warp_check.py --envs 8 --steps 100 --out benchmarks/results/warp_check.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks import common, env_throughput  # noqa: E402
from envs import (  # noqa: E402
    a1,
    env_config,
    heightmap,
    mjx_internal,
    parkour_env,
    probes,
    terrain,
    wrappers,
)


def check(num_envs: int, steps: int, rows: int, cols: int) -> dict:
    cfg = env_config.EnvConfig(
        num_envs=num_envs, terrain=terrain.TerrainConfig(num_rows=rows, num_cols=cols)
    )
    env = parkour_env.ParkourEnv(cfg)
    state = jax.jit(lambda k: wrappers.reset(env, k, num_envs))(jax.random.key(0))
    mjx_data = state.data
    warp_data, warp_step = env_throughput.warp_physics(env, mjx_data.qpos)
    mjx_step = jax.jit(jax.vmap(lambda d, a: env_throughput.physics_step(env, d, a)))
    warp_step = jax.jit(warp_step)
    hold = jnp.zeros((num_envs, 12))
    for _ in range(steps):
        mjx_data, warp_data = mjx_step(mjx_data, hold), warp_step(warp_data, hold)
    z_mjx, z_warp = np.asarray(mjx_data.qpos[:, 2]), np.asarray(warp_data.qpos[:, 2])
    return common.row(
        "warp_check",
        num_envs=num_envs,
        terrain=[rows, cols],
        steps=steps,
        seconds=round(steps * cfg.decimation * env.mj_model.opt.timestep, 3),
        base_height_mjx_m=round(float(z_mjx.mean()), 4),
        base_height_warp_m=round(float(z_warp.mean()), 4),
        max_abs_qpos_diff=round(float(jnp.max(jnp.abs(mjx_data.qpos - warp_data.qpos))), 4),
        within_1cm=round(float(np.mean(np.abs(z_mjx - z_warp) < 0.01)), 3),
        finite=bool(np.isfinite(z_warp).all()),
        robot=a1.collision_set(cfg.robot),
    )


def _held_depths(env: parkour_env.ParkourEnv, model, data, qpos, warp: bool = False) -> dict:
    """Hold the probes' robots on ``model`` from ``data``; the deepest leg and trunk points."""
    control = jax.jit(jax.vmap(lambda d, q: probes.hold_control(env, model, q)(d)))
    for _ in range(probes.HOLD_STEPS):
        data = control(data, qpos)
    m = env.mj_model
    ids = lambda names: [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names]  # noqa: E731
    legs = ids((*a1.THIGH_GEOMS, *a1.CALF_GEOMS))
    out = {}
    for group, geoms in (("legs", legs), ("trunk", list(env.trunk_geoms))):
        depth = [
            max(
                float(
                    heightmap.box_depth(
                        env.heightmap, data.geom_xpos[b, g], data.geom_xmat[b, g], m.geom_size[g]
                    )
                )
                for g in geoms
            )
            for b in range(qpos.shape[0])
        ]
        out[group] = dict(zip(probes.NAMES, (round(d, 4) for d in depth), strict=True))
    out["legs_normal_y"] = _bar_normal_y(data, legs, warp)
    return out


def _bar_normal_y(data, legs: list[int], warp: bool) -> float | None:
    """The largest |y| of the normals of leg contacts on the knee bar (which runs uniform along
    y, so that its surface's normals have none): how far sideways the engine pushes the legs."""
    if not warp:  # MJX: slots per env
        c = jax.vmap(mjx_internal.contacts)(data)
        dist, geom, normal = c.dist[probes.KNEES], c.geom[probes.KNEES], c.frame[probes.KNEES, :, 0]
    else:  # MuJoCo Warp: one buffer, each contact with its env
        c = mjx_internal.warp_contacts(data)
        used = (np.arange(c.dist.shape[0]) < int(c.count)) & (np.asarray(c.world) == probes.KNEES)
        dist, geom, normal = c.dist[used], c.geom[used], c.frame[used, 0]
    on_legs = (np.asarray(dist) < 0) & np.isin(np.asarray(geom), legs).any(axis=-1)
    ys = np.abs(np.asarray(normal)[on_legs, 1])
    return round(float(ys.max()), 3) if ys.size else None


def probe() -> dict:
    """The probes under MJX with our colliders, under MuJoCo Warp with its own, and, as the
    control that shows the bar can be passed through, under MJX with legs that do not collide."""
    env, base = probes.probe_env(a1.RobotConfig())
    qpos = probes.held_qpos(jnp.asarray(base))

    def at_rest(e: parkour_env.ParkourEnv):
        return jax.jit(jax.vmap(e.at_rest))

    no_legs, _ = probes.probe_env(dataclasses.replace(a1.RobotConfig(), leg_collisions=False))
    runs = {
        "mjx": _held_depths(env, env.model, at_rest(env)(qpos), qpos),
        "warp": _held_depths(env, *env_throughput.warp_model_data(env, qpos), qpos, warp=True),
        "mjx_no_legs": _held_depths(no_legs, no_legs.model, at_rest(no_legs)(qpos), qpos),
    }
    out = {f"{g}_depth_{e}_m": depths[g] for e, depths in runs.items() for g in ("legs", "trunk")}
    out |= {f"legs_normal_y_{e}": depths["legs_normal_y"] for e, depths in runs.items()}
    seconds = probes.HOLD_STEPS * env.cfg.decimation * env.mj_model.opt.timestep
    return common.row("warp_probe", seconds=round(seconds, 3), **out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", type=int, default=8)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--rows", type=int, default=2)
    p.add_argument("--cols", type=int, default=4)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    common.emit(check(args.envs, args.steps, args.rows, args.cols), args.out)
    common.emit(probe(), args.out)


if __name__ == "__main__":
    main()
