"""A depth student (a run of ``mjx_parkour.distill``) on the evaluation course, beside its teacher.

  python -m mjx_parkour.evaluate checkpoint=STUDENT_RUN [with_teacher=true] [key=value ...]

``mjx_parkour.evaluate`` hands a student run to ``run_benchmark``. The course, robots, time limit
and scoring are evaluate's for the same benchmark and protocol (``evaluate.benchmark_setup``, on the
student's env config), so the fields and lanes are those a teacher is scored on. The student
runs with the original's evaluation settings: the camera pitch U(0, 1) degrees per robot, the
one-step action delay on, physics DR and pushes off, a frame every 5 control steps of which the
encoder sees the previous one (``course_policy``).

``with_teacher=true`` adds a row for the teacher that the run's checkpoint keeps, on the same
course, robots, PRNG key and delay, acting as it labelled the student: scandots and the history
latent (the original's play script). ``evaluate checkpoint=TEACHER_RUN`` scores a teacher its
own way instead: the privileged latent and no delay. Each row is one JSON line, as evaluate's.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from agents import student as student_lib
from envs import a1, depth, parkour_env
from mjx_parkour.config import TrainConfig
from mjx_parkour.distill import depth_student
from mjx_parkour.distill.depth_student import (
    DepthState,
    DistillConfig,
    init_depth_state,
    observe_frame,
)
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


@struct.dataclass
class CourseState:
    """The student's state on an evaluation course (``course_policy``)."""

    depth: DepthState  # [R]
    seen: jax.Array  # [R, H, W] the frame the encoder saw at the last frame step
    steps: jax.Array  # [] int32 control steps taken; a frame step where steps % interval == 0


def course_policy(
    env: parkour_env.ParkourEnv,
    student: student_lib.Student,
    params: student_lib.Params,
    cfg: depth.DepthConfig,
) -> course.StatefulPolicy:
    """The student as ``course.run_course``'s policy, with the frame timing of distillation.

    Every ``cfg.update_interval`` control steps, from the first, a frame is rendered from the
    robots' world qpos and the encoder takes a frame step (``observe_frame``); a robot that the
    course restarts is ``fresh``: its next frame step sees the new frame from a zero GRU state, and
    until then it acts on its previous latent, as in distillation. The camera pitch is drawn per
    robot from ``cfg.pitch_deg`` (``depth_student.EVAL_PITCH_DEG`` for the original's evaluation).
    The view (what ``record`` keeps) is the frame the first robot's encoder last saw.
    """
    n_proprio = student.networks.layout.n_proprio

    def init(key: jax.Array, env_state: parkour_env.EnvState) -> CourseState:
        ds = init_depth_state(student, env_state.obs.shape[0], key, cfg)
        return CourseState(depth=ds, seen=ds.frame, steps=jnp.zeros((), jnp.int32))

    def frame_step(state: CourseState, env_state: parkour_env.EnvState) -> CourseState:
        qpos = jax.vmap(env.world_qpos)(env_state)
        new = depth.frames(env.heightmap, qpos, state.depth.pitch, cfg)
        proprio = env_state.obs[:, :n_proprio]
        ds, seen, _ = observe_frame(student, params, state.depth, new, proprio)
        return state.replace(depth=ds, seen=seen)

    def step(state: CourseState, env_state: parkour_env.EnvState):
        due = state.steps % cfg.update_interval == 0
        state = jax.lax.cond(due, frame_step, lambda s, _: s, state, env_state)
        ds = state.depth
        action = student_lib.act(student, params, env_state.obs, ds.latent, ds.yaw)
        return action, state.replace(steps=state.steps + 1)

    def reset(state: CourseState, restart: jax.Array) -> CourseState:
        return state.replace(depth=state.depth.replace(fresh=state.depth.fresh | restart))

    return course.StatefulPolicy(
        init=init, step=step, reset=reset, view=lambda state: state.seen[0]
    )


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
            acting = course_policy(built.env, student, params, camera)
        else:
            acting = functools.partial(student_lib.teacher_action, student.networks, params)
        return course.run_course(built.env, lanes, acting, key, scoring, record, delay_on=True)

    return CourseEvaluator(course=built, scoring=scoring, policy=policy, run=jax.jit(run))


def _timed(evaluator: CourseEvaluator, params: student_lib.Params, seed: int) -> dict[str, Any]:
    """Compiles ahead of time, runs and summarises (``course.timed_runs``)."""
    (outcome,), timing = course.timed_runs(
        evaluator.run,
        [evaluator.args(params, jax.random.key(seed))],
        evaluator.course.lanes.start_xy.shape[0],
        evaluator.scoring.limit_steps,
        evaluator.policy,
    )
    return {**report.summarize(outcome, evaluator.course), **timing}


def run_benchmark(
    run_dir: str | Path,
    setup: SetupFn,
    bench: course.Benchmark,
    *,
    with_teacher: bool = False,
) -> Iterator[dict[str, Any]]:
    """Loads a student run and evaluates it (and its teacher) on ``bench``; yields each row
    as its evaluation finishes (the student's first).

    Args:
        run_dir: a run directory of ``mjx_parkour.distill``.
        setup: ``evaluate.setup_of``.
        bench: the benchmark, protocol, robots, limit, step and key.
        with_teacher: add the teacher's row, same course, robots and key.
    Raises:
        FileNotFoundError, ValueError: bad run directory, step, config or checkpoint (at the
            first row asked for, before anything compiles).
    """
    cfg, teacher_cfg = depth_student.load_configs(run_dir)
    course_cfg, num_robots, time_limit_s = setup(setup_config(cfg, teacher_cfg), bench)
    _, student, params, step = depth_student.load_student(run_dir, bench.step)
    policies = {"student": params}
    if with_teacher:
        policies["teacher"] = depth_student.load_teacher(run_dir, student, step)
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
            "robot": a1.collision_set(cfg.env.robot),
            "action_delay": True,
            "camera_pitch_deg": depth_student.EVAL_PITCH_DEG if policy == "student" else None,
            **_timed(evaluator, policy_params, bench.seed),
        }
        yield report.json_safe(row)
