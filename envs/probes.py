"""Hand-made terrain features under a held A1, for physics checks: one feature per tile of a
one-row grid of flat ground, the base held in place (pose reset after every control step) while
the joints keep the default pose under PD.

KNEES: a 0.22 m bar two samples wide under the front knees; BELLY: a block 1.2 cm above the
trunk box's bottom, mid-belly; RISER: a 0.1 m step whose face the front feet stand against;
FLAT: flat ground with the feet pressed in.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs import a1, env_config, parkour_env, terrain

STAND_Z = 0.31  # feet just clear of flat ground in the default pose
LOADED_Z = 0.29  # feet pressed into flat ground
HOLD_STEPS = 25  # 0.5 s
NAMES = ("knees", "belly", "riser", "flat")  # the tiles, in this order
KNEES, BELLY, RISER, FLAT = range(len(NAMES))


def features(cfg: terrain.TerrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """Flat ground with one feature per tile; returns (heights [nx, ny], base xyz [4, 3])."""
    grid = terrain.build_grid(cfg)
    heights = np.zeros_like(grid.heights_m)
    h, border = cfg.horizontal_scale_m, cfg.border_m
    ix = lambda x: int(round((x + border) / h))  # noqa: E731
    base = []
    for j in range(4):
        ox, oy = grid.origins[0, j, :2]
        base.append((ox, oy, LOADED_Z if j == FLAT else STAND_Z))
        if j == KNEES:  # 0.22 m bar two samples wide at base x + 0.015 and + 0.065, full width
            bx = ox + 0.05
            base[-1] = (bx - 0.015, oy, STAND_Z)
            heights[ix(bx) : ix(bx) + 2, ix(oy - 1.5) : ix(oy + 1.5)] = 0.22
        elif j == BELLY:  # a 0.15 m x 0.1 m block 1.2 cm above the box's bottom, mid-belly
            heights[ix(ox + 0.05) : ix(ox + 0.15) + 1, ix(oy - 0.05) : ix(oy + 0.05) + 1] = 0.265
        elif j == RISER:  # a 0.1 m step whose face the front feet stand against
            heights[ix(ox + 0.2) :, ix(oy - 1.5) : ix(oy + 1.5)] = 0.1
    return heights, np.array(base, np.float32)


def probe_env(robot: a1.RobotConfig) -> tuple[parkour_env.ParkourEnv, np.ndarray]:
    """The env of the four features (one env each) and the held base positions [4, 3]."""
    cfg = env_config.EnvConfig(
        num_envs=4,
        robot=robot,
        terrain=terrain.TerrainConfig(num_rows=1, num_cols=4, seed=3, roughness_m=(0.0, 0.0)),
    )
    heights, base = features(cfg.terrain)
    grid = dataclasses.replace(terrain.build_grid(cfg.terrain), heights_m=heights)
    return parkour_env.ParkourEnv(cfg, grid), base


def held_qpos(base: jax.Array) -> jax.Array:
    """The held generalized coordinates [B, 19]: base at ``base`` [B, 3], level, default pose."""
    quat = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0, 0.0]), (base.shape[0], 4))
    pose = jnp.broadcast_to(jnp.asarray(a1.DEFAULT_POSE), (base.shape[0], 12))
    return jnp.concatenate([base, quat, pose], axis=-1)


def hold_control(env: parkour_env.ParkourEnv, model, qpos: jax.Array):
    """One control step of one held robot on ``model`` (MJX of any impl): the env's PD
    substeps towards the default pose, then the base put back at ``qpos`` [19] at rest."""
    q0 = jnp.asarray(a1.DEFAULT_POSE)

    def control(data):
        data, _ = env.physics(model, data, q0, env.cfg.kp, env.cfg.kd)
        return data.replace(qpos=data.qpos.at[:7].set(qpos[:7]), qvel=data.qvel.at[:6].set(0))

    return control
