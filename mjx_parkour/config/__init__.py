"""TrainConfig: the env, network and PPO configs composed with the run's own fields.

`load(argv)` runs a configs/*.py file (or a path), applies dotted `key.sub=value` overrides and
validates the result; see `mjx_parkour.config.configlib` for the override syntax and error
messages. The run's own keys (`config=`, `resume=`, ...) are `TrainArgs`, parsed as every entry
point's arguments are (`mjx_parkour.config.cli`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents import network_config, ppo_config
from envs import env_config
from mjx_parkour.config import configlib

CONFIGS_DIR = Path(__file__).resolve().parents[2] / "configs"


DR_SCHEDULES = ("report", "original")


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """One training run.

    Attributes:
        name: label of the run (run directory name, plot legend).
        seed: the run's PRNG seed (with num_seeds > 1, the first seed's).
        num_seeds: independent runs trained together, of seeds seed, seed + 1, ...: every state
            leaf gets a leading seed axis and one compiled step trains them all (vmapped).
        unroll_length: control steps per env per iteration (rollout length T).
        num_iterations: PPO iterations (one rollout + one update each).
        iterations_per_chunk: iterations scanned inside one jitted host call.
        checkpoint_every: iterations between checkpoints (a multiple of iterations_per_chunk).
        dr_start_iteration: domain randomisation switches on at this iteration, inside the
            same compiled function.
        dr_schedule: "report" (physics DR, pushes and the action delay all from
            dr_start_iteration, the report's reading) or "original" (Extreme Parkour's code:
            physics DR and pushes from iteration 0, the action delay from dr_start_iteration).
        runs_dir: parent of the run directory when run_dir is not given.
        continued_from: the portable training state a run went on from (continue_from=): its
            directory, the run it was exported from and the iteration; empty for a run that
            started at iteration 0 here. Written by the trainer, not a setting.
    """

    name: str = "run"
    seed: int = 1
    num_seeds: int = 1
    env: env_config.EnvConfig = env_config.EnvConfig()
    network: network_config.NetworkConfig = network_config.NetworkConfig()
    ppo: ppo_config.PPOConfig = ppo_config.PPOConfig()
    unroll_length: int = 24
    num_iterations: int = 6000
    iterations_per_chunk: int = 10
    checkpoint_every: int = 500
    keep_checkpoints: int = 3
    dr_start_iteration: int = 8000
    dr_schedule: str = "report"
    runs_dir: str = "runs"
    continued_from: str = ""

    @property
    def batch_size(self) -> int:
        """Env steps of one iteration of one seed."""
        return self.env.num_envs * self.unroll_length

    @property
    def seeds(self) -> tuple[int, ...]:
        """The PRNG seeds of the run's num_seeds runs, in the order of the seed axis."""
        return tuple(range(self.seed, self.seed + self.num_seeds))

    def validate(self) -> None:
        for name in (
            "num_seeds",
            "unroll_length",
            "num_iterations",
            "iterations_per_chunk",
            "checkpoint_every",
            "keep_checkpoints",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be an int >= 1, got {getattr(self, name)}")
        if self.num_iterations % self.iterations_per_chunk:
            raise ValueError(
                f"num_iterations ({self.num_iterations}) must be a multiple of "
                f"iterations_per_chunk ({self.iterations_per_chunk})"
            )
        if self.checkpoint_every % self.iterations_per_chunk:
            raise ValueError(
                f"checkpoint_every ({self.checkpoint_every}) must be a multiple of "
                f"iterations_per_chunk ({self.iterations_per_chunk})"
            )
        if self.batch_size % self.ppo.num_minibatches:
            raise ValueError(
                f"num_envs * unroll_length = {self.batch_size} must be divisible by "
                f"ppo.num_minibatches = {self.ppo.num_minibatches}"
            )
        if self.dr_start_iteration < 0:
            raise ValueError(f"dr_start_iteration must be >= 0, got {self.dr_start_iteration}")
        if self.dr_schedule not in DR_SCHEDULES:
            raise ValueError(f"dr_schedule must be one of {DR_SCHEDULES}, got {self.dr_schedule!r}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class RunArgs:
    """The command line of a run (``mjx_parkour.distill``), besides its config's overrides.

    Attributes:
        config: configs/NAME.py (by NAME) or a path to a config file.
        resume: a run directory to continue; without config= its config.json is the base.
        run_dir: where a new run goes; none: runs_dir/NAME-DATE-TIME.
    """

    config: str | None = None
    resume: Path | None = None
    run_dir: Path | None = None

    def validate(self) -> None:
        if self.resume is not None and self.run_dir is not None:
            raise configlib.ConfigError("give resume=RUN_DIR or run_dir=DIR, not both")

    def directory(self, runs_dir: str, name: str) -> Path:
        """The run directory: resume's, run_dir, or a new runs_dir/NAME-DATE-TIME."""
        stamp = time.strftime("%Y%m%d-%H%M%S")
        return self.resume or self.run_dir or Path(runs_dir) / f"{name}-{stamp}"

    def base(self) -> tuple[str, Path] | None:
        """(key, directory) whose config.json is the base config without config=; None: none."""
        return None if self.resume is None else ("resume", self.resume)


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrainArgs(RunArgs):
    """The command line of ``mjx_parkour.train``, besides the TrainConfig overrides.

    Attributes:
        resume_step: the checkpoint step to resume from; none: the newest complete one.
        continue_from: a portable training state (mjx_parkour.export training=true) to go on
            from in a new run directory, on any machine and number of envs; not bitwise.
    """

    resume_step: int | None = None
    continue_from: Path | None = None

    def validate(self) -> None:
        super().validate()
        if self.resume_step is not None and self.resume is None:
            raise configlib.ConfigError("resume_step=N needs resume=RUN_DIR")
        if self.continue_from is not None and self.resume is not None:
            raise configlib.ConfigError(
                "give resume=RUN_DIR (the same run, bitwise) or continue_from=STATE_DIR (a new "
                "run from a portable state), not both"
            )

    def base(self) -> tuple[str, Path] | None:
        if self.continue_from is not None:
            return "continue_from", self.continue_from
        return super().base()


def load(argv: Sequence[str]) -> tuple[TrainConfig, TrainArgs]:
    """Parses `config=NAME_OR_PATH key=value ... [resume=RUN_DIR [resume_step=N]] [run_dir=DIR]`
    (or `continue_from=STATE_DIR` instead of resume=).

    With resume=RUN_DIR (or continue_from=) and no config=, its saved config.json is the base.
    Returns:
        (validated TrainConfig, the run's arguments).
    """
    return load_run(argv, TrainConfig, TrainArgs, "mjx_parkour.train", "config=NAME_OR_PATH")


def load_run(
    argv: Sequence[str], config_cls: type, args_cls: type, program: str, usage: str
) -> tuple[Any, Any]:
    """A run's command line: its ``RunArgs`` and its config (file or resumed, then overrides).

    Args:
        config_cls: the config dataclass the file's ``get_config()`` must return.
        args_cls: ``RunArgs`` or a subclass; its keys are taken out of the overrides.
        program: the entry point, e.g. ``mjx_parkour.train``, for messages.
        usage: how to give a config, for the message when there is none.
    Raises:
        configlib.ConfigError: bad arguments, overrides, config file or resume directory.
    """
    own, overrides = configlib.split_items(args_cls, argv)
    args = configlib.from_items(args_cls, own)
    base = args.base()
    if base is not None:
        key, directory = base
        if not directory.is_dir():
            raise configlib.ConfigError(f"{key} directory {str(directory)!r} does not exist")
        if not (directory / "config.json").is_file():
            raise configlib.ConfigError(
                f"{key} directory {str(directory)!r} is not a run of {program} "
                "(it has no config.json)"
            )
    if args.config is None and base is not None:
        cfg = configlib.load_json(config_cls, base[1] / "config.json")
        cfg = configlib.apply_overrides(cfg, overrides)
    elif args.config is None:
        raise configlib.ConfigError(
            f"missing {usage}; available configs: "
            + ", ".join(configlib.available_configs(CONFIGS_DIR))
        )
    else:
        cfg = configlib.load(args.config, overrides, CONFIGS_DIR)
    if not isinstance(cfg, config_cls):
        raise configlib.ConfigError(
            f"get_config() must return a {config_cls.__name__}, got {type(cfg).__name__}"
        )
    return cfg, args
