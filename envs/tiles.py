"""Tile generators: the five Extreme Parkour types, roughness, and the rocky evaluation field.

A tile generator is ``fn(difficulty, rng, cfg) -> Tile``. Inside a generator arrays are indexed
``[x_px, y_px]`` (x forward, y lateral) and heights are integer multiples of
``cfg.vertical_scale_m``; the returned ``Tile`` holds metres. The built-ins follow §4.3-4.4 of
``shared/reference/extreme_parkour.md`` (legged_gym ``utils/terrain.py``), with pixel sizes derived
from metres so that other grid scales work too.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple, Protocol

import numpy as np

_PLATFORM_M = 2.5  # flat start platform [0, 2.5) m at height 0
_PAD_M = 0.1  # rim reset to 0 on all four tile edges (2 px at 0.05 m)
_LANE_Y_M = (-0.4, 0.4)  # lateral lane offset range of hurdle/flat/step/gap obstacles
_ROUGHNESS_SPACING_M = 0.075  # coarse noise grid, bilinearly upsampled


class Tile(NamedTuple):
    """One generated tile.

    Attributes:
        heights_m: [L_px, W_px] float32 heights in metres, indexed [x, y].
        goals_xy: [num_goals, 2] waypoints in tile-local metres.
    """

    heights_m: np.ndarray
    goals_xy: np.ndarray


class TileParams(Protocol):
    """What a tile generator reads of its config: ``envs.terrain.TerrainConfig`` has all of it."""

    @property
    def tile_length_m(self) -> float: ...
    @property
    def tile_width_m(self) -> float: ...
    @property
    def horizontal_scale_m(self) -> float: ...
    @property
    def vertical_scale_m(self) -> float: ...
    @property
    def num_goals(self) -> int: ...
    @property
    def roughness_m(self) -> tuple[float, float]: ...
    @property
    def tile_length_px(self) -> int: ...
    @property
    def tile_width_px(self) -> int: ...


TileFn = Callable[[float, np.random.Generator, TileParams], Tile]


class _Geom(NamedTuple):
    length: int  # tile length in px (x)
    width: int  # tile width in px (y)
    mid: int  # lateral centre line in px
    platform: int  # start platform length in px
    h: float
    vs: float


def _geom(cfg: TileParams) -> _Geom:
    h, width = cfg.horizontal_scale_m, round(cfg.tile_width_m / cfg.horizontal_scale_m)
    length = round(cfg.tile_length_m / h)
    return _Geom(length, width, width // 2, round(_PLATFORM_M / h), h, cfg.vertical_scale_m)


def _lane(g: _Geom) -> tuple[int, int]:
    return round(_LANE_Y_M[0] / g.h), round(_LANE_Y_M[1] / g.h)


def _clamp_final_x(x_px: int, g: _Geom) -> float:
    # Original: `length - 0.5 // h`; 0.5 // 0.05 == 9.0 in floating point, hence 351 px, not 350.
    return float(x_px) if x_px <= g.length else g.length - 0.5 // g.h


def add_roughness(units: np.ndarray, rng: np.random.Generator, cfg: TileParams) -> np.ndarray:
    """Adds the uniform roughness of §4.3 to an integer height map (in vertical units).

    Amplitude a ~ U(roughness_m) once per tile; integer noise in [int(-a/vs), int(a/vs)] on a
    0.075 m coarse grid spanning the tile, bilinearly upsampled to the tile pixels and rounded.

    Args:
        units: [L_px, W_px] integer heights in vertical units.
        rng: host generator.
        cfg: terrain config (roughness_m, scales).

    Returns:
        [L_px, W_px] int32 heights with the noise added.
    """
    amp = rng.uniform(*cfg.roughness_m)
    lo, hi = int(-amp / cfg.vertical_scale_m), int(amp / cfg.vertical_scale_m)
    length, width = units.shape
    nx = max(2, int(length * cfg.horizontal_scale_m / _ROUGHNESS_SPACING_M + 1e-9))
    ny = max(2, int(width * cfg.horizontal_scale_m / _ROUGHNESS_SPACING_M + 1e-9))
    coarse = rng.integers(lo, hi + 1, size=(nx, ny)).astype(np.float64)
    # Like the original (scipy interp2d on linspace(0, size_m, n)), the fine samples span the
    # tile end to end, so their spacing is slightly larger than the horizontal scale.
    fine = _upsample_axis(_upsample_axis(coarse, length, axis=0), width, axis=1)
    return units + np.rint(fine).astype(np.int32)


def _upsample_axis(a: np.ndarray, n: int, axis: int) -> np.ndarray:
    pos = np.linspace(0.0, a.shape[axis] - 1, n)
    i0 = np.minimum(np.floor(pos).astype(int), a.shape[axis] - 2)
    w = pos - i0
    lo, hi = np.take(a, i0, axis=axis), np.take(a, i0 + 1, axis=axis)
    w = w[:, None] if axis == 0 else w[None, :]
    return (1.0 - w) * lo + w * hi


def _finish(
    units: np.ndarray,
    goals_px: np.ndarray,
    rng: np.random.Generator,
    cfg: TileParams,
    rough: bool,
) -> Tile:
    g = _geom(cfg)
    pad = round(_PAD_M / g.h)
    if pad > 0:
        units[:pad, :] = units[-pad:, :] = 0
        units[:, :pad] = units[:, -pad:] = 0
    if rough:  # added last, over the whole tile including pits, obstacles and the rim
        units = add_roughness(units, rng, cfg)
    heights = (units * g.vs).astype(np.float32)
    return Tile(heights, (goals_px * g.h).astype(np.float32))


def _hurdle_course(d: float, rng: np.random.Generator, cfg: TileParams, *, flat: bool) -> tuple:
    g = _geom(cfg)
    units = np.zeros((g.length, g.width), np.int32)
    goals = np.zeros((cfg.num_goals, 2))
    x_range = (1.5, 2.4) if flat else (1.2, 2.2)
    x_lo, x_hi = round(x_range[0] / g.h), round(x_range[1] / g.h)
    y_lo, y_hi = _lane(g)
    # Flat draws no bar width: the original passes one but it has no geometric effect.
    half_w = 0 if flat else round(rng.uniform(0.4, 0.8) / g.h)
    # Even-pixel carving (weakness #12): a hurdle is [x - t//2, x + t//2) px.
    half_t = round((0.1 + 0.3 * d) / g.h) // 2
    z_lo, z_hi = round((0.1 + 0.1 * d) / g.vs), round((0.15 + 0.25 * d) / g.vs)
    x = g.platform
    goals[0] = (g.platform - 1, g.mid)
    for k in range(cfg.num_goals - 2):
        rand_x, rand_y = int(rng.integers(x_lo, x_hi)), int(rng.integers(y_lo, y_hi))
        x += rand_x
        if not flat:
            y0, y1 = max(g.mid + rand_y - half_w, 0), g.mid + rand_y + half_w
            units[x - half_t : x + half_t, y0:y1] = rng.integers(z_lo, z_hi)
        goals[k + 1] = (x - rand_x // 2, g.mid + rand_y)
    goals[-1] = (_clamp_final_x(x + int(rng.integers(x_lo, x_hi)), g), g.mid)
    return units, goals


def hurdle(
    difficulty: float, rng: np.random.Generator, cfg: TileParams, *, rough: bool = True
) -> Tile:
    """Six hurdles, heights U[0.10+0.10d, 0.15+0.25d) m, thickness 0.1+0.3d m (even px)."""
    units, goals = _hurdle_course(difficulty, rng, cfg, flat=False)
    return _finish(units, goals, rng, cfg, rough)


def flat(
    difficulty: float, rng: np.random.Generator, cfg: TileParams, *, rough: bool = True
) -> Tile:
    """Flat ground (roughness only) with zig-zag waypoints spaced 1.50-2.35 m."""
    units, goals = _hurdle_course(difficulty, rng, cfg, flat=True)
    return _finish(units, goals, rng, cfg, rough)


def step(
    difficulty: float, rng: np.random.Generator, cfg: TileParams, *, rough: bool = True
) -> Tile:
    """Steps up three rises of 0.1+0.35d m, a two-segment plateau, then down three."""
    g = _geom(cfg)
    units = np.zeros((g.length, g.width), np.int32)
    goals = np.zeros((cfg.num_goals, 2))
    rise_m = 0.1 + 0.35 * difficulty
    x_lo, x_hi = round((0.3 + rise_m) / g.h), round((1.5 + rise_m) / g.h)
    y_lo, y_hi = _lane(g)
    rise = round(rise_m / g.vs)
    half_w = round(rng.uniform(0.5, 1.0) / g.h)
    n, x, level = cfg.num_goals - 2, g.platform, 0
    goals[0] = (g.platform - round(1.0 / g.h), g.mid)
    for k in range(n):
        rand_x, rand_y = int(rng.integers(x_lo, x_hi)), int(rng.integers(y_lo, y_hi))
        level += rise if k < n // 2 else (-rise if k > n // 2 else 0)
        y0, y1 = max(g.mid + rand_y - half_w, 0), g.mid + rand_y + half_w
        units[x : x + rand_x, y0:y1] = level
        x += rand_x
        goals[k + 1] = (x - rand_x // 2, g.mid + rand_y)
    goals[-1] = (_clamp_final_x(x + int(rng.integers(x_lo, x_hi)), g), g.mid)
    return _finish(units, goals, rng, cfg, rough)


def gap(
    difficulty: float, rng: np.random.Generator, cfg: TileParams, *, rough: bool = True
) -> Tile:
    """Six full-width gaps of 0.1+0.7d m (even px) between lane-wide landing strips."""
    g = _geom(cfg)
    units = np.zeros((g.length, g.width), np.int32)
    goals = np.zeros((cfg.num_goals, 2))
    gap_px = round((0.1 + 0.7 * difficulty) / g.h)
    x_lo, x_hi = round(0.8 / g.h) + gap_px, round(1.5 / g.h) + gap_px
    y_lo, y_hi = _lane(g)
    depth = -round(rng.uniform(0.2, 1.0) / g.vs)
    half_w = round(rng.uniform(0.6, 1.2) / g.h)
    x = last_x = g.platform
    goals[0] = (g.platform - 1, g.mid)
    for k in range(cfg.num_goals - 2):
        rand_x = int(rng.integers(x_lo, x_hi))
        x += rand_x
        rand_y = int(rng.integers(y_lo, y_hi))
        # Even-pixel carving (weakness #12): the gap is [x - g//2, x + g//2) px.
        units[x - gap_px // 2 : x + gap_px // 2, :] = depth
        units[last_x:x, : max(g.mid + rand_y - half_w, 0)] = depth
        units[last_x:x, g.mid + rand_y + half_w :] = depth
        last_x = x
        goals[k + 1] = (x - rand_x // 2, g.mid + rand_y)
    goals[-1] = (_clamp_final_x(x + int(rng.integers(x_lo, x_hi)), g), g.mid)
    return _finish(units, goals, rng, cfg, rough)


def tilt(
    difficulty: float, rng: np.random.Generator, cfg: TileParams, *, rough: bool = True
) -> Tile:
    """Alternating tilted stones over a pit ("parkour" type); incline 0.25d m, last 0.1+0.15d m."""
    d, g = difficulty, _geom(cfg)
    units = np.full((g.length, g.width), -round(rng.uniform(0.2, 1.0) / g.vs), np.int32)
    goals = np.zeros((cfg.num_goals, 2))
    stone = round(2 * round(rng.uniform(0.9 - 0.3 * d, 1.0 - 0.2 * d) / 2.0, 1) / g.h)
    r_lo, r_hi = stone + round(-0.1 / g.h), stone + round((0.1 + 0.3 * d) / g.h)
    y_lo, y_hi = round(0.2 / g.h), round((0.3 + 0.1 * d) / g.h)
    units[: g.platform, :] = 0
    half_y, last_len = round(1.0 / g.h) // 2, round(1.6 / g.h)
    incline, last_incline = round(0.25 * d / g.vs), round((0.25 * d + 0.1 - 0.1 * d) / g.vs)
    # The extra r_0 draw lets the first stone overlap the start platform (by up to 0.45 m).
    x = g.platform - int(rng.integers(r_lo, r_hi)) + stone // 2
    goals[0] = (g.platform - stone // 2, g.mid)
    side = int(rng.integers(0, 2))
    n = cfg.num_goals - 2
    for k in range(n):
        x += int(rng.integers(r_lo, r_hi))
        sign = 1 if side else -1
        y = g.mid + sign * int(rng.integers(y_lo, y_hi))
        length, a = (last_len, last_incline) if k == n - 1 else (stone, incline)
        if k == n - 1:
            x += last_len // 4
        # Edge away from the centre line at +a; int() truncates towards zero as in the original.
        profile = (np.linspace(-a, a, 2 * half_y) * sign).astype(np.int32)
        units[x - length // 2 : x + length // 2, y - half_y : y + half_y] = profile[None, :]
        goals[k + 1] = (x, y)
        side = 1 - side
    final_x = x + 2 * int(rng.integers(r_lo, r_hi))  # not clamped to the tile, as in the original
    # Final platform starts 1 px (round(0.05 // h)) after the last stone: a 0.05 m slot remains.
    units[x + last_len // 2 + round(0.05 // g.h) :, :] = 0
    goals[-1] = (final_x, g.mid)
    return _finish(units, goals, rng, cfg, rough)


_REGISTRY: dict[str, TileFn] = dict(tilt=tilt, hurdle=hurdle, flat=flat, step=step, gap=gap)


def register_tile(name: str, fn: TileFn, *, overwrite: bool = False) -> None:
    """Registers a training tile type usable in ``TerrainConfig.types``.

    Args:
        name: type name.
        fn: ``fn(difficulty, rng, cfg) -> Tile`` with heights [L_px, W_px] and cfg.num_goals goals.
        overwrite: replace an existing entry instead of raising.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"tile type name must be a non-empty string, got {name!r}")
    if not callable(fn):
        raise ValueError(f"tile generator for {name!r} must be callable, got {fn!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"tile type {name!r} is already registered; pass overwrite=True")
    _REGISTRY[name] = fn


def registered_types() -> tuple[str, ...]:
    """Names of all registered training tile types, in registration order."""
    return tuple(_REGISTRY)


def get_tile_fn(name: str) -> TileFn:
    """Returns the generator registered under ``name`` (ValueError lists the valid names)."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown tile type {name!r}; registered types: {registered_types()}")
    return _REGISTRY[name]


@dataclasses.dataclass(frozen=True, kw_only=True)
class RockyConfig:
    """Rocky evaluation field (never a training type).

    Tile-local layout: flat start [0, start_m), a rock field x in [start_m, start_m +
    field_length_m) across the full tile width, then flat ground. Rocks are irregular ellipsoidal
    boulders: count ~ randint(num_rocks) inclusive, major radius U(radius_m), minor/major ratio
    U(aspect), random yaw, outline radius modulated by 2nd and 3rd angular harmonics of
    amplitude U(-lobe_amplitude, lobe_amplitude) each, profile height * (1 - rho^2)^p with p ~
    U(profile_exponent) and peak U(height_m). Centres are uniform (random spacing, overlaps merge
    by maximum). Roughness from the terrain config is added on top. Goals lie on the centre line:
    goal 0 at start_m - 0.5, goals 1..n-2 evenly inside the field (centres of n-2 equal slices),
    the last at field end + goal_beyond_m.
    """

    start_m: float = 3.0
    field_length_m: float = 8.0
    num_rocks: tuple[int, int] = (60, 120)
    radius_m: tuple[float, float] = (0.15, 0.45)
    height_m: tuple[float, float] = (0.08, 0.30)
    aspect: tuple[float, float] = (0.6, 1.0)
    lobe_amplitude: float = 0.15
    profile_exponent: tuple[float, float] = (0.4, 1.0)
    goal_beyond_m: float = 2.0

    def validate(self, tile_length_m: float) -> RockyConfig:
        """Raises ValueError unless the field fits a tile of the given length."""
        if self.start_m < _PLATFORM_M:
            raise ValueError(f"rocky start_m must be >= {_PLATFORM_M} m, got {self.start_m}")
        end = self.start_m + self.field_length_m + self.goal_beyond_m
        if self.field_length_m <= 0 or self.goal_beyond_m <= 0 or end >= tile_length_m:
            raise ValueError(
                f"rocky field needs field_length_m > 0, goal_beyond_m > 0 and start + field + "
                f"goal_beyond ({end} m) < tile_length_m ({tile_length_m} m)"
            )
        for name in ("num_rocks", "radius_m", "height_m", "aspect", "profile_exponent"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"rocky {name} must satisfy 0 < lo <= hi, got {(lo, hi)}")
        if not 0 <= self.lobe_amplitude < 0.5:
            raise ValueError(f"rocky lobe_amplitude must be in [0, 0.5), got {self.lobe_amplitude}")
        reach = 2 * self.radius_m[1] * (1 + 2 * self.lobe_amplitude)
        if self.field_length_m <= reach:
            raise ValueError(f"rocky field_length_m must exceed the largest rock ({reach:.2f} m)")
        return self


def _stamp_rock(z: np.ndarray, rng: np.random.Generator, rc: RockyConfig, x0: float, h: float):
    major = rng.uniform(*rc.radius_m)
    minor = major * rng.uniform(*rc.aspect)
    reach = major * (1 + 2 * rc.lobe_amplitude)  # outline bound, keeps rocks inside the field
    cx = rng.uniform(x0 + reach, x0 + rc.field_length_m - reach)
    cy = rng.uniform(0.0, z.shape[1] * h)
    yaw, peak = rng.uniform(0, np.pi), rng.uniform(*rc.height_m)
    power = rng.uniform(*rc.profile_exponent)
    lobes = rng.uniform(-rc.lobe_amplitude, rc.lobe_amplitude, 2)
    phases = rng.uniform(0, 2 * np.pi, 2)
    ix = np.arange(max(int((cx - reach) / h), 0), min(int((cx + reach) / h) + 2, z.shape[0]))
    iy = np.arange(max(int((cy - reach) / h), 0), min(int((cy + reach) / h) + 2, z.shape[1]))
    dx, dy = ix[:, None] * h - cx, iy[None, :] * h - cy
    u = (np.cos(yaw) * dx + np.sin(yaw) * dy) / major
    v = (-np.sin(yaw) * dx + np.cos(yaw) * dy) / minor
    phi = np.arctan2(v, u)
    outline = 1 + lobes[0] * np.cos(2 * phi + phases[0]) + lobes[1] * np.cos(3 * phi + phases[1])
    rho2 = (u**2 + v**2) / outline**2
    rock = peak * np.clip(1.0 - rho2, 0.0, None) ** power
    window = z[ix[0] : ix[-1] + 1, iy[0] : iy[-1] + 1]
    np.maximum(window, rock, out=window)


def rocky_tile(
    rng: np.random.Generator, cfg: TileParams, rocky: RockyConfig, *, rough: bool = True
) -> tuple[Tile, np.ndarray]:
    """One rocky evaluation tile (see RockyConfig for the parameters).

    Args:
        rng: host generator.
        cfg: terrain config (tile size, scales, num_goals, roughness_m).
        rocky: rock field parameters.
        rough: add roughness on top.

    Returns:
        (tile, extent) where extent is [4] tile-local (x0, x1, y0, y1) metres of the rock field.
    """
    g = _geom(cfg)
    rocky.validate(cfg.tile_length_m)
    z = np.zeros((g.length, g.width))
    for _ in range(int(rng.integers(rocky.num_rocks[0], rocky.num_rocks[1] + 1))):
        _stamp_rock(z, rng, rocky, rocky.start_m, g.h)
    units = np.rint(z / g.vs).astype(np.int32)
    if rough:
        units = add_roughness(units, rng, cfg)
    x1 = rocky.start_m + rocky.field_length_m
    inner = rocky.start_m + (np.arange(cfg.num_goals - 2) + 0.5) / max(cfg.num_goals - 2, 1) * (
        rocky.field_length_m
    )
    goals_x = np.concatenate([[rocky.start_m - 0.5], inner, [x1 + rocky.goal_beyond_m]])
    goals = np.stack([goals_x, np.full_like(goals_x, cfg.tile_width_m / 2)], axis=-1)
    extent = np.array([rocky.start_m, x1, 0.0, cfg.tile_width_m], np.float32)
    return Tile((units * g.vs).astype(np.float32), goals.astype(np.float32)), extent
