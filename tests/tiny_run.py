"""The tiny trainer run of the train tests: one program, compiled once a session through the
compilation cache of tests/conftest.py."""

from pathlib import Path

import pytest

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


def rows_without_timings(run_dir: Path) -> list[dict]:
    """The run's metrics.jsonl rows without their timing keys."""
    rows = metrics.read_jsonl(Path(run_dir) / "metrics.jsonl")
    return [{k: v for k, v in r.items() if k not in metrics.TIMING_KEYS} for r in rows]


def full_disk_from(monkeypatch: pytest.MonkeyPatch, iteration: int) -> None:
    """The metrics row of ``iteration`` and every later one go to /dev/full: the OS's own ENOSPC."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    real_write = metrics.JsonlSink.write

    def write(self, step, row):
        if row.get("iteration") == iteration:
            self._file.close()
            self._file = open("/dev/full", "a")  # noqa: SIM115
        real_write(self, step, row)

    monkeypatch.setattr(metrics.JsonlSink, "write", write)
