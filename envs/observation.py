"""Extreme Parkour's 753-value observation: layout, named slices and pure builders (§8)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

N_PROPRIO = 53
N_SCAN = 132
N_PRIV_EXPLICIT = 9
N_PRIV_LATENT = 29
HISTORY_LEN = 10
OBS_SIZE = N_PROPRIO + N_SCAN + N_PRIV_EXPLICIT + N_PRIV_LATENT + HISTORY_LEN * N_PROPRIO

_sizes = {
    "proprio": N_PROPRIO,
    "scan": N_SCAN,
    "priv_explicit": N_PRIV_EXPLICIT,
    "priv_latent": N_PRIV_LATENT,
    "history": HISTORY_LEN * N_PROPRIO,
}
_ends = np.cumsum(list(_sizes.values()))
# Named slices of the observation vector, in order: proprio, scan, priv_explicit, priv_latent,
# history (10 frames x 53, oldest first).
SLICES = {
    name: slice(int(e - n), int(e)) for (name, n), e in zip(_sizes.items(), _ends, strict=True)
}
# Inside proprio: the two heading slots that the history stores as zeros.
DELTA_YAW = slice(6, 8)

# Scandot grid in the yaw-aligned base frame: 12 x 11 points, x-major.
SCAN_X = np.linspace(-0.45, 1.2, 12)
SCAN_Y = np.linspace(-0.75, 0.75, 11)
SCAN_POINTS = (
    np.stack(np.meshgrid(SCAN_X, SCAN_Y, indexing="ij"), -1).reshape(-1, 2).astype(np.float32)
)


def proprio(
    *,
    ang_vel,
    roll_pitch,
    delta_yaw,
    v_cmd,
    is_flat,
    dof_pos_error,
    dof_vel,
    last_action,
    contact_filt,
) -> jax.Array:
    """The 53 proprioceptive values (§8.2), policy order throughout."""
    return jnp.concatenate(
        [
            0.25 * ang_vel,
            roll_pitch,
            jnp.zeros(1),
            delta_yaw,
            jnp.zeros(2),
            jnp.reshape(v_cmd, (1,)),
            jnp.stack([1.0 - is_flat, is_flat]),
            dof_pos_error,
            0.05 * dof_vel,
            last_action,
            contact_filt.astype(jnp.float32) - 0.5,
        ]
    )


def scan_points_world(base_xy: jax.Array, yaw: jax.Array) -> jax.Array:
    """World xy of the 132 scandots around the base, rotated by yaw only. Returns [132, 2]."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    p = jnp.asarray(SCAN_POINTS)
    return base_xy + jnp.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]], -1)


def _history_frame(proprio_frame: jax.Array) -> jax.Array:
    return proprio_frame.at[DELTA_YAW].set(0.0)


def push_history(history: jax.Array, proprio_frame: jax.Array) -> jax.Array:
    """Drops the oldest of [10, 53] frames and appends this one (heading slots zeroed)."""
    return jnp.concatenate([history[1:], _history_frame(proprio_frame)[None]], axis=0)


def fill_history(proprio_frame: jax.Array) -> jax.Array:
    """History at episode start: ten copies of the reset frame (the original zero-fills it
    and refills on the next step; filling at once avoids the all-zero first observation)."""
    return jnp.tile(_history_frame(proprio_frame)[None], (HISTORY_LEN, 1))
