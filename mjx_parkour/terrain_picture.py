"""A top-down picture of the training terrain grid, or of rocky evaluation fields.

  python -m mjx_parkour.terrain_picture out=terrain.png [rows=N] [cols=M] [seed=S] [rocky=true]

Heights, each tile's waypoints and the column types, drawn by ``envs.terrain.save_png``; the
command line lives here, beside the other entry points, since envs/ never imports mjx_parkour/.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from envs import terrain
from mjx_parkour.config import cli, configlib


@dataclasses.dataclass(frozen=True, kw_only=True)
class TerrainPictureArgs:
    """The command line of ``python -m mjx_parkour.terrain_picture``.

    Attributes:
        out: the PNG.
        rows: tile rows (difficulty levels); none takes TerrainConfig's (rocky: 1).
        cols: tile columns (types); none takes TerrainConfig's (rocky: 1).
        seed: the grid's seed (rocky: the first field's; the others follow it).
        rocky: rocky evaluation fields instead of the training grid.
    """

    out: Path
    rows: int | None = None
    cols: int | None = None
    seed: int = 1
    rocky: bool = False

    def validate(self) -> None:
        for key in ("rows", "cols"):
            value = getattr(self, key)
            if value is not None and value < 1:
                raise configlib.ConfigError(f"{key} must be >= 1, got {value}")


def build(args: TerrainPictureArgs) -> terrain.TerrainGrid:
    """The grid the arguments describe."""
    if args.rocky:
        rows, cols = args.rows or 1, args.cols or 1
        seeds = args.seed + np.arange(rows * cols).reshape(rows, cols)
        return terrain.rocky_field(seeds, terrain.TerrainConfig())
    cfg = terrain.TerrainConfig(seed=args.seed)
    rows, cols = args.rows or cfg.num_rows, args.cols or cfg.num_cols
    return terrain.build_grid(dataclasses.replace(cfg, num_rows=rows, num_cols=cols))


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit code (2 for bad arguments or an unwritable path)."""
    return cli.run(TerrainPictureArgs, _draw, argv, __doc__)


def _draw(args: TerrainPictureArgs) -> int:
    grid = build(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    terrain.save_png(grid, str(args.out))
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
