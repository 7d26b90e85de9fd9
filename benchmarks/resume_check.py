"""Resume equality: the iteration after a resume against the same iteration of a run that went on.

A run of `--iterations` + 1 iterations (one a chunk) checkpoints at `--iterations` and at the
end; a copy of its run directory is then resumed from the checkpoint at `--iterations`
(`resume_step=`, which sets the last checkpoint aside) in a new process and trains that last
iteration again. Both are `python -m mjx_parkour.train` processes, each compiling on its own as
a real resume does. One JSON line: the largest absolute differences of the last iteration's
params and metrics (NaN-aware; 0 means bitwise equal) and the metric that differs most.
Run it with and without XLA_FLAGS=--xla_gpu_deterministic_ops=true (benchmarks/gpu_call.sh,
phase resume).

  python benchmarks/resume_check.py --config smoke --iterations 4 --out resume_check.jsonl
"""

from __future__ import annotations

import argparse
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks import common  # noqa: E402
from envs import parkour_env  # noqa: E402
from mjx_parkour import leaf_tree  # noqa: E402
from mjx_parkour.train import metrics, train, train_step  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _train(argv: list[str]) -> float:
    """Runs the trainer CLI; returns its wall time. Raises with its stderr's tail on failure."""
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-m", "mjx_parkour.train", *argv], cwd=REPO, capture_output=True, text=True
    )
    if out.returncode != 0:
        raise RuntimeError(f"train {' '.join(argv)} exited {out.returncode}: {out.stderr[-2000:]}")
    return time.perf_counter() - t0


def _max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Largest |a - b| (a NaN on one side only counts as inf; NaN on both as equal)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    both_nan = np.isnan(a) & np.isnan(b)
    diff = np.where(both_nan, 0.0, np.abs(a - b))
    return float(np.nan_to_num(diff, nan=math.inf).max(initial=0.0))


def _row(run_dir: Path, iteration: int) -> dict:
    rows = [r for r in metrics.read_jsonl(run_dir / "metrics.jsonl") if r["iteration"] == iteration]
    (row,) = rows  # exactly one: resume drops the set-aside iteration's row
    return {k: v for k, v in row.items() if k not in metrics.TIMING_KEYS}


def _params(run_dir: Path, step: int, target) -> dict[str, np.ndarray]:
    _, carry = train.restore_carry(run_dir, target, step)
    return {k: np.asarray(v) for k, v in leaf_tree.to_storable(carry.agent.params).items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="smoke", help="a config, optionally ':key=value,...'")
    p.add_argument("--iterations", type=int, default=4, help="iterations before the resume")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    n = args.iterations
    name, _, overrides = args.config.partition(":")
    argv = [f"config={name}", *filter(None, overrides.split(","))]
    argv += ["iterations_per_chunk=1", f"num_iterations={n + 1}", f"checkpoint_every={n}"]
    argv += ["keep_checkpoints=2"]
    with tempfile.TemporaryDirectory(prefix="resume_check_") as tmp:
        went_on, resumed = Path(tmp) / "went_on", Path(tmp) / "resumed"
        first_s = _train([*argv, f"run_dir={went_on}"])
        shutil.copytree(went_on, resumed)
        resume_s = _train([f"resume={resumed}", f"resume_step={n}"])
        cfg = common.load_config(args.config)
        env = parkour_env.ParkourEnv(cfg.env)
        target = jax.eval_shape(
            lambda: train_step.init_carry(env, train_step.make_networks(cfg), cfg)
        )
        a, b = _params(went_on, n + 1, target), _params(resumed, n + 1, target)
        ra, rb = _row(went_on, n + 1), _row(resumed, n + 1)
    param_diff = max(_max_abs_diff(a[k], b[k]) for k in a)
    metric_diffs = {k: _max_abs_diff(ra[k], rb[k]) for k in ra if isinstance(ra[k], int | float)}
    worst = max(metric_diffs, key=metric_diffs.get)
    common.emit(
        common.row(
            "resume_check",
            **common.train_fields(args.config, cfg),
            resumed_at=n,
            compared_iteration=n + 1,
            bitwise_equal=param_diff == 0 and metric_diffs[worst] == 0,
            max_abs_param_diff=param_diff,
            max_abs_metric_diff=metric_diffs[worst],
            worst_metric=worst if metric_diffs[worst] else None,
            num_param_leaves=len(a),
            first_run_s=round(first_s, 1),
            resume_run_s=round(resume_s, 1),
        ),
        args.out,
    )


if __name__ == "__main__":
    main()
