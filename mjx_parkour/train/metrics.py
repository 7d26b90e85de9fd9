"""Host-side metric sinks: JSON lines, TensorBoard, a console line, and fan-out.

The training loop hands each chunk's scalar metrics to a :class:`MetricsSink`; nothing here runs
inside compiled code. Values may be Python numbers, numpy scalars or 0-d jax arrays; sinks convert
them with ``float()`` (ints stay ints in JSON). Rows are keyed by ``metrics["iteration"]``: a run
resumed from a checkpoint drops the rows after its iteration (:func:`truncate_jsonl`) and purges
the TensorBoard events after it, whatever the batch size was. The rows of an N-seed run carry
``metrics["seed"]``: one per seed and chunk in ``metrics.jsonl``, TensorBoard events under
``<logdir>/seed_<S>``, and one console line of the mean and [min, max] over the seeds.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any, Protocol, runtime_checkable

ITERATION_KEY = "iteration"
SEED_KEY = "seed"  # the PRNG seed of an N-seed run's row; absent from one-seed runs' rows
TERRAIN_LEVEL_KEY = "env/terrain_level"
REWARD_KEY = "episode/reward"
EPISODE_LENGTH_KEY = "episode/length"
CHUNK_S_KEY = "perf/chunk_s"  # a chunk's seconds, its compile included (the first of a process)
STEPS_PER_S_KEY = "perf/env_steps_per_s"  # a chunk's env steps (of one seed) over its seconds
# Keys of a metrics row that differ between two runs of the same program: the clock's.
TIMING_KEYS = ("wall_time", STEPS_PER_S_KEY, CHUNK_S_KEY)

# (label, metric key, format spec) for ConsoleSink; missing keys are left out of the line.
DEFAULT_CONSOLE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("terrain", TERRAIN_LEVEL_KEY, ".2f"),
    ("reward", REWARD_KEY, ".2f"),
    ("len", EPISODE_LENGTH_KEY, ".0f"),
)


@runtime_checkable
class MetricsSink(Protocol):
    """Receives one mapping of scalar metrics per logging step."""

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        """Records ``metrics`` at ``step`` (env steps so far)."""
        ...

    def close(self) -> None:
        """Flushes and releases resources; the sink is not written to afterwards."""
        ...


class MetricsWriteError(OSError):
    """A sink could not write its file (a full disk, say); the message names the file."""


class JsonlSink:
    """Appends one JSON object per write: ``{"step", "wall_time", **metrics}``.

    Appends rather than truncates, so a resumed run continues its file (after
    :func:`truncate_jsonl`). Each line is flushed and synced to disk when written, so that a
    checkpoint saved after its row never outlives it. Non-finite floats are written as
    ``NaN``/``Infinity`` (Python's json reads them).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        """Opens ``path`` for appending, creating parent directories."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] | None = self.path.open("a")

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        """Appends one line."""
        if self._file is None:
            raise ValueError(f"JsonlSink for {str(self.path)!r} is closed")
        record: dict[str, Any] = {"step": int(step), "wall_time": time.time()}
        record.update({str(k): _scalar(v) for k, v in metrics.items()})
        try:
            self._file.write(json.dumps(record) + "\n")
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as e:
            with contextlib.suppress(OSError):
                self._file.close()  # closes the file even when its flush fails
            self._file = None
            row = f"the metrics row of iteration {record.get(ITERATION_KEY, '?')}"
            raise MetricsWriteError(
                f"could not write {row} to {str(self.path)!r}: {e.strerror or e}"
            ) from e

    def close(self) -> None:
        """Closes the file."""
        if self._file is not None:
            self._file.close()
            self._file = None


def read_jsonl(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Reads a file written by :class:`JsonlSink`.

    A truncated last line (a run killed mid-write) is skipped with a warning; a malformed line
    anywhere else raises ``ValueError`` naming the line.
    """
    path = Path(path)
    return _parse_jsonl(path, path.read_text())[0]


def _parse_jsonl(path: Path, text: str) -> tuple[list[dict[str, Any]], bool]:
    """``(records, whether a truncated last line was skipped)`` of ``text``, read from ``path``."""
    lines = text.splitlines()
    records = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as e:
            if number == len(lines):
                warnings.warn(f"{path}: skipping truncated last line {number}", stacklevel=3)
                return records, True
            raise ValueError(f"{path}:{number}: not a JSON object: {e}") from e
        if not isinstance(record, dict):
            raise ValueError(
                f"{path}:{number}: expected a JSON object, got {type(record).__name__}"
            )
        records.append(record)
    return records, False


def missing_rows(
    path: str | os.PathLike, iterations: Sequence[int], num_seeds: int = 1
) -> list[int]:
    """The ``iterations`` with fewer than ``num_seeds`` rows (one per seed) in a
    :class:`JsonlSink` file; a cut-off last line counts as no row."""
    path = Path(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the cut-off last line: see cut_last_line
        rows = read_jsonl(path) if path.exists() else []
    counts = collections.Counter(r.get(ITERATION_KEY) for r in rows)
    return [i for i in iterations if counts[i] < num_seeds]


def cut_last_line(path: str | os.PathLike) -> str | None:
    """The last line of a :class:`JsonlSink` file if it was cut off mid-write (it is not JSON),
    else None; :func:`read_jsonl` skips it, :func:`truncate_jsonl` drops it."""
    lines = Path(path).read_text().splitlines()
    if not lines or not lines[-1].strip():
        return None
    try:
        json.loads(lines[-1])
    except json.JSONDecodeError:
        return lines[-1]
    return None


def truncate_jsonl(path: str | os.PathLike, keep_through: int) -> list[dict[str, Any]]:
    """Drops the rows of a :class:`JsonlSink` file whose iteration is after ``keep_through``.

    A resumed run calls it with its checkpoint's iteration, so no iteration is logged twice; rows
    without an iteration are kept. A truncated last line is dropped too; the file is replaced
    atomically. Nothing happens if ``path`` does not exist or has nothing to drop (a sink opened
    on it before, as a notebook's, keeps writing to it).

    Returns:
        The rows dropped.
    Raises:
        ValueError: a malformed line other than the last (names the file and line).
    """
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the truncated last line is dropped on purpose
        rows, truncated = _parse_jsonl(path, text)
    kept = [r for r in rows if r.get(ITERATION_KEY, -1) <= keep_through]
    dropped = [r for r in rows if r.get(ITERATION_KEY, -1) > keep_through]
    if not dropped and not truncated and (not text or text.endswith("\n")):
        return dropped  # every line whole and kept: the file, and any handle on it, stays
    tmp = path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in kept))
    os.replace(tmp, path)
    return dropped


class TensorBoardSink:
    """Writes every metric as a TensorBoard scalar (tensorboardX ``SummaryWriter``).

    Events are keyed by ``metrics["iteration"]`` (else the ``step`` given). A row with
    ``metrics["seed"]`` goes to ``<logdir>/seed_<S>`` (one TensorBoard run per seed).
    """

    def __init__(self, logdir: str | os.PathLike, purge_step: int | None = None) -> None:
        """Creates the event file under ``logdir``.

        purge_step: a resumed run's first iteration; TensorBoard then hides the events of the
            earlier files at or after it (the iterations this run writes again).
        """
        from tensorboardX import SummaryWriter  # heavy import, only for runs that use it

        self.logdir = Path(logdir)
        self._purge_step = purge_step
        # The file name has the time in seconds only; a second writer in the same second would
        # overwrite the first one's file without this suffix (names also sort in time order).
        self._suffix = f".{time.time_ns()}"
        self._make = SummaryWriter
        self._writers: dict[int | None, Any] = {None: self._writer_in(self.logdir)}

    def _writer_in(self, logdir: Path) -> Any:
        return self._make(
            logdir=str(logdir), purge_step=self._purge_step, filename_suffix=self._suffix
        )

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        """Adds one scalar per metric at the iteration (else ``step``) and flushes."""
        global_step = int(_scalar(metrics.get(ITERATION_KEY, step)))
        seed = metrics.get(SEED_KEY)
        seed = None if seed is None else int(_scalar(seed))
        if seed not in self._writers:
            self._writers[seed] = self._writer_in(self.logdir / f"seed_{seed}")
        writer = self._writers[seed]
        try:
            for key, value in metrics.items():
                if key != SEED_KEY:
                    writer.add_scalar(str(key), float(_scalar(value)), global_step=global_step)
            writer.flush()
        except OSError as e:
            raise self._error(f"the events of iteration {global_step}", e) from e

    def close(self) -> None:
        """Flushes and closes the event files."""
        try:
            for writer in self._writers.values():
                writer.close()
        except OSError as e:
            raise self._error("the last events", e) from e

    def _error(self, what: str, e: OSError) -> MetricsWriteError:
        return MetricsWriteError(
            f"could not write {what} to {str(self.logdir)!r} (TensorBoard): {e.strerror or e}"
        )


class ConsoleSink:
    """Prints one compact line per write, in the style of rsl_rl and Playground.

    Example::

        it 120 | steps 12.29M | 45.60k sps | terrain 2.31 | reward 12.30 | len 812 | ETA 1h02m

    ``it`` is ``metrics["iteration"]`` when present, else the number of writes so far. Steps per
    second come from the step and wall-time differences since the previous write, so the first
    line includes compilation time; the ETA uses the rate since the first write.

    With ``num_seeds > 1`` a line is printed once every seed's row of a step has come: the mean
    and [min, max] over the seeds, steps per seed and steps/s of all seeds together::

        it 120 | 4 seeds | steps 3.07M | 182.40k sps | terrain 2.31 [2.10, 2.50] | ...
    """

    def __init__(
        self,
        total_env_steps: int | None = None,
        columns: Sequence[tuple[str, str, str]] = DEFAULT_CONSOLE_COLUMNS,
        stream: IO[str] | None = None,
        num_seeds: int = 1,
    ) -> None:
        """Configures the line.

        Args:
            total_env_steps: planned total (of each seed), for the ETA; None leaves it out.
            columns: ``(label, metric key, format spec)`` for each metric shown, in order.
            stream: where lines go; defaults to ``sys.stdout`` at write time.
            num_seeds: rows (with ``metrics["seed"]``) that make up one line.
        """
        self.total_env_steps = total_env_steps
        self.columns = tuple(columns)
        self.num_seeds = num_seeds
        self._stream = stream
        self._writes = 0
        self._start_time = time.monotonic()
        self._last: tuple[float, int] | None = None
        self._first: tuple[float, int] | None = None
        self._seed_rows: list[Mapping[str, float]] = []

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        """Prints the line for this step (an N-seed run's: after its last seed's row)."""
        if self.num_seeds > 1:
            self._seed_rows.append(metrics)
            if len(self._seed_rows) < self.num_seeds:
                return
            rows, self._seed_rows = self._seed_rows, []
        else:
            rows = [metrics]
        now = time.monotonic()
        self._writes += 1
        iteration = metrics.get(ITERATION_KEY, self._writes)
        parts = [f"it {int(_scalar(iteration))}"]
        if self.num_seeds > 1:
            parts.append(f"{self.num_seeds} seeds")
        parts.append(f"steps {_si(step)}")
        last_time, last_step = self._last or (self._start_time, 0)
        if all(STEPS_PER_S_KEY in row for row in rows):  # the chunk's own (a resumed run's too)
            rate = math.fsum(float(_scalar(row[STEPS_PER_S_KEY])) for row in rows)
            parts.append(f"{_si(rate)} sps")
        elif now > last_time and step >= last_step:
            parts.append(f"{_si(len(rows) * (step - last_step) / (now - last_time))} sps")
        for label, key, spec in self.columns:
            values = [float(_scalar(row[key])) for row in rows if key in row]
            if len(values) == 1:
                parts.append(f"{label} {values[0]:{spec}}")
            elif values:
                mean = math.fsum(values) / len(values)
                parts.append(f"{label} {mean:{spec}} [{min(values):{spec}}, {max(values):{spec}}]")
        eta = self._eta(now, step)
        if eta is not None:
            parts.append(f"ETA {eta}")
        stream = self._stream or sys.stdout
        stream.write(" | ".join(parts) + "\n")
        stream.flush()
        self._last = (now, int(step))
        self._first = self._first or self._last

    def _eta(self, now: float, step: int) -> str | None:
        if self.total_env_steps is None or self._first is None:
            return None
        first_time, first_step = self._first
        if now <= first_time or step <= first_step:
            return None
        rate = (step - first_step) / (now - first_time)
        return _duration(max(self.total_env_steps - step, 0) / rate)

    def close(self) -> None:
        """Flushes the stream."""
        (self._stream or sys.stdout).flush()


class MultiSink:
    """Forwards every write to several sinks."""

    def __init__(self, *sinks: MetricsSink) -> None:
        """Keeps ``sinks`` in order."""
        self.sinks = sinks

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        """Writes to each sink in order."""
        for sink in self.sinks:
            sink.write(step, metrics)

    def close(self) -> None:
        """Closes every sink, even if one raises; re-raises the first error."""
        error: BaseException | None = None
        for sink in self.sinks:
            try:
                sink.close()
            except Exception as e:  # noqa: BLE001 - close the rest, then re-raise
                error = error or e
        if error is not None:
            raise error


def seed_interval(values: Sequence[float], level: float = 0.95) -> tuple[float, float, float]:
    """Mean over seeds and its Student-t interval: mean +- t(n - 1) * std / sqrt(n).

    The seeds are the independent units (each a training run); with a handful of them a
    bootstrap's percentile interval comes out too narrow, the t interval does not.

    Args:
        values: one value per seed (at least 2).
        level: the interval's coverage.
    Returns:
        (mean, low, high).
    """
    from scipy import stats  # a jax dependency; imported by the callers that need it only

    x = [float(v) for v in values]
    if len(x) < 2:
        raise ValueError(f"an interval over seeds needs at least 2 values, got {len(x)}")
    n = len(x)
    mean = math.fsum(x) / n
    std = math.sqrt(math.fsum((v - mean) ** 2 for v in x) / (n - 1))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * std / math.sqrt(n)
    return mean, mean - half, mean + half


def _scalar(value: Any) -> int | float:
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, int):
        return value
    if hasattr(value, "item"):
        value = value.item()  # numpy and jax scalars; raises for non-scalar arrays
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    return float(value)


def _si(value: float) -> str:
    for threshold, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(value) >= threshold:
            return f"{value / threshold:.2f}{suffix}"
    return f"{value:.0f}"


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s"
