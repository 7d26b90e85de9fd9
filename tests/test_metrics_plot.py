"""mjx_parkour.train.metrics sinks, the mjx_parkour.plot CLI and the CLIs' terminal logging."""

import errno
import io
import json
import logging
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_parkour import plot
from mjx_parkour.config import cli
from mjx_parkour.train import metrics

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


def test_resume_drops_the_rows_after_the_checkpoint_by_iteration(tmp_path: Path):
    """Iterations 1-4 at 768 env steps each; a resume from iteration 2 with half the batch (384):
    by step it kept iterations 1, 2, 5, 6; by iteration it keeps 1, 2 and logs 3, 4 again."""
    path = tmp_path / "metrics.jsonl"
    sink = metrics.JsonlSink(path)
    for it in (1, 2, 3, 4):
        sink.write(it * 768, {"iteration": it})
    sink.close()
    with path.open("a") as f:
        f.write('{"step": 3840, "itera')  # killed mid-write
    dropped = metrics.truncate_jsonl(path, keep_through=2)
    assert [r["iteration"] for r in dropped] == [3, 4]
    sink = metrics.JsonlSink(path)
    for it in (3, 4):
        sink.write(2 * 768 + (it - 2) * 384, {"iteration": it})
    sink.close()
    rows = metrics.read_jsonl(path)
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    assert [r["step"] for r in rows] == [768, 1536, 1920, 2304]
    assert metrics.truncate_jsonl(tmp_path / "absent.jsonl", 2) == []


def test_malformed_line_is_named(tmp_path: Path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"iteration": 1}\n{"iteration": 2,,}\n{"iteration": 3}\n')
    with pytest.raises(ValueError, match="metrics.jsonl:2: not a JSON object"):
        metrics.truncate_jsonl(path, 3)
    assert len(path.read_text().splitlines()) == 3  # nothing rewritten


def _tensorboard_scalars(logdir: Path) -> list[tuple[str, int]]:
    """(tag, step) of the scalars TensorBoard shows: event files in name order; a SessionLog
    START (tensorboardX's purge_step) hides the earlier events at or after its step."""
    from tensorboardX.proto import event_pb2

    shown: list[tuple[str, int]] = []
    for path in sorted(logdir.glob("events.out.tfevents.*")):
        data, pos = path.read_bytes(), 0
        while pos < len(data):
            (length,) = struct.unpack("<Q", data[pos : pos + 8])
            event = event_pb2.Event.FromString(data[pos + 12 : pos + 12 + length])
            pos += 12 + length + 4  # length, its crc, the record, its crc
            if event.session_log.status == event_pb2.SessionLog.START:
                shown = [(tag, step) for tag, step in shown if step < event.step]
            shown += [(value.tag, event.step) for value in event.summary.value]
    return shown


def test_tensorboard_events_are_keyed_by_iteration_and_purged_on_resume(tmp_path: Path):
    sink = metrics.TensorBoardSink(tmp_path / "tb")
    for it in (1, 2, 3, 4):  # killed after iteration 4; the checkpoint is at 2
        sink.write(it * 768, {"iteration": it, "episode/reward": np.float32(it)})
    sink.close()
    sink = metrics.TensorBoardSink(tmp_path / "tb", purge_step=3)  # resumed at 2, half batch
    for it in (3, 4, 5):
        sink.write(1536 + (it - 2) * 384, {"iteration": it, "episode/reward": float(it)})
    sink.close()
    assert len(list((tmp_path / "tb").glob("events.out.tfevents.*"))) == 2
    shown = [s for tag, s in _tensorboard_scalars(tmp_path / "tb") if tag == "episode/reward"]
    assert shown == [1, 2, 3, 4, 5]


class _FullDisk:
    """A TensorBoard writer on a full disk."""

    def add_scalar(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    flush = close = add_scalar


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_sinks_on_a_full_disk_name_their_file(tmp_path: Path):
    jsonl = metrics.JsonlSink(tmp_path / "metrics.jsonl")
    jsonl.write(1, {"iteration": 1})
    jsonl._file.close()
    jsonl._file = open("/dev/full", "a")  # noqa: SIM115  (the OS's own ENOSPC)
    with pytest.raises(metrics.MetricsWriteError) as e:
        jsonl.write(2, {"iteration": 2})
    assert str(e.value) == (
        f"could not write the metrics row of iteration 2 to {str(tmp_path / 'metrics.jsonl')!r}: "
        "No space left on device"
    )
    jsonl.close()  # nothing left to flush
    assert [r["iteration"] for r in metrics.read_jsonl(tmp_path / "metrics.jsonl")] == [1]
    tb = metrics.TensorBoardSink(tmp_path / "tb")
    tb._writers[None].close()
    tb._writers[None] = _FullDisk()
    with pytest.raises(metrics.MetricsWriteError, match=r"could not write the events of iter"):
        tb.write(3, {"iteration": 3, "episode/reward": 1.0})
    with pytest.raises(metrics.MetricsWriteError, match=r"events to '.*/tb' \(TensorBoard\): No"):
        tb.close()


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

    # A resumed run's first line: the chunk's own rate, not its steps since step 0.
    resumed = io.StringIO()
    line = metrics.ConsoleSink(stream=resumed)
    line.write(64_000_000, {"iteration": 1330, metrics.STEPS_PER_S_KEY: 1_010.0})
    assert "steps 64.00M | 1.01k sps" in resumed.getvalue()


def test_plot_cli_writes_png_for_two_runs(tmp_path: Path):
    _fake_run(tmp_path / "run_a", name="moe_dense", scale=1.0)
    _fake_run(tmp_path / "run_b", name=None, scale=0.5)
    assert plot.load_run(tmp_path / "run_a").label == "moe_dense"
    assert plot.load_run(tmp_path / "run_b").label == "run_b"
    # Runs of one config are told apart by their directories in the legend, then numbered.
    twins = [plot.Run("mlp", [], "mlp"), plot.Run("mlp", [], "mlp_feet"), plot.Run("mlp", [], "")]
    assert plot._unique_labels(twins) == ["mlp (1)", "mlp (mlp_feet)", "mlp (2)"]
    out = tmp_path / "figs" / "curves.png"
    assert plot.main([str(tmp_path / "run_a"), str(tmp_path / "run_b"), f"out={out}"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    with pytest.warns(UserWarning, match="has no metric 'missing/key'"):
        code = plot.main(
            [str(tmp_path / "run_a"), f"out={out}", "separate=true"]
            + [f"keys={metrics.REWARD_KEY},missing/key"]
        )
    assert code == 0
    assert (tmp_path / "figs" / "curves_episode_reward.png").is_file()
    assert not (tmp_path / "figs" / "curves_missing_key.png").exists()


def test_plot_cli_missing_run_dir_or_malformed_line_exits_2(tmp_path: Path):
    (tmp_path / "no_metrics").mkdir()
    _fake_run(tmp_path / "malformed", name=None, scale=1.0)
    with (tmp_path / "malformed" / plot.METRICS_FILE).open("r+") as f:
        f.write("#")  # a hand edit gone wrong in line 1
    cases = [
        ("absent", "does not exist"),
        ("no_metrics", "no metrics.jsonl"),
        ("malformed", "metrics.jsonl:1: not a JSON object"),
    ]
    for bad, message in cases:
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
from mjx_parkour import checkpoint  # imports orbax, which installs a root handler
from mjx_parkour.config import cli
cli.setup_cli_logging()
absl_logging.info("orbax-style chatter")
logging.getLogger("jax").info("jax chatter")
logging.getLogger("jax").warning("a library warning")
logging.getLogger("mjx_parkour.train").info("our progress line")
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO
    )
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stderr.splitlines()
    assert "our progress line" in lines and "a library warning" in lines  # bare, no prefix
    assert "chatter" not in out.stderr


def test_cli_logging_sends_orbax_and_asyncio_noise_to_the_log_file(tmp_path: Path):
    """Orbax logs through absl, hundreds of warnings on a failed save; asyncio's abandoned
    coroutines print "Exception ignored in" blocks at exit; tensorboardX warns of each NaN
    scalar, and its writer thread dies with a traceback on a full disk: all of it goes to the
    run's log."""
    code = f"""
import asyncio, logging
from absl import logging as absl_logging
from pathlib import Path
from mjx_parkour import checkpoint  # imports orbax, as the CLIs do
from mjx_parkour.config import cli
cli.setup_cli_logging()
cli.attach_log_file(Path({str(tmp_path / "train.log")!r}))
absl_logging.warning("orbax-style warning")
logging.getLogger("asyncio").error("asyncio-style error")
logging.getLogger("tensorboardX.x2num").warning("NaN or Inf found in input tensor.")
logging.getLogger("mjx_parkour.train").info("our progress line")
import threading  # tensorboardX writes events on a thread, which dies on a full disk
thread = threading.Thread(target=lambda: 1 / 0, name="event-writer")
thread.start()
thread.join()
class Suspend:
    def __await__(self):
        yield
async def fails():  # as orbax's reads do when a restore fails and the loop has closed
    try:
        await Suspend()
    finally:
        raise RuntimeError("Event loop is closed")
coroutine = fails()
coroutine.send(None)
del coroutine  # closed while suspended: its error is "Exception ignored in: <coroutine ...>"
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stderr.splitlines() == ["our progress line"] and out.stdout == ""
    logged = (tmp_path / "train.log").read_text()
    for text in ("orbax-style warning", "asyncio-style error", "our progress line", "closed"):
        assert text in logged
    assert "NaN or Inf found" in logged and "event-writer" in logged
    assert "ZeroDivisionError" in logged


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_a_log_file_on_a_full_disk_says_so_once(capsys):
    handler = cli.attach_log_file(Path("/dev/full"))  # every write: the OS's ENOSPC
    try:
        for n in range(3):
            logging.getLogger("mjx_parkour.train").warning("line %d", n)
    finally:
        logging.getLogger().removeHandler(handler)
        handler.close()
    err = capsys.readouterr().err
    assert err == (
        "warning: cannot write the log file '/dev/full': No space left on device; its lines "
        "are lost while it cannot\n"
    )


def test_seed_rows_make_one_console_line_and_a_tensorboard_run_per_seed(tmp_path: Path):
    stream = io.StringIO()
    console = metrics.ConsoleSink(total_env_steps=8_000, stream=stream, num_seeds=2)
    tb = metrics.TensorBoardSink(tmp_path / "tb")
    for it in (1, 2):
        for seed, scale in ((3, 1.0), (4, 2.0)):
            row = {"iteration": it, "seed": seed, metrics.TERRAIN_LEVEL_KEY: scale * it}
            console.write(2_000 * it, row)
            tb.write(2_000 * it, row)
    tb.close()
    first, second = stream.getvalue().splitlines()
    assert first.startswith("it 1 | 2 seeds | steps 2.00k | ")
    assert "terrain 1.50 [1.00, 2.00]" in first and "terrain 3.00 [2.00, 4.00]" in second
    for seed in (3, 4):
        shown = _tensorboard_scalars(tmp_path / "tb" / f"seed_{seed}")
        assert "seed" not in {tag for tag, _ in shown}
        assert [s for tag, s in shown if tag == metrics.TERRAIN_LEVEL_KEY] == [1, 2]


def test_seed_interval_is_the_student_t_interval_of_the_mean():
    values = [0.2, 0.4, 0.3, 0.5]
    mean, lo, hi = metrics.seed_interval(values)
    t_975_3 = 3.182446305284263  # Student t, 3 degrees of freedom, 97.5th percentile
    half = t_975_3 * np.std(values, ddof=1) / 2
    assert mean == pytest.approx(0.35)
    assert (lo, hi) == pytest.approx((0.35 - half, 0.35 + half))
    with pytest.raises(ValueError, match="at least 2 values, got 1"):
        metrics.seed_interval([0.5])


def _fake_seed_run(run_dir: Path, name: str, scales: dict, iterations: int = 4) -> None:
    """An N-seed run's metrics: one row per seed and iteration, level = scale * iteration."""
    sink = metrics.JsonlSink(run_dir / plot.METRICS_FILE)
    for it in range(1, iterations + 1):
        for seed, scale in scales.items():
            sink.write(
                it * 100, {"iteration": it, "seed": seed, metrics.TERRAIN_LEVEL_KEY: scale * it}
            )
    sink.close()
    (run_dir / plot.CONFIG_FILE).write_text(json.dumps({"name": name}))


def test_plot_draws_the_mean_and_band_over_seeds(tmp_path: Path):
    _fake_seed_run(tmp_path / "seeds", "moe_dense", {1: 1.0, 2: 2.0, 3: 3.0})
    run = plot.load_run(tmp_path / "seeds")
    assert plot.seeds(run) == [1, 2, 3]
    label, xs, ys, (lo, hi) = plot.curve(run.label, [run], metrics.TERRAIN_LEVEL_KEY)
    assert label == "moe_dense (3 seeds, 95% CI)" and xs == [1.0, 2.0, 3.0, 4.0]
    assert ys == pytest.approx([2.0 * x for x in xs])  # the mean of 1x, 2x and 3x
    want = [metrics.seed_interval([x, 2 * x, 3 * x]) for x in xs]
    assert lo == pytest.approx([w[1] for w in want]) and hi == pytest.approx([w[2] for w in want])

    # Two one-seed runs of one config, pooled by label: the band where both have logged.
    _fake_run(tmp_path / "a", name="mlp", scale=1.0, iterations=5)
    _fake_run(tmp_path / "b", name="mlp", scale=3.0, iterations=3)
    runs = [plot.load_run(tmp_path / d) for d in ("a", "b")]
    label, xs, ys, limits = plot.curve("mlp", runs, metrics.TERRAIN_LEVEL_KEY)
    assert label == "mlp (2 seeds, 95% CI)" and xs == [0.0, 1.0, 2.0] and ys == [0.0, 2.0, 4.0]
    assert plot.curve("mlp", runs[:1], metrics.TERRAIN_LEVEL_KEY)[3] is None  # one: a line
    out = tmp_path / "bands.png"
    dirs = [str(tmp_path / d) for d in ("seeds", "a", "b")]
    assert plot.main([*dirs, "by_label=true", f"out={out}"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
