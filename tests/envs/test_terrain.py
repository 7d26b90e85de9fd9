"""Terrain: tile geometry (§4.3-4.5), grid layout, lookups, edges, MuJoCo hfield, rocky field."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import heightmap, terrain, tiles

H, VS = 0.05, 0.005
SMOOTH = terrain.TerrainConfig(num_rows=2, num_cols=5, roughness_m=(0.0, 0.0))
TINY = terrain.TerrainConfig(num_rows=2, num_cols=5)
LEVELS = (0.0, 4 / 9, 1.0)


def _units(tile: tiles.Tile) -> np.ndarray:
    return np.rint(tile.heights_m / VS).astype(int)


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    padded = np.concatenate([[False], flags, [False]]).astype(int)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2], edges[1::2], strict=True))


def _smooth_tile(name: str, d: float, seed: int = 0) -> tiles.Tile:
    return tiles.get_tile_fn(name)(d, np.random.default_rng(seed), SMOOTH)


def _goals_px(tile: tiles.Tile) -> np.ndarray:
    return np.rint(tile.goals_xy / H).astype(int)


def test_registry_defaults_and_column_types():
    assert tiles.registered_types()[:5] == terrain.TERRAIN_TYPES
    assert terrain.TerrainConfig().validate().types == terrain.TERRAIN_TYPES
    cols = terrain.column_types(terrain.TerrainConfig())
    np.testing.assert_array_equal(cols, np.repeat(np.arange(5), 8))  # §4.2: 8 columns per type
    skewed = terrain.TerrainConfig(num_cols=4, proportions=(0.5, 0.0, 0.5, 0.0, 0.0))
    np.testing.assert_array_equal(terrain.column_types(skewed), [0, 0, 2, 2])


@pytest.mark.parametrize("d", LEVELS)
def test_hurdle_geometry(d):
    for seed in range(3):
        tile = _smooth_tile("hurdle", d, seed)
        units, goals = _units(tile), _goals_px(tile)
        raised = units > 0
        runs = _runs(raised.any(axis=1))
        assert len(runs) == 6
        thickness = 2 * (round((0.1 + 0.3 * d) / H) // 2)  # even-pixel carving
        assert all(b - a == thickness for a, b in runs)
        lo, hi = round((0.1 + 0.1 * d) / VS), round((0.15 + 0.25 * d) / VS)
        widths = set()
        for k, (a, b) in enumerate(runs):
            values = np.unique(units[a:b][raised[a:b]])
            assert len(values) == 1 and lo <= values[0] < hi
            ((y0, y1),) = _runs(raised[a])
            widths.add(y1 - y0)
            assert (y0 + y1) // 2 == goals[k + 1, 1]  # the lane the goal in front of it uses
            assert -8 <= goals[k + 1, 1] - 40 < 8
            assert goals[k + 1, 0] < a  # goal k is in front of hurdle k
        assert len(widths) == 1 and 16 <= widths.pop() <= 32  # bar width 0.8-1.6 m, once per tile
        np.testing.assert_allclose(tile.goals_xy[0], (2.45, 2.0))


@pytest.mark.parametrize("d", LEVELS)
def test_gap_geometry(d):
    tile = _smooth_tile("gap", d)
    units, goals = _units(tile)[2:-2, 2:-2], _goals_px(tile) - 2  # inside the 2-px rim
    depth = units.min()
    assert -200 <= depth <= -40 and set(np.unique(units)) == {depth, 0}
    pit_rows = _runs((units == depth).all(axis=1))
    assert len(pit_rows) == 6
    carved = 2 * (round((0.1 + 0.7 * d) / H) // 2)
    assert all(b - a == carved for a, b in pit_rows)
    for k in range(1, 7):  # goal k sits mid-platform before gap k, centred on its landing strip
        gx, gy = goals[k]
        ((y0, y1),) = _runs(units[gx] == 0)
        assert (y0 + y1) // 2 == gy and 24 <= y1 - y0 <= 48
    assert (units[pit_rows[-1][1] + 1 :] == 0).all()  # full-width ground after the last gap


@pytest.mark.parametrize("d", LEVELS)
def test_step_geometry(d):
    tile = _smooth_tile("step", d)
    units, goals = _units(tile), _goals_px(tile)
    rise = round((0.1 + 0.35 * d) / VS)
    assert set(np.unique(units)) == {0, rise, 2 * rise, 3 * rise}
    levels = [units[gx, gy] for gx, gy in goals[1:7]]
    assert levels == [rise, 2 * rise, 3 * rise, 3 * rise, 2 * rise, rise]
    rise_m = 0.1 + 0.35 * d
    seg_lo, seg_hi = round((0.3 + rise_m) / H), round((1.5 + rise_m) / H)
    for k, (gx, gy) in enumerate(goals[1:7], start=1):
        (run,) = [(a, b) for a, b in _runs(units[:, gy] == levels[k - 1]) if a <= gx < b]
        # Segments 3 and 4 share a height, so their runs may merge along a lane.
        assert seg_lo <= run[1] - run[0] < (2 * seg_hi if k in (3, 4) else seg_hi)
    assert goals[1, 0] - 50 < seg_hi  # segment 1 starts at the platform end (2.5 m)
    np.testing.assert_allclose(tile.goals_xy[0], (1.5, 2.0))


@pytest.mark.parametrize("d", LEVELS)
def test_tilt_geometry(d):
    tile = _smooth_tile("tilt", d)
    units, goals = _units(tile), _goals_px(tile)
    assert -200 <= units.min() <= -40  # pit depth 0.2-1.0 m
    incline, last = round(0.25 * d / VS), round((0.1 + 0.15 * d) / VS)
    sides = []
    for k in range(1, 7):
        gx, gy = goals[k]
        side = 1 if gy > 40 else -1
        assert 4 <= abs(gy - 40) < round((0.3 + 0.1 * d) / H)
        profile = units[gx, gy - 10 : gy + 10]
        a = last if k == 6 else incline
        expected = (np.linspace(-a, a, 20) * side).astype(int)
        np.testing.assert_array_equal(profile, expected)  # outer edge +a, inner edge -a
        sides.append(side)
    # stones alternate sides
    assert all(s1 == -s2 for s1, s2 in zip(sides, sides[1:], strict=False))
    assert (units[goals[6, 0] + 17 : -2, 2:-2] == 0).all()  # final platform after the last stone


@pytest.mark.parametrize("name", terrain.TERRAIN_TYPES)
@pytest.mark.parametrize("d", (0.0, 1.0))
def test_common_tile_elements(name, d):
    tile = _smooth_tile(name, d, seed=7)
    units = _units(tile)
    assert tile.heights_m.shape == (360, 80) and tile.heights_m.dtype == np.float32
    assert tile.goals_xy.shape == (8, 2)
    assert (units[:2] == 0).all() and (units[-2:] == 0).all()  # 2-px rim at 0
    assert (units[:, :2] == 0).all() and (units[:, -2:] == 0).all()
    platform = 40 if name == "tilt" else 50  # the first tilt stone may overlap by < 0.45 m
    assert (units[:platform] == 0).all()
    x, y = tile.goals_xy.T
    assert ((x > 0) & (x < 18.0) & (y > 0) & (y < 4.0)).all()
    assert np.all(np.diff(x) > 0) and y[-1] == 2.0
    if name != "tilt":
        assert x[-1] <= 17.55 + 1e-6  # final goal clamp
    if name == "flat":
        assert (units == 0).all()


def test_roughness_is_bounded_and_smooth():
    cfg = dataclasses.replace(TINY, roughness_m=(0.03, 0.03))
    for name in terrain.TERRAIN_TYPES:
        rough = tiles.get_tile_fn(name)(0.5, np.random.default_rng(3), cfg)
        base = tiles.get_tile_fn(name)(0.5, np.random.default_rng(3), cfg, rough=False)
        noise = np.rint((rough.heights_m - base.heights_m) / VS)
        np.testing.assert_array_equal(rough.goals_xy, base.goals_xy)
        assert np.abs(noise).max() <= 6 and noise.std() > 1.5  # int(0.03/0.005) = 6 units
        assert np.abs(np.diff(noise, axis=0)).mean() < noise.std()  # upsampled, not white
    flat = tiles.flat(0.0, np.random.default_rng(0), TINY)
    assert np.abs(flat.heights_m).max() <= 0.06 + 1e-6


def test_build_grid_layout_and_determinism():
    grid = terrain.build_grid(TINY)
    border = 100
    assert grid.heights_m.shape == (2 * 360 + 2 * border, 5 * 80 + 2 * border)
    assert grid.heights_m.dtype == np.float32 and grid.edge_mask.dtype == bool
    np.testing.assert_allclose(grid.heights_m / VS, np.rint(grid.heights_m / VS), atol=1e-3)
    assert (grid.heights_m[:border] == 0).all() and (grid.heights_m[:, -border:] == 0).all()
    assert grid.col_names == terrain.TERRAIN_TYPES
    np.testing.assert_allclose(grid.difficulty, [[0.0] * 5, [1.0] * 5])
    np.testing.assert_allclose(grid.origins[1, 3], (18.0 + 1.0, 3.5 * 4.0, 0.0))
    assert grid.goals_xy.shape == (2, 5, 8, 2)
    for i in range(2):
        for j in range(5):
            x, y = grid.goals_xy[i, j].T
            assert ((i * 18 < x) & (x < (i + 1) * 18) & (j * 4 < y) & (y < (j + 1) * 4)).all()
    # Tile (i, j) sits at world (i*L, j*W): compare with the generator's output there.
    for i, j in ((0, 0), (1, 3)):
        tile = tiles.get_tile_fn(TINY.types[j])(float(i), np.random.default_rng((1, i, j)), TINY)
        x0, y0 = border + i * 360, border + j * 80
        np.testing.assert_array_equal(grid.heights_m[x0 : x0 + 360, y0 : y0 + 80], tile.heights_m)
    again = terrain.build_grid(TINY)
    np.testing.assert_array_equal(again.heights_m, grid.heights_m)
    np.testing.assert_array_equal(again.goals_xy, grid.goals_xy)
    other = terrain.build_grid(dataclasses.replace(TINY, seed=2))
    assert not np.array_equal(other.heights_m, grid.heights_m)
    random_d = terrain.build_grid(dataclasses.replace(TINY, curriculum=False)).difficulty
    assert ((random_d >= 0) & (random_d <= 1)).all() and len(np.unique(random_d)) == 10


def test_lookups_match_numpy_reference():
    grid = terrain.build_grid(TINY)
    hm = terrain.to_heightmap(grid)
    nx, ny = grid.heights_m.shape
    # Exact sample points: height_at returns the stored sample.
    ix = np.random.default_rng(0).integers(0, nx, 64)
    iy = np.random.default_rng(1).integers(0, ny, 64)
    xy = np.stack([ix * H - 5.0, iy * H - 5.0], -1).astype(np.float32)
    np.testing.assert_array_equal(heightmap.height_at(hm, xy), grid.heights_m[ix, iy])
    # Random points, 0.1 m beyond the grid on all sides, and away from cell boundaries.
    rng = np.random.default_rng(2)
    cells = rng.integers(-2, [nx + 2, ny + 2], (2000, 2)) + rng.uniform(0.05, 0.45, (2000, 2))
    pts = (cells * H - 5.0).astype(np.float32).reshape(40, 50, 2)
    fx, fy = np.floor(cells[:, 0]).astype(int), np.floor(cells[:, 1]).astype(int)
    sx, sy = np.clip(fx, 0, nx - 2), np.clip(fy, 0, ny - 2)
    h = grid.heights_m
    scan_ref = np.minimum(np.minimum(h[sx, sy], h[sx + 1, sy]), h[sx, sy + 1])
    nearest = np.clip(fx, 0, nx - 1), np.clip(fy, 0, ny - 1)  # fractions < 0.5 round down

    def look(p):
        return (
            heightmap.height_at(hm, p),
            heightmap.scandot_heights(hm, p),
            heightmap.edge_at(hm, p),
        )

    lookups = jax.jit(jax.vmap(look))
    near, scan, edge = (np.asarray(a).reshape(-1) for a in lookups(jnp.asarray(pts)))
    np.testing.assert_array_equal(near, h[nearest])
    np.testing.assert_array_equal(scan, scan_ref)
    np.testing.assert_array_equal(edge, grid.edge_mask[nearest])


def test_edge_mask_marks_known_edges():
    cfg = dataclasses.replace(SMOOTH, num_rows=1, num_cols=1)
    heights = np.zeros((360, 80), np.float32)
    heights[100:120] = 0.2  # marked rise and fall
    heights[200:220] = 0.075  # exactly at the threshold: not marked
    heights[260:280] = 0.08  # 16 units > 15: marked
    heights[300] = -0.3  # one-cell trench, lower than both neighbours
    heights[:, 60:] += 0.5  # a lateral (y) edge: never marked
    heights[:50, 60:] = 0.0
    tile = tiles.Tile(heights, np.zeros((8, 2), np.float32))
    grid = terrain.assemble([[tile]], cfg, [0])
    expected = np.zeros(360, bool)
    for cell in (99, 120, 259, 280, 300):
        expected[cell - 1 : cell + 2] = True
    expected_lat = expected.copy()
    expected_lat[48:51] = True  # the 0.5 m rise at x = 2.5 m in the y >= 3 m part
    expected_lat[359] = True  # the drop to the border: the border cell is lower, dilated onto 359
    mask = grid.edge_mask[100:460, 100:180]
    np.testing.assert_array_equal(mask[:, 30], expected)
    np.testing.assert_array_equal(mask[:, 70], expected_lat)
    hm = terrain.to_heightmap(grid)
    assert bool(heightmap.edge_at(hm, jnp.array([4.95, 1.0])))  # cell 99: lower side of the rise
    assert not bool(heightmap.edge_at(hm, jnp.array([5.5, 1.0])))  # on top of the block


def test_hfield_round_trip_with_mujoco():
    cfg = terrain.TerrainConfig(
        num_rows=1, num_cols=1, tile_length_m=1.0, tile_width_m=0.5, border_m=0.25
    )
    rng = np.random.default_rng(0)
    tile = tiles.Tile(rng.uniform(-0.3, 0.5, (20, 10)).astype(np.float32), np.zeros((8, 2)))
    grid = terrain.assemble([[tile]], cfg, [0])
    p = terrain.hfield_params(grid)
    size, pos = " ".join(map(str, p["size"])), " ".join(map(str, p["pos"]))
    xml = f"""<mujoco><asset><hfield name="ground" nrow="{p["nrow"]}" ncol="{p["ncol"]}"
      size="{size}"/></asset><worldbody><geom type="hfield" hfield="ground" pos="{pos}"/>
      </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    assert p["data"].min() >= 0.0 and p["data"].max() <= 1.0
    model.hfield_data[:] = p["data"]
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    nx, ny = grid.heights_m.shape
    # Every sample, nudged inwards so rays at the rim stay inside the geom.
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    xy = np.stack([ix * H - 0.25, iy * H - 0.25], -1).reshape(-1, 2)
    xy += np.where(np.stack([ix, iy], -1).reshape(-1, 2) < (nx - 1, ny - 1), 1e-6, -1e-6)
    expected = np.asarray(heightmap.height_at(terrain.to_heightmap(grid), jnp.asarray(xy)))
    geom_id = np.zeros(1, np.int32)
    for (x, y), z in zip(xy, expected, strict=True):
        dist = mujoco.mj_ray(
            model, data, np.array([x, y, 5.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geom_id
        )
        assert dist > 0 and abs((5.0 - dist) - z) < 1e-3
    # Between the samples: surface_at is MuJoCo's triangulated surface.
    xy = rng.uniform((-0.25, -0.25), ((nx - 1) * H - 0.25, (ny - 1) * H - 0.25), (300, 2))
    expected = np.asarray(heightmap.surface_at(terrain.to_heightmap(grid), jnp.asarray(xy)))
    for (x, y), z in zip(xy, expected, strict=True):
        dist = mujoco.mj_ray(
            model, data, np.array([x, y, 5.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geom_id
        )
        assert dist > 0 and abs((5.0 - dist) - z) < 1e-4
    nearest = np.asarray(heightmap.height_at(terrain.to_heightmap(grid), jnp.asarray(xy)))
    assert np.abs(nearest - expected).max() > 0.05  # the rough tile tells them apart


def _both_gradients(units: np.ndarray) -> float:
    """Fraction of cells whose height changes along x and along y (curved surfaces)."""
    gx, gy = np.diff(units, axis=0)[:, :-1] != 0, np.diff(units, axis=1)[:-1] != 0
    return float((gx & gy).mean())


def test_rocky_field_deterministic_and_unlike_training():
    assert "rocky" not in tiles.registered_types()
    one = terrain.rocky_field(5, TINY)
    assert one.heights_m.shape == (560, 280) and list(one.col_types) == [-1]
    np.testing.assert_array_equal(one.heights_m, terrain.rocky_field(5, TINY).heights_m)
    assert not np.array_equal(one.heights_m, terrain.rocky_field(6, TINY).heights_m)
    x0, x1, y0, y1 = one.field_extent_m[0, 0]
    goals = one.goals_xy[0, 0]
    assert goals.shape == (8, 2) and (goals[:, 1] == 2.0).all()  # straight line
    assert x0 >= 2.5 and goals[-1, 0] > x1 and (goals[:-1, 0] < x1).all()
    np.testing.assert_allclose(one.final_goals[0, 0], goals[-1])
    assert (y0, y1) == (0.0, 4.0)
    multi = terrain.rocky_field([[1, 2, 3]], TINY)
    assert multi.goals_xy.shape == (1, 3, 8, 2) and multi.field_extent_m[0, 2, 2] == 8.0
    smooth = terrain.rocky_field(5, SMOOTH).heights_m[100:460, 100:180]
    units = np.rint(smooth / VS).astype(int)
    start, field = units[: round(x0 / H)], units[round(x0 / H) : round(x1 / H)]
    assert (start == 0).all() and (units[round(x1 / H) :] == 0).all()
    assert field.min() >= 0 and 0.08 <= field.max() * VS <= 0.30 + 1e-9
    assert len(np.unique(field)) > 30 and _both_gradients(field) > 0.15
    for name in terrain.TERRAIN_TYPES:  # training tiles are plateaus, ramps and pits
        for d in LEVELS:
            assert _both_gradients(_units(_smooth_tile(name, d))) < 0.03


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(types=("tilt", "stairs")), r"unknown terrain types \['stairs'\]; registered types"),
        (dict(proportions=(0.5, 0.5)), "proportions has 2 entries but types has 5"),
        (dict(proportions=(0.2, 0.2, 0.2, 0.2, 0.1)), "sum to 1"),
        (dict(proportions=(0.6, 0.6, -0.2, 0.0, 0.0)), "sum to 1"),
        (dict(tile_length_m=18.02), "tile_length_m=18.02 must be a multiple"),
        (dict(tile_width_m=0.0), "tile_width_m must be positive"),
        (dict(horizontal_scale_m=-0.05), "horizontal_scale_m must be positive"),
        (dict(roughness_m=(0.06, 0.02)), "0 <= lo <= hi"),
        (dict(roughness_m=(-0.01, 0.02)), "0 <= lo <= hi"),
        (dict(num_rows=0), "num_rows must be an integer >= 1"),
        (dict(num_cols=2.5), "num_cols must be an integer >= 1"),
        (dict(num_goals=1), "num_goals must be an integer >= 2"),
        (dict(border_m=-1.0), "border_m must be >= 0"),
        (dict(edge_threshold_m=0.0), "edge_threshold_m must be positive"),
    ],
)
def test_bad_config_raises(change, message):
    with pytest.raises(ValueError, match=message):
        terrain.build_grid(dataclasses.replace(TINY, **change))


def test_register_tile(monkeypatch):
    monkeypatch.setattr(tiles, "_REGISTRY", dict(tiles._REGISTRY))

    def ramp(difficulty, rng, cfg):
        x = np.arange(cfg.tile_length_px) * cfg.horizontal_scale_m
        heights = np.tile((0.02 * difficulty * x)[:, None], (1, cfg.tile_width_px))
        goals = np.stack([np.linspace(1, 17, cfg.num_goals), np.full(cfg.num_goals, 2.0)], -1)
        return tiles.Tile(heights.astype(np.float32), goals)

    tiles.register_tile("ramp", ramp)
    with pytest.raises(ValueError, match="already registered"):
        tiles.register_tile("ramp", ramp)
    cfg = dataclasses.replace(TINY, num_cols=2, types=("flat", "ramp"), proportions=(0.5, 0.5))
    grid = terrain.build_grid(cfg)
    assert grid.col_names == ("flat", "ramp")
    expected = np.rint(ramp(1.0, None, cfg).heights_m / VS) * VS
    np.testing.assert_allclose(grid.heights_m[460:820, 180:260], expected, atol=1e-6)
    np.testing.assert_allclose(grid.goals_xy[1, 1, :, 0], np.linspace(19, 35, 8))


def test_save_png(tmp_path):
    grid = terrain.build_grid(dataclasses.replace(TINY, num_rows=1, num_cols=2))
    terrain.save_png(grid, str(tmp_path / "grid.png"), dpi=40)
    assert (tmp_path / "grid.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
