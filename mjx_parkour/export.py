"""A policy-only copy of a training checkpoint, to evaluate or render a run elsewhere.

    python -m mjx_parkour.export checkpoint=RUN_DIR out=DIR [step=N] [seed=S|all]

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

import mjx_parkour.quiet_mjx  # noqa: F401  (before envs: keeps MJX's warp message off stdout)
from mjx_parkour import checkpoint, evaluate, saved_policy, train

_CLI_KEYS = {"checkpoint": str, "out": str, "step": int, "seed": str}
ALL_SEEDS = "all"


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


def parse_seed(value: str | None) -> int | None:
    """``seed=``'s value: an int, or None for ``all`` (or no seed= at all)."""
    if value is None or value == ALL_SEEDS:
        return None
    try:
        return int(value)
    except ValueError:
        raise ValueError(
            f"seed must be one of the run's seeds (an int) or all, got {value!r}"
        ) from None


def main(argv: Sequence[str] | None = None) -> int:
    train.setup_cli_logging()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = evaluate.parse_kv(argv, _CLI_KEYS)
        if "out" not in args:
            raise ValueError("missing out=DIR (where the agent-only run directory goes)")
        seed = parse_seed(args.get("seed"))
        step = export_agent(args["checkpoint"], args["out"], args.get("step"), seed)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    which = "" if seed is None else f", seed {seed}"
    print(f"exported step {step} of {args['checkpoint']} (agent only{which}) to {args['out']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
