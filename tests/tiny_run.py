"""The tiny trainer run of the train tests: one program, compiled once a session through the
compilation cache of tests/conftest.py."""

from pathlib import Path

from mjx_parkour.train import metrics

ARGV = [
    "config=smoke",
    "env.num_envs=8",
    "unroll_length=8",
    "iterations_per_chunk=2",
    "num_iterations=4",
    "checkpoint_every=2",
    "dr_start_iteration=3",
]
# Keys of a metrics row that differ between two runs of the same program.
TIMING_KEYS = ("wall_time", "perf/env_steps_per_s", "perf/chunk_s")


def rows_without_timings(run_dir: Path) -> list[dict]:
    """The run's metrics.jsonl rows without their timing keys."""
    rows = metrics.read_jsonl(Path(run_dir) / "metrics.jsonl")
    return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in rows]
