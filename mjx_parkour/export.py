"""An agent-only copy of a training checkpoint, to evaluate or render a run elsewhere.

    python -m mjx_parkour.export checkpoint=RUN_DIR out=DIR [step=N]

A training checkpoint holds the state of every env (about 28 KB an env: some 58 MB at 2048
envs) and the optimizer states, which resuming needs and acting does not. The export holds the
agent's params at the same step and the run's config, a few MB, in a run directory that
`mjx_parkour.evaluate` and `mjx_parkour.render` read like the run's own. It cannot be
resumed: `resume=` reports the missing leaves.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import mjx_parkour.quiet_mjx  # noqa: F401  (before envs: keeps MJX's warp message off stdout)
from mjx_parkour import checkpoint, evaluate, train

_CLI_KEYS = {"checkpoint": str, "out": str, "step": int}


def export_agent(run_dir: str | Path, out_dir: str | Path, step: int | None = None) -> int:
    """Writes the params of checkpoint ``step`` (default: the latest) of ``run_dir`` to ``out_dir``.

    Returns:
        The step exported.
    Raises:
        FileNotFoundError: no such run or step.
        ValueError: ``out_dir`` already holds checkpoints, or the checkpoint does not match
            its config's networks.
    """
    cfg, step = evaluate.load_config(run_dir, step)
    if checkpoint.latest_step(out_dir) is not None:
        raise ValueError(f"{str(out_dir)!r} already holds checkpoints; give an empty out=")
    params = evaluate.restore_params(run_dir, cfg, step)
    agent = evaluate.params_only(params)
    checkpoint.save(out_dir, step, train.Carry(agent, None, None, None), cfg)
    return step


def main(argv: Sequence[str] | None = None) -> int:
    train.setup_cli_logging()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = evaluate.parse_kv(argv, _CLI_KEYS)
        if "out" not in args:
            raise ValueError("missing out=DIR (where the agent-only run directory goes)")
        step = export_agent(args["checkpoint"], args["out"], args.get("step"))
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"exported step {step} of {args['checkpoint']} (agent only) to {args['out']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
