"""A CPU-sized run that finishes in minutes: a 2 x 5 tile grid, 32 envs, a small dense MoE."""

from agents import network_config, ppo_config
from envs import env_config, terrain
from mjx_parkour import config


def get_config() -> config.TrainConfig:
    return config.TrainConfig(
        name="smoke",
        env=env_config.EnvConfig(
            num_envs=32, terrain=terrain.TerrainConfig(num_rows=2, num_cols=5)
        ),
        network=network_config.NetworkConfig(
            actor="moe",
            num_experts=3,
            actor_hidden=(64, 64),
            critic_hidden=(64, 64),
            gate_hidden=(32,),
        ),
        ppo=ppo_config.PPOConfig(num_epochs=2, num_minibatches=2),
        unroll_length=24,
        num_iterations=20,
        iterations_per_chunk=5,
        checkpoint_every=10,
        dr_start_iteration=10,
    )
