"""The A1 parkour environment on MJX: pure-functional reset/step over flax.struct pytrees.

One `ParkourEnv` holds the static parts (config, the compiled mjx.Model with the whole terrain
grid as one heightfield, the JAX height map, goals and origins). `reset_to` and `step` are pure
functions of one env's state; `envs.wrappers` vmaps them and adds auto-reset and the curriculum.
Observation layout, rewards, termination and control follow Extreme Parkour
(shared/reference/extreme_parkour.md §1, §3, §5, §7-§10); deviations are noted where they occur.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from envs import (
    a1,
    domain_rand,
    heightmap,
    hfield_contact,
    mjx_internal,
    observation,
    rewards,
    terrain,
)
from envs.env_config import EnvConfig


@struct.dataclass
class EnvState:
    """State of one env (the wrappers add a leading [num_envs] axis).

    The base's x, y in ``data.qpos`` are relative to the origin of the env's tile (``frame_xy``):
    float32 positions some 160 m from the world origin round every physics step's move to 1.5e-5
    m, which made robots settled at the grid's far corner end 1.4e-4 m from those at its origin.
    """

    data: mjx.Data
    obs: jax.Array  # [753]
    reward: jax.Array  # []
    terminated: jax.Array  # [] bool: fell, tilted past max_tilt_rad, dropped below fall_height_m
    truncated: jax.Array  # [] bool: time limit or last waypoint reached
    step_count: jax.Array  # [] int32, episode clock for the time limit (may start past 0)
    episode_steps: jax.Array  # [] int32, control steps taken in this episode
    level: jax.Array  # [] int32, terrain row (difficulty)
    col: jax.Array  # [] int32, terrain column (type), fixed per env
    goal_idx: jax.Array  # [] int32
    goal_timer: jax.Array  # [] int32
    v_cmd: jax.Array  # [] m/s
    last_action: jax.Array  # [12] raw policy output of the previous step
    last_applied: jax.Array  # [12] action applied at the previous step (delayed, clipped)
    last_dof_vel: jax.Array  # [12]
    last_torques: jax.Array  # [12]
    last_contact: jax.Array  # [4] bool
    history: jax.Array  # [10, 53] past proprioception, oldest first
    friction: jax.Array  # [] sampled terrain friction (applied when dr_on)
    added_mass: jax.Array  # [] kg
    com_shift: jax.Array  # [3] m
    kp_factor: jax.Array  # [12]
    kd_factor: jax.Array  # [12]
    dr_on: jax.Array  # [] float32, 0 or 1: physics DR and pushes; the trainer flips it
    delay_on: jax.Array  # [] float32, 0 or 1: the one-step action delay (if env.dr.action_delay)
    held_scan: jax.Array  # [132] scandots as last sampled (every obs_hold_steps control steps)
    held_yaw: jax.Array  # [2] delta yaws to the current and next goal, held likewise
    episode_return: jax.Array  # []
    key: jax.Array
    metrics: dict[str, jax.Array]


def _quat_rotate_inv(quat: jax.Array, v: jax.Array) -> jax.Array:
    """Rotates world vector v into the frame of the (w, x, y, z) quaternion."""
    w, xyz = quat[0], quat[1:]
    t = 2.0 * jnp.cross(xyz, v)
    return v - w * t + jnp.cross(xyz, t)


def _euler(quat: jax.Array) -> jax.Array:
    w, x, y, z = quat
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw])


def wrap_angle(a: jax.Array) -> jax.Array:
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


# Extreme Parkour's terrain mesh turns every rise steeper than 1.5 (0.075 m over a 0.05 m cell)
# into a vertical wall; a triangle whose normal is tilted further than this is such a wall.
WALL_NORMAL_Z = 1.0 / np.sqrt(1.0 + 1.5**2)

# Per-step diagnostics in EnvState.metrics (averaged over steps): the fraction of steps in which
# each body group touches the terrain (the base, thighs, calves above 0.1 N as §9 counts them;
# feet above 2 N, the contact filter's rule), crawling (the trunk down and at most two feet), a
# total reward clipped to 0 (§9's only_positive_rewards) and the base's height above the terrain
# sample under it.
DIAGNOSTICS = (
    "contact/trunk",
    "contact/thighs",
    "contact/calves",
    "contact/feet",
    "contact/crawl",
    "env/reward_clipped",
    "env/base_height_m",
)
# Why an episode ended, one cause each (the first in this order), 1 on the step that ends it.
END_CAUSES = ("end/nonfinite", "end/fall", "end/roll", "end/pitch", "end/goal", "end/timeout")


class ParkourEnv:
    """A1 parkour on one heightfield grid shared by all envs."""

    def __init__(self, cfg: EnvConfig, grid: terrain.TerrainGrid | None = None):
        cfg.validate()
        self.cfg = cfg
        self.grid = terrain.build_grid(cfg.terrain) if grid is None else grid
        hf = terrain.hfield_params(self.grid)
        self.mj_model = mujoco.MjModel.from_xml_string(a1.make_xml(cfg.robot, hf))
        self.mj_model.hfield_data[:] = hf["data"]
        self.model = mjx.put_model(self.mj_model, impl="jax")
        self.heightmap = terrain.to_heightmap(self.grid)
        self.goals = jnp.asarray(self.grid.goals_xy, jnp.float32)  # [rows, cols, G, 2]
        self.origins = jnp.asarray(self.grid.origins, jnp.float32)  # [rows, cols, 3]
        self.col_is_flat = jnp.asarray([name == "flat" for name in self.grid.col_names])
        self.num_rows, self.num_cols = self.grid.origins.shape[:2]
        self.num_goals = self.grid.goals_xy.shape[2]
        self._name = lambda kind, n: mujoco.mj_name2id(self.mj_model, kind, n)
        g = mujoco.mjtObj.mjOBJ_GEOM
        self.floor_geom = self._name(g, a1.FLOOR_GEOM)
        self.trunk_body = self._name(mujoco.mjtObj.mjOBJ_BODY, a1.TRUNK_BODY)
        self.foot_geoms = np.array([self._name(g, n) for n in a1.FOOT_GEOMS])
        # The penalised bodies of §9: the base, then each thigh and calf.
        self.trunk_geoms = np.array([self._name(g, n) for n in a1.trunk_geom_names(cfg.robot)])
        bodies = [self.trunk_geoms] + [
            np.array([self._name(g, n)]) for n in (*a1.THIGH_GEOMS, *a1.CALF_GEOMS)
        ]
        self.num_penalised_bodies = len(bodies)
        self.geom_penalised_body = np.full(self.mj_model.ngeom, -1, np.int32)
        for i, geoms in enumerate(bodies):
            self.geom_penalised_body[geoms] = i
        self._box_samples = hfield_contact.box_edge_samples(self.mj_model)
        self._box_bands = hfield_contact.box_vertex_bands(self.mj_model)
        self._template = mjx.make_data(self.mj_model, impl="jax")
        self.num_contacts = mjx_internal.num_contact_slots(self._template)  # after the cap
        self.default_pose = jnp.asarray(a1.DEFAULT_POSE)
        self.torque_limits = jnp.asarray(a1.TORQUE_LIMITS)

    @property
    def observation_size(self) -> int:
        return observation.OBS_SIZE

    @property
    def action_size(self) -> int:
        return 12

    def reset(self, key: jax.Array) -> EnvState:
        """Resets to a random tile (level below max_init_level, any column)."""
        key, key_level, key_col = jax.random.split(key, 3)
        level = jax.random.randint(key_level, (), 0, self.cfg.init_level_cap + 1)
        col = jax.random.randint(key_col, (), 0, self.num_cols)
        return self.reset_to(key, level, col)

    def reset_to(
        self,
        key: jax.Array,
        level: jax.Array,
        col: jax.Array,
        dr_on: jax.Array | float = 0.0,
        delay_on: jax.Array | float | None = None,
    ) -> EnvState:
        """Starts an episode at the origin of tile (level, col); physics DR and pushes switched by
        dr_on (0 or 1), the action delay by delay_on (dr_on when None)."""
        cfg = self.cfg
        key, key_q, key_cmd, key_dr = jax.random.split(key, 4)
        level = jnp.asarray(level, jnp.int32)
        col = jnp.asarray(col, jnp.int32)
        origin = self.origins[level, col]
        z = heightmap.height_at(self.heightmap, origin[:2]) + a1.SPAWN_HEIGHT_M
        lo, hi = cfg.joint_reset_noise
        q = self.default_pose + jax.random.uniform(key_q, (12,), minval=lo, maxval=hi)
        if cfg.joint_reset_clip:
            q = jnp.clip(q, a1.JOINT_LOWER, a1.JOINT_UPPER)
        qpos = jnp.concatenate([jnp.zeros(2), z[None], jnp.array([1.0, 0, 0, 0]), q])
        data = self.at_rest(qpos)
        dr = domain_rand.sample(key_dr, cfg.dr)
        zeros12 = jnp.zeros(12)
        state = EnvState(
            data=data,
            obs=jnp.zeros(observation.OBS_SIZE),
            reward=jnp.zeros(()),
            terminated=jnp.zeros((), bool),
            truncated=jnp.zeros((), bool),
            step_count=jnp.zeros((), jnp.int32),
            episode_steps=jnp.zeros((), jnp.int32),
            level=level,
            col=col,
            goal_idx=jnp.zeros((), jnp.int32),
            goal_timer=jnp.zeros((), jnp.int32),
            v_cmd=jax.random.uniform(
                key_cmd, (), minval=cfg.v_cmd_range[0], maxval=cfg.v_cmd_range[1]
            ),
            last_action=zeros12,
            last_applied=zeros12,
            last_dof_vel=zeros12,
            last_torques=zeros12,
            last_contact=jnp.zeros(4, bool),
            history=jnp.zeros((observation.HISTORY_LEN, observation.N_PROPRIO)),
            dr_on=jnp.asarray(dr_on, jnp.float32),
            delay_on=jnp.asarray(dr_on if delay_on is None else delay_on, jnp.float32),
            held_scan=jnp.zeros(observation.N_SCAN),
            held_yaw=jnp.zeros(2),
            episode_return=jnp.zeros(()),
            key=key,
            metrics=self._zero_metrics(),
            **dr,
        )
        state, proprio, obs = self._observe(state, data, jnp.zeros(4, bool))
        history = observation.fill_history(proprio)
        obs = obs.at[observation.SLICES["history"]].set(history.reshape(-1))
        return state.replace(obs=obs, history=history)

    def _zero_metrics(self) -> dict[str, jax.Array]:
        m = {f"reward/{name}": jnp.zeros(()) for name in rewards.TERMS}
        m["env/nan_resets"] = jnp.zeros(())
        for name in (*DIAGNOSTICS, *END_CAUSES):
            m[name] = jnp.zeros(())
        return m

    def effective_dr(self, state: EnvState) -> dict[str, jax.Array]:
        """DR values in force: nominal when dr_on is 0, the sampled ones when it is 1."""
        on = state.dr_on
        # Contacts take the terrain's friction (it has priority): as for DR's samples, the
        # robot's coefficient averaged with the terrain's 1.0 (PhysX's rule, §10).
        friction = 0.5 * (self.cfg.robot.foot_friction + 1.0)
        return {
            "friction": friction + on * (state.friction - friction),
            "added_mass": on * state.added_mass,
            "com_shift": on * state.com_shift,
            "kp_factor": 1.0 + on * (state.kp_factor - 1.0),
            "kd_factor": 1.0 + on * (state.kd_factor - 1.0),
        }

    def frame_xy(self, state: EnvState) -> jax.Array:
        """World xy [2] of the env's frame: the origin of its tile."""
        return self.origins[state.level, state.col, :2]

    def world_qpos(self, state: EnvState) -> jax.Array:
        """The robot's qpos [nq] in world coordinates (what C MuJoCo on the same terrain shows)."""
        return state.data.qpos.at[:2].add(self.frame_xy(state))

    def model_for(self, state: EnvState) -> mjx.Model:
        """The env's mjx.Model: the terrain moved into the env's frame, the DR in force."""
        m, dr = self.model, self.effective_dr(state)
        floor = m.geom_pos.at[self.floor_geom, :2].add(-self.frame_xy(state))
        friction = m.geom_friction.at[self.floor_geom, 0].set(dr["friction"])
        mass = m.body_mass.at[self.trunk_body].add(dr["added_mass"])
        ipos = m.body_ipos.at[self.trunk_body].add(dr["com_shift"])
        return m.replace(geom_pos=floor, geom_friction=friction, body_mass=mass, body_ipos=ipos)

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """One 50 Hz control step (decimation physics substeps); no reset here.

        Args:
            state: the env's state.
            action: [12] raw policy output, policy order.
        Returns:
            The next state with reward, terminated and truncated of this step. A non-finite
            simulator state sets terminated, zero reward and a zero observation, and counts
            in metrics['env/nan_resets']; the wrapper then resets it.

        Waypoints follow Extreme Parkour's rule (timer > 5 steps advances the goal; in-radius
        steps count on the goal held before this step), but the reward and observation of a step
        already use the advanced goal, where the original shows the previous one for one more step.
        """
        key, key_push, key_cmd = jax.random.split(state.key, 3)
        applied, target = self._control(state, action)
        model = self.model_for(state)
        data, torques, finite = self._simulate(state, model, target)
        data, v_cmd = self._events(state, data, key_push, key_cmd)
        goal_idx, goal_timer = self._waypoints(state, data)
        contact = self._contacts(model, data)
        contact["filtered"] = contact["now"] | state.last_contact
        state = state.replace(
            data=data,
            step_count=state.step_count + 1,
            episode_steps=state.episode_steps + 1,
            v_cmd=v_cmd,
            goal_idx=goal_idx,
            goal_timer=goal_timer,
            key=key,
        )
        terminated, truncated, causes = self._termination(state, finite)
        goal = self._goals_local(state)[jnp.minimum(goal_idx, self.num_goals - 1)]
        inputs = self._reward_inputs(state, applied, torques, contact, goal)
        reward, terms = rewards.compute(inputs, self.cfg.rewards)
        reward = jnp.where(finite, reward, 0.0)
        observed, proprio, obs = self._observe(
            state.replace(last_action=action), data, contact["filtered"]
        )
        metrics = {f"reward/{k}": jnp.where(finite, v, 0.0) for k, v in terms.items()}
        metrics["env/nan_resets"] = (~finite).astype(jnp.float32)
        metrics.update(self._diagnostics(state, contact, terms, finite))
        metrics.update({k: v.astype(jnp.float32) for k, v in causes.items()})
        return state.replace(
            obs=jnp.where(finite, obs, 0.0),
            reward=reward,
            terminated=terminated,
            truncated=truncated & ~terminated,
            last_action=jnp.where(finite, action, 0.0),
            last_applied=applied,
            last_dof_vel=data.qvel[6:],
            last_torques=torques,
            last_contact=contact["now"],
            history=observation.push_history(state.history, proprio),
            held_scan=observed.held_scan,
            held_yaw=observed.held_yaw,
            episode_return=state.episode_return + reward,
            metrics=metrics,
        )

    def _control(self, state: EnvState, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(the action applied [12]: clipped, one step late under the delay; the PD target)."""
        cfg = self.cfg
        clipped = jnp.clip(action, -cfg.clip_actions, cfg.clip_actions)
        delayed = jnp.clip(state.last_action, -cfg.clip_actions, cfg.clip_actions)
        delay_on = (state.delay_on > 0) & cfg.dr.action_delay
        applied = jnp.where(delay_on, delayed, clipped)
        return applied, self.default_pose + cfg.action_scale * applied

    def _simulate(self, state: EnvState, model: mjx.Model, target: jax.Array):
        """(data after the substeps, the last substep's torques [12], finite); a non-finite
        result keeps the step's starting data."""
        dr = self.effective_dr(state)
        kp, kd = self.cfg.kp * dr["kp_factor"], self.cfg.kd * dr["kd_factor"]
        data, taus = self.physics(model, state.data, target, kp, kd)
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        data = jax.tree.map(lambda new, old: jnp.where(finite, new, old), data, state.data)
        return data, taus[-1], finite

    def _events(self, state: EnvState, data: mjx.Data, key_push, key_cmd):
        """Pushes (under DR) and command resampling, on the step count after this step."""
        cfg = self.cfg
        step_count = state.step_count + 1
        push_steps = int(round(cfg.dr.push_interval_s / cfg.ctrl_dt))
        push = (state.dr_on > 0) & (step_count % push_steps == 0)
        push_vel = jax.random.uniform(key_push, (2,), minval=-1, maxval=1) * cfg.dr.push_vel_m_s
        data = data.replace(qvel=data.qvel.at[:2].set(jnp.where(push, push_vel, data.qvel[:2])))
        resample = step_count % int(round(cfg.resample_command_s / cfg.ctrl_dt)) == 0
        new_cmd = jax.random.uniform(
            key_cmd, (), minval=cfg.v_cmd_range[0], maxval=cfg.v_cmd_range[1]
        )
        return data, jnp.where(resample, new_cmd, state.v_cmd)

    def _waypoints(self, state: EnvState, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """(goal index, timer) after this step: the held goal advances after reach_goal_steps."""
        goal = self._goals_local(state)[jnp.minimum(state.goal_idx, self.num_goals - 1)]
        advance = state.goal_timer > self.cfg.reach_goal_steps
        near = jnp.linalg.norm(goal - data.qpos[:2]) < self.cfg.next_goal_threshold_m
        goal_idx = state.goal_idx + advance.astype(jnp.int32)
        return goal_idx, jnp.where(advance, 0, state.goal_timer) + near.astype(jnp.int32)

    def _termination(self, state: EnvState, finite: jax.Array):
        """(terminated: tilted, fallen or not finite; truncated: time limit or last goal; the
        cause of an end, one of ``END_CAUSES`` [] bool each, the first that applies in order)."""
        cfg, qpos = self.cfg, state.data.qpos
        rpy = _euler(qpos[3:7])
        roll = jnp.abs(rpy[0]) > cfg.max_tilt_rad
        pitch = jnp.abs(rpy[1]) > cfg.max_tilt_rad
        fall = qpos[2] < cfg.fall_height_m
        goal = state.goal_idx >= self.num_goals
        timeout = state.step_count >= cfg.max_episode_steps
        terminated = roll | pitch | fall | ~finite
        causes, taken = {}, jnp.zeros((), bool)
        fired_by = (~finite, fall, roll, pitch, goal, timeout)
        for name, fired in zip(END_CAUSES, fired_by, strict=True):
            causes[name] = fired & ~taken
            taken = taken | fired
        return terminated, timeout | goal, causes

    def _diagnostics(self, state, contact, terms, finite) -> dict[str, jax.Array]:
        """One step's ``DIAGNOSTICS`` (0 where the step was not finite): which body groups
        touch the terrain, crawling, a total reward clipped to 0, the base's height."""
        bodies = contact["body_touch"]  # [9]: the base, 4 thighs, 4 calves
        feet_down = jnp.sum(contact["now"])
        trunk = bodies[0]
        base = state.data.qpos[:3]
        ground = heightmap.height_at(self.heightmap, base[:2] + self.frame_xy(state))
        values = {
            "contact/trunk": trunk,
            "contact/thighs": jnp.any(bodies[1:5]),
            "contact/calves": jnp.any(bodies[5:9]),
            "contact/feet": feet_down > 0,
            "contact/crawl": trunk & (feet_down <= 2),
            "env/reward_clipped": sum(terms.values()) < 0.0,
            "env/base_height_m": base[2] - ground,
        }
        return {k: jnp.where(finite, jnp.asarray(v, jnp.float32), 0.0) for k, v in values.items()}

    def at_rest(self, qpos: jax.Array) -> mjx.Data:
        """The physics data of the robot at rest at ``qpos`` [19]: no velocity, no control."""
        return self._template.replace(qpos=qpos, qvel=jnp.zeros(18), ctrl=jnp.zeros(12))

    def physics(self, model: mjx.Model, data: mjx.Data, target, kp, kd):
        """The decimation physics substeps under explicit PD control towards `target` [12].

        Returns the advanced data and each substep's clipped torques [decimation, 12].
        """

        robot = self.cfg.robot
        triangles = robot.terrain_collider == "triangles"

        def substep(data, _):
            q, qd = data.qpos[7:], data.qvel[6:]
            tau = jnp.clip(kp * (target - q) - kd * qd, -self.torque_limits, self.torque_limits)
            with hfield_contact.patched(
                triangles, self._box_samples, robot.box_lookup, self._box_bands
            ):
                return mjx.step(model, data.replace(ctrl=tau)), tau

        return jax.lax.scan(substep, data, None, length=self.cfg.decimation)

    def _contacts(self, model: mjx.Model, data: mjx.Data) -> dict[str, jax.Array]:
        c = mjx_internal.contacts(data)
        local = mjx_internal.contact_forces(model, data)  # [ncon, 3], normal first
        frame = c.frame  # [ncon, 3, 3], rows are the contact axes
        active = (c.dist < 0.0)[:, None]
        force = jnp.where(active, jnp.einsum("ci,cij->cj", local, frame), 0.0)  # world
        # Read each slot's geom from the data: under robot.max_contacts, MJX keeps the deepest
        # contacts, so a slot's geom changes from step to step.
        robot = jnp.max(c.geom, axis=1)  # the floor is the lower id
        foot_slots = (robot[None, :] == jnp.asarray(self.foot_geoms)[:, None]).astype(force.dtype)
        foot_force = foot_slots @ force  # [4, 3]
        now = jnp.linalg.norm(foot_force, axis=-1) > 2.0
        stumble = jnp.linalg.norm(foot_force[:, :2], axis=-1) > 4.0 * jnp.abs(foot_force[:, 2])
        # A push on the original's vertical walls is horizontal whatever the friction, so a foot
        # pressing (> 2 N) on a triangle the mesh would have made a wall stumbles too.
        on_wall = (frame[:, 0, 2] < WALL_NORMAL_Z) & (local[:, 0] > 2.0) & active[:, 0]
        stumble = (stumble & now) | (foot_slots @ on_wall.astype(force.dtype) > 0)
        # Bodies, not geoms, are counted (the trunk is one body whatever its shape): the base and
        # each thigh and calf whose summed contact force exceeds 0.1 N (§9).
        body = jnp.asarray(self.geom_penalised_body)[robot]  # [ncon], -1 for other geoms
        body_slots = (body[None, :] == jnp.arange(self.num_penalised_bodies)[:, None]).astype(
            force.dtype
        )
        body_force = jnp.linalg.norm(body_slots @ force, axis=-1)  # [bodies]
        return {
            "now": now,
            "stumble": jnp.any(stumble),
            "body_touch": body_force > 0.1,
            "num_collisions": jnp.sum(body_force > 0.1).astype(jnp.int32),
            "foot_xy": data.geom_xpos[self.foot_geoms, :2],
        }

    def _reward_inputs(self, state, applied, torques, contact, goal) -> rewards.RewardInputs:
        data = state.data
        quat = data.qpos[3:7]
        rpy = _euler(quat)
        rel = goal - data.qpos[:2]
        foot_xy = contact["foot_xy"] + self.frame_xy(state)
        on_edge = heightmap.edge_at(self.heightmap, foot_xy) & contact["filtered"]
        return rewards.RewardInputs(
            world_lin_vel=data.qvel[:3],
            body_lin_vel=_quat_rotate_inv(quat, data.qvel[:3]),
            body_ang_vel=data.qvel[3:6],
            projected_gravity=_quat_rotate_inv(quat, jnp.array([0.0, 0.0, -1.0])),
            target_dir=rel / (jnp.linalg.norm(rel) + 1e-5),
            yaw_error=wrap_angle(jnp.arctan2(rel[1], rel[0]) - rpy[2]),
            v_cmd=state.v_cmd,
            is_flat=self.col_is_flat[state.col],
            dof_pos_error=data.qpos[7:] - self.default_pose,
            dof_vel=data.qvel[6:],
            last_dof_vel=state.last_dof_vel,
            torques=torques,
            last_torques=state.last_torques,
            action=applied,
            last_action=state.last_applied,
            num_collisions=contact["num_collisions"],
            foot_stumble=contact["stumble"],
            feet_on_edge=jnp.sum(on_edge),
            terrain_level=state.level,
            ctrl_dt=self.cfg.ctrl_dt,
        )

    def _goals_local(self, state: EnvState) -> jax.Array:
        """The tile's goals [G, 2] in the env's frame."""
        return self.goals[state.level, state.col] - self.frame_xy(state)

    def _observe(self, state: EnvState, data: mjx.Data, contact_filt: jax.Array):
        """(state with the held scandots and yaws, proprioception [53], observation [753]).

        Scandots and delta yaws are sampled every obs_hold_steps control steps (Extreme
        Parkour's 10 Hz) and held in between; the episode's first step samples them.
        """
        quat = data.qpos[3:7]
        base = data.qpos[:3]
        rpy = _euler(quat)
        idx = jnp.minimum(state.goal_idx, self.num_goals - 1)
        goals = self._goals_local(state)
        rel = goals[idx] - base[:2]
        rel_next = goals[jnp.minimum(idx + 1, self.num_goals - 1)] - base[:2]
        yaw_to = lambda r: wrap_angle(jnp.arctan2(r[1], r[0]) - rpy[2])  # noqa: E731
        points = observation.scan_points_world(base[:2] + self.frame_xy(state), rpy[2])
        scan = jnp.clip(
            base[2] - 0.3 - heightmap.scandot_heights(self.heightmap, points), -1.0, 1.0
        )
        yaw = jnp.stack([yaw_to(rel), yaw_to(rel_next)])
        # episode_steps counts the control steps taken (0 at reset, 1 after the first step).
        sample = state.episode_steps % self.cfg.obs_hold_steps == 0
        state = state.replace(
            held_scan=jnp.where(sample, scan, state.held_scan),
            held_yaw=jnp.where(sample, yaw, state.held_yaw),
        )
        is_flat = self.col_is_flat[state.col].astype(jnp.float32)
        proprio = observation.proprio(
            ang_vel=data.qvel[3:6],
            roll_pitch=rpy[:2],
            delta_yaw=state.held_yaw,
            v_cmd=state.v_cmd,
            is_flat=is_flat,
            dof_pos_error=data.qpos[7:] - self.default_pose,
            dof_vel=data.qvel[6:],
            last_action=state.last_action,
            contact_filt=contact_filt,
        )
        scan = state.held_scan
        dr = self.effective_dr(state)
        priv_explicit = jnp.concatenate([2.0 * _quat_rotate_inv(quat, data.qvel[:3]), jnp.zeros(6)])
        priv_latent = jnp.concatenate(
            [
                dr["added_mass"][None],
                dr["com_shift"],
                dr["friction"][None],
                dr["kp_factor"] - 1.0,
                dr["kd_factor"] - 1.0,
            ]
        )
        obs = jnp.concatenate(
            [proprio, scan, priv_explicit, priv_latent, state.history.reshape(-1)]
        )
        return state, proprio, jnp.clip(obs, -100.0, 100.0)
