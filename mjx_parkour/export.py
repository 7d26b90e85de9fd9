"""A policy-only copy of a training checkpoint, to evaluate or render a run elsewhere, or with
``training=true`` also its portable training state, to train on elsewhere.

    python -m mjx_parkour.export checkpoint=RUN_DIR out=DIR [step=N] [seed=S|all]   (--help)
    python -m mjx_parkour.export checkpoint=RUN_DIR out=DIR training=true

A training checkpoint holds its policy item (the agent's params, a few MB) beside the training
state (the state of every env, about 28 KB an env: some 58 MB at 2048 envs, and the optimizer
states), which resuming needs and acting does not. The export holds the policy item at the same
step and the run's config, in a run directory that `mjx_parkour.evaluate` and
`mjx_parkour.render` read like the run's own. It cannot be resumed: `resume=` says so. A run saved
before checkpoints had items exports the same way, into today's layout.

``training=true`` adds the portable training state beside the policy
(``mjx_parkour.train.portable``: the optimizer states, learning rate, PRNG key, iteration and
each env's curriculum level and column, in ``training_state.npz`` and ``training_state.json``,
and the run's ``metrics.jsonl`` through the step; no env physics), from which
``python -m mjx_parkour.train continue_from=DIR`` goes on, on any machine and number of envs.
The agent is some 10 MB for baseline_modified and 22 MB for moe_dense, whatever the envs.

A run of ``num_seeds=N`` holds one agent per seed. ``seed=S`` exports seed S alone, as a one-seed
run of seed S (evaluate, render and distill's teacher= read it); ``seed=all`` (the default)
exports every seed, a run directory that evaluate reads like the run (each seed, and the mean
over seeds). With ``training=true`` the state is that seed's alone, or every seed's.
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
from mjx_parkour.train import metrics, portable, train

ALL_SEEDS = "all"


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExportArgs:
    """The command line of ``python -m mjx_parkour.export``.

    Attributes:
        checkpoint: a run directory of mjx_parkour.train.
        out: the new run directory (empty or absent) that gets the agent-only copy.
        step: the checkpoint step; none takes the newest complete one.
        seed: one seed of a num_seeds > 1 run, exported alone; all: every seed.
        training: also the portable training state, which mjx_parkour.train continue_from= goes
            on from on any machine.
    """

    checkpoint: str
    out: Path
    step: int | None = None
    seed: int | Literal["all"] = ALL_SEEDS
    training: bool = False


def export_agent(
    run_dir: str | Path,
    out_dir: str | Path,
    step: int | None = None,
    seed: int | None = None,
    training: bool = False,
) -> int:
    """Writes the policy of checkpoint ``step`` (default: the latest) of ``run_dir`` to ``out_dir``.

    Args:
        seed: one of the run's seeds, exported alone as a one-seed run of that seed; None: all
            of them, under the run's own config.
        training: also write the step's portable training state (``portable.write``).
    Returns:
        The step exported.
    Raises:
        FileNotFoundError: no such run or step.
        ValueError: ``out_dir`` already holds checkpoints, ``seed`` is not one of the run's, the
            checkpoint does not match its config's networks, or (``training``) it holds no
            training state.
    """
    if training and portable.is_state(run_dir):
        raise ValueError(
            f"{run_dir} is a portable training state already: copy the directory, or go on from "
            f"it with python -m mjx_parkour.train continue_from={run_dir}"
        )
    run_cfg, step = saved_policy.load_config(run_dir, step)
    if checkpoint.latest_step(out_dir) is not None:
        raise ValueError(f"{str(out_dir)!r} already holds checkpoints; give an empty out=")
    cfg = run_cfg
    if seed is None:
        params = saved_policy.restore_seed_params(run_dir, cfg, step)
    else:
        params = saved_policy.restore_params(run_dir, cfg, step, seed=seed)
        cfg = dataclasses.replace(cfg, seed=seed, num_seeds=1)
    legacy = train.LEGACY_PREFIXES
    state = portable.from_run(run_dir, run_cfg, step, legacy=legacy) if training else None
    saved_policy.save(out_dir, step, params, cfg)
    if state is not None:
        rows_path = Path(run_dir) / train.METRICS_FILE
        rows = metrics.read_jsonl(rows_path) if rows_path.is_file() else []
        if seed is not None:
            state = portable.select_seed(state, run_cfg.seeds.index(seed))
            rows = [
                {k: v for k, v in r.items() if k != metrics.SEED_KEY}
                for r in rows
                if r.get(metrics.SEED_KEY) == seed
            ]
        source = {"run_dir": str(Path(run_dir).resolve()), "continued_from": cfg.continued_from}
        portable.write(out_dir, state, cfg, source, rows)
    return step


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit code (2 for bad arguments or checkpoints)."""
    cli.setup_cli_logging()
    return cli.run(ExportArgs, _export_cli, argv, __doc__)


def _export_cli(args: ExportArgs) -> int:
    seed = None if args.seed == ALL_SEEDS else args.seed
    step = export_agent(args.checkpoint, args.out, args.step, seed, args.training)
    which = "" if seed is None else f", seed {seed}"
    if not args.training:
        print(f"exported step {step} of {args.checkpoint} (agent only{which}) to {args.out}")
        return 0
    size = checkpoint.directory_bytes(args.out) / 2**20
    print(
        f"exported step {step} of {args.checkpoint} (agent and training state{which}, "
        f"{size:.1f} MiB) to {args.out}; go on from it on any machine with "
        f"python -m mjx_parkour.train continue_from={args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
