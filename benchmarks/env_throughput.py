"""Env steps per second of the A1 parkour env, side by side with MuJoCo Playground's Go1 rough.

Both run in the same harness: jit of a lax.scan over `unroll` vmapped steps with random actions,
after warm-up (first call compiles, two more warm up, the next is timed). Prints one JSON line per
(env, variant, num_envs) and appends it to --out.

  python benchmarks/env_throughput.py --envs 1024 4096 8192 --peer \
      --out benchmarks/results/env_throughput.jsonl

Variants (--variants) change the physics to profile the cost; each is commented in VARIANTS.
Only `default` is the env that trains; the others profile it.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import struct
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from benchmarks import common  # noqa: E402
from envs import a1, env_config, mjx_internal, parkour_env, terrain, wrappers  # noqa: E402

VARIANTS = {
    "default": {},  # the original's collision set: trunk box, leg boxes, foot spheres
    "feet_trunk": a1.FEET_AND_TRUNK,  # the robot of earlier runs: feet and four trunk spheres
    "no_legs": {"leg_collisions": False},  # trunk box and feet
    "trunk_spheres": {"trunk_shape": "spheres"},  # leg boxes, feet, four trunk spheres
    "feet": {**a1.FEET_AND_TRUNK, "trunk_collisions": False},  # feet alone, as Playground's Go1
    "mjx_collider": {"terrain_collider": "mjx"},  # MJX's prism-by-prism tests
    "onehot": {"box_lookup": "onehot"},  # box edge points read the terrain by one-hot products
    "iter2": {"solver_iterations": 2, "ls_iterations": 6},
    "iter4": {"solver_iterations": 4, "ls_iterations": 8},  # the audit's: no leg graze at the spawn
    "all_slots": {"max_contacts": 0},  # every slot goes to the solver, not the deepest few
    "max24": {"max_contacts": 24},
    "max8": {"max_contacts": 8},
    "physics": {},  # the default model's PD + mjx.step substeps alone: no obs, reward, reset
    # "physics" under MuJoCo Warp (needs warp-lang): its own box and sphere against heightfield
    # colliders (MuJoCo's convex-prism tests) in place of ours, contact buffers as Playground's
    "physics_warp": {},
}
# MuJoCo Warp's contact and constraint buffers: contacts for all envs, constraint rows per env.
WARP_CONTACTS_PER_ENV = 32
WARP_NJMAX = 4 * WARP_CONTACTS_PER_ENV  # pyramidal friction: 4 rows a contact of condim 3


def rollout_fn(step_fn, num_envs: int, action_size: int, unroll: int):
    """jit(scan) of `unroll` batched steps under random actions; state is donated."""

    def body(carry, _):
        state, key = carry
        key, key_a = jax.random.split(key)
        action = 0.3 * jax.random.normal(key_a, (num_envs, action_size))
        return (step_fn(state, action), key), None

    def run(state, key):
        (state, key), _ = jax.lax.scan(body, (state, key), None, length=unroll)
        return state, key

    return jax.jit(run, donate_argnums=0)


def measure(
    name: str,
    variant: str,
    state,
    step_fn,
    num_envs: int,
    action_size: int,
    unroll: int,
    substeps: int,
    **extra,
) -> dict:
    fn = rollout_fn(step_fn, num_envs, action_size, unroll)
    compile_s, per_call, retraced, _ = common.time_jitted(fn, state, jax.random.key(1))
    sps = num_envs * unroll / per_call
    return common.row(
        name,
        variant=variant,
        num_envs=num_envs,
        unroll=unroll,
        substeps=substeps,
        env_steps_per_s=round(sps),
        physics_steps_per_s=round(sps * substeps),
        compile_s=round(compile_s, 2),
        retraced=retraced,
        peak_mem_gb=common.peak_memory_gb(),
        **extra,
    )


def parkour(num_envs: int, variant: str, unroll: int, rows: int, cols: int) -> dict:
    robot = dataclasses.replace(a1.RobotConfig(), **VARIANTS[variant])
    cfg = env_config.EnvConfig(
        num_envs=num_envs, robot=robot, terrain=terrain.TerrainConfig(num_rows=rows, num_cols=cols)
    )
    env = parkour_env.ParkourEnv(cfg)
    state = jax.jit(lambda k: wrappers.reset(env, k, num_envs))(jax.random.key(0))
    step = lambda s, a: wrappers.step(env, s, a)[0]  # noqa: E731
    obs_size = int(state.obs.shape[-1])
    if variant == "physics":
        state, step = state.data, jax.vmap(functools.partial(physics_step, env))
    elif variant == "physics_warp":
        state, step = warp_physics(env, state.data.qpos)
    return measure(
        "a1_parkour",
        variant,
        state,
        step,
        num_envs,
        12,
        unroll,
        cfg.decimation,
        obs_size=obs_size,
        hfield=list(env.grid.heights_m.shape),
        # Warp's contacts are its own (up to WARP_CONTACTS_PER_ENV an env), not the env's slots.
        num_contacts=None if variant == "physics_warp" else env.num_contacts,
        robot=a1.collision_set(robot),
    )


def trace(num_envs: int, unroll: int, rows: int, cols: int, log_dir: str) -> None:
    """A Perfetto trace of two rollouts of the default env, and its optimized HLO beside
    (env_hlo.txt), for trace_summary.py: where the env's device time goes, by source line."""
    cfg = env_config.EnvConfig(
        num_envs=num_envs, terrain=terrain.TerrainConfig(num_rows=rows, num_cols=cols)
    )
    env = parkour_env.ParkourEnv(cfg)
    state = jax.jit(lambda k: wrappers.reset(env, k, num_envs))(jax.random.key(0))
    fn = rollout_fn(lambda s, a: wrappers.step(env, s, a)[0], num_envs, 12, unroll)
    compiled = fn.lower(state, jax.random.key(1)).compile()  # once: the HLO is the traced one
    state, key = jax.block_until_ready(compiled(state, jax.random.key(1)))
    with jax.profiler.trace(log_dir, create_perfetto_trace=True):
        for _ in range(2):
            state, key = jax.block_until_ready(compiled(state, key))
    Path(log_dir, "env_hlo.txt").write_text(compiled.as_text())


def physics_step(env: parkour_env.ParkourEnv, data, action, model=None):
    """The env step's PD torques and decimation mjx.step substeps, nothing else (on ``model``,
    the env's own by default)."""
    target = env.default_pose + env.cfg.action_scale * action
    model = env.model if model is None else model
    return env.physics(model, data, target, env.cfg.kp, env.cfg.kd)[0]


def warp_model_data(env: parkour_env.ParkourEnv, qpos: jax.Array):
    """(model, data) of the env's model under MuJoCo Warp, the batch at rest at ``qpos``
    [B, nq], with Warp's contact buffer for all B envs and its overflow warnings off."""
    from mujoco import mjx

    def make(q):
        data = mjx.make_data(
            env.mj_model,
            impl="warp",
            naconmax=WARP_CONTACTS_PER_ENV * qpos.shape[0],
            njmax=WARP_NJMAX,
        )
        return data.replace(qpos=q)

    model = mjx_internal.warp_overflow_warnings_off(mjx.put_model(env.mj_model, impl="warp"))
    return model, jax.jit(jax.vmap(make))(qpos)


def warp_physics(env: parkour_env.ParkourEnv, qpos: jax.Array):
    """(data, step) of the default model's PD + substeps under MuJoCo Warp, from the spawn
    poses ``qpos`` [num_envs, nq] that the MJX env's reset drew."""
    model, data = warp_model_data(env, qpos)
    return data, jax.vmap(lambda d, a: physics_step(env, d, a, model))


def _placeholder_menagerie_meshes() -> None:
    """Playground's Go1 XML names Menagerie meshes for its visual geoms (contype 0, explicit
    inertials); offline, tetrahedra stand in for them. Collisions and dynamics are unchanged."""
    from mujoco_playground._src import mjx_env

    assets = Path(mjx_env.MENAGERIE_PATH) / "unitree_go1" / "assets"
    assets.mkdir(parents=True, exist_ok=True)
    # One binary-STL tetrahedron (MuJoCo reads binary STL only).
    v = [(0, 0, 0), (0.01, 0, 0), (0, 0.01, 0), (0, 0, 0.01)]
    faces = [(0, 1, 2), (0, 3, 1), (0, 2, 3), (1, 3, 2)]
    tetra = (
        b"\0" * 80
        + struct.pack("<I", len(faces))
        + b"".join(struct.pack("<12fH", 0, 0, 0, *v[a], *v[b], *v[c], 0) for a, b, c in faces)
    )
    for name in ("trunk", "hip", "thigh_mirror", "calf", "thigh"):
        path = assets / f"{name}.stl"
        if not path.exists():
            path.write_bytes(tetra)


# Go1's engines: MJX, MuJoCo Warp as Playground ships it, and MuJoCo Warp with its overflow
# warnings off (at Playground's 1 solver iteration each world prints one most steps).
GO1_IMPLS = ("jax", "warp", "warp-quiet")


def go1_engine(impl: str) -> str:
    """A row's name for ``impl`` of GO1_IMPLS."""
    return "warp, warn_overflow=0" if impl == "warp-quiet" else impl


def playground_impl(impl: str) -> str:
    """Playground's own name of the engine of ``impl`` of GO1_IMPLS."""
    return "warp" if impl == "warp-quiet" else impl


def load_go1(impl: str):
    """Playground's Go1JoystickRoughTerrain under ``impl`` of GO1_IMPLS (warp needs warp-lang)."""
    _placeholder_menagerie_meshes()
    from mujoco_playground import registry

    overrides = {"impl": playground_impl(impl)}
    env = registry.load("Go1JoystickRoughTerrain", config_overrides=overrides)
    if impl == "warp-quiet":  # Playground's envs step on their _mjx_model
        env._mjx_model = mjx_internal.warp_overflow_warnings_off(env._mjx_model)
    return env


def playground_go1(num_envs: int, unroll: int, impl: str = "jax") -> dict:
    """Playground's Go1JoystickRoughTerrain under ``impl`` of GO1_IMPLS: "warp" (MuJoCo Warp) is
    Playground 0.2.0's default."""
    from mujoco_playground import wrapper

    env = wrapper.wrap_for_brax_training(load_go1(impl), episode_length=1000, action_repeat=1)
    # Brax's wrappers read the batch shape from raw uint32 keys ([B, 2]), not typed keys.
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    state = jax.jit(env.reset)(keys)
    substeps = int(round(env.unwrapped._config.ctrl_dt / env.unwrapped._config.sim_dt))
    return measure(
        "playground_go1_rough",
        f"impl={go1_engine(impl)}",
        state,
        env.step,
        num_envs,
        env.action_size,
        unroll,
        substeps,
        obs_size=int(jnp.size(state.obs["state"][0])),
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", type=int, nargs="+", default=[1024, 4096, 8192])
    p.add_argument("--variants", nargs="+", default=["default"], choices=[*VARIANTS, "none"])
    p.add_argument(
        "--variant-envs", type=int, default=8192, help="num_envs for non-default variants"
    )
    p.add_argument("--unroll", type=int, default=100)
    p.add_argument("--rows", type=int, default=10)
    p.add_argument("--cols", type=int, default=40)
    p.add_argument(
        "--peer", action="store_true", help="also run Playground Go1JoystickRoughTerrain"
    )
    p.add_argument(
        "--peer-impl",
        nargs="+",
        default=["jax"],
        choices=GO1_IMPLS,
        help="the peer's engines, each a row (warp: MuJoCo Warp, needs warp-lang; warp-quiet: "
        "its overflow warnings off)",
    )
    p.add_argument("--out", default=None)
    p.add_argument(
        "--trace", default=None, help="write a Perfetto trace of the default env's rollout here"
    )
    p.add_argument("--trace-unroll", type=int, default=10, help="steps of the traced rollout")
    args = p.parse_args()
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    if args.trace:  # first: a time limit should cut the rows, not the trace
        try:
            trace(max(args.envs), args.trace_unroll, args.rows, args.cols, args.trace)
        except Exception as e:  # a failed trace must not cost the call its rows
            print(f"trace failed: {type(e).__name__}: {e}", file=sys.stderr)
    # Largest size first, ours then the peer, so that a time limit cuts the least useful rows.
    for n in sorted(args.envs, reverse=True):
        if "default" in args.variants:
            common.emit(parkour(n, "default", args.unroll, args.rows, args.cols), args.out)
        for impl in args.peer_impl if args.peer else ():
            common.emit(playground_go1(n, args.unroll, impl), args.out)
    for variant in args.variants:
        if variant not in ("default", "none"):
            common.emit(
                parkour(args.variant_envs, variant, args.unroll, args.rows, args.cols), args.out
            )


if __name__ == "__main__":
    main()
