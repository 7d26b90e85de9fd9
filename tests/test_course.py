"""course.run_course with a policy that has state: reset semantics, the stateless path, the delay.

On the point robot of tests/fake_course_env.py (compiles in seconds): robot 0 walks to its goal
in 4 steps, robot 1 stands and falls every 3rd step of an attempt, robot 2 steps out of its tile
at every step.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from mjx_parkour.evaluate import course
from tests import fake_course_env

STEPS = 10
SCORING = course.Scoring(goal_radius_m=0.3, ctrl_dt=0.02, limit_steps=STEPS)
ENV = fake_course_env.FakeEnv(obs_size=8, fall_after=[0, 3, 0], speed_m=3.0)
ACTIONS = jnp.array([[10.0, 0.0], [0.0, 0.0], [0.0, 3.0]])  # per column: walk, stand, leave


def _policy_fn(obs):
    return ACTIONS[obs[:, 4].astype(jnp.int32)]


@struct.dataclass
class _Counter:
    since_restart: jax.Array  # [R] int32 steps taken since the robot's last (re)start
    delay_seen: jax.Array  # [R] the env's delay flag at the last step
    key: jax.Array


def _counting_policy() -> course.StatefulPolicy:
    def init(key, env_state):
        n = env_state.obs.shape[0]
        return _Counter(jnp.zeros(n, jnp.int32), jnp.zeros(n), key)

    def step(state, env_state):
        since = state.since_restart + 1
        return _policy_fn(env_state.obs), state.replace(
            since_restart=since, delay_seen=env_state.delay_on
        )

    def reset(state, restart):
        return state.replace(since_restart=jnp.where(restart, 0, state.since_restart))

    return course.StatefulPolicy(
        init=init, step=step, reset=reset, view=lambda s: (s.since_restart, s.delay_seen, s.key)
    )


def _run(policy, delay_on=False):
    run = jax.jit(
        lambda key: course.run_course(
            ENV, fake_course_env.lanes(3), policy, key, SCORING, True, delay_on
        )
    )
    return jax.device_get(run(jax.random.key(0)))


def test_a_stateful_policy_is_reset_where_the_course_restarts_robots():
    outcome, (qpos, (since, delay_seen, keys)) = _run(_counting_policy())
    np.testing.assert_array_equal(outcome.success, [True, False, False])
    np.testing.assert_allclose(outcome.time_to_goal_s[0], 4 * SCORING.ctrl_dt, rtol=1e-6)
    np.testing.assert_array_equal(outcome.falls, [0, 3, 0])
    np.testing.assert_array_equal(outcome.exits, [0, 0, STEPS])
    # The view is taken after each step's action, before the restart: steps since a restart.
    np.testing.assert_array_equal(since[:, 0], np.arange(1, STEPS + 1))  # frozen, not reset
    np.testing.assert_array_equal(since[:, 1], [1, 2, 3] * 3 + [1])
    np.testing.assert_array_equal(since[:, 2], np.ones(STEPS))
    np.testing.assert_array_equal(qpos[3:, 0, 0], qpos[3, 0, 0])  # robot 0 frozen at its goal
    np.testing.assert_array_equal(delay_seen, 0.0)
    # The policy's key is fold_in(key, 1), apart from the robots' reset keys.
    want = jax.random.key_data(jax.random.fold_in(jax.random.key(0), 1))
    np.testing.assert_array_equal(jax.random.key_data(keys[0]), want)


def test_the_stateless_path_equals_a_stateful_wrapper_bitwise():
    outcome, qpos = _run(_policy_fn)
    wrapped, (qpos_wrapped, _) = _run(_counting_policy())
    for a, b in zip(jax.tree.leaves(outcome), jax.tree.leaves(wrapped), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(qpos, qpos_wrapped)
    assert course.stateless(_policy_fn).view is None


@pytest.mark.parametrize("delay_on", [False, True])
def test_delay_on_holds_for_every_attempt(delay_on):
    _, (_, (_, delay_seen, _)) = _run(_counting_policy(), delay_on)
    np.testing.assert_array_equal(delay_seen, float(delay_on))  # restarts included
