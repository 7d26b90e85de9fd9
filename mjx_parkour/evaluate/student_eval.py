"""A depth student (a run of ``mjx_parkour.distill``) on the evaluation course, beside its teacher.

  python -m mjx_parkour.evaluate checkpoint=STUDENT_RUN [with_teacher=true] [key=value ...]

``mjx_parkour.evaluate`` hands a student run to ``run_benchmark``. The course, robots, time limit
and scoring are evaluate's for the same benchmark and protocol (``evaluate.benchmark_setup``, on the
student's env config), so the fields and lanes are those a teacher is scored on. The student
runs with the original's evaluation settings: the camera pitch U(0, 1) degrees per robot, the
one-step action delay on, physics DR and pushes off, a frame every 5 control steps of which the
encoder sees the previous one (``depth_student.course_policy``).

``with_teacher=true`` adds a row for the teacher that the run's checkpoint keeps, on the same
course, robots, PRNG key and delay, acting as it labelled the student: scandots and the history
latent (the original's play script). ``evaluate checkpoint=TEACHER_RUN`` scores a teacher its
own way instead: the privileged latent and no delay. Each row is one JSON line, as evaluate's.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

from agents import student as student_lib
from mjx_parkour.config import TrainConfig
from mjx_parkour.distill import depth_student
from mjx_parkour.distill.depth_student import DistillConfig
from mjx_parkour.evaluate import course, report

POLICIES = ("student", "teacher")
# evaluate.setup_of: evaluate passes it in when it dispatches here, so this module stays below
# evaluate in the import graph.
SetupFn = Callable[[TrainConfig, course.Benchmark], tuple[course.CourseConfig, int, float]]


@dataclasses.dataclass(frozen=True, eq=False)
class CourseEvaluator:
    """A course and the jitted rollout of one policy on it.

    ``run(params, key, lanes) -> (Outcome, record)``, as ``course.run_course`` returns them.
    """

    course: course.Course
    scoring: course.Scoring
    policy: str  # "student" or "teacher"
    run: Callable[..., tuple[course.Outcome, Any]]

    def __call__(self, params: student_lib.Params, key: jax.Array) -> tuple[course.Outcome, Any]:
        return self.run(*self.args(params, key))

    def args(self, params: student_lib.Params, key: jax.Array) -> tuple:
        """run's arguments for the course's own lanes, committed to the first device."""
        return jax.device_put((params, key, self.course.lanes), jax.devices()[0])


def setup_config(cfg: DistillConfig, teacher_cfg: TrainConfig) -> TrainConfig:
    """The teacher's TrainConfig on the student's env: what ``evaluate.benchmark_setup`` reads."""
    return dataclasses.replace(teacher_cfg, env=cfg.env)


@functools.lru_cache(maxsize=4)
def make_evaluator(
    cfg: DistillConfig,
    teacher_cfg: TrainConfig,
    course_cfg: course.CourseConfig,
    num_robots: int,
    time_limit_s: float,
    policy: str = "student",
    record: bool = False,
) -> CourseEvaluator:
    """Builds (once per process for the same arguments) the course and a policy's rollout.

    Args:
        cfg, teacher_cfg: the run's configs (``depth_student.load_configs``).
        course_cfg, num_robots, time_limit_s: the course (``evaluate.benchmark_setup``).
        policy: "student" (params: the student's) or "teacher" (params: ``load_teacher``'s).
        record: keep the joint positions; the student's record also holds the frames its
            first robot saw, (qpos [T, R, nq], frames [T, H, W]).
    """
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    built = course.build_course(cfg.env, course_cfg, num_robots, float(time_limit_s))
    scoring = course.Scoring(
        goal_radius_m=course_cfg.goal_radius_m,
        ctrl_dt=built.env.cfg.ctrl_dt,
        limit_steps=course.limit_steps(time_limit_s, built.env.cfg.ctrl_dt),
    )
    student = depth_student.make_student(teacher_cfg, cfg)
    camera = dataclasses.replace(cfg.depth, pitch_deg=depth_student.EVAL_PITCH_DEG)

    def run(params: student_lib.Params, key: jax.Array, lanes: course.Lanes):
        if policy == "student":
            acting = depth_student.course_policy(built.env, student, params, camera)
        else:
            acting = functools.partial(student_lib.teacher_action, student.networks, params)
        return course.run_course(built.env, lanes, acting, key, scoring, record, delay_on=True)

    return CourseEvaluator(course=built, scoring=scoring, policy=policy, run=jax.jit(run))


def _timed(evaluator: CourseEvaluator, params: student_lib.Params, seed: int) -> dict[str, Any]:
    """Compiles ahead of time (so the row tells compile from run time), runs and summarises."""
    args = evaluator.args(params, jax.random.key(seed))
    t0 = time.perf_counter()
    compiled = evaluator.run.lower(*args).compile()
    t1 = time.perf_counter()
    outcome = jax.block_until_ready(compiled(*args)[0])
    t2 = time.perf_counter()
    num_robots, steps = evaluator.course.lanes.start_xy.shape[0], evaluator.scoring.limit_steps
    return {
        **report.summarize(outcome, evaluator.course),
        "compile_s": t1 - t0,
        "run_s": t2 - t1,
        "wall_s": t2 - t0,
        "policy_steps": steps,
        "robot_steps_per_s": num_robots * steps / (t2 - t1),
        "device": str(jax.devices()[0].device_kind),
    }


def run_benchmark(
    run_dir: str | Path,
    setup: SetupFn,
    bench: course.Benchmark,
    *,
    with_teacher: bool = False,
) -> list[dict[str, Any]]:
    """Loads a student run and evaluates it (and its teacher) on ``bench``; returns the rows.

    Args:
        run_dir: a run directory of ``mjx_parkour.distill``.
        setup: ``evaluate.setup_of``.
        bench: the benchmark, protocol, robots, limit, step and key.
        with_teacher: add the teacher's row, same course, robots and key.
    Raises:
        FileNotFoundError, ValueError: bad run directory, step, config or checkpoint.
    """
    cfg, teacher_cfg = depth_student.load_configs(run_dir)
    course_cfg, num_robots, time_limit_s = setup(setup_config(cfg, teacher_cfg), bench)
    _, student, params, step = depth_student.load_student(run_dir, bench.step)
    policies = {"student": params}
    if with_teacher:
        policies["teacher"] = depth_student.load_teacher(run_dir, student, step)
    rows = []
    for policy, policy_params in policies.items():
        evaluator = make_evaluator(
            cfg, teacher_cfg, course_cfg, num_robots, time_limit_s, policy=policy
        )
        row = {
            **bench.row(course_cfg, time_limit_s),
            "checkpoint": str(run_dir),
            "step": step,
            "policy": policy,
            "config": cfg.name,
            "teacher": cfg.teacher,
            "teacher_step": cfg.teacher_step,
            "teacher_config": teacher_cfg.name,
            "actor": teacher_cfg.network.actor,
            "action_delay": True,
            "camera_pitch_deg": depth_student.EVAL_PITCH_DEG if policy == "student" else None,
            **_timed(evaluator, policy_params, bench.seed),
        }
        rows.append(report.json_safe(row))
    return rows
