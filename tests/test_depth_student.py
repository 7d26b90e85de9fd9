"""student_eval.course_policy on the course: frame timing, the previous frame seen, and a robot
restarted by the course seeing its new episode's frame from a zero GRU state.

The course is run_course's on the point robot of tests/fake_course_env.py over a bumpy height
map, with a tiny student; the check is a Python loop of the rules in course_policy's doc.
"""

import jax
import jax.numpy as jnp
import numpy as np

from agents import network_config
from agents import networks as nw
from agents import student as st
from envs import depth
from mjx_parkour.distill import depth_student
from mjx_parkour.evaluate import course, student_eval
from tests import fake_course_env

LAYOUT = network_config.ObsLayout(
    n_proprio=10, n_scan=8, n_priv_explicit=3, n_priv_latent=4, history_len=6
)
TINY_NET = dict(actor_hidden=(8,), critic_hidden=(8,), scan_hidden=(8,), scan_latent_size=4)
TINY_STUDENT = st.StudentConfig(
    conv_channels=(4, 4), backbone_hidden=8, backbone_out=4, combination_hidden=8, gru_size=6
)
CAMERA = depth.DepthConfig(resized_px=(12, 16), pitch_deg=depth_student.EVAL_PITCH_DEG)
STEPS = 16
FALL_AFTER = 7  # robot 0 falls at step 7: restarted before the frame step at step 10


def _reference(env, student, params, key):
    """The rules, step by step: (qpos [T, R, 7], robot 0's seen frames [T, H, W])."""
    n = 2
    state = jax.vmap(env.reset_to)(jax.random.split(key, n), jnp.zeros(n), jnp.arange(n))
    ds = depth_student.init_depth_state(student, n, jax.random.fold_in(key, 1), CAMERA)
    prev, hidden, fresh = ds.frame, ds.hidden, np.ones(n, bool)
    render = jax.jit(lambda q: depth.frames(env.heightmap, q, ds.pitch, CAMERA))
    qpos, seen_0 = [], []
    for k in range(STEPS):
        if k % CAMERA.update_interval == 0:
            new = render(state.qpos)
            seen = jnp.where(fresh[:, None, None], new, prev)
            hidden = jnp.where(fresh[:, None], 0.0, hidden)
            hidden, latent, yaw = student.encode(params, hidden, seen, state.obs[:, :10])
            prev, fresh = new, np.zeros(n, bool)
        action = st.act(student, params, state.obs, latent, yaw)
        state = jax.vmap(env.step)(state, action)
        fell = np.asarray(state.terminated)
        fresh |= fell
        restarted = jax.vmap(env.reset_to)(state.key, state.level, state.col)
        state = course._tree_where(jnp.asarray(fell), restarted, state)
        qpos.append(state.qpos)
        seen_0.append(seen[0])
    return np.stack(qpos), np.stack(seen_0)


def test_course_policy_sees_the_previous_frame_and_restarts_fresh():
    env = fake_course_env.FakeEnv(
        obs_size=LAYOUT.obs_size, fall_after=[FALL_AFTER, 0], speed_m=0.02, drift_m=0.1, side=0.0
    )
    networks = nw.make_networks(network_config.NetworkConfig(**TINY_NET), LAYOUT, 4)
    student = st.make_student(TINY_STUDENT, networks, CAMERA.resized_px)
    params = student.init(jax.random.key(0), networks.init(jax.random.key(1)))
    policy = student_eval.course_policy(env, student, params, CAMERA)
    scoring = course.Scoring(goal_radius_m=0.3, ctrl_dt=0.02, limit_steps=STEPS)
    key = jax.random.key(3)
    run = jax.jit(
        lambda k: course.run_course(env, fake_course_env.lanes(2), policy, k, scoring, True)
    )
    outcome, (qpos, seen) = jax.device_get(run(key))
    np.testing.assert_array_equal(outcome.falls, [2, 0])  # at steps 7 and 14

    want_qpos, want_seen = _reference(env, student, params, key)
    np.testing.assert_allclose(qpos, want_qpos, atol=1e-5)
    np.testing.assert_allclose(seen, want_seen, atol=1e-5)
    # Held between frame steps; the first frame step sees its own frame, the second the first's
    # (one frame old); the third, robot 0 having restarted, its new frame, not the previous one.
    for t in range(STEPS):
        np.testing.assert_array_equal(seen[t], seen[5 * (t // 5)])
    np.testing.assert_array_equal(seen[5], seen[0])
    pitch = depth_student.init_depth_state(student, 2, jax.random.fold_in(key, 1), CAMERA).pitch
    now = depth.frames(env.heightmap, want_qpos[9, :1], pitch[:1], CAMERA)[0]  # before step 11
    np.testing.assert_allclose(seen[10], now, atol=1e-5)
    assert np.abs(seen[10] - seen[5]).max() > 1e-2
