"""Depth images of the terrain from a camera on the A1's base, ray-marched in JAX (§12.1).

The camera sits on the base at ``DepthConfig.position_m``, pitched down by a per-env angle, and
looks along its x axis (y left, z up), as Isaac Gym's camera sensor does. Each pixel's ray is
marched through the same height grid that the scandots read (``envs.heightmap.HeightMap``):
a 2-D DDA over the cells that the ray's ground track crosses, a fixed number of steps for
every ray, and in each cell the exact crossing with the cell's two triangles, split along the
(ix, iy)-(ix+1, iy+1) diagonal as MuJoCo splits a heightfield cell (``mj_ray`` on the
terrain's hfield geom gives the same depths). Only the terrain is seen, not the robot.

Depth is planar (along the optical axis, as a depth buffer stores it), capped at ``far_m``
where no terrain is hit. ``process`` is the original's pipeline: crop 2 bottom rows and 4
columns each side, clip to [near, far], bicubic resize to 58 x 87 (PyTorch's kernel, a = -0.75,
no antialiasing), normalise to [-0.5, 0.5]. ``frame`` renders only the cropped window.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from envs.heightmap import HeightMap


@dataclasses.dataclass(frozen=True, kw_only=True)
class DepthConfig:
    """Camera, processing and update rate of the depth frames (§12.1).

    Attributes:
        width_px, height_px: raw image size.
        horizontal_fov_deg: horizontal field of view (the vertical one follows from the size).
        position_m: camera position in the base frame.
        pitch_deg: per-env pitch drawn from U(low, high) degrees; positive looks down.
        crop_px: rows cut at the top and bottom, columns cut at the left and right.
        resized_px: (height, width) after the resize.
        near_m, far_m: clip range of the depths, mapped to -0.5 and 0.5.
        update_interval: control steps between two frames.
        march_unroll: DDA steps per loop iteration in the compiled march (a speed knob: 4 is
            the fastest measured on a GPU, benchmarks/results/depth_throughput.jsonl).
    """

    width_px: int = 106
    height_px: int = 60
    horizontal_fov_deg: float = 87.0
    position_m: tuple[float, float, float] = (0.27, 0.0, 0.03)
    pitch_deg: tuple[float, float] = (-5.0, 5.0)
    crop_px: tuple[int, int, int, int] = (0, 2, 4, 4)
    resized_px: tuple[int, int] = (58, 87)
    near_m: float = 0.0
    far_m: float = 2.0
    update_interval: int = 5
    march_unroll: int = 4

    def __post_init__(self):
        for name in ("position_m", "pitch_deg", "crop_px", "resized_px"):
            object.__setattr__(self, name, tuple(getattr(self, name)))

    @property
    def focal_px(self) -> float:
        return 0.5 * self.width_px / math.tan(math.radians(self.horizontal_fov_deg) / 2)

    @property
    def cropped_px(self) -> tuple[int, int]:
        """(height, width) of the cropped window (58 x 98 by default)."""
        top, bottom, left, right = self.crop_px
        return self.height_px - top - bottom, self.width_px - left - right

    def validate(self) -> None:
        if self.width_px < 1 or self.height_px < 1:
            raise ValueError(
                f"depth image size must be >= 1 px, got {self.width_px} x {self.height_px}"
            )
        if not 0 < self.horizontal_fov_deg < 180:
            raise ValueError(
                f"depth.horizontal_fov_deg must be in (0, 180), got {self.horizontal_fov_deg}"
            )
        if min(self.crop_px) < 0 or min(self.cropped_px) < 1:
            raise ValueError(f"depth.crop_px must be >= 0 and leave pixels, got {self.crop_px}")
        if min(self.resized_px) < 1 or not 0 <= self.near_m < self.far_m:
            raise ValueError("depth.resized_px must be >= 1 and 0 <= depth.near_m < depth.far_m")
        if self.pitch_deg[0] > self.pitch_deg[1]:
            raise ValueError(f"depth.pitch_deg must be (low, high), got {self.pitch_deg}")
        if self.update_interval < 1 or self.march_unroll < 1:
            raise ValueError("depth.update_interval and depth.march_unroll must be >= 1")


def sample_pitch(key: jax.Array, shape: tuple[int, ...], cfg: DepthConfig) -> jax.Array:
    """Per-env camera pitch in radians, U(cfg.pitch_deg)."""
    lo, hi = (math.radians(a) for a in cfg.pitch_deg)
    return jax.random.uniform(key, shape, minval=lo, maxval=hi)


def pixel_directions(cfg: DepthConfig, crop: bool = True) -> np.ndarray:
    """Ray directions in the camera frame, forward component 1 (so t is planar depth).

    Returns:
        [H, W, 3] for the cropped window (or the raw image), row 0 at the top, column 0 left.
    """
    f = cfg.focal_px
    top, bottom, left, right = cfg.crop_px if crop else (0, 0, 0, 0)
    rows = np.arange(top, cfg.height_px - bottom) + 0.5
    cols = np.arange(left, cfg.width_px - right) + 0.5
    y = (0.5 * cfg.width_px - cols) / f  # left of the image is +y
    z = (0.5 * cfg.height_px - rows) / f  # top of the image is +z
    yy, zz = np.meshgrid(y, z)
    return np.stack([np.ones_like(yy), yy, zz], -1).astype(np.float32)


def _quat_to_mat(quat: jax.Array) -> jax.Array:
    w, x, y, z = quat
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def camera_rays(
    base_pos: jax.Array, base_quat: jax.Array, pitch: jax.Array, cfg: DepthConfig, crop: bool = True
) -> tuple[jax.Array, jax.Array]:
    """World origin [3] and directions [H, W, 3] of the camera's rays (one env).

    Args:
        base_pos: [3] base position (qpos[:3]).
        base_quat: [4] base orientation (w, x, y, z).
        pitch: [] camera pitch in radians, positive down (a rotation about the base's y axis).
        cfg: camera config.
        crop: rays of the cropped window only.
    """
    rot = _quat_to_mat(base_quat)
    c, s = jnp.cos(pitch), jnp.sin(pitch)
    rot_pitch = jnp.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    origin = base_pos + rot @ jnp.asarray(cfg.position_m, jnp.float32)
    dirs = jnp.asarray(pixel_directions(cfg, crop)) @ (rot @ rot_pitch).T
    return origin, dirs


def march_steps(hm: HeightMap, max_dir_norm: float, far_m: float) -> int:
    """DDA steps that cover every ray out to t = far_m: cells its ground track can cross."""
    # Start cell plus at most ceil(L) x and ceil(L) y boundaries for a track of length L.
    return int(math.ceil(math.sqrt(2.0) * far_m * max_dir_norm / hm.h)) + 3


def _surface(z00, z10, z01, z11, u, v):
    # MuJoCo's split: triangles (00, 11, 10) where u >= v and (00, 11, 01) where v > u.
    u, v = jnp.clip(u, 0.0, 1.0), jnp.clip(v, 0.0, 1.0)
    lower = z00 + u * (z10 - z00) + v * (z11 - z10)
    upper = z00 + v * (z01 - z00) + u * (z11 - z01)
    return jnp.where(u >= v, lower, upper)


def _crossing(t0, f0, t1, f1):
    """Where f, linear between (t0, f0) and (t1, f1), first reaches 0 from above; else inf."""
    hit = (f0 > 0) & (f1 <= 0)
    t = t0 + (t1 - t0) * f0 / jnp.where(hit, f0 - f1, 1.0)
    return jnp.where(hit, t, jnp.inf)


def ray_depths(
    hm: HeightMap,
    origin: jax.Array,
    dirs: jax.Array,
    far_m: float,
    num_steps: int,
    unroll: int = 1,
) -> jax.Array:
    """Ray parameter t of each ray's first hit with the grid's triangulated surface.

    Args:
        hm: height map (heights[ix, iy] at world (ix*h - border_m, iy*h - border_m)); outside
            it the edge cells' heights extend.
        origin: [3] common origin of the rays.
        dirs: [..., 3] directions; the march covers t in [0, far_m] (for camera rays with
            forward component 1, t is the planar depth).
        far_m: t where rays that hit nothing stop.
        num_steps: DDA steps (``march_steps``: enough for the longest ray to reach far_m).
        unroll: loop unroll of the march.
    Returns:
        [...] t of the first hit, far_m where none within it; 0 when the origin is under the
        surface.
    """
    shape = dirs.shape[:-1]
    d = dirs.reshape(-1, 3)
    nx, ny = hm.heights.shape
    flat = hm.heights.reshape(-1)
    g0 = (origin[:2] + hm.border_m) / hm.h  # grid coordinates: vertex (ix, iy) at (ix, iy)
    dg = d[:, :2] / hm.h  # [R, 2]
    cell0 = jnp.floor(g0).astype(jnp.int32)
    step = jnp.sign(dg).astype(jnp.int32)
    safe = jnp.where(dg == 0, 1.0, dg)
    t_next0 = jnp.where(dg == 0, jnp.inf, (cell0 + (step > 0) - g0) / safe)  # [R, 2]
    dt = jnp.where(dg == 0, jnp.inf, 1.0 / jnp.abs(safe))

    def body(_, carry):
        cell, t_in, t_next, hit = carry
        t_out = jnp.minimum(jnp.min(t_next, axis=-1), far_m)
        cx = jnp.clip(cell[:, 0], 0, nx - 2)
        cy = jnp.clip(cell[:, 1], 0, ny - 2)
        idx = cx * ny + cy
        z00, z01, z10, z11 = flat[idx], flat[idx + 1], flat[idx + ny], flat[idx + ny + 1]
        local = g0 - jnp.stack([cx, cy], -1)  # [R, 2] at t = 0, relative to the cell

        def f(t):
            u, v = local[:, 0] + t * dg[:, 0], local[:, 1] + t * dg[:, 1]
            return origin[2] + t * d[:, 2] - _surface(z00, z10, z01, z11, u, v)

        # The diagonal u = v splits the segment into at most two pieces, each over one plane.
        dw = dg[:, 0] - dg[:, 1]
        t_diag = -(local[:, 0] - local[:, 1]) / jnp.where(dw == 0, 1.0, dw)
        t_diag = jnp.where(dw == 0, t_in, jnp.clip(t_diag, t_in, t_out))
        f_in, f_diag, f_out = f(t_in), f(t_diag), f(t_out)
        t_hit = jnp.where(f_in <= 0, t_in, _crossing(t_in, f_in, t_diag, f_diag))
        t_hit = jnp.minimum(t_hit, _crossing(t_diag, f_diag, t_out, f_out))
        t_hit = jnp.where(t_in < far_m, t_hit, jnp.inf)
        hit = jnp.minimum(hit, t_hit)  # cells come in order of t: the first hit is the least
        axis = jnp.argmin(t_next, axis=-1)  # the boundary crossed next: 0 = x, 1 = y
        move = jnp.arange(2) == axis[:, None]  # [R, 2]
        t_in = jnp.min(t_next, axis=-1)
        return cell + jnp.where(move, step, 0), t_in, jnp.where(move, t_next + dt, t_next), hit

    init = (
        jnp.broadcast_to(cell0, dg.shape),
        jnp.zeros(d.shape[0]),
        t_next0,
        jnp.full(d.shape[0], jnp.inf),
    )
    hit = jax.lax.fori_loop(0, num_steps, body, init, unroll=unroll)[3]
    return jnp.minimum(hit, far_m).reshape(shape)


def raw_depth(
    hm: HeightMap,
    base_pos: jax.Array,
    base_quat: jax.Array,
    pitch: jax.Array,
    cfg: DepthConfig,
    crop: bool = True,
) -> jax.Array:
    """Planar depth in metres of one env's camera, [H, W] (the cropped window by default)."""
    origin, dirs = camera_rays(base_pos, base_quat, pitch, cfg, crop)
    # Rotations keep lengths: the camera-frame directions bound the march.
    norm = float(np.linalg.norm(pixel_directions(cfg, crop), axis=-1).max())
    steps = march_steps(hm, norm, cfg.far_m)
    return ray_depths(hm, origin, dirs, cfg.far_m, steps, cfg.march_unroll)


def _cubic_weights(size_in: int, size_out: int) -> np.ndarray:
    """[size_out, size_in] matrix of PyTorch's bicubic resize (align_corners=False, a=-0.75)."""
    a = -0.75
    w = np.zeros((size_out, size_in))
    for o in range(size_out):
        src = (o + 0.5) * size_in / size_out - 0.5
        i0 = math.floor(src)
        t = src - i0
        x = np.array([t + 1, t, 1 - t, 2 - t])
        near = ((a + 2) * x - (a + 3)) * x * x + 1
        far = ((a * x - 5 * a) * x + 8 * a) * x - 4 * a
        weights = np.where(x <= 1, near, far)
        for k, weight in zip(range(i0 - 1, i0 + 3), weights, strict=True):
            w[o, min(max(k, 0), size_in - 1)] += weight
    return w.astype(np.float32)


def process(depth_m: jax.Array, cfg: DepthConfig) -> jax.Array:
    """The original's processing of a cropped depth image [..., 58, 98] -> [..., 58, 87].

    Clip to [near_m, far_m], bicubic resize, then (d - near) / (far - near) - 0.5.
    """
    h_in, w_in = depth_m.shape[-2:]
    h_out, w_out = cfg.resized_px
    d = jnp.clip(depth_m, cfg.near_m, cfg.far_m)
    d = jnp.einsum(
        "oh,...hw,pw->...op", _cubic_weights(h_in, h_out), d, _cubic_weights(w_in, w_out)
    )
    return (d - cfg.near_m) / (cfg.far_m - cfg.near_m) - 0.5


def frame(
    hm: HeightMap, base_pos: jax.Array, base_quat: jax.Array, pitch: jax.Array, cfg: DepthConfig
) -> jax.Array:
    """One env's processed depth frame [58, 87] in [-0.5, 0.5] (up to the resize's overshoot)."""
    return process(raw_depth(hm, base_pos, base_quat, pitch, cfg), cfg)


def frames(hm: HeightMap, qpos: jax.Array, pitch: jax.Array, cfg: DepthConfig) -> jax.Array:
    """Processed frames of a batch of robots: world qpos [B, >=7] (free joint first; see
    ``ParkourEnv.world_qpos``), pitch [B]."""
    return jax.vmap(lambda q, p: frame(hm, q[:3], q[3:7], p, cfg))(qpos, pitch)
