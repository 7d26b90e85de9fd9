"""mjx_parkour.distill: frame timing, GRU carry and reset, config errors, and (slow) a tiny
distillation run with resume, checked step by step against a reference loop."""

from __future__ import annotations

import dataclasses
import json
import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agents import network_config
from agents import networks as nw
from agents import student as st
from envs import depth, env_config
from mjx_parkour import checkpoint, config, saved_policy
from mjx_parkour.config import configlib
from mjx_parkour.distill import depth_student, distill
from mjx_parkour.train import loop, metrics, stats, train_step
from tests import stand_in_env
from tests.conftest import NUM_ENVS, tiny_env_config
from tests.tiny_run import full_disk_from

LAYOUT = network_config.ObsLayout(
    n_proprio=10, n_scan=8, n_priv_explicit=3, n_priv_latent=4, history_len=6
)
TINY_NET = dict(actor_hidden=(8,), critic_hidden=(8,), scan_hidden=(8,), scan_latent_size=4)
TINY_STUDENT = st.StudentConfig(
    conv_channels=(4, 4), backbone_hidden=8, backbone_out=4, combination_hidden=8, gru_size=6
)


def test_a_frame_step_sees_the_previous_frame_and_the_new_one_after_a_reset():
    networks = nw.make_networks(network_config.NetworkConfig(**TINY_NET), LAYOUT, 4)
    student = st.make_student(TINY_STUDENT, networks, (12, 16))
    params = student.init(jax.random.key(0), networks.init(jax.random.key(1)))
    cfg = depth_student.DistillConfig(
        env=env_config.EnvConfig(num_envs=2), depth=depth.DepthConfig(resized_px=(12, 16))
    )
    state = depth_student.init_depth_state(student, 2, jax.random.key(2), cfg.depth)
    frames = [jnp.full((2, 12, 16), v) for v in (-0.4, 0.1, 0.3)]
    proprio = jnp.ones((2, LAYOUT.n_proprio))
    encode = lambda h, f: student.encode(params, h, f, proprio)[0]  # noqa: E731

    state, seen, fresh = depth_student.observe_frame(student, params, state, frames[0], proprio)
    np.testing.assert_array_equal(seen, frames[0])  # the first frame fills the buffer
    assert fresh.all() and not state.fresh.any()
    np.testing.assert_allclose(state.hidden, encode(jnp.zeros((2, 6)), frames[0]), atol=1e-6)
    h1 = state.hidden
    state, seen, _ = depth_student.observe_frame(student, params, state, frames[1], proprio)
    np.testing.assert_array_equal(seen, frames[0])  # one frame old
    np.testing.assert_array_equal(state.frame, frames[1])
    np.testing.assert_allclose(state.hidden, encode(h1, frames[0]), atol=1e-6)  # carried
    h2 = state.hidden
    state = state.replace(fresh=jnp.array([True, False]))  # env 0's episode ended meanwhile
    state, seen, fresh = depth_student.observe_frame(student, params, state, frames[2], proprio)
    np.testing.assert_array_equal(seen[0], frames[2][0])  # its new episode's first frame
    np.testing.assert_array_equal(seen[1], frames[1][1])
    np.testing.assert_array_equal(fresh, [True, False])
    want = jnp.stack(
        [encode(jnp.zeros((2, 6)), frames[2])[0], encode(h2, frames[1])[1]]
    )  # env 0 restarts from a zero state, env 1 carries its own
    np.testing.assert_allclose(state.hidden, want, atol=1e-6)


def test_config_and_command_line_errors(tmp_path):
    with pytest.raises(ValueError, match="action_delay"):
        dr = dataclasses.replace(env_config.EnvConfig().dr, action_delay=False)
        depth_student.DistillConfig(env=env_config.EnvConfig(dr=dr)).validate()
    with pytest.raises(ValueError, match="yaw_index must be 6"):
        depth_student.DistillConfig(student=st.StudentConfig(yaw_index=5)).validate()
    with pytest.raises(configlib.ConfigError, match="multiple of iterations_per_chunk"):
        distill.load(["config=distill_depth", "num_iterations=15"])
    with pytest.raises(configlib.ConfigError, match="must return a DistillConfig"):
        distill.load(["config=smoke"])
    with pytest.raises(configlib.ConfigError, match="missing config="):
        distill.load(["teacher=x"])
    cfg, args = distill.load(["config=distill_depth", "teacher=runs/t", f"run_dir={tmp_path}"])
    assert cfg.teacher == "runs/t" and args == config.RunArgs(
        config="distill_depth", run_dir=tmp_path
    )
    assert cfg.env.num_envs == 1024 and cfg.steps_per_iteration == 120
    with pytest.raises(ValueError, match="missing teacher="):
        distill.load_teacher("", None)
    assert distill.main(["config=distill_depth", f"run_dir={tmp_path / 'r'}"]) == 2
    assert distill.main(["config=distill_depth", f"teacher={tmp_path / 'none'}"]) == 2
    assert distill.main([f"resume={tmp_path / 'none'}"]) == 2


def _stand_in_loop(monkeypatch, diverge_at: int | None = None, interrupt_at: int | None = None):
    """distill.distill without the env or a compiled chunk: a tiny carry, and a chunk that only
    advances the iteration (NaN losses at ``diverge_at``; Ctrl-C after ``interrupt_at``)."""
    carry = depth_student.Carry(
        student=st.StudentState(params={"w": jnp.ones(2)}, opt_state={"mu": jnp.zeros(2)}),
        teacher={"actor": {"w": jnp.full(2, 3.0)}},
        env_state=stand_in_env.EnvState(obs=jnp.zeros((2, 3))),
        depth={"hidden": jnp.zeros((2, 4))},
        key=jax.random.key(0),
        iteration=jnp.zeros((), jnp.int32),
    )

    def make_distill_chunk(env, student, cfg, length=None):
        def chunk(c):
            iterations = np.asarray(c.iteration) + 1 + np.arange(length)
            finite = (iterations != diverge_at).astype(np.float32)
            ones = np.ones(length)
            out = stats.Stats(
                means={
                    "loss/action": np.where(finite > 0, 1.0, np.nan),
                    train_step.FINITE_KEY: finite,
                },
                counts={"env/nan_resets": 0 * ones},
                latest={"env/terrain_level": ones},
                episodes=stats.Episodes(count=ones, return_sum=ones, length_sum=ones),
            )
            if interrupt_at is not None and iterations[-1] == interrupt_at:
                signal.raise_signal(signal.SIGINT)  # a Ctrl-C while this chunk runs
            return c.replace(iteration=c.iteration + length), out

        return chunk

    def setup(cfg, run_dir, resume):
        start = depth_student.restore_carry(run_dir, carry)[1] if resume else carry
        return cfg, None, None, start

    monkeypatch.setattr(distill, "_setup", setup)
    monkeypatch.setattr(distill, "make_distill_chunk", make_distill_chunk)
    return carry


def test_the_host_loop_is_the_trainers_divergence_and_ctrl_c(tmp_path, monkeypatch):
    cfg = depth_student.DistillConfig(num_iterations=8, iterations_per_chunk=2, checkpoint_every=4)
    _stand_in_loop(monkeypatch, diverge_at=7)
    run = tmp_path / "run"
    with pytest.raises(loop.TrainingDiverged, match="diverged at iteration 7: loss/action is nan"):
        distill.distill(cfg, run)
    assert checkpoint.complete_steps(run) == [4]  # the last finite state
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [2, 4, 6]  # none of the diverged chunk
    assert rows[0]["episode/reward"] == 1.0 and rows[0]["env/nan_resets"] == 0.0
    # A Ctrl-C stops after the running chunk, saved off the schedule; nothing else runs.
    carry = _stand_in_loop(monkeypatch, interrupt_at=2)
    with pytest.raises(KeyboardInterrupt):
        distill.distill(cfg, tmp_path / "stopped")
    assert checkpoint.complete_steps(tmp_path / "stopped") == [2]
    student = st.StudentState(params={"w": jnp.zeros(2)}, opt_state={"mu": jnp.ones(2)})
    target = carry.replace(student=student, teacher={"actor": {"w": jnp.zeros(2)}})
    _, restored = depth_student.restore_carry(tmp_path / "stopped", target)
    assert checkpoint.held_items(tmp_path / "stopped", 2) == ["policy", "teacher", "training"]
    np.testing.assert_array_equal(restored.student.params["w"], carry.student.params["w"])
    np.testing.assert_array_equal(restored.teacher["actor"]["w"], carry.teacher["actor"]["w"])
    assert int(restored.iteration) == 2


def test_a_write_error_or_ctrl_c_says_how_to_continue(tmp_path, monkeypatch, capsys):
    """As train's: a full disk for a metrics row names the file, then how to continue from the
    newest complete checkpoint; so does a Ctrl-C, after saving the running chunk."""
    real_write = metrics.JsonlSink.write
    full_disk_from(monkeypatch, 6)
    argv = ["config=distill_depth", f"teacher={tmp_path}", "num_iterations=8"]
    argv += ["iterations_per_chunk=2", "checkpoint_every=4"]
    _stand_in_loop(monkeypatch)
    run = tmp_path / "run"
    assert distill.main([*argv, f"run_dir={run}"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[-2].startswith("error: could not write the metrics row of iteration 6 to ")
    assert err[-1] == f"stopped; continue with resume={run} (from iteration 4)"
    monkeypatch.setattr(metrics.JsonlSink, "write", real_write)
    _stand_in_loop(monkeypatch, interrupt_at=2)
    stopped = tmp_path / "stopped"
    assert distill.main([*argv, f"run_dir={stopped}"]) == 130
    err = capsys.readouterr().err.splitlines()
    assert err[-1] == f"interrupted; continue with resume={stopped} (from iteration 2)"


def test_a_resume_past_a_damaged_checkpoint_sets_the_later_one_aside(tmp_path, monkeypatch):
    cfg = depth_student.DistillConfig(num_iterations=8, iterations_per_chunk=2, checkpoint_every=4)
    _stand_in_loop(monkeypatch)
    distill.distill(cfg, tmp_path)
    (tmp_path / "checkpoints" / "8" / checkpoint.TRAINING_ITEM / "_METADATA").unlink()
    distill.distill(cfg, tmp_path, resume=True)  # from 4: 8 is saved again, not refused
    assert checkpoint.complete_steps(tmp_path) == [4, 8]
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [(r["iteration"], r["step"]) for r in rows] == [
        (i, i * cfg.batch_size) for i in (2, 4, 6, 8)
    ]
    (aside,) = (tmp_path / "set_aside").iterdir()
    assert (aside / "8").is_dir()


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, compiled_env):
    """A teacher (the smoke config's networks, untrained) and a 2-iteration run of 2 frames."""
    teacher_cfg = dataclasses.replace(config.load(["config=smoke"])[0], env=tiny_env_config())
    params = train_step.make_networks(teacher_cfg).init(jax.random.key(0))
    teacher_dir = tmp_path_factory.mktemp("teacher")
    saved_policy.save(teacher_dir, 3, params, teacher_cfg)
    cfg = depth_student.DistillConfig(
        teacher=str(teacher_dir),
        env=compiled_env.env.cfg,
        student=dataclasses.replace(TINY_STUDENT, remat=False),
        frames_per_iteration=2,
        num_iterations=2,
        iterations_per_chunk=1,
        checkpoint_every=1,
    )
    run_dir = tmp_path_factory.mktemp("distill")
    distill.distill(cfg, run_dir)
    return teacher_cfg, dataclasses.replace(cfg, teacher_step=3), run_dir


def _carry_like(compiled_env, teacher_cfg, cfg):
    student = depth_student.make_student(teacher_cfg, cfg)
    teacher = student.networks.init(jax.random.key(9))
    return student, distill.init_carry(compiled_env.env, student, teacher, cfg)


@pytest.mark.slow
def test_distill_runs_logs_and_resumes_exactly(tiny_run, compiled_env):
    teacher_cfg, cfg, run_dir = tiny_run
    assert checkpoint.all_steps(run_dir) == [1, 2]
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["teacher_step"] == 3  # the teacher's step used is on record
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]
    for key in ("loss/action", "loss/yaw", "loss/total", "loss/delta_yaw_ok"):
        assert all(np.isfinite(r[key]) for r in rows), key
    assert rows[-1]["step"] == 2 * NUM_ENVS * 10
    # Resume from the command line for one more iteration ...
    assert distill.main([f"resume={run_dir}", "num_iterations=3"]) == 0
    assert checkpoint.all_steps(run_dir)[-1] == 3
    # ... which equals running iteration 3 from checkpoint 2 in this process.
    student, target = _carry_like(compiled_env, teacher_cfg, cfg)
    _, at2 = depth_student.restore_carry(run_dir, target, step=2)
    _, at3 = depth_student.restore_carry(run_dir, target, step=3)
    chunk = distill.make_distill_chunk(compiled_env.env, student, cfg)
    again, _ = chunk(jax.device_put(at2, jax.devices()[0]))
    for a, b in zip(jax.tree.leaves(again.student), jax.tree.leaves(at3.student), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(again.depth.hidden, at3.depth.hidden)
    # The teacher came with the checkpoint, and the student started as its copy.
    _, at1 = depth_student.restore_carry(run_dir, target, step=1)
    params = saved_policy.restore_params(cfg.teacher, teacher_cfg, 3)
    same = jax.tree.map(np.array_equal, at1.teacher["actor"], params["actor"])
    assert jax.tree.all(same)
    # What an evaluation reads: the student's params alone.
    _, _, student_params, step = depth_student.load_student(run_dir)
    assert step == 3
    same = jax.tree.map(np.array_equal, student_params, at3.student.params)
    assert jax.tree.all(same)


@pytest.mark.slow
def test_iteration_matches_a_reference_loop_of_frames_and_steps(tiny_run, compiled_env):
    """One compiled iteration from checkpoint 1 equals the loop below, in which a frame is
    rendered every 5 control steps, the encoder sees the previous one (the new one in a new
    episode), and the GRU state continues from the checkpoint except for a new episode."""
    teacher_cfg, cfg, run_dir = tiny_run
    student, target = _carry_like(compiled_env, teacher_cfg, cfg)
    _, carry = depth_student.restore_carry(run_dir, target, step=1)
    # Env 0's episode times out at the iteration's 3rd step, so its 2nd frame starts anew.
    limit = compiled_env.env.cfg.max_episode_steps
    steps = carry.env_state.step_count.at[0].set(limit - 3)
    carry = carry.replace(env_state=carry.env_state.replace(step_count=steps))
    assert float(jnp.abs(carry.depth.hidden).sum()) > 0  # a carried state, not a fresh one
    host = jax.device_get(carry)

    params, teacher = carry.student.params, carry.teacher
    render = jax.jit(lambda q, p: depth.frames(compiled_env.env.heightmap, q, p, cfg.depth))
    encode = jax.jit(student.encode)
    act = jax.jit(lambda o, lat, y: st.act(student, params, o, lat, y))
    label = jax.jit(lambda o: st.teacher_action(student.networks, teacher, o))
    state, prev, hidden = carry.env_state, carry.depth.frame, carry.depth.hidden
    new_episode = np.asarray(carry.depth.fresh)
    for f in range(cfg.frames_per_iteration):
        new = render(jax.vmap(compiled_env.env.world_qpos)(state), carry.depth.pitch)
        seen = jnp.where(new_episode[:, None, None], new, prev)
        hidden = jnp.where(new_episode[:, None], 0.0, hidden)
        hidden, latent, yaw = encode(params, hidden, seen, state.obs[:, :53])
        prev, new_episode = new, np.zeros(NUM_ENVS, bool)
        for k in range(cfg.depth.update_interval):
            label(state.obs)
            state, info = compiled_env.step(state, act(state.obs, latent, yaw))
            new_episode |= np.asarray(info.done)
            assert bool(info.done[0]) == (f == 0 and k == 2)
    chunk = distill.make_distill_chunk(compiled_env.env, student, cfg)
    out, _ = chunk(jax.device_put(host, jax.devices()[0]))
    np.testing.assert_allclose(out.env_state.data.qpos, state.data.qpos, atol=1e-5)
    np.testing.assert_allclose(out.depth.frame, prev, atol=1e-5)
    np.testing.assert_allclose(out.depth.hidden, hidden, atol=1e-5)
    np.testing.assert_allclose(out.depth.latent, latent, atol=1e-5)
    np.testing.assert_array_equal(out.depth.fresh, new_episode)
    assert int(out.iteration) == 2
