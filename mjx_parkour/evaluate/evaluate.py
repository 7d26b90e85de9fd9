"""Generalisation benchmark: a trained policy on the unseen rocky field (or the training grid).

  python -m mjx_parkour.evaluate checkpoint=RUN_DIR [key=value ...]   (--help: every key)

The rocky course (``terrain.rocky_field``, never a training type) is, per 18 x 4 m tile: a flat
start x in [0, 3) m, then an 8 m x 4 m field of 60-120 irregular ellipsoidal boulders (1.9-3.75
per m^2 at uniform random centres, so spacing is random and rocks merge where they overlap; major
radius 0.15-0.45 m, aspect 0.6-1, heights 0.08-0.30 m, dome profiles curved in both directions,
lobed outlines), then flat ground, all with the training roughness on top. The training tiles
are plateaus, ramps and pits with straight edges: full-width gaps of 0.1-0.8 m, six hurdle bars
0.10-0.40 m high, three rises of 0.10-0.45 m up and down, and alternating tilted stones over a
pit. The final goal is 2 m beyond the field on the tile's centre line, 12 m from the start.

Protocol of one evaluation (the same for every policy; fields fixed by ``field_seed``):
- Robot r drives lane r: tile r % num_tiles, lateral offset spread evenly over ``lane_span_m``
  around the centre line; its start and waypoints are the tile's, shifted by that offset, so
  the waypoint commands (heading observations) point along the lane as in training.
- Every robot acts with the deterministic action (``ppo.act_deterministic``) on nominal physics
  (no domain randomisation); the env's velocity command is sampled as in training.
- All robots run in one ``lax.scan`` of ``floor(time_limit_s / ctrl_dt)`` control steps, with no
  auto-reset. A robot succeeds at the first step at which its base is within ``goal_radius_m``
  of its lane's final goal, or the env's waypoint logic has passed the last waypoint (the env's
  last-waypoint truncation counts as success), and it is then frozen there.
- A fall (the env's termination: tilt, drop, non-finite state) or leaving the tile sideways (a
  detour around the field) resets that robot to its start; it keeps trying until the limit.
  Falls and exits are counted; progress is the best distance along the lane over all attempts.
  The row also gives ``first_try_successes``: robots that reached the goal with no fall or
  exit before it (the score if a fall ended a robot's run).

``rock_height_scale`` multiplies every rock's peak height (1.5: 0.12-0.45 m), for a harder
field than the benchmark's (which stays at 1); rows record the heights used.

Two protocols: ``report`` (the report's: 10 robots on one field, 75 s, success %) and
``statistical`` (1024 robots on 4 x 8 fields, 75 s, success % with a 95% Wilson interval).
``benchmark=training_terrains`` runs robots from the tile origins of the training grid for the
training episode length and reports last-waypoint success per terrain type and level.

A run of ``num_seeds=N`` is evaluated seed by seed on the same course with the same robots and
key (one compiled rollout): the row gives each seed's success (``per_seed``), the mean over the
seeds with a Student-t 95% interval over the per-seed rates (``seed_ci95``: the seeds are the
independent units), and beside it the pooled success of all N x num_robots robots with its Wilson
interval (``success_rate``, ``ci95``), which treats every robot as independent.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import functools
import json
import logging
import math
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

import mjx_parkour.quiet_mjx  # noqa: F401  (before envs: keeps MJX's warp message off stdout)
from agents import networks as networks_lib
from agents import ppo
from envs import a1, tiles
from mjx_parkour import saved_policy
from mjx_parkour.config import TrainConfig, cli
from mjx_parkour.distill import depth_student
from mjx_parkour.evaluate import student_eval
from mjx_parkour.evaluate.course import (
    BENCHMARKS,
    Benchmark,
    Course,
    CourseConfig,
    Lanes,
    Outcome,
    Scoring,
    build_course,
    limit_steps,
    run_course,
    timed_runs,
)
from mjx_parkour.evaluate.report import format_table, json_safe, summarize, summarize_seeds
from mjx_parkour.train import train_step

log = logging.getLogger("mjx_parkour.evaluate")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Protocol:
    """A named evaluation protocol on the rocky field."""

    name: str
    num_robots: int
    time_limit_s: float
    field_shape: tuple[int, int]  # rows x cols of field seeds field_seed, field_seed + 1, ...


PROTOCOLS = {
    "report": Protocol(name="report", num_robots=10, time_limit_s=75.0, field_shape=(1, 1)),
    "statistical": Protocol(
        name="statistical", num_robots=1024, time_limit_s=75.0, field_shape=(4, 8)
    ),
}


@dataclasses.dataclass(frozen=True, eq=False)
class Evaluator:
    """A course, the policy networks and the jitted rollout.

    ``run(params, key, lanes) -> (Outcome, qpos or None)``: lanes (normally ``course.lanes``)
    are data, so scoring another geometry on the same course does not recompile.
    """

    course: Course
    networks: networks_lib.Networks
    scoring: Scoring
    run: Callable[[networks_lib.Params, jax.Array, Lanes], tuple[Outcome, jax.Array | None]]

    def __call__(self, params: networks_lib.Params, key: jax.Array) -> tuple[Outcome, Any]:
        """Runs the course's own lanes; inputs are committed to the first device first."""
        return self.run(*self.args(params, key))

    def args(self, params: networks_lib.Params, key: jax.Array) -> tuple:
        """run's arguments for the course's own lanes, committed to the first device (jit
        caches committed and uncommitted arguments apart)."""
        return jax.device_put((params, key, self.course.lanes), jax.devices()[0])


@functools.lru_cache(maxsize=4)
def make_evaluator(
    config: TrainConfig,
    course: CourseConfig,
    num_robots: int,
    time_limit_s: float = 75.0,
    record: bool = False,
) -> Evaluator:
    """Builds (once per process for the same arguments) the course and its compiled rollout."""
    built = build_course(config.env, course, num_robots, float(time_limit_s))
    networks = train_step.make_networks(config)
    scoring = Scoring(
        goal_radius_m=course.goal_radius_m,
        ctrl_dt=built.env.cfg.ctrl_dt,
        limit_steps=limit_steps(time_limit_s, built.env.cfg.ctrl_dt),
    )

    def run(params: networks_lib.Params, key: jax.Array, lanes: Lanes):
        policy_fn = functools.partial(ppo.act_deterministic, networks, params)
        return run_course(built.env, lanes, policy_fn, key, scoring, record)

    return Evaluator(course=built, networks=networks, scoring=scoring, run=jax.jit(run))


def evaluate(
    params: networks_lib.Params,
    config: TrainConfig,
    key: jax.Array,
    num_robots: int,
    time_limit_s: float = 75.0,
    *,
    course: CourseConfig = CourseConfig(),  # noqa: B008  (frozen, hence safe as a default)
) -> Outcome:
    """Runs num_robots robots of the deterministic policy on the course (see the module doc).

    Compiles once per (config, course, num_robots, time_limit_s) in a process.

    Args:
        params: the agent's params (``saved_policy.restore_params``).
        config: the run's TrainConfig (network, robot and control settings).
        key: PRNG key of the robots' initial joint noise and velocity commands.
        num_robots: robots, spread over the course's tiles and lanes.
        time_limit_s: time each robot has to reach its goal.
        course: the course and the goal radius.
    Returns:
        Outcome with [num_robots] arrays.
    """
    return make_evaluator(config, course, int(num_robots), float(time_limit_s))(params, key)[0]


def benchmark_setup(
    config: TrainConfig,
    benchmark: str = "rocky_field",
    protocol: str = "report",
    num_robots: int | None = None,
    time_limit_s: float | None = None,
    field_seed: int = 0,
    rock_height_scale: float = 1.0,
    limit_key: str = "time_limit_s",
) -> tuple[CourseConfig, int, float]:
    """(course, num_robots, time_limit_s) of a benchmark and protocol; None takes its default.

    rocky_field: the protocol's robots, limit and fields (seeds field_seed, field_seed + 1, ...).
    training_terrains: the run's training grid, robots from the tile origins (one per tile for
    ``report``, at least 1000 in all for ``statistical``), the training episode length, and
    success = the env's last waypoint reached. ``limit_key`` names the time limit in errors
    (render calls it ``seconds``).

    Raises:
        ValueError: an unknown benchmark or protocol, fewer than 1 robot, or a limit that is not
            a finite number of at least one control step.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {tuple(PROTOCOLS)}, got {protocol!r}")
    p = PROTOCOLS[protocol]
    if not (math.isfinite(rock_height_scale) and rock_height_scale > 0):
        raise ValueError(f"rock_height_scale must be a finite number > 0, got {rock_height_scale}")
    if benchmark != "rocky_field" and rock_height_scale != 1.0:
        raise ValueError(
            f"rock_height_scale applies to benchmark=rocky_field only, not {benchmark!r}"
        )
    if benchmark == "rocky_field":
        rows, cols = p.field_shape
        seeds = (field_seed + np.arange(rows * cols)).reshape(rows, cols)
        rocky = tiles.RockyConfig()
        lo, hi = rocky.height_m
        rocky = dataclasses.replace(
            rocky, height_m=(round(lo * rock_height_scale, 6), round(hi * rock_height_scale, 6))
        )
        course = CourseConfig(field_seeds=tuple(tuple(r) for r in seeds.tolist()), rocky=rocky)
        default_robots, default_limit = p.num_robots, p.time_limit_s
    elif benchmark == "training_terrains":
        course = CourseConfig(benchmark=benchmark, lane_span_m=0.0, goal_radius_m=0.0)
        num_tiles = config.env.terrain.num_rows * config.env.terrain.num_cols
        per_tile = 1 if protocol == "report" else -(-1000 // num_tiles)
        default_robots, default_limit = num_tiles * per_tile, config.env.episode_length_s
    else:
        raise ValueError(f"benchmark must be one of {BENCHMARKS}, got {benchmark!r}")
    num_robots = default_robots if num_robots is None else num_robots
    time_limit_s = default_limit if time_limit_s is None else time_limit_s
    if num_robots < 1:
        raise ValueError(f"num_robots must be >= 1, got {num_robots}")
    ctrl_dt = config.env.ctrl_dt
    if not (math.isfinite(time_limit_s) and limit_steps(time_limit_s, ctrl_dt) >= 1):
        raise ValueError(
            f"{limit_key} must be a finite number of seconds, at least one control step "
            f"({ctrl_dt:g} s), got {time_limit_s}"
        )
    return course, int(num_robots), float(time_limit_s)


def setup_of(config: TrainConfig, bench: Benchmark) -> tuple[CourseConfig, int, float]:
    """``benchmark_setup`` of a ``Benchmark``."""
    return benchmark_setup(
        config,
        bench.benchmark,
        bench.protocol,
        bench.num_robots,
        bench.time_limit_s,
        bench.field_seed,
        bench.rock_height_scale,
    )


def run_benchmark(run_dir: str | Path, bench: Benchmark | None = None) -> dict[str, Any]:
    """Loads a checkpoint, evaluates it on ``bench`` (None: the defaults) and returns the row.

    Raises:
        FileNotFoundError, ValueError: bad run directory, step, config or checkpoint; the
            message names the path and what is wrong.
    """
    bench = Benchmark() if bench is None else bench
    cfg, step = saved_policy.load_config(run_dir, bench.step)
    course, num_robots, time_limit_s = setup_of(cfg, bench)
    log.info("building %s course for %d robots", bench.benchmark, num_robots)
    # Seeds share everything the rollout compiles for (networks, env): one evaluator for all.
    evaluator = make_evaluator(
        dataclasses.replace(cfg, num_seeds=1), course, num_robots, time_limit_s
    )
    params = saved_policy.restore_seed_params(run_dir, cfg, step)
    per_seed = [
        params if cfg.num_seeds == 1 else jax.tree.map(lambda x, i=i: x[i], params)
        for i in range(cfg.num_seeds)
    ]
    key = jax.random.key(bench.seed)  # every seed on the same robots, key and course
    outcomes, timing = timed_runs(
        evaluator.run,
        [evaluator.args(p, key) for p in per_seed],
        num_robots,
        evaluator.scoring.limit_steps,
        cfg.name,
    )
    summary = (
        summarize(outcomes[0], evaluator.course)
        if cfg.num_seeds == 1
        else summarize_seeds(outcomes, evaluator.course, cfg.seeds)
    )
    row = {
        **bench.row(course, time_limit_s),
        "checkpoint": str(run_dir),
        "step": step,
        "config": cfg.name,
        "actor": cfg.network.actor,
        "robot": a1.collision_set(cfg.env.robot),
        **summary,
        **timing,
    }
    return json_safe(row)


@dataclasses.dataclass(frozen=True, kw_only=True)
class EvaluateArgs(Benchmark):
    """The command line of ``python -m mjx_parkour.evaluate``: a ``Benchmark`` and where.

    Attributes:
        checkpoint: a run directory of mjx_parkour.train, distill or export.
        with_teacher: a depth student's run only: add its teacher's row on the same course.
        out: a JSONL file the row is appended to; none prints it only.
    """

    checkpoint: str
    with_teacher: bool = False
    out: Path | None = None


def log_to_run_dir(run_dir: str | Path, name: str = "evaluate.log") -> None:
    """Attaches ``run_dir/name`` as the log file (orbax's lines) if the run directory exists and
    is writable; otherwise those lines are dropped."""
    if Path(run_dir).is_dir():
        with contextlib.suppress(OSError):
            cli.attach_log_file(Path(run_dir) / name)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit code (2 for bad arguments or checkpoints)."""
    cli.setup_cli_logging()
    argv = cli.argv_or_sys(argv)
    return cli.run(EvaluateArgs, functools.partial(_evaluate_cli, argv=argv), argv, __doc__)


def check_out(path: Path) -> None:
    """Raises OSError (one line) unless rows can be appended to ``path``; changes nothing.

    The directories it needs are made only when the rows are written; the nearest one that
    exists must take a new file.
    """
    try:
        if path.exists():
            with path.open("a"):
                pass
        else:
            parent = next(p for p in path.parents if p.exists())
            if not parent.is_dir():
                raise NotADirectoryError(f"{str(parent)!r} is not a directory")
            with tempfile.TemporaryFile(dir=parent):
                pass
    except OSError as e:
        raise OSError(
            f"cannot write out={str(path)!r}: {e.strerror or e}; give a writable file"
        ) from e


def append_line(path: Path, line: str) -> None:
    """Appends one JSON line to ``path``, making its directories; OSError says it was printed."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a") as f:
            f.write(line + "\n")
    except OSError as e:
        raise OSError(
            f"could not append the row to out={str(path)!r}: {e.strerror or e}; it is printed above"
        ) from e


def _evaluate_cli(args: EvaluateArgs, argv: Sequence[str]) -> int:
    if args.out is not None:  # before anything is compiled
        check_out(args.out)
    log_to_run_dir(args.checkpoint)
    if depth_student.is_student_run(args.checkpoint):  # a depth student of mjx_parkour.distill
        rows = student_eval.run_benchmark(
            args.checkpoint, setup_of, args, with_teacher=args.with_teacher
        )
    elif args.with_teacher:
        raise ValueError(
            f"with_teacher=true needs a depth student's run (mjx_parkour.distill), and "
            f"{args.checkpoint!r} holds no {depth_student.TEACHER_CONFIG}"
        )
    else:
        rows = [run_benchmark(args.checkpoint, args)]  # the args are a Benchmark
    # Provenance, as benchmarks/ rows carry it (the commit is the appender's to add).
    date = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d")
    command = " ".join(["python -m mjx_parkour.evaluate", *argv])
    for row in rows:  # each as it finishes, so that a run cut after the student keeps its row
        if "policy" in row:  # a student's row, or its teacher's
            teacher = f"teacher config {row['teacher_config']}, {row['actor']} actor"
            print(f"== {row['policy']}  ({teacher})")
        print(format_table(row))
        line = json.dumps({**row, "date": date, "command": command})
        print(line, flush=True)
        if args.out is not None:
            append_line(args.out, line)
    return 0
