"""Properties of the A1 parkour env on a tiny 2 x 5 grid, compiled once per session."""

import copy
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import a1, domain_rand, heightmap, observation, parkour_env, wrappers
from tests.conftest import NUM_ENVS, tiny_env_config

pytestmark = pytest.mark.slow


def _zeros():
    return jnp.zeros((NUM_ENVS, 12))


def _tree_equal(a, b) -> bool:
    leaves = jax.tree.leaves(jax.tree.map(lambda x, y: jnp.array_equal(x, y, equal_nan=True), a, b))
    return all(bool(x) for x in leaves)


def test_observation_layout(compiled_env):
    state = compiled_env.reset(jax.random.key(0))
    assert state.obs.shape == (NUM_ENVS, 753)
    assert observation.OBS_SIZE == 53 + 132 + 9 + 29 + 10 * 53
    s = observation.SLICES
    assert [s[k].stop - s[k].start for k in s] == [53, 132, 9, 29, 530]
    assert s["history"].stop == 753
    proprio = state.obs[:, s["proprio"]]
    np.testing.assert_allclose(
        proprio[:, 13:25], state.data.qpos[:, 7:] - a1.DEFAULT_POSE, atol=1e-6
    )
    np.testing.assert_allclose(proprio[:, 10], state.v_cmd)
    # History holds copies of the reset frame with the heading slots zeroed.
    hist = state.obs[:, s["history"]].reshape(NUM_ENVS, 10, 53)
    np.testing.assert_array_equal(hist[:, :, 6:8], 0.0)
    np.testing.assert_allclose(hist[:, -1, 13:25], proprio[:, 13:25])
    # Scandots at spawn: the base is 0.42 m above the ground, minus the 0.3 offset.
    scan = state.obs[:, s["scan"]]
    assert np.all(np.abs(np.asarray(scan)) <= 1.0)
    assert float(jnp.median(scan)) == pytest.approx(0.12, abs=0.07)


def test_reset_and_step_are_deterministic(compiled_env):
    a = compiled_env.reset(jax.random.key(1))
    b = compiled_env.reset(jax.random.key(1))
    c = compiled_env.reset(jax.random.key(2))
    assert _tree_equal(a, b)
    assert not np.allclose(a.data.qpos, c.data.qpos)
    assert not np.allclose(a.v_cmd, c.v_cmd)
    action = 0.3 * jnp.ones((NUM_ENVS, 12))
    s1, _ = compiled_env.step(a, action)
    s2, _ = compiled_env.step(b, action)
    assert _tree_equal(s1, s2)


def test_step_compiles_once(compiled_env):
    state = compiled_env.reset(jax.random.key(3))
    for _ in range(3):
        state, _ = compiled_env.step(state, _zeros())
    jax.block_until_ready(state)
    assert compiled_env.step._cache_size() == 1
    assert compiled_env.reset._cache_size() == 1


def test_columns_fixed_by_env_index(compiled_env):
    state = compiled_env.reset(jax.random.key(4))
    np.testing.assert_array_equal(state.col, np.arange(NUM_ENVS) * 5 // NUM_ENVS)
    assert int(state.level.max()) <= compiled_env.env.cfg.init_level_cap


def test_robot_stands_for_two_seconds(compiled_env):
    state = compiled_env.reset(jax.random.key(5))
    for _ in range(100):  # 2 s at 50 Hz, zero action = default pose targets
        state, info = compiled_env.step(state, _zeros())
        assert not bool(info.done.any())
    world = jax.vmap(compiled_env.env.world_qpos)(state)
    z = world[:, 2] - heightmap.height_at(compiled_env.env.heightmap, world[:, :2])
    assert np.all((z > 0.22) & (z < 0.36)), z
    assert np.all(np.asarray(state.obs[:, 49:53]) == 0.5), "all four feet should be in contact"
    assert np.all(np.asarray(state.reward) >= 0.0)
    # The diagnostics of a standing robot: feet down, nothing else, its height above the ground.
    m = {k: np.asarray(v) for k, v in state.metrics.items()}
    np.testing.assert_array_equal(m["contact/feet"], 1.0)
    for group in ("trunk", "thighs", "calves", "crawl"):
        np.testing.assert_array_equal(m[f"contact/{group}"], 0.0, err_msg=group)
    np.testing.assert_allclose(m["env/base_height_m"], z, atol=1e-5)
    assert not any(np.asarray(m[k]).any() for k in parkour_env.END_CAUSES)


def test_autoreset_on_termination_keeps_terminal_obs_and_applies_curriculum(compiled_env):
    env = compiled_env.env
    state = compiled_env.reset(jax.random.key(6))
    state = state.replace(level=jnp.full((NUM_ENVS,), 1, jnp.int32))
    qpos = state.data.qpos.at[:, :2].set(0.0)  # at their tiles' origins (the envs' frames)
    roll = 2.0  # env 0 rolled past max_tilt_rad
    qpos = qpos.at[0, 3:7].set(jnp.array([np.cos(roll / 2), np.sin(roll / 2), 0.0, 0.0]))
    state = state.replace(data=state.data.replace(qpos=qpos))
    state = state.replace(step_count=state.step_count.at[1].set(env.cfg.max_episode_steps - 1))
    new, info = compiled_env.step(state, _zeros())
    assert bool(new.terminated[0]) and not bool(new.truncated[0])
    assert bool(new.truncated[1]) and not bool(new.terminated[1])
    assert np.asarray(info.done).tolist() == [True, True, False, False, False]
    # Both restarted at their tiles' origins; terminal obs is that of the step, not the reset's.
    assert int(new.step_count[0]) == 0 and int(new.step_count[1]) == 0
    assert int(new.step_count[2]) == 1
    assert not np.allclose(info.terminal_obs[0], new.obs[0])
    np.testing.assert_array_equal(info.terminal_obs[2], new.obs[2])
    # Neither moved: the curriculum demotes both from level 1 to 0; others stay; columns stay.
    assert new.level.tolist() == [0, 0, 1, 1, 1]
    np.testing.assert_array_equal(new.col, state.col)
    origin = env.origins[new.level[:2], new.col[:2], :2]
    np.testing.assert_array_equal(new.data.qpos[:2, :2], 0.0)  # positions are tile-relative
    world = jax.vmap(env.world_qpos)(jax.tree.map(lambda x: x[:2], new))
    np.testing.assert_allclose(world[:, :2], origin, atol=1e-6)
    # The clock ran out for env 1, but each episode length counts the one step it took.
    assert info.episode_length.tolist() == [1, 1, 0, 0, 0]
    # Each end has one cause; the distance signal of both is "short of demotion".
    causes = {k: np.asarray(new.metrics[k]).tolist() for k in parkour_env.END_CAUSES}
    assert causes["end/roll"] == [1, 0, 0, 0, 0] and causes["end/timeout"] == [0, 1, 0, 0, 0]
    assert sum(sum(v) for v in causes.values()) == 2
    assert info.demoted.tolist() == [True, True, False, False, False]
    assert not info.promoted.any() and info.end_distance.tolist()[2:] == [0, 0, 0]
    assert int(new.episode_steps[0]) == 0 and int(new.episode_steps[2]) == 1


def test_nan_state_is_reset_and_counted(compiled_env):
    state = compiled_env.reset(jax.random.key(7))
    qvel = state.data.qvel.at[2, :].set(jnp.nan)
    state = state.replace(data=state.data.replace(qvel=qvel))
    new, info = compiled_env.step(state, _zeros())
    assert np.asarray(new.metrics["env/nan_resets"]).tolist() == [0, 0, 1, 0, 0]
    assert np.asarray(new.metrics["end/nonfinite"]).tolist() == [0, 0, 1, 0, 0]
    assert float(new.metrics["env/base_height_m"][2]) == 0.0  # not finite: no diagnostics
    assert bool(new.terminated[2]) and float(new.reward[2]) == 0.0
    assert bool(jnp.isfinite(info.terminal_obs).all()) and bool(jnp.isfinite(new.obs).all())
    assert bool(jnp.isfinite(new.data.qvel).all()) and int(new.step_count[2]) == 0


def test_curriculum_rules(compiled_env):
    env = compiled_env.env
    base = jax.tree.map(lambda x: x[0], compiled_env.reset(jax.random.key(8)))
    v = 0.5  # promotion beyond 0.8 * 0.5 * 20 = 8 m, demotion below 0.4 * 0.5 * 20 = 4 m

    def level_after(level, dist, goal_idx=0):
        qpos = base.data.qpos.at[:2].set(jnp.array([dist, 0.0]))  # from the tile's origin
        s = base.replace(
            level=jnp.int32(level),
            v_cmd=jnp.float32(v),
            goal_idx=jnp.int32(goal_idx),
            data=base.data.replace(qpos=qpos),
        )
        return int(wrappers.next_level(env, s, jax.random.key(0)))

    assert level_after(0, 9.0) == 1
    assert level_after(0, 1.0) == 0  # clipped at 0
    assert level_after(1, 1.0) == 0
    assert level_after(1, 6.0) == 1
    assert 0 <= level_after(1, 9.0) < env.num_rows  # past the top: a random level
    # Finishing a short course promotes only with env.promote_on_finish (off, as in §6).
    assert level_after(1, 3.0, goal_idx=env.num_goals) == 0
    env = copy.copy(env)
    env.cfg = dataclasses.replace(env.cfg, promote_on_finish=True)
    assert level_after(0, 3.0, goal_idx=env.num_goals) == 1
    assert level_after(1, 3.0) == 0


def test_domain_randomization_ranges_and_switch(compiled_env):
    env = compiled_env.env
    dr_cfg = env.cfg.dr
    samples = jax.vmap(lambda k: domain_rand.sample(k, dr_cfg))(
        jax.random.split(jax.random.key(9), 512)
    )
    mu = 2 * samples["friction"] - 1
    assert float(mu.min()) >= 0.6 and float(mu.max()) <= 2.0
    assert float(samples["added_mass"].min()) >= 0.0 and float(samples["added_mass"].max()) <= 3.0
    assert float(jnp.abs(samples["com_shift"]).max()) <= 0.2
    for k in ("kp_factor", "kd_factor"):
        assert float(samples[k].min()) >= 0.8 and float(samples[k].max()) <= 1.2
    state = compiled_env.reset(jax.random.key(10))
    off = jax.vmap(env.effective_dr)(state)
    np.testing.assert_array_equal(off["added_mass"], 0.0)
    np.testing.assert_array_equal(off["kp_factor"], 1.0)
    on_state = wrappers.set_domain_randomization(state, True)
    on = jax.vmap(env.effective_dr)(on_state)
    np.testing.assert_allclose(on["added_mass"], state.added_mass)
    # The switch is data: the same compiled step runs with DR on, and the delay applies.
    new, _ = compiled_env.step(on_state, jnp.ones((NUM_ENVS, 12)))
    np.testing.assert_array_equal(new.last_applied, 0.0)  # previous raw action was zero
    assert compiled_env.step._cache_size() == 1
    priv = new.obs[:, observation.SLICES["priv_latent"]]
    np.testing.assert_allclose(priv[:, 0], state.added_mass, rtol=1e-6)
    # An episode that auto-resets under DR observes its new sample from its first step.
    last = on_state.replace(step_count=jnp.full(NUM_ENVS, env.cfg.max_episode_steps - 1, jnp.int32))
    reset, info = compiled_env.step(last, jnp.zeros((NUM_ENVS, 12)))
    assert bool(jnp.all(info.done)) and compiled_env.step._cache_size() == 1
    assert not np.allclose(reset.added_mass, state.added_mass)  # resampled
    priv = reset.obs[:, observation.SLICES["priv_latent"]]
    np.testing.assert_allclose(priv[:, 0], reset.added_mass, rtol=1e-6)
    np.testing.assert_array_equal(reset.dr_on, 1.0)


def test_bad_config_values_raise_clear_errors():
    with pytest.raises(ValueError, match="decimation"):
        tiny_env_config(decimation=0).validate()
    with pytest.raises(ValueError, match="v_cmd_range"):
        tiny_env_config(v_cmd_range=(0.8, 0.3)).validate()
    with pytest.raises(ValueError, match="trunk_shape"):
        tiny_env_config(robot=a1.RobotConfig(trunk_shape="mesh")).validate()
    with pytest.raises(ValueError, match="trunk_sphere_radius"):
        tiny_env_config(robot=a1.RobotConfig(trunk_sphere_radius=-0.05)).validate()
    with pytest.raises(ValueError, match="'triangles' or 'mjx', got 'prisms'"):
        tiny_env_config(robot=a1.RobotConfig(terrain_collider="prisms")).validate()
    with pytest.raises(ValueError, match="max_contacts must be >= 0"):
        tiny_env_config(robot=a1.RobotConfig(max_contacts=-1)).validate()
    with pytest.raises(ValueError, match=r"robot.foot_friction > 0"):
        tiny_env_config(robot=a1.RobotConfig(foot_friction=0.0)).validate()
    with pytest.raises(ValueError, match="friction_range"):
        tiny_env_config(dr=domain_rand.DomainRandConfig(friction_range=(2.0, 1.0))).validate()
    with pytest.raises(ValueError, match="env.resample_command_s must be at least one control"):
        tiny_env_config(resample_command_s=0.001).validate()
    with pytest.raises(ValueError, match="env.dr.push_interval_s must be at least one control"):
        tiny_env_config(dr=domain_rand.DomainRandConfig(push_interval_s=0.004)).validate()
    bad_terrain = dataclasses.replace(tiny_env_config().terrain, num_rows=0)
    with pytest.raises(ValueError, match="num_rows"):
        parkour_env.ParkourEnv(tiny_env_config(terrain=bad_terrain))


def test_without_the_curriculum_envs_start_on_every_level():
    rows10 = dataclasses.replace(tiny_env_config().terrain, num_rows=10)
    assert tiny_env_config(terrain=rows10).init_level_cap == 5  # max_init_level
    assert tiny_env_config(terrain=rows10, curriculum=False).init_level_cap == 9


def test_foot_friction_sets_the_nominal_contact_friction(compiled_env):
    state = jax.tree.map(lambda x: x[0], compiled_env.reset(jax.random.key(12)))
    assert float(compiled_env.env.effective_dr(state)["friction"]) == 1.0
    robot = a1.RobotConfig(foot_friction=2.0)
    env = parkour_env.ParkourEnv(tiny_env_config(robot=robot))
    assert float(env.effective_dr(state)["friction"]) == 1.5  # averaged with the terrain's 1.0
    on = env.effective_dr(state.replace(dr_on=jnp.ones(())))
    assert float(on["friction"]) == pytest.approx(float(state.friction))  # DR's sample
