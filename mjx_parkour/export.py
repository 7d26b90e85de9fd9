"""A policy-only copy of a training checkpoint, to evaluate or render a run elsewhere.

    python -m mjx_parkour.export checkpoint=RUN_DIR out=DIR [step=N] [seed=S|all]   (--help)

A training checkpoint holds its policy item (the agent's params, a few MB) beside the training
state (the state of every env, about 28 KB an env: some 58 MB at 2048 envs, and the optimizer
states), which resuming needs and acting does not. The export holds the policy item at the same
step and the run's config, in a run directory that `mjx_parkour.evaluate` and
`mjx_parkour.render` read like the run's own. It cannot be resumed: `resume=` says so. A run saved
before checkpoints had items exports the same way, into today's layout.

A run of ``num_seeds=N`` holds one agent per seed. ``seed=S`` exports seed S alone, as a one-seed
run of seed S (evaluate, render and distill's teacher= read it); ``seed=all`` (the default)
exports every seed, a run directory that evaluate reads like the run (each seed, and the mean
over seeds).
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import mjx_parkour.quiet_mjx  # noqa: F401  (before envs: keeps MJX's warp message off stdout)
from mjx_parkour import checkpoint, saved_policy
from mjx_parkour.config import cli

ALL_SEEDS = "all"


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExportArgs:
    """The command line of ``python -m mjx_parkour.export``.

    Attributes:
        checkpoint: a run directory of mjx_parkour.train.
        out: the new run directory (empty or absent) that gets the agent-only copy.
        step: the checkpoint step; none takes the newest complete one.
        seed: one seed of a num_seeds > 1 run, exported alone; all: every seed.
    """

    checkpoint: str
    out: Path
    step: int | None = None
    seed: int | Literal["all"] = ALL_SEEDS


def export_agent(
    run_dir: str | Path, out_dir: str | Path, step: int | None = None, seed: int | None = None
) -> int:
    """Writes the policy of checkpoint ``step`` (default: the latest) of ``run_dir`` to ``out_dir``.

    Args:
        seed: one of the run's seeds, exported alone as a one-seed run of that seed; None: all
            of them, under the run's own config.
    Returns:
        The step exported.
    Raises:
        FileNotFoundError: no such run or step.
        ValueError: ``out_dir`` already holds checkpoints, ``seed`` is not one of the run's, or
            the checkpoint does not match its config's networks.
    """
    cfg, step = saved_policy.load_config(run_dir, step)
    if checkpoint.latest_step(out_dir) is not None:
        raise ValueError(f"{str(out_dir)!r} already holds checkpoints; give an empty out=")
    if seed is None:
        params = saved_policy.restore_seed_params(run_dir, cfg, step)
    else:
        params = saved_policy.restore_params(run_dir, cfg, step, seed=seed)
        cfg = dataclasses.replace(cfg, seed=seed, num_seeds=1)
    saved_policy.save(out_dir, step, params, cfg)
    return step


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit code (2 for bad arguments or checkpoints)."""
    cli.setup_cli_logging()
    return cli.run(ExportArgs, _export_cli, argv, __doc__)


def _export_cli(args: ExportArgs) -> int:
    seed = None if args.seed == ALL_SEEDS else args.seed
    step = export_agent(args.checkpoint, args.out, args.step, seed)
    which = "" if seed is None else f", seed {seed}"
    print(f"exported step {step} of {args.checkpoint} (agent only{which}) to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
