"""Phase 2: a trained teacher distilled into a depth-camera student (§12.3).

  python -m mjx_parkour.distill teacher=runs/moe_dense-... config=distill_depth [key=value ...]
  python -m mjx_parkour.distill resume=runs/distill_depth-... [num_iterations=N]

One iteration is ``frames_per_iteration`` frame periods of ``depth.update_interval`` control
steps (24 x 5 = 120, as the original), all in one jitted scan with the Adam step (``distill_step``;
``iterations_per_chunk`` of them per host call, as ``mjx_parkour.train``). At the start of each
period a frame is rendered from the current state (``envs.depth``), the encoder sees the previous
one (about 100 ms old; both the same at an episode's first frame) and its latent and headings are
held for the period's steps. The env is stepped with the student's actions, with one step of
action delay from the start (domain randomisation on, which carries the delay). The loss is the
action error to the teacher (scandots, history latent) plus the heading error (agents.student).

The GRU state is carried across iterations, and zeroed at the first frame of each new episode;
the original never resets it. A new episode starts on another tile, and an evaluation or a
deployment starts from a zero state, so the state a student learns to use should not carry
memory of another tile's terrain or heading. Until that first frame (up to 4 steps), the new
episode acts on the previous episode's held latent, as the original's student does.

The teacher's actor and history encoder are read from the teacher run's policy item
(``mjx_parkour.saved_policy``) and kept in the carry, saved as the checkpoint's ``teacher`` item
(with the teacher's config in ``teacher_config.json``), so a resumed run needs nothing from the
teacher's directory; the student's params are its ``policy`` item. The run's config, state pytrees
and frame step are in ``mjx_parkour.distill.depth_student``, which evaluation reads without this
loop. The host loop is the trainer's (``mjx_parkour.train.loop``): rows, checkpoints, Ctrl-C and the
stop at a non-finite iteration (exit status 3) are the trainer's.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

from agents import student as student_lib
from envs import depth, parkour_env, wrappers
from mjx_parkour import checkpoint, saved_policy
from mjx_parkour.config import RunArgs, TrainConfig, cli, configlib, load_run
from mjx_parkour.distill import depth_student
from mjx_parkour.distill.depth_student import Carry, DistillConfig
from mjx_parkour.train import loop, metrics, rollout, stats, train, train_step

log = logging.getLogger("mjx_parkour.distill")


def init_carry(
    env: parkour_env.ParkourEnv,
    student: student_lib.Student,
    teacher_params: student_lib.Params,
    cfg: DistillConfig,
) -> Carry:
    key, key_student, key_env, key_pitch = jax.random.split(jax.random.key(cfg.seed), 4)
    reset = lambda k: wrappers.set_domain_randomization(  # noqa: E731  (DR carries the delay)
        wrappers.reset(env, k, cfg.env.num_envs), 1.0
    )
    return Carry(
        student=student_lib.init_state(student, key_student, teacher_params),
        teacher={k: teacher_params[k] for k in student_lib.ACTOR_KEYS},
        env_state=jax.jit(reset)(key_env),
        depth=depth_student.init_depth_state(student, cfg.env.num_envs, key_pitch, cfg.depth),
        key=key,
        iteration=jnp.zeros((), jnp.int32),
    )


def unroll(
    env: parkour_env.ParkourEnv,
    student: student_lib.Student,
    cfg: DistillConfig,
    carry: Carry,
) -> tuple[parkour_env.EnvState, depth_student.DepthState, student_lib.Batch, stats.Stats]:
    """One iteration's rollout of the student with the teacher labelling every step.

    Returns:
        (env state, depth state after it, the loss's Batch, the rollout's Stats).
    """
    params, teacher = carry.student.params, carry.teacher
    n_proprio = student.networks.layout.n_proprio

    def control(c, _):
        env_state, ds = c
        obs = env_state.obs
        target = student_lib.teacher_action(student.networks, teacher, obs)
        action = student_lib.act(student, params, obs, ds.latent, ds.yaw)
        env_state, info = wrappers.step(env, env_state, action)
        ds = ds.replace(fresh=ds.fresh | info.done)
        return (env_state, ds), (obs, target, rollout.step_stats(env_state, info))

    def period(c, _):
        env_state, ds = c
        new = depth.frames(env.heightmap, jax.vmap(env.world_qpos)(env_state), ds.pitch, cfg.depth)
        proprio = env_state.obs[:, :n_proprio]
        ds, seen, fresh = depth_student.observe_frame(student, params, ds, new, proprio)
        c, (obs, target, m) = jax.lax.scan(
            control, (env_state, ds), length=cfg.depth.update_interval
        )
        return c, (seen, fresh, obs, target, m)

    start = (carry.env_state, carry.depth)
    (env_state, ds), (seen, fresh, obs, target, per_step) = jax.lax.scan(
        period, start, length=cfg.frames_per_iteration
    )
    batch = student_lib.Batch(
        hidden=carry.depth.hidden, frames=seen, fresh=fresh, obs=obs, teacher_action=target
    )
    per_step = jax.tree.map(lambda v: v.reshape(-1, *v.shape[2:]), per_step)  # [F * K]
    return env_state, ds, batch, stats.reduce(per_step)


def distill_step(
    env: parkour_env.ParkourEnv, student: student_lib.Student, cfg: DistillConfig, carry: Carry
) -> tuple[Carry, stats.Stats]:
    """One iteration: rollout, then one Adam step. Pure; jit it with the first three static.

    The stats' means carry ``train_step.FINITE_KEY``: whether the losses and the new student state
    are finite (the host loop stops the run at the first iteration that is not).
    """
    env_state, ds, batch, roll_stats = unroll(env, student, cfg, carry)
    state, update_metrics = student_lib.update(student, carry.student, batch)
    finite = train_step.all_finite((update_metrics, state)).astype(jnp.float32)
    step_stats = roll_stats.replace(
        means={**roll_stats.means, **update_metrics, train_step.FINITE_KEY: finite},
        latest={"env/terrain_level": wrappers.terrain_level(env_state)},
    )
    new = carry.replace(student=state, env_state=env_state, depth=ds, iteration=carry.iteration + 1)
    return new, step_stats


def make_distill_chunk(env, student, cfg: DistillConfig, length: int | None = None):
    """jit of a lax.scan of `length` (default `iterations_per_chunk`) distill steps; the carry
    is donated."""
    length = cfg.iterations_per_chunk if length is None else length

    def chunk(carry: Carry):
        step = lambda c, _: distill_step(env, student, cfg, c)  # noqa: E731
        return jax.lax.scan(step, carry, None, length=length)

    return jax.jit(chunk, donate_argnums=0)


def load_teacher(run_dir: str | Path, step: int | None) -> tuple[TrainConfig, int, dict]:
    """The teacher's TrainConfig, resolved step and params (``saved_policy.load``)."""
    if not str(run_dir):
        raise ValueError("missing teacher=RUN_DIR (a run directory of mjx_parkour.train)")
    return saved_policy.load(run_dir, step)


def _setup(cfg: DistillConfig, run_dir: Path, resume: bool):
    """(teacher config, env, student, carry) of a fresh or a resumed run."""
    if resume:
        teacher_cfg = configlib.load_json(TrainConfig, run_dir / depth_student.TEACHER_CONFIG)
        student = depth_student.make_student(teacher_cfg, cfg)
        teacher_params = student.networks.init(jax.random.key(0))  # a target; restored below
    else:
        existing = checkpoint.latest_step(run_dir)
        if existing is not None:
            raise ValueError(
                f"run_dir {str(run_dir)!r} already holds checkpoints (latest iteration "
                f"{existing}): continue it with resume={run_dir}, or give another run_dir"
            )
        teacher_cfg, step, teacher_params = load_teacher(cfg.teacher, cfg.teacher_step)
        cfg = dataclasses.replace(cfg, teacher_step=step)
        student = depth_student.make_student(teacher_cfg, cfg)
        if teacher_cfg.env.robot != cfg.env.robot:
            log.warning("the student's env.robot differs from the teacher's: %s", cfg.env.robot)
    env = parkour_env.ParkourEnv(cfg.env)
    carry = init_carry(env, student, teacher_params, cfg)
    if resume:
        step, carry = depth_student.restore_carry(run_dir, carry)
        log.info("resumed %s at iteration %d", run_dir, step)
    else:
        configlib.save_json(teacher_cfg, run_dir / depth_student.TEACHER_CONFIG)
        configlib.save_json(cfg, run_dir / checkpoint.CONFIG_FILE)
    return cfg, env, student, jax.device_put(carry, jax.devices()[0])


def distill(
    cfg: DistillConfig,
    run_dir: str | Path,
    resume: bool = False,
    sinks: metrics.MetricsSink | None = None,
) -> Carry:
    """Distils (or continues) the run in run_dir on one device; returns the final carry.

    The host loop is ``loop.run_loop``'s: a row then its checkpoint, Ctrl-C stops after the
    running chunk and saves it, and a non-finite iteration stops the run.

    Raises:
        loop.TrainingDiverged: an iteration was not finite; the latest checkpoint is the last
            finite state.
        KeyboardInterrupt: after saving the last finished chunk if it had its metrics row.
    """
    run_dir = Path(run_dir)
    cfg, env, student, carry = _setup(cfg, run_dir, resume)
    chunk_for = functools.cache(lambda length: make_distill_chunk(env, student, cfg, length))
    start = int(carry.iteration)
    columns = (("action", "loss/action", ".4f"), ("yaw", "loss/yaw", ".4f"))
    # As train's resume: later checkpoints and rows (after a damaged step) are set aside.
    env_steps = train.resume_records(run_dir, start, cfg.batch_size) if resume else 0
    sinks = sinks or metrics.MultiSink(
        metrics.ConsoleSink(
            total_env_steps=cfg.num_iterations * cfg.batch_size,
            columns=columns + metrics.DEFAULT_CONSOLE_COLUMNS,
        ),
        metrics.JsonlSink(run_dir / train.METRICS_FILE),
        metrics.TensorBoardSink(run_dir / "tb", purge_step=start + 1 if resume else None),
    )
    ckpt = checkpoint.Checkpointer(run_dir, keep=cfg.keep_checkpoints)
    try:
        return loop.run_loop(
            cfg,
            carry,
            chunk_for,
            sinks,
            ckpt,
            env_steps,
            items=depth_student.checkpoint_items,
        )
    finally:
        ckpt.close()
        sinks.close()


def load(argv: list[str]) -> tuple[DistillConfig, RunArgs]:
    """Parses `config=NAME teacher=RUN_DIR key=value ...` or `resume=RUN_DIR key=value ...`."""
    usage = "config=NAME_OR_PATH (e.g. config=distill_depth teacher=RUN_DIR)"
    return load_run(argv, DistillConfig, RunArgs, "mjx_parkour.distill", usage)


def main(argv: list[str] | None = None) -> int:
    cli.setup_cli_logging()
    argv = cli.argv_or_sys(argv)
    if cli.wants_help(argv):
        print(cli.help_text(RunArgs, __doc__, config=DistillConfig()))
        return 0
    run_dir = None
    try:
        cfg, args = load(argv)
        run_dir = args.directory(cfg.runs_dir, cfg.name)
        log.info("run directory: %s (%s)", run_dir, jax.devices()[0])
        with loop.ctrl_c_remembered():
            distill(cfg, run_dir, resume=args.resume is not None)
    except loop.TrainingDiverged as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    except (ValueError, OSError) as e:
        code = cli.fail(e)
        if isinstance(e, checkpoint.CheckpointWriteError | metrics.MetricsWriteError):
            print(checkpoint.stopped_message(run_dir, "stopped"), file=sys.stderr)
        return code
    except KeyboardInterrupt as e:
        if run_dir is None:
            return cli.interrupted(e, "interrupted")
        return cli.interrupted(e, checkpoint.stopped_message(run_dir, "interrupted"))
    return 0
