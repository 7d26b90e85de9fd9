"""One JSON row per training run: the learning check's curve and where it got to.

Reads each run directory's config.json and metrics.jsonl (written by `python -m mjx_parkour.train`)
and prints, with the usual provenance, the config, env count, iterations and wall time reached,
the mean terrain level at the first and last logged chunk and its minimum in between, and the
curve of terrain level, episode reward and episode length at every logged chunk.

  python benchmarks/learning_summary.py RUN_DIR [RUN_DIR ...] [--device "cpu: 2 cores"] \
      --out benchmarks/results/learning.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import common  # noqa: E402
from mjx_parkour import metrics  # noqa: E402

CURVE_KEYS = {
    "terrain_level": metrics.TERRAIN_LEVEL_KEY,
    "episode_reward": metrics.REWARD_KEY,
    "episode_length": metrics.EPISODE_LENGTH_KEY,
}


def summarize(run_dir: Path, device: str | None = None, note: str | None = None) -> dict:
    cfg = json.loads((run_dir / "config.json").read_text())
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    if not rows:
        raise ValueError(f"{run_dir}/metrics.jsonl has no rows")
    level = [r[metrics.TERRAIN_LEVEL_KEY] for r in rows]
    row = common.row(
        "learning_check",
        run_dir=str(run_dir),
        config=cfg["name"],
        actor=cfg["network"]["actor"],
        num_envs=cfg["env"]["num_envs"],
        grid=[cfg["env"]["terrain"]["num_rows"], cfg["env"]["terrain"]["num_cols"]],
        iterations=rows[-1][metrics.ITERATION_KEY],
        env_steps=rows[-1]["step"],
        train_wall_s=round(rows[-1]["wall_time"] - rows[0]["wall_time"] + rows[0]["perf/chunk_s"]),
        terrain_level_first=round(level[0], 3),
        terrain_level_min=round(min(level), 3),
        terrain_level_last=round(level[-1], 3),
        # The curriculum's mean level saturates near 6 (fidelity_audit.md): how fast it rises
        # separates runs, not where it ends.
        first_iteration_at_level={
            str(k): next(
                (r[metrics.ITERATION_KEY] for r, x in zip(rows, level, strict=True) if x >= k),
                None,
            )
            for k in (1, 2, 3, 4, 5)
        },
        robot={k: cfg["env"]["robot"][k] for k in ("trunk_shape", "leg_collisions")},
        episode_reward_last=round(rows[-1][metrics.REWARD_KEY], 3),
        curve={
            "iteration": [r[metrics.ITERATION_KEY] for r in rows],
            **{name: [round(r[key], 4) for r in rows] for name, key in CURVE_KEYS.items()},
        },
    )
    if device:  # the training ran elsewhere than this summary (e.g. a CPU run summarised later)
        row["device"] = device
    if note:
        row["note"] = note
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("run_dirs", nargs="+", type=Path)
    p.add_argument("--device", default=None, help="where the runs trained, if not here")
    p.add_argument("--note", default=None, help="e.g. the training command")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    for run_dir in args.run_dirs:
        common.emit(summarize(run_dir, args.device, args.note), args.out)


if __name__ == "__main__":
    main()
