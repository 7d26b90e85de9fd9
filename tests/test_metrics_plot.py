"""Tests for mjx_parkour.metrics sinks, the mjx_parkour.plot CLI and the CLIs' terminal logging."""

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_parkour import metrics, plot

REPO = Path(__file__).resolve().parents[1]


def _fake_run(run_dir: Path, name: str | None, scale: float, iterations: int = 5) -> None:
    sink = metrics.JsonlSink(run_dir / plot.METRICS_FILE)
    for it in range(iterations):
        sink.write(
            (it + 1) * 1000,
            {
                "iteration": it,
                metrics.TERRAIN_LEVEL_KEY: scale * it,
                metrics.REWARD_KEY: np.float32(scale * it * 2),
                metrics.EPISODE_LENGTH_KEY: 100.0 + it,
            },
        )
    sink.close()
    if name is not None:
        (run_dir / plot.CONFIG_FILE).write_text(json.dumps({"name": name, "seed": 0}))


def test_jsonl_sink_appends_and_reads_back(tmp_path: Path):
    path = tmp_path / "run" / "metrics.jsonl"
    sink = metrics.JsonlSink(path)
    sink.write(100, {"iteration": 0, "loss": np.float32(0.5), "ok": np.bool_(True)})
    sink.close()
    sink = metrics.JsonlSink(path)  # a resumed run appends
    sink.write(200, {"iteration": 1, "loss": float("nan")})
    sink.close()
    records = metrics.read_jsonl(path)
    assert [r["step"] for r in records] == [100, 200]
    assert records[0]["iteration"] == 0 and isinstance(records[0]["iteration"], int)
    assert records[0]["loss"] == 0.5 and records[0]["ok"] == 1.0
    assert np.isnan(records[1]["loss"])
    assert all(isinstance(r["wall_time"], float) for r in records)
    with path.open("a") as f:
        f.write('{"step": 300, "lo')  # killed mid-write
    with pytest.warns(UserWarning, match="truncated last line 3"):
        assert len(metrics.read_jsonl(path)) == 2


def test_jsonl_sink_resumed_from_an_earlier_step_drops_the_later_rows(tmp_path: Path):
    path = tmp_path / "metrics.jsonl"
    sink = metrics.JsonlSink(path)
    for step in (100, 200, 300):
        sink.write(step, {"iteration": step // 100})
    sink.close()
    with path.open("a") as f:
        f.write('{"step": 400, "itera')  # killed mid-write
    sink = metrics.JsonlSink(path, keep_until=200)  # resumed from the checkpoint at step 200
    sink.write(300, {"iteration": 3})
    sink.close()
    assert [r["step"] for r in metrics.read_jsonl(path)] == [100, 200, 300]


def test_tensorboard_sink_writes_event_file(tmp_path: Path):
    sink = metrics.TensorBoardSink(tmp_path / "tb")
    sink.write(10, {"episode/reward": 1.5, "env/terrain_level": np.float32(0.25)})
    sink.close()
    events = list((tmp_path / "tb").glob("events.out.tfevents.*"))
    assert len(events) == 1 and events[0].stat().st_size > 0


def test_console_and_multi_sink(tmp_path: Path):
    stream = io.StringIO()
    console = metrics.ConsoleSink(total_env_steps=10_000, stream=stream)
    multi = metrics.MultiSink(console, metrics.JsonlSink(tmp_path / "m.jsonl"))
    assert isinstance(multi, metrics.MetricsSink) and isinstance(console, metrics.MetricsSink)
    multi.write(2_000, {"iteration": 1, metrics.TERRAIN_LEVEL_KEY: 1.234, "other": 1.0})
    multi.write(4_000, {"iteration": 2, metrics.REWARD_KEY: 5.0, metrics.EPISODE_LENGTH_KEY: 800})
    multi.close()
    first, second = stream.getvalue().splitlines()
    assert first.startswith("it 1 | steps 2.00k | ") and "terrain 1.23" in first
    assert "other" not in first and "ETA" not in first
    assert second.startswith("it 2 | steps 4.00k | ") and " sps" in second
    assert "reward 5.00 | len 800 | ETA " in second
    assert len(metrics.read_jsonl(tmp_path / "m.jsonl")) == 2


def test_plot_cli_writes_png_for_two_runs(tmp_path: Path):
    _fake_run(tmp_path / "run_a", name="moe_dense", scale=1.0)
    _fake_run(tmp_path / "run_b", name=None, scale=0.5)
    assert plot.load_run(tmp_path / "run_a").label == "moe_dense"
    assert plot.load_run(tmp_path / "run_b").label == "run_b"
    out = tmp_path / "figs" / "curves.png"
    assert plot.main([str(tmp_path / "run_a"), str(tmp_path / "run_b"), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    with pytest.warns(UserWarning, match="has no metric 'missing/key'"):
        code = plot.main(
            [str(tmp_path / "run_a"), "--out", str(out), "--separate"]
            + ["--keys", metrics.REWARD_KEY, "missing/key"]
        )
    assert code == 0
    assert (tmp_path / "figs" / "curves_episode_reward.png").is_file()
    assert not (tmp_path / "figs" / "curves_missing_key.png").exists()


def test_plot_cli_missing_run_dir_exits_2(tmp_path: Path):
    (tmp_path / "no_metrics").mkdir()
    for bad, message in [("absent", "does not exist"), ("no_metrics", "no metrics.jsonl")]:
        result = subprocess.run(
            [sys.executable, "-m", "mjx_parkour.plot", str(tmp_path / bad)],
            capture_output=True,
            text=True,
            cwd=REPO,
        )
        assert result.returncode == 2
        assert message in result.stderr and str(tmp_path / bad) in result.stderr


def test_cli_logging_shows_our_info_lines_and_only_warnings_of_other_libraries():
    """The CLIs' terminal: orbax logs INFO lines through absl (96 around the smoke run's two
    checkpoints), and the root handler it installs on import must not let them through; our
    progress lines pass."""
    code = """
import logging
from absl import logging as absl_logging
from mjx_parkour import train  # imports orbax, which installs a root handler
train.setup_cli_logging()
absl_logging.info("orbax-style chatter")
logging.getLogger("jax").info("jax chatter")
absl_logging.warning("a library warning")
logging.getLogger("mjx_parkour.train").info("our progress line")
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO
    )
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stderr.splitlines()
    assert "our progress line" in lines and "a library warning" in lines  # bare, no prefix
    assert "chatter" not in out.stderr
