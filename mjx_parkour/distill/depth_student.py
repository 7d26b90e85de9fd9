"""The depth student of a distillation run: its config, state pytrees, loading, frame step.

``mjx_parkour.distill`` trains a student with these pieces; ``mjx_parkour.evaluate.student_eval``
(and through it ``evaluate`` and ``render``) reads a finished run with ``load_student`` and drives
it on the evaluation course (its ``course_policy``), without the training loop.

A frame step (``observe_frame``) is Extreme Parkour's (§12.1): the encoder sees the previous
frame, about 100 ms old, except at an episode's first frame step, where it sees the new one and
starts from a zero GRU state; its latent and headings are held until the next frame step.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
from flax import struct

from agents import student as student_lib
from envs import depth, env_config, observation, parkour_env
from mjx_parkour import checkpoint
from mjx_parkour.config import TrainConfig, configlib
from mjx_parkour.train import train, train_step

TEACHER_CONFIG = "teacher_config.json"  # the teacher's TrainConfig, beside config.json
TEACHER_ITEM = "teacher"  # the checkpoint item of the teacher a run keeps
EVAL_PITCH_DEG = (0.0, 1.0)  # the camera pitch of the original's play and evaluate scripts


@dataclasses.dataclass(frozen=True, kw_only=True)
class DistillConfig:
    """One distillation run.

    Attributes:
        teacher: run directory of ``mjx_parkour.train`` (or an export) holding the teacher.
        teacher_step: its checkpoint; None takes the latest (config.json records the one used).
        frames_per_iteration: frame periods (GRU steps) per iteration.
    """

    name: str = "distill"
    teacher: str = ""
    teacher_step: int | None = None
    seed: int = 1
    env: env_config.EnvConfig = env_config.EnvConfig()
    depth: depth.DepthConfig = depth.DepthConfig()
    student: student_lib.StudentConfig = student_lib.StudentConfig()
    frames_per_iteration: int = 24
    num_iterations: int = 5000
    iterations_per_chunk: int = 10
    checkpoint_every: int = 500
    keep_checkpoints: int = 3
    runs_dir: str = "runs"

    @property
    def steps_per_iteration(self) -> int:
        return self.frames_per_iteration * self.depth.update_interval

    @property
    def batch_size(self) -> int:
        return self.env.num_envs * self.steps_per_iteration

    def validate(self) -> None:
        for name in ("frames_per_iteration", "num_iterations", "iterations_per_chunk"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be an int >= 1, got {getattr(self, name)}")
        for name in ("num_iterations", "checkpoint_every"):
            if getattr(self, name) % self.iterations_per_chunk or getattr(self, name) < 1:
                raise ValueError(
                    f"{name} ({getattr(self, name)}) must be a positive multiple of "
                    f"iterations_per_chunk ({self.iterations_per_chunk})"
                )
        if self.keep_checkpoints < 1:
            raise ValueError(f"keep_checkpoints must be >= 1, got {self.keep_checkpoints}")
        if not self.env.dr.action_delay:
            raise ValueError("env.dr.action_delay must stay true: the student acts with delay")
        if self.student.yaw_index != observation.DELTA_YAW.start:
            raise ValueError(
                f"student.yaw_index must be {observation.DELTA_YAW.start}, the observation's "
                f"heading slots, got {self.student.yaw_index}"
            )


@struct.dataclass
class DepthState:
    """The student's camera buffer and recurrent state, per env."""

    frame: jax.Array  # [B, H, W] the newest processed frame
    fresh: jax.Array  # [B] bool: an episode began since the last frame step
    hidden: jax.Array  # [B, G] GRU state
    latent: jax.Array  # [B, L] depth latent, held between frame steps
    yaw: jax.Array  # [B, 2] predicted headings, held likewise
    pitch: jax.Array  # [B] camera pitch in radians, fixed per env


@struct.dataclass
class Carry:
    """Everything a distillation run needs to continue exactly: the checkpointed pytree."""

    student: student_lib.StudentState
    teacher: student_lib.Params  # the teacher's actor and history encoder, fixed
    env_state: parkour_env.EnvState
    depth: DepthState
    key: jax.Array
    iteration: jax.Array  # [] int32, completed iterations


# Where a checkpoint saved before items (one state: the whole Carry) keeps each item's leaves.
LEGACY_PREFIXES = {
    checkpoint.POLICY_ITEM: "student.params.",
    TEACHER_ITEM: "teacher.",
    checkpoint.TRAINING_ITEM: "",
}


def checkpoint_items(carry: Carry) -> dict[str, checkpoint.PyTree]:
    """The carry as checkpoint items: the policy (the student's params), the teacher it keeps,
    and the training state (the rest: the student's optimizer state, env and depth states)."""
    training = carry.replace(
        student=carry.student.replace(params=None),
        teacher=None,
        env_state=train.without_env_metrics(carry.env_state),
    )
    return {
        checkpoint.POLICY_ITEM: carry.student.params,
        TEACHER_ITEM: carry.teacher,
        checkpoint.TRAINING_ITEM: training,
    }


def restore_carry(run_dir: str | Path, target: Carry, step: int | None = None) -> tuple[int, Carry]:
    """``(step, carry)`` of checkpoint ``step`` (None: the newest complete one), restored into
    ``target``'s structure; a step saved before items loads too."""
    step, items = checkpoint.restore(
        run_dir,
        checkpoint_items(target),
        step,
        legacy=LEGACY_PREFIXES,
        ignore=(train.ENV_METRICS_PREFIX,),
    )
    training = items[checkpoint.TRAINING_ITEM]
    student = training.student.replace(params=items[checkpoint.POLICY_ITEM])
    env_state = train.with_env_metrics(training.env_state, target.env_state)
    return step, training.replace(student=student, teacher=items[TEACHER_ITEM], env_state=env_state)


def make_student(teacher_cfg: TrainConfig, cfg: DistillConfig) -> student_lib.Student:
    return student_lib.make_student(
        cfg.student, train_step.make_networks(teacher_cfg), cfg.depth.resized_px
    )


def init_depth_state(
    student: student_lib.Student, num_envs: int, key: jax.Array, cfg: depth.DepthConfig
) -> DepthState:
    """Empty buffer (the first frame fills it), zero GRU state, pitch U(cfg.pitch_deg)."""
    return DepthState(
        frame=jnp.zeros((num_envs, *cfg.resized_px)),
        fresh=jnp.ones(num_envs, bool),
        hidden=student.initial_hidden(num_envs),
        latent=jnp.zeros((num_envs, student.networks.cfg.scan_latent_size)),
        yaw=jnp.zeros((num_envs, 2)),
        pitch=depth.sample_pitch(key, (num_envs,), cfg),
    )


def observe_frame(
    student: student_lib.Student,
    params: student_lib.Params,
    state: DepthState,
    new_frame: jax.Array,
    proprio: jax.Array,
) -> tuple[DepthState, jax.Array, jax.Array]:
    """A frame step: the encoder sees the previous frame (the new one after a reset).

    Args:
        new_frame: [B, H, W] rendered now; proprio: [B, P] the current observation's.
    Returns:
        (state with new_frame buffered and the new latent and headings, the frame seen
        [B, H, W], fresh [B]: where the GRU state was zeroed first).
    """
    fresh = state.fresh
    seen = jnp.where(fresh[:, None, None], new_frame, state.frame)
    hidden = jnp.where(fresh[:, None], 0.0, state.hidden)
    hidden, latent, yaw = student.encode(params, hidden, seen, proprio)
    new = state.replace(frame=new_frame, fresh=jnp.zeros_like(fresh), hidden=hidden)
    return new.replace(latent=latent, yaw=yaw), seen, fresh


def is_student_run(run_dir: str | Path) -> bool:
    """Whether run_dir was written by ``mjx_parkour.distill`` (it holds the teacher's config)."""
    return (Path(run_dir) / TEACHER_CONFIG).is_file()


def load_configs(run_dir: str | Path) -> tuple[DistillConfig, TrainConfig]:
    """A distillation run's DistillConfig and its teacher's TrainConfig."""
    run_dir = Path(run_dir)
    cfg = configlib.load_json(DistillConfig, run_dir / checkpoint.CONFIG_FILE)
    return cfg, configlib.load_json(TrainConfig, run_dir / TEACHER_CONFIG)


def load_student(
    run_dir: str | Path, step: int | None = None
) -> tuple[DistillConfig, student_lib.Student, student_lib.Params, int]:
    """A distillation run's config, student and params at ``step`` (default: the latest), for
    evaluation: only the student's params are read from the checkpoint."""
    cfg, teacher_cfg = load_configs(run_dir)
    student = make_student(teacher_cfg, cfg)
    teacher = jax.eval_shape(student.networks.init, jax.random.key(0))
    params = jax.eval_shape(student.init, jax.random.key(0), teacher)
    step, items = checkpoint.restore(
        run_dir, {checkpoint.POLICY_ITEM: params}, step, legacy=LEGACY_PREFIXES
    )
    return cfg, student, items[checkpoint.POLICY_ITEM], step


def load_teacher(
    run_dir: str | Path, student: student_lib.Student, step: int
) -> student_lib.Params:
    """The teacher kept in a distillation run's checkpoint: its actor and history encoder."""
    shapes = jax.eval_shape(student.networks.init, jax.random.key(0))
    teacher = {k: shapes[k] for k in student_lib.ACTOR_KEYS}
    _, items = checkpoint.restore(run_dir, {TEACHER_ITEM: teacher}, step, legacy=LEGACY_PREFIXES)
    return items[TEACHER_ITEM]
