"""Extreme Parkour's unified reward terms (shared/reference/extreme_parkour.md §9).

Each term is a small pure function of a `RewardInputs` pytree that `ParkourEnv.step` fills once
per control step. The total reward is ctrl_dt * sum(scale * term), clipped at zero.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct


@dataclasses.dataclass(frozen=True, kw_only=True)
class RewardScales:
    """One float per term; multiplied by ctrl_dt at use (the original's values)."""

    tracking_goal_vel: float = 1.5
    tracking_yaw: float = 0.5
    lin_vel_z: float = -1.0
    ang_vel_xy: float = -0.05
    orientation: float = -1.0
    dof_acc: float = -2.5e-7
    collision: float = -10.0
    action_rate: float = -0.1
    delta_torques: float = -1.0e-7
    torques: float = -1.0e-5
    hip_pos: float = -0.5
    dof_error: float = -0.04
    feet_stumble: float = -1.0
    feet_edge: float = -1.0


@struct.dataclass
class RewardInputs:
    """What the reward terms read, for one env at one control step."""

    world_lin_vel: jax.Array  # [3]
    body_lin_vel: jax.Array  # [3]
    body_ang_vel: jax.Array  # [3]
    projected_gravity: jax.Array  # [3]
    target_dir: jax.Array  # [2] unit vector from the base to the current goal
    yaw_error: jax.Array  # [] target yaw - yaw, wrapped to (-pi, pi]
    v_cmd: jax.Array  # []
    is_flat: jax.Array  # [] bool: the tile is of type "flat"
    dof_pos_error: jax.Array  # [12] q - q_default
    dof_vel: jax.Array  # [12]
    last_dof_vel: jax.Array  # [12]
    torques: jax.Array  # [12] last substep
    last_torques: jax.Array  # [12]
    action: jax.Array  # [12] applied (delayed, clipped)
    last_action: jax.Array  # [12]
    num_collisions: jax.Array  # [] penalised bodies in contact
    foot_stumble: jax.Array  # [] bool: some foot has |F_xy| > 4 |F_z|
    feet_on_edge: jax.Array  # [] feet in contact on an edge cell
    terrain_level: jax.Array  # [] int32
    ctrl_dt: float = struct.field(pytree_node=False, default=0.02)


def tracking_goal_vel(x: RewardInputs) -> jax.Array:
    v = jnp.dot(x.target_dir, x.world_lin_vel[:2])
    return jnp.minimum(v, x.v_cmd) / (x.v_cmd + 1e-5)


def tracking_yaw(x: RewardInputs) -> jax.Array:
    return jnp.exp(-jnp.abs(x.yaw_error))


def lin_vel_z(x: RewardInputs) -> jax.Array:
    return jnp.square(x.body_lin_vel[2]) * jnp.where(x.is_flat, 1.0, 0.5)


def ang_vel_xy(x: RewardInputs) -> jax.Array:
    return jnp.sum(jnp.square(x.body_ang_vel[:2]))


def orientation(x: RewardInputs) -> jax.Array:
    return jnp.where(x.is_flat, jnp.sum(jnp.square(x.projected_gravity[:2])), 0.0)


def dof_acc(x: RewardInputs) -> jax.Array:
    return jnp.sum(jnp.square((x.last_dof_vel - x.dof_vel) / x.ctrl_dt))


def collision(x: RewardInputs) -> jax.Array:
    return x.num_collisions.astype(jnp.float32)


def action_rate(x: RewardInputs) -> jax.Array:
    return jnp.linalg.norm(x.last_action - x.action)


def delta_torques(x: RewardInputs) -> jax.Array:
    return jnp.sum(jnp.square(x.torques - x.last_torques))


def torques(x: RewardInputs) -> jax.Array:
    return jnp.sum(jnp.square(x.torques))


def hip_pos(x: RewardInputs) -> jax.Array:
    return jnp.sum(jnp.square(x.dof_pos_error[jnp.array([0, 3, 6, 9])]))


def dof_error(x: RewardInputs) -> jax.Array:
    return jnp.sum(jnp.square(x.dof_pos_error))


def feet_stumble(x: RewardInputs) -> jax.Array:
    return x.foot_stumble.astype(jnp.float32)


def feet_edge(x: RewardInputs) -> jax.Array:
    return jnp.where(x.terrain_level > 3, x.feet_on_edge.astype(jnp.float32), 0.0)


TERMS = {
    "tracking_goal_vel": tracking_goal_vel,
    "tracking_yaw": tracking_yaw,
    "lin_vel_z": lin_vel_z,
    "ang_vel_xy": ang_vel_xy,
    "orientation": orientation,
    "dof_acc": dof_acc,
    "collision": collision,
    "action_rate": action_rate,
    "delta_torques": delta_torques,
    "torques": torques,
    "hip_pos": hip_pos,
    "dof_error": dof_error,
    "feet_stumble": feet_stumble,
    "feet_edge": feet_edge,
}


def compute(x: RewardInputs, scales: RewardScales) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Total reward (clipped at zero) and the scaled per-term values for logging."""
    scaled = {name: x.ctrl_dt * getattr(scales, name) * fn(x) for name, fn in TERMS.items()}
    total = jnp.maximum(sum(scaled.values()), 0.0)
    return total, scaled
