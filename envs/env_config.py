"""The parkour task's configuration, ``EnvConfig``."""

from __future__ import annotations

import dataclasses

import numpy as np

from envs import a1, domain_rand, rewards, terrain


@dataclasses.dataclass(frozen=True, kw_only=True)
class EnvConfig:
    """Everything that defines the parkour task; hashable, so it can be a static jit argument."""

    num_envs: int = 2048
    terrain: terrain.TerrainConfig = terrain.TerrainConfig()
    robot: a1.RobotConfig = a1.RobotConfig()
    rewards: rewards.RewardScales = rewards.RewardScales()
    dr: domain_rand.DomainRandConfig = domain_rand.DomainRandConfig()
    decimation: int = 4
    episode_length_s: float = 20.0
    kp: float = 40.0
    kd: float = 1.0
    action_scale: float = 0.25
    clip_actions: float = 4.8
    v_cmd_range: tuple[float, float] = (0.3, 0.8)
    resample_command_s: float = 6.0
    next_goal_threshold_m: float = 0.2
    reach_goal_steps: int = 5
    max_init_level: int = 5
    joint_reset_noise: tuple[float, float] = (0.0, 0.9)
    joint_reset_clip: bool = False  # clip reset joints to their ranges (the original does not)
    obs_hold_steps: int = 5  # scandots and delta yaws sampled every this many steps (10 Hz)
    max_tilt_rad: float = 1.5
    fall_height_m: float = -0.25
    curriculum: bool = True
    promote_on_finish: bool = False  # the curriculum also promotes on reaching the last goal

    @property
    def ctrl_dt(self) -> float:
        return self.robot.sim_dt * self.decimation

    @property
    def init_level_cap(self) -> int:
        """Highest starting level: max_init_level capped by the grid's top row; without the
        curriculum, which then keeps each env's level, the top row itself (§6)."""
        top = self.terrain.num_rows - 1
        return min(self.max_init_level, top) if self.curriculum else top

    @property
    def max_episode_steps(self) -> int:
        return int(np.ceil(self.episode_length_s / self.ctrl_dt))

    def validate(self) -> None:
        if self.num_envs < 1:
            raise ValueError(f"env.num_envs must be >= 1, got {self.num_envs}")
        if self.decimation < 1:
            raise ValueError(f"env.decimation must be >= 1, got {self.decimation}")
        if self.episode_length_s <= 0 or self.kp <= 0 or self.kd < 0 or self.clip_actions <= 0:
            raise ValueError(
                "env.episode_length_s, env.kp, env.clip_actions must be > 0, env.kd >= 0"
            )
        lo, hi = self.v_cmd_range
        if not 0 < lo <= hi:
            raise ValueError(
                f"env.v_cmd_range must satisfy 0 < low <= high, got {self.v_cmd_range}"
            )
        if self.obs_hold_steps < 1:
            raise ValueError(f"env.obs_hold_steps must be >= 1, got {self.obs_hold_steps}")
        if self.max_init_level < 0:
            raise ValueError(f"env.max_init_level must be >= 0, got {self.max_init_level}")
        for name, seconds in (
            ("env.resample_command_s", self.resample_command_s),
            ("env.dr.push_interval_s", self.dr.push_interval_s),
        ):
            if round(seconds / self.ctrl_dt) < 1:
                raise ValueError(
                    f"{name} must be at least one control step ({self.ctrl_dt} s), got {seconds}"
                )
        self.terrain.validate()
        self.robot.validate()
        self.dr.validate()
