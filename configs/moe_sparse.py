"""The report's sparse MoE: noisy top-2 of 5 experts, 2048 envs, 8 epochs x 4 minibatches,
importance loss on; dual clip bounds the ratio when an expert enters the top-k set."""

from agents import network_config, ppo_config
from envs import env_config
from mjx_parkour import config


def get_config() -> config.TrainConfig:
    return config.TrainConfig(
        name="moe_sparse",
        env=env_config.EnvConfig(num_envs=2048),
        network=network_config.NetworkConfig(
            actor="moe", num_experts=5, top_k=2, importance_coef=0.01
        ),
        ppo=ppo_config.PPOConfig(
            num_epochs=8, num_minibatches=4, schedule="fixed", clip_value_loss=False, dual_clip=3.0
        ),
        num_iterations=6000,
    )
