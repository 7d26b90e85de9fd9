"""Parkour terrain grid: config, assembly, edge mask, device height map, MuJoCo hfield, picture.

Conventions (the env relies on these exactly):

- Arrays are indexed ``heights[ix, iy]``: x forward along the course (tile rows = difficulty
  levels), y lateral (tile columns = types). Metres, float32, multiples of vertical_scale_m.
- Sample (ix, iy) sits at world ``(ix*h - border_m, iy*h - border_m)`` with h =
  horizontal_scale_m, so tile (i, j) local point (0, 0) is world ``(i*tile_length_m,
  j*tile_width_m)``. The border is flat ground at height 0.
- The origin (spawn point) of tile (i, j) is world ``(i*L + 1.0, (j + 0.5)*W, 0)``; goals are
  stored in world xy.

Host-side generation is numpy with ``np.random.Generator``; the jnp lookups for use under jit and
vmap live in ``envs/heightmap.py``; tile generators and ``register_tile`` in ``envs/tiles.py``.

The picture's command line: ``python -m mjx_parkour.terrain_picture out=terrain.png``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from envs import heightmap, tiles

TERRAIN_TYPES = ("tilt", "hurdle", "flat", "step", "gap")

_ROCKY_STREAM = 0x524F434B  # mixed into rocky seeds so they never share a stream with training
_SPAWN_X_M = 1.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class TerrainConfig:
    """Training terrain grid (§4.1-4.2); defaults are the A1 parkour values."""

    num_rows: int = 10  # difficulty levels, along x
    num_cols: int = 40  # type columns, along y
    tile_length_m: float = 18.0
    tile_width_m: float = 4.0
    horizontal_scale_m: float = 0.05
    vertical_scale_m: float = 0.005
    border_m: float = 5.0
    num_goals: int = 8
    roughness_m: tuple[float, float] = (0.02, 0.06)
    types: tuple[str, ...] = TERRAIN_TYPES
    proportions: tuple[float, ...] = (0.2,) * 5
    seed: int = 1
    edge_threshold_m: float = 0.075  # x-direction jump (strictly greater) that marks an edge
    curriculum: bool = True  # difficulty = row/(num_rows-1); False: U(0, 1) per tile

    def __post_init__(self):
        # Overrides loaded from JSON arrive as lists; tuples keep the config hashable.
        for name in ("roughness_m", "types", "proportions"):
            object.__setattr__(self, name, tuple(getattr(self, name)))

    @property
    def tile_length_px(self) -> int:
        return round(self.tile_length_m / self.horizontal_scale_m)

    @property
    def tile_width_px(self) -> int:
        return round(self.tile_width_m / self.horizontal_scale_m)

    @property
    def border_px(self) -> int:
        return round(self.border_m / self.horizontal_scale_m)

    def validate(self) -> TerrainConfig:
        """Returns self, or raises ValueError naming the bad field and what is valid."""
        for name, lo in (("num_rows", 1), ("num_cols", 1), ("num_goals", 2), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        for name in ("tile_length_m", "tile_width_m", "horizontal_scale_m", "vertical_scale_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not self.border_m >= 0:
            raise ValueError(f"border_m must be >= 0, got {self.border_m!r}")
        h = self.horizontal_scale_m
        for name in ("tile_length_m", "tile_width_m", "border_m"):
            ratio = getattr(self, name) / h
            if abs(ratio - round(ratio)) > 1e-6:
                raise ValueError(
                    f"{name}={getattr(self, name)} must be a multiple of horizontal_scale_m={h}"
                )
        if len(self.roughness_m) != 2 or not 0 <= self.roughness_m[0] <= self.roughness_m[1]:
            raise ValueError(f"roughness_m must be (lo, hi), 0 <= lo <= hi, got {self.roughness_m}")
        known = tiles.registered_types()
        unknown = [t for t in self.types if t not in known]
        if not self.types or unknown:
            raise ValueError(f"unknown terrain types {unknown or '()'}; registered types: {known}")
        if len(self.proportions) != len(self.types):
            raise ValueError(
                f"proportions has {len(self.proportions)} entries but types has "
                f"{len(self.types)}; give one proportion per type"
            )
        if any(p < 0 for p in self.proportions) or abs(sum(self.proportions) - 1.0) > 1e-6:
            raise ValueError(f"proportions must be >= 0 and sum to 1, got {self.proportions}")
        if not self.edge_threshold_m > 0:
            raise ValueError(f"edge_threshold_m must be positive, got {self.edge_threshold_m!r}")
        return self


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class TerrainGrid:
    """Host-side terrain: the heightfield plus per-tile goals and origins (all world frame)."""

    heights_m: np.ndarray  # [nx, ny] float32, nx = rows*L_px + 2*border_px
    edge_mask: np.ndarray  # [nx, ny] bool
    goals_xy: np.ndarray  # [rows, cols, num_goals, 2] float32 world
    origins: np.ndarray  # [rows, cols, 3] float32 world, z = 0
    col_types: np.ndarray  # [cols] int32 index into cfg.types; -1 = not a training type (rocky)
    difficulty: np.ndarray  # [rows, cols] float32 difficulty each tile was generated with
    cfg: TerrainConfig  # num_rows, num_cols match the grid
    field_extent_m: np.ndarray | None = None  # [rows, cols, 4] world (x0, x1, y0, y1), rocky only

    @property
    def col_names(self) -> tuple[str, ...]:
        """Type name of each column ("rocky" for -1)."""
        return tuple(self.cfg.types[t] if t >= 0 else "rocky" for t in self.col_types)

    @property
    def final_goals(self) -> np.ndarray:
        """[rows, cols, 2] world xy of each tile's last goal."""
        return self.goals_xy[:, :, -1]


def column_types(cfg: TerrainConfig) -> np.ndarray:
    """[num_cols] int32 type per column from cumulative proportions (choice = j/cols + 0.001)."""
    cum = np.cumsum(cfg.proportions)
    last = max(k for k, p in enumerate(cfg.proportions) if p > 0)
    choice = np.arange(cfg.num_cols) / cfg.num_cols + 0.001
    return np.minimum(np.searchsorted(cum, choice, side="right"), last).astype(np.int32)


def build_grid(cfg: TerrainConfig) -> TerrainGrid:
    """Generates the training grid: num_rows x num_cols tiles inside a flat border.

    Tile (i, j) draws from its own ``np.random.default_rng((cfg.seed, i, j))``, so a tile depends
    only on the seed and its position.

    Args:
        cfg: terrain config (validated here).

    Returns:
        The assembled TerrainGrid.
    """
    cfg.validate()
    col_types = column_types(cfg)
    difficulty = np.zeros((cfg.num_rows, cfg.num_cols), np.float32)
    grid = []
    for i in range(cfg.num_rows):
        row = []
        for j in range(cfg.num_cols):
            rng = np.random.default_rng((cfg.seed, i, j))
            if cfg.curriculum:
                d = i / (cfg.num_rows - 1) if cfg.num_rows > 1 else 0.0
            else:
                d = float(rng.uniform(0.0, 1.0))
            difficulty[i, j] = d
            row.append(tiles.get_tile_fn(cfg.types[col_types[j]])(d, rng, cfg))
        grid.append(row)
    return assemble(grid, cfg, col_types, difficulty=difficulty)


def assemble(
    tile_grid: Sequence[Sequence[tiles.Tile]],
    cfg: TerrainConfig,
    col_types: Sequence[int],
    *,
    difficulty: np.ndarray | None = None,
    field_extent_m: np.ndarray | None = None,
) -> TerrainGrid:
    """Places tiles into one heightfield with a flat border; also for hand-made courses.

    Args:
        tile_grid: rows x cols tiles, each heights [L_px, W_px] and goals [cfg.num_goals, 2] local.
        cfg: terrain config; num_rows/num_cols are taken from tile_grid.
        col_types: [cols] index into cfg.types per column, or -1 for a non-training type.
        difficulty: [rows, cols]; default row/(rows-1).
        field_extent_m: [rows, cols, 4] world extents of an evaluation field, if any.

    Returns:
        TerrainGrid with heights quantised to cfg.vertical_scale_m and the edge mask.
    """
    rows, cols = len(tile_grid), len(tile_grid[0]) if len(tile_grid) else 0
    if rows == 0 or cols == 0 or any(len(r) != cols for r in tile_grid):
        raise ValueError("tile_grid must be a non-empty rectangular rows x cols sequence of tiles")
    cfg = dataclasses.replace(cfg, num_rows=rows, num_cols=cols).validate()
    length, width, border = cfg.tile_length_px, cfg.tile_width_px, cfg.border_px
    heights = np.zeros((rows * length + 2 * border, cols * width + 2 * border))
    goals = np.zeros((rows, cols, cfg.num_goals, 2))
    for i, row in enumerate(tile_grid):
        for j, tile in enumerate(row):
            h, g = np.asarray(tile.heights_m), np.asarray(tile.goals_xy)
            if h.shape != (length, width) or g.shape != (cfg.num_goals, 2):
                raise ValueError(
                    f"tile ({i}, {j}) has heights {h.shape} and goals {g.shape}; expected "
                    f"{(length, width)} (tile size / horizontal_scale_m) and {(cfg.num_goals, 2)}"
                )
            if not (np.isfinite(h).all() and np.isfinite(g).all()):
                raise ValueError(f"tile ({i}, {j}) has non-finite heights or goals")
            x0, y0 = border + i * length, border + j * width
            heights[x0 : x0 + length, y0 : y0 + width] = h
            goals[i, j] = g + (i * cfg.tile_length_m, j * cfg.tile_width_m)
    heights = (np.rint(heights / cfg.vertical_scale_m) * cfg.vertical_scale_m).astype(np.float32)
    col_types = np.asarray(col_types, np.int32)
    if col_types.shape != (cols,) or not ((col_types >= -1) & (col_types < len(cfg.types))).all():
        raise ValueError(f"col_types must be [{cols}] ints in [-1, {len(cfg.types)}): {col_types}")
    ii, jj = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    origins = np.stack(
        [ii * cfg.tile_length_m + _SPAWN_X_M, (jj + 0.5) * cfg.tile_width_m, np.zeros_like(ii)], -1
    )
    if difficulty is None:
        difficulty = np.broadcast_to(ii / max(rows - 1, 1), (rows, cols))
    return TerrainGrid(
        heights_m=heights,
        edge_mask=compute_edge_mask(heights, cfg),
        goals_xy=goals.astype(np.float32),
        origins=origins.astype(np.float32),
        col_types=col_types,
        difficulty=np.asarray(difficulty, np.float32),
        cfg=cfg,
        field_extent_m=None if field_extent_m is None else np.asarray(field_extent_m, np.float32),
    )


def compute_edge_mask(heights_m: np.ndarray, cfg: TerrainConfig) -> np.ndarray:
    """Edge mask (§4.6): x jumps > edge_threshold_m mark the lower cell, then dilate ±1 cell in x.

    Args:
        heights_m: [nx, ny] quantised heights.
        cfg: terrain config (edge_threshold_m, vertical_scale_m).

    Returns:
        [nx, ny] bool. Lateral (y-direction) edges are not marked, as in the original.
    """
    units = np.rint(heights_m / cfg.vertical_scale_m).astype(np.int64)
    threshold = round(cfg.edge_threshold_m / cfg.vertical_scale_m, 6)  # 0.075 m -> 15 units
    rise = units[1:] - units[:-1]
    lower = np.zeros(units.shape, bool)
    # The original sums +1/-1 flags, so a 1-cell trench lower than both neighbours cancels and
    # goes unmarked; here it is marked, since it is the lower cell of two edges.
    lower[:-1] |= rise > threshold
    lower[1:] |= -rise > threshold
    mask = lower.copy()
    mask[1:] |= lower[:-1]
    mask[:-1] |= lower[1:]
    return mask


def rocky_field(
    seed: int | Sequence[Sequence[int]],
    cfg: TerrainConfig,
    *,
    rocky: tiles.RockyConfig = tiles.RockyConfig(),  # noqa: B008  (frozen, hence safe as a default)
    rough: bool = True,
) -> TerrainGrid:
    """Rocky evaluation course, never part of the training grid (see RockyConfig).

    Per tile: flat start [0, 3.0) m; a 8 m field x in [3.0, 11.0) m across the full tile width
    with 60-120 irregular ellipsoidal boulders (major radius 0.15-0.45 m, aspect 0.6-1.0, height
    0.08-0.30 m, profile exponent 0.4-1.0, 2nd/3rd harmonic outline wobble up to ±0.15, uniform
    random centres that may overlap); flat ground after it; roughness from cfg on top. The
    waypoints lie on the centre line: 2.5 m, then num_goals-2 evenly inside the field (3.67 ...
    10.33 m for 8 goals), and the last at 13.0 m, beyond the field, so reaching it means
    crossing the field (a detour would leave the tile laterally by more than W/2).

    Args:
        seed: one seed (1 x 1 course) or a rows x cols array of seeds, one per tile.
        cfg: tile size, scales, border, num_goals and roughness; rows/cols come from seed.
        rocky: rock parameters.
        rough: add cfg roughness on top of the rocks.

    Returns:
        TerrainGrid with col_types -1, difficulty 0, final_goals the goal positions and
        field_extent_m the world (x0, x1, y0, y1) of each rock field.
    """
    seeds = np.asarray(seed, np.int64)
    seeds = seeds.reshape(1, 1) if seeds.ndim == 0 else seeds
    if seeds.ndim != 2 or seeds.size == 0 or (seeds < 0).any():
        raise ValueError(f"seed must be an int >= 0 or a 2-D array of them, got {seed!r}")
    cfg = dataclasses.replace(cfg, num_rows=seeds.shape[0], num_cols=seeds.shape[1]).validate()
    grid, extents = [], np.zeros((*seeds.shape, 4), np.float32)
    for i, seed_row in enumerate(seeds):
        row = []
        for j, s in enumerate(seed_row):
            rng = np.random.default_rng((int(s), _ROCKY_STREAM))
            tile, extent = tiles.rocky_tile(rng, cfg, rocky, rough=rough)
            row.append(tile)
            offset = np.array([i * cfg.tile_length_m] * 2 + [j * cfg.tile_width_m] * 2)
            extents[i, j] = extent + offset
        grid.append(row)
    col_types = [-1] * seeds.shape[1]
    return assemble(grid, cfg, col_types, difficulty=np.zeros(seeds.shape), field_extent_m=extents)


def to_heightmap(grid: TerrainGrid) -> heightmap.HeightMap:
    """Copies the grid's heights and edge mask to device arrays."""
    return heightmap.HeightMap(
        heights=jnp.asarray(grid.heights_m, jnp.float32),
        edge_mask=jnp.asarray(grid.edge_mask, bool),
        h=float(grid.cfg.horizontal_scale_m),
        border_m=float(grid.cfg.border_m),
    )


def hfield_params(grid: TerrainGrid) -> dict:
    """MuJoCo ``<hfield>`` and geom parameters that reproduce grid.heights_m in world coordinates.

    MuJoCo hfield rows run along y and columns along x (data index r*ncol + c); the geom spans
    [-rx, rx] x [-ry, ry] around pos and the surface is data*elev + pos_z. Set the data at run
    time (``model.hfield_data``), where MuJoCo does not renormalise it.

    Args:
        grid: terrain grid.

    Returns:
        dict(nrow, ncol, size=(rx, ry, elev, base), pos=(x, y, z), data=[nrow*ncol] float32 in
        [0, 1]).
    """
    heights = grid.heights_m.astype(np.float64)
    nx, ny = heights.shape
    h, border = grid.cfg.horizontal_scale_m, grid.cfg.border_m
    lo = float(heights.min())
    elev = max(float(heights.max()) - lo, 1e-4)
    data = ((heights - lo) / elev).T.reshape(-1).astype(np.float32)
    rx, ry = (nx - 1) * h / 2, (ny - 1) * h / 2
    return dict(
        nrow=ny, ncol=nx, size=(rx, ry, elev, 1.0), pos=(rx - border, ry - border, lo), data=data
    )


def save_png(grid: TerrainGrid, path: str, *, dpi: int = 150) -> None:
    """Writes a top-down heightmap picture with waypoints and column type labels.

    Args:
        grid: terrain grid.
        path: output PNG path.
        dpi: resolution.
    """
    from matplotlib import patches
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cfg = grid.cfg
    nx, ny = grid.heights_m.shape
    extent = (-cfg.border_m, (nx - 1) * cfg.horizontal_scale_m - cfg.border_m)
    extent += (-cfg.border_m, (ny - 1) * cfg.horizontal_scale_m - cfg.border_m)
    fig = Figure(figsize=(12.0, max(3.0, 12.0 * ny / nx) + 0.6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    image = ax.imshow(grid.heights_m.T, origin="lower", extent=extent, cmap="terrain")
    fig.colorbar(image, ax=ax, label="height [m]", fraction=0.03)
    for goals in grid.goals_xy.reshape(-1, cfg.num_goals, 2):
        ax.plot(goals[:, 0], goals[:, 1], "-", color="red", lw=0.5)
        ax.plot(goals[:, 0], goals[:, 1], ".", color="red", ms=2)
    fontsize = max(3.0, min(8.0, 200.0 / cfg.num_cols))
    for j, name in enumerate(grid.col_names):
        y = (j + 0.5) * cfg.tile_width_m
        ax.text(-cfg.border_m / 2, y, name, ha="center", va="center", fontsize=fontsize)
    if grid.field_extent_m is not None:
        for x0, x1, y0, y1 in grid.field_extent_m.reshape(-1, 4):
            ax.add_patch(patches.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="blue"))
    ax.set_xlabel("x [m] (rows: difficulty)")
    ax.set_ylabel("y [m] (columns: type)")
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)


if __name__ == "__main__":  # the picture's command line moved beside the other entry points
    raise SystemExit(
        "error: the terrain picture is now python -m mjx_parkour.terrain_picture out=terrain.png "
        "[rows=N] [cols=M] [seed=S] [rocky=true]"
    )
