"""Contacts per geom-heightfield pair in the A1 parkour env: what the solver is given.

MJX gives every geom-heightfield pair 4 contact slots, every step, whether touching or not.
This script rolls the env out (random actions, or a checkpoint's deterministic policy) and
counts, after each control step, per pair class (foot, trunk, thigh, calf): how often the pair
touches, how many of its 4 slots are then active (dist < 0), and how many of those are
distinct points (> 1 mm apart), and the env's diagnostics (the shares of steps with each body
group on the terrain, crawling, a clipped reward). --solver-iterations compares solver budgets
under one policy. Counts are physics, not speed: any device gives the same.

  python benchmarks/contact_profile.py --envs 64 --steps 250 [--checkpoint RUN_DIR] \
      --out benchmarks/results/contact_profile.jsonl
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

from agents import ppo  # noqa: E402
from benchmarks import common  # noqa: E402
from envs import a1, env_config, mjx_internal, parkour_env, wrappers  # noqa: E402
from mjx_parkour import saved_policy  # noqa: E402
from mjx_parkour.train import train_step  # noqa: E402


def pair_stats(dist: jax.Array, pos: jax.Array, idx: np.ndarray) -> dict[str, jax.Array]:
    """Per pair of one step: touching, active slots, distinct active points.

    Args:
        dist: [B, C] contact distances; pos: [B, C, 3] contact points.
        idx: [P, 4] the contact slots of each pair.
    Returns:
        dict of [B, P] arrays: touching (bool), active (int), distinct (int).
    """
    d, p = dist[:, idx], pos[:, idx]  # [B, P, 4], [B, P, 4, 3]
    active = d < 0.0
    gap = jnp.linalg.norm(p[..., :, None, :] - p[..., None, :, :], axis=-1)  # [B, P, 4, 4]
    both = active[..., :, None] & active[..., None, :]
    earlier = jnp.tril(jnp.ones((4, 4), bool), k=-1)  # j < i
    dup = jnp.any(both & (gap < 1e-3) & earlier, axis=-1)  # slot i repeats an earlier point
    return {
        "touching": jnp.any(active, axis=-1),
        "active": jnp.sum(active, axis=-1),
        "distinct": jnp.sum(active & ~dup, axis=-1),
    }


def _slot_geoms(env, num_envs: int) -> np.ndarray:
    """The robot geom of each contact slot [C] (fixed while every slot is kept)."""
    state = jax.jit(lambda k: wrappers.reset(env, k, num_envs))(jax.random.key(0))
    state, _ = jax.jit(lambda s: wrappers.step(env, s, jnp.zeros((num_envs, 12))))(state)
    geom = mjx_internal.contacts(state.data).geom
    return np.asarray(geom)[0].max(axis=1)  # the floor is the lower id


def profile(env, num_envs: int, steps: int, policy=None, seed: int = 0) -> dict:
    geom = lambda names: [env._name(mujoco.mjtObj.mjOBJ_GEOM, n) for n in names]  # noqa: E731
    classes = {
        "foot": list(env.foot_geoms),
        "trunk": list(env.trunk_geoms),
        "thigh": geom(a1.THIGH_GEOMS),
        "calf": geom(a1.CALF_GEOMS),
    }
    classes = {k: [g for g in v if g >= 0] for k, v in classes.items()}
    slot_geoms = _slot_geoms(env, num_envs)
    classes = {k: [g for g in v if np.any(slot_geoms == g)] for k, v in classes.items()}
    classes = {k: v for k, v in classes.items() if v}  # legs that do not collide have no slots
    idx = np.stack([np.flatnonzero(slot_geoms == g) for c in classes.values() for g in c])

    def body(carry, key):
        state = carry
        if policy is None:
            action = 0.3 * jax.random.normal(key, (num_envs, 12))
        else:
            action = policy(state.obs)
        state, _ = wrappers.step(env, state, action)
        c = mjx_internal.contacts(state.data)
        stats = pair_stats(c.dist, c.pos, idx)
        stats["terminated"] = state.terminated
        stats["diagnostics"] = {k: state.metrics[k] for k in parkour_env.DIAGNOSTICS}
        stats["collision"] = state.metrics["reward/collision"]
        return state, stats

    @jax.jit
    def run(key):
        state = wrappers.reset(env, key, num_envs)
        return jax.lax.scan(body, state, jax.random.split(key, steps))[1]

    out = jax.tree.map(np.asarray, run(jax.random.key(seed)))
    row = {"slots_per_pair": 4, "num_contacts": env.num_contacts, "samples": steps * num_envs}
    start = 0
    for name, members in classes.items():
        sl = slice(start, start + len(members))
        start += len(members)
        touch = out["touching"][:, :, sl]
        act, dist = out["active"][:, :, sl], out["distinct"][:, :, sl]
        row[name] = {
            "pairs": len(members),
            "touching_fraction": float(touch.mean()),
            "active_slots_when_touching": float(act[touch].mean()) if touch.any() else None,
            "distinct_points_when_touching": float(dist[touch].mean()) if touch.any() else None,
            "active_slots_per_env_step": float(act.sum(-1).mean()),
        }
    row["active_contacts_per_env_step"] = float(
        sum(row[n]["active_slots_per_env_step"] for n in classes)
    )
    # The tail decides what a cap on contacts (robot.max_contacts) would drop.
    total = out["active"].sum(-1)  # [T, B] active slots of all pairs
    distinct = out["distinct"].sum(-1)
    row["active_contacts_p99"] = float(np.percentile(total, 99))
    row["active_contacts_max"] = int(total.max())
    row["distinct_contacts_max"] = int(distinct.max())
    row["env_steps_over"] = {
        str(n): float((total > n).mean()) for n in (4, 6, 8, 12, 16, 20, 24, 32)
    }
    row["terminations_per_env_step"] = float(out["terminated"].mean())
    # The env's own diagnostics (shares of steps, base height) and collision term per step.
    row["diagnostics"] = {k: round(float(v.mean()), 5) for k, v in out["diagnostics"].items()}
    row["collision_reward_per_step"] = round(float(out["collision"].mean()), 5)
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=250)
    p.add_argument("--rows", type=int, default=4)
    p.add_argument("--cols", type=int, default=10)
    p.add_argument("--checkpoint", default=None, help="run dir: act with its deterministic policy")
    p.add_argument(
        "--solver-iterations", type=int, default=None, help="override robot.solver_iterations"
    )
    p.add_argument("--ls-iterations", type=int, default=None, help="override robot.ls_iterations")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    cfg = env_config.EnvConfig(num_envs=args.envs)
    policy, step = None, None
    if args.checkpoint:
        tcfg, step = saved_policy.load_config(args.checkpoint)
        cfg = dataclasses.replace(tcfg.env, num_envs=args.envs)
    # Every slot is kept (no robot.max_contacts): the profile reads pairs from fixed slots.
    solver = {
        k: v
        for k, v in (
            ("solver_iterations", args.solver_iterations),
            ("ls_iterations", args.ls_iterations),
        )
        if v is not None
    }
    cfg = dataclasses.replace(
        cfg,
        robot=dataclasses.replace(cfg.robot, max_contacts=0, **solver),
        terrain=dataclasses.replace(cfg.terrain, num_rows=args.rows, num_cols=args.cols),
    )
    env = parkour_env.ParkourEnv(cfg)
    if args.checkpoint:
        params = saved_policy.restore_params(args.checkpoint, tcfg, step)
        networks = train_step.make_networks(tcfg)
        policy = lambda obs: ppo.act_deterministic(networks, params, obs)  # noqa: E731
    row = profile(env, args.envs, args.steps, policy)
    common.emit(
        common.row(
            "contact_profile",
            actions="random (0.3 std)" if policy is None else f"{args.checkpoint} step {step}",
            num_envs=args.envs,
            steps=args.steps,
            grid=[args.rows, args.cols],
            terrain_collider=cfg.robot.terrain_collider,
            solver_iterations=cfg.robot.solver_iterations,
            ls_iterations=cfg.robot.ls_iterations,
            **row,
        ),
        args.out,
    )


if __name__ == "__main__":
    main()
