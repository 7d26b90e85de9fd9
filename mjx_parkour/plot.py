"""Training curves of several runs, from each run's ``metrics.jsonl``.

``python -m mjx_parkour.plot RUN_DIR [RUN_DIR ...] [out=curves.png] [keys=K1,K2] [separate=true]
[by_label=true]`` draws terrain level, mean episode reward and episode length against the iteration
(one subplot per metric, one line per run), like the report's Figures 4-6. ``separate=true`` writes
one PNG per metric instead, named ``<out stem>_<metric>.png``. Exits with status 2 when a run
directory or its ``metrics.jsonl`` is missing or has a malformed line.

A run of ``num_seeds > 1`` (rows with ``seed``) is drawn as the mean over its seeds with a 95%
band (Student t over the seeds, at the iterations every seed logged: ``metrics.seed_interval``).
``by_label=true`` pools the runs that share a label (say, one config trained seed by seed) the same
way.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from mjx_parkour.config import cli, configlib
from mjx_parkour.train import metrics

METRICS_FILE = "metrics.jsonl"
CONFIG_FILE = "config.json"
DEFAULT_KEYS: tuple[str, ...] = (
    metrics.TERRAIN_LEVEL_KEY,
    metrics.REWARD_KEY,
    metrics.EPISODE_LENGTH_KEY,
)
X_KEY = metrics.ITERATION_KEY
X_FALLBACK_KEY = "step"
# Top-level config.json fields tried, in order, for a run's label before the directory name.
LABEL_FIELDS: tuple[str, ...] = ("name", "config_name", "experiment")
_TITLES = {
    metrics.TERRAIN_LEVEL_KEY: "Mean terrain level",
    metrics.REWARD_KEY: "Mean episode reward",
    metrics.EPISODE_LENGTH_KEY: "Mean episode length",
}


@dataclasses.dataclass(frozen=True)
class Run:
    """One run's label and metric records."""

    label: str
    records: list[dict[str, Any]]
    dir_name: str = ""  # tells apart runs of one config in the legend


def load_run(run_dir: str | Path) -> Run:
    """Reads ``run_dir/metrics.jsonl`` and picks a label.

    The label is the first of :data:`LABEL_FIELDS` found as a string in ``run_dir/config.json``,
    else the directory name.

    Raises:
        FileNotFoundError: ``run_dir`` or its ``metrics.jsonl`` does not exist.
        ValueError: a malformed line before the last (names the file and line).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory {str(run_dir)!r} does not exist")
    path = run_dir / METRICS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no {METRICS_FILE} in run directory {str(run_dir)!r}")
    return Run(label=_label(run_dir), records=metrics.read_jsonl(path), dir_name=run_dir.name)


def series(run: Run, key: str, seed: int | None = None) -> tuple[list[float], list[float]]:
    """``(x, y)`` for ``key``: x is ``iteration`` (else ``step``); records without key skipped.

    seed: only the rows of this seed (of an N-seed run; None: every row).
    """
    xs, ys = [], []
    for index, record in enumerate(run.records):
        if key not in record or (seed is not None and record.get(metrics.SEED_KEY) != seed):
            continue
        x = record.get(X_KEY, record.get(X_FALLBACK_KEY, index))
        y = record[key]
        xs.append(float(x))
        ys.append(float(y) if y is not None else math.nan)
    return xs, ys


def seeds(run: Run) -> list[int | None]:
    """The seeds whose rows the run holds, in first-seen order; [None] for a one-seed run."""
    return list(dict.fromkeys(record.get(metrics.SEED_KEY) for record in run.records)) or [None]


def band(
    members: Sequence[tuple[list[float], list[float]]],
) -> tuple[list[float], list[float], list[float], list[float]]:
    """``(x, mean, low, high)`` over ``members`` (one ``(x, y)`` series per seed) at the x that
    every member has: the mean and its 95% Student-t interval (``metrics.seed_interval``)."""
    by_x = [dict(zip(xs, ys, strict=True)) for xs, ys in members]
    common = sorted(set.intersection(*(set(d) for d in by_x)))
    stats = [metrics.seed_interval([d[x] for d in by_x]) for x in common]
    return common, [m for m, _, _ in stats], [lo for _, lo, _ in stats], [h for _, _, h in stats]


Line = tuple[str, list[float], list[float], tuple[list[float], list[float]] | None]


def plot_runs(
    runs: Sequence[Run],
    keys: Sequence[str],
    out: str | Path,
    *,
    separate: bool = False,
    by_label: bool = False,
) -> list[Path]:
    """Draws every key for every run and saves PNG files.

    A key missing from a run is skipped for that run with a warning; a key missing from all runs
    leaves an empty subplot (or no file with ``separate``). A run with several seeds (or, with
    ``by_label``, several runs of one label) is drawn as the mean with a 95% band (:func:`band`).

    Args:
        runs: runs to overlay; labels are made unique (with ``by_label``: pooled).
        keys: metric keys, one subplot (or file) each.
        out: PNG path; with ``separate`` its stem prefixes one file per key.
        separate: one PNG per key instead of one PNG with a subplot per key.
        by_label: the runs that share a label are the seeds of one curve.
    Returns:
        The files written.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if by_label:
        groups = {run.label: [r for r in runs if r.label == run.label] for run in runs}
    else:
        labels = _unique_labels(runs)
        groups = {label: [run] for run, label in zip(runs, labels, strict=True)}
    data = {key: [curve(label, group, key) for label, group in groups.items()] for key in keys}
    has_iteration = any(X_KEY in record for run in runs for record in run.records)
    x_label = X_KEY if has_iteration else X_FALLBACK_KEY
    for key, lines in data.items():
        for label, xs, _, _ in lines:
            if not xs:
                warnings.warn(f"run {label!r} has no metric {key!r}", stacklevel=2)
    if not separate:
        fig = Figure(figsize=(5.0 * len(keys), 4.0), layout="constrained")
        axes = fig.subplots(1, len(keys), squeeze=False)[0]
        for ax, key in zip(axes, keys, strict=True):
            _draw(ax, key, data[key], x_label)
        fig.savefig(out, dpi=120)
        return [out]
    written = []
    for key in keys:
        if not any(xs for _, xs, _, _ in data[key]):
            continue
        fig = Figure(figsize=(6.0, 4.0), layout="constrained")
        _draw(fig.subplots(), key, data[key], x_label)
        path = out.with_name(f"{out.stem}_{re.sub(r'[^A-Za-z0-9_.-]+', '_', key)}{out.suffix}")
        fig.savefig(path, dpi=120)
        written.append(path)
    return written


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlotArgs:
    """The command line of ``python -m mjx_parkour.plot``.

    Attributes:
        runs: run directories, given as RUN_DIR RUN_DIR ... (or runs=A,B).
        out: the PNG; with separate=true the stem of one PNG per metric.
        keys: metric keys, one subplot each.
        separate: one PNG per metric instead of one with a subplot each.
        by_label: pool the runs that share a label as the seeds of one curve.
    """

    runs: tuple[str, ...]
    out: Path = Path("curves.png")
    keys: tuple[str, ...] = DEFAULT_KEYS
    separate: bool = False
    by_label: bool = False

    def validate(self) -> None:
        for name in ("runs", "keys"):
            if not getattr(self, name):
                raise configlib.ConfigError(f"{name} is empty; give at least one")


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (2 for a missing run or file)."""
    return cli.run(PlotArgs, _plot_cli, argv, __doc__, positional="runs")


def _plot_cli(args: PlotArgs) -> int:
    runs = [load_run(d) for d in args.runs]
    paths = plot_runs(runs, args.keys, args.out, separate=args.separate, by_label=args.by_label)
    for path in paths:
        print(path)
    return 0


def curve(label: str, group: Sequence[Run], key: str) -> Line:
    """``(legend label, x, y, (low, high) or None)`` of ``key`` for a group of runs: one series
    as it is, several seeds (of one run or, pooled, of several) as their mean and band."""
    members = [series(run, key, seed) for run in group for seed in seeds(run)]
    members = [m for m in members if m[0]]
    if len(members) <= 1:
        xs, ys = members[0] if members else ([], [])
        return label, xs, ys, None
    xs, mean, lo, hi = band(members)
    return f"{label} ({len(members)} seeds, 95% CI)", xs, mean, (lo, hi)


def _draw(ax: Any, key: str, lines: list[Line], x_label: str) -> None:
    for label, xs, ys, limits in lines:
        if xs:
            (drawn,) = ax.plot(xs, ys, label=label, linewidth=1.2)
            if limits is not None:
                ax.fill_between(xs, *limits, color=drawn.get_color(), alpha=0.25, linewidth=0)
    ax.set_title(_TITLES.get(key, key))
    ax.set_xlabel(x_label)
    ax.set_ylabel(key)
    ax.grid(alpha=0.3)
    if any(xs for _, xs, _, _ in lines):
        ax.legend(fontsize="small")


def _label(run_dir: Path) -> str:
    config_path = run_dir / CONFIG_FILE
    if config_path.is_file():
        try:
            config = json.loads(config_path.read_text())
        except json.JSONDecodeError:
            config = {}
        for field in LABEL_FIELDS:
            value = config.get(field) if isinstance(config, dict) else None
            if isinstance(value, str) and value:
                return value
    return run_dir.resolve().name


def _unique_labels(runs: Sequence[Run]) -> list[str]:
    """Each run's label; runs sharing one add their directory's name, then a number."""
    labels = [run.label for run in runs]
    labels = [
        f"{run.label} ({run.dir_name})"
        if labels.count(run.label) > 1 and run.dir_name not in ("", run.label)
        else run.label
        for run in runs
    ]
    counts = {label: labels.count(label) for label in labels}
    seen: dict[str, int] = {}
    out = []
    for label in labels:
        if counts[label] > 1:
            seen[label] = seen.get(label, 0) + 1
            label = f"{label} ({seen[label]})"
        out.append(label)
    return out


if __name__ == "__main__":
    sys.exit(main())
