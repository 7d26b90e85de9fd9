"""envs.depth: ray-marched depths against MuJoCo's C mj_ray on the terrain's hfield geom, the
camera geometry, and the original's image processing."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import a1, depth, heightmap, terrain, tiles

CFG = depth.DepthConfig()


@pytest.fixture(scope="module")
def scene():
    """A 6 x 6 m tile of 3 cm roughness with a 25 cm block, a 15 cm bar and a 20 cm pit, the
    A1 MJCF on its heightfield (robot geoms moved to group 3, so mj_ray sees the terrain)."""
    cfg = terrain.TerrainConfig(num_goals=2, tile_length_m=6.0, tile_width_m=6.0, border_m=0.5)
    rng = np.random.default_rng(0)
    h = rng.uniform(0.0, 0.03, (cfg.tile_length_px, cfg.tile_width_px))
    h[60:75, 40:70] += 0.25
    h[:, 80:84] += 0.15
    h[40:47, 20:50] -= 0.2
    grid = terrain.assemble([[tiles.Tile(h, np.zeros((2, 2)))]], cfg, [0])
    hf = terrain.hfield_params(grid)
    m = mujoco.MjModel.from_xml_string(a1.make_xml(a1.RobotConfig(), hf))
    m.hfield_data[:] = hf["data"]
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, a1.FLOOR_GEOM)
    m.geom_group[:] = 3
    m.geom_group[floor] = 0
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d, floor, terrain.to_heightmap(grid)


def _mj_depths(m, d, floor, origin, dirs, far_m):
    out = np.empty(dirs.shape[:-1])
    geom = np.zeros(1, np.int32)
    group = np.array([1, 0, 0, 0, 0, 0], np.uint8)
    for idx in np.ndindex(*out.shape):
        t = mujoco.mj_ray(m, d, origin, dirs[idx].astype(np.float64), group, 1, -1, geom)
        assert t < 0 or geom[0] == floor
        out[idx] = far_m if t < 0 or t > far_m else t
    return out


def _pose(rng, hm):
    """A base over the tile's middle (its rays stay on the tile), 0.25-0.45 m above the highest
    terrain around it, tilted and turned at random."""
    xy = rng.uniform(2.0, 3.5, 2)
    ix, iy = ((xy + hm.border_m) / hm.h).astype(int)
    ground = float(np.max(np.asarray(hm.heights[ix - 3 : ix + 4, iy - 3 : iy + 4])))
    pos = np.array([*xy, ground + rng.uniform(0.25, 0.45)])
    quat = np.zeros(4)
    euler = [rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.5), rng.uniform(-np.pi, np.pi)]
    mujoco.mju_euler2Quat(quat, euler, "xyz")
    return pos, quat, rng.uniform(-0.09, 0.09)


def test_camera_depths_match_mj_ray(scene):
    m, d, floor, hm = scene
    rays = jax.jit(lambda p, q, a: depth.camera_rays(p, q, a, CFG, crop=False))
    render = jax.jit(lambda p, q, a: depth.raw_depth(hm, p, q, a, CFG, crop=False))
    rng = np.random.default_rng(1)
    hits = []
    for _ in range(4):
        pos, quat, pitch = _pose(rng, hm)
        origin, dirs = (np.asarray(x, np.float64) for x in rays(pos, quat, pitch))
        ours = np.asarray(render(pos, quat, pitch))
        ref = _mj_depths(m, d, floor, origin, dirs, CFG.far_m)
        assert ours.shape == (CFG.height_px, CFG.width_px)
        # Exact to the surface up to float32 rounding, far below a 5 cm cell's error.
        np.testing.assert_allclose(ours, ref, atol=2e-5)
        hits.append(np.mean(ref < CFG.far_m))
    assert np.mean(hits) > 0.5  # most rays hit terrain, so the comparison covers surfaces


def test_degenerate_directions_match_mj_ray(scene):
    """Rays along the grid axes, along the cells' diagonal, straight down, and level."""
    m, d, floor, hm = scene
    origin = np.array([2.51, 3.02, 0.4])
    dirs = np.array(
        [[1, 0, -0.2], [0, 1, -0.2], [-1, 0, -0.3], [0, -1, -0.1], [1, 1, -0.3], [-1, -1, -0.2]]
        + [[0, 0, -1], [1e-7, 0, -1], [1, 0, 0], [0.6, 0.6, 0]],
        np.float32,
    )
    steps = depth.march_steps(hm, float(np.linalg.norm(dirs, axis=-1).max()), 2.0)
    ours = jax.jit(lambda o, v: depth.ray_depths(hm, o, v, 2.0, steps))(origin, dirs)
    ref = _mj_depths(m, d, floor, origin, dirs, 2.0)
    np.testing.assert_allclose(np.asarray(ours), ref, atol=2e-5)
    assert np.sum(ref < 2.0) >= 7


def test_origin_under_the_surface_reads_zero(scene):
    _, _, _, hm = scene
    origin = jnp.array([3.5, 3.0, 0.1])  # inside the 25 cm block
    t = depth.ray_depths(hm, origin, jnp.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]), 2.0, 60)
    np.testing.assert_array_equal(np.asarray(t), [0.0, 0.0])


def _flat_heightmap(height_m: float) -> heightmap.HeightMap:
    return heightmap.HeightMap(
        heights=jnp.full((200, 200), height_m),
        edge_mask=jnp.zeros((200, 200), bool),
        h=0.05,
        border_m=5.0,
    )


def test_camera_geometry_on_flat_ground():
    """Level base at 0.4 m over ground at 0.1 m, camera pitched 0.1 rad down: every pixel's
    planar depth is the analytic one, the principal ray looks along (cos p, 0, -sin p)."""
    hm = _flat_heightmap(0.1)
    pos, quat, pitch = jnp.array([1.0, 2.0, 0.4]), jnp.array([1.0, 0.0, 0.0, 0.0]), 0.1
    origin, dirs = depth.camera_rays(pos, quat, pitch, CFG, crop=False)
    np.testing.assert_allclose(np.asarray(origin), [1.27, 2.0, 0.43], atol=1e-6)
    cam = depth.pixel_directions(CFG, crop=False)
    assert cam.shape == (60, 106, 3)
    pixel = cam[0, 0, 1] - cam[0, 1, 1]  # pixel centres sit half a pixel inside the edges
    horizontal = 2 * math.degrees(math.atan(cam[0, 0, 1] + pixel / 2))
    vertical = 2 * math.degrees(math.atan(cam[0, 0, 2] + pixel / 2))
    assert abs(horizontal - 87.0) < 1e-4 and abs(vertical - 56.5) < 0.1
    centre = np.asarray(dirs[29:31, 52:54].mean(axis=(0, 1)))
    np.testing.assert_allclose(centre, [math.cos(0.1), 0.0, -math.sin(0.1)], atol=1e-6)
    dz = np.asarray(dirs[..., 2])
    want = np.where(dz < 0, (0.43 - 0.1) / np.maximum(-dz, 1e-9), CFG.far_m)
    got = depth.raw_depth(hm, pos, quat, pitch, CFG, crop=False)
    np.testing.assert_allclose(np.asarray(got), np.minimum(want, CFG.far_m), rtol=1e-5, atol=1e-5)


def test_resize_weights_are_the_bicubic_kernel():
    w = depth._cubic_weights(98, 87)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(depth._cubic_weights(58, 58), np.eye(58), atol=1e-7)
    # Halving samples half-way between pixels, where the a = -0.75 kernel (PyTorch's; Keys'
    # a = -0.5 would give -0.0625, 0.5625) weighs the 4 neighbours as below.
    half = depth._cubic_weights(8, 4)
    np.testing.assert_allclose(half[1, 1:5], [-0.09375, 0.59375, 0.59375, -0.09375], atol=1e-7)
    # Mirror symmetry of the sample points, as align_corners=False places them.
    np.testing.assert_allclose(w[::-1, ::-1], w, atol=1e-6)


def test_process_crops_clips_resizes_and_normalises():
    assert CFG.cropped_px == (58, 98)
    raw = jnp.full((58, 98), 3.0).at[:, :49].set(1.0)  # 3 m clips to the 2 m far plane
    out = np.asarray(depth.process(raw, CFG))
    assert out.shape == (58, 87)
    np.testing.assert_allclose(out[:, :40], 0.0, atol=1e-6)  # 1 m -> 1/2 - 0.5
    np.testing.assert_allclose(out[:, 47:], 0.5, atol=1e-6)  # clipped far plane
    assert CFG.resized_px == (58, 87)


def test_batched_frames_equal_single_frames(scene):
    _, _, _, hm = scene
    rng = np.random.default_rng(2)
    poses = [_pose(rng, hm) for _ in range(3)]
    qpos = jnp.array([np.concatenate([p, q]) for p, q, _ in poses], jnp.float32)
    pitch = jnp.array([a for _, _, a in poses], jnp.float32)
    batch = jax.jit(lambda q, a: depth.frames(hm, q, a, CFG))(qpos, pitch)
    assert batch.shape == (3, 58, 87)
    one = jax.jit(lambda q, a: depth.frame(hm, q[:3], q[3:7], a, CFG))(qpos[1], pitch[1])
    np.testing.assert_allclose(np.asarray(batch[1]), np.asarray(one), atol=1e-6)
    assert float(batch.min()) >= -0.5 - 1e-3 and float(batch.max()) <= 0.5 + 0.1


def test_pitch_samples_and_config_errors():
    p = np.degrees(np.asarray(depth.sample_pitch(jax.random.key(0), (1000,), CFG)))
    assert -5.0 <= p.min() < -4.5 and 4.5 < p.max() <= 5.0
    with pytest.raises(ValueError, match="pitch_deg"):
        depth.DepthConfig(pitch_deg=(5.0, -5.0)).validate()
    with pytest.raises(ValueError, match="crop_px"):
        depth.DepthConfig(crop_px=(30, 30, 0, 0)).validate()
