"""The report's dense MoE: 5 experts, all used (no top-k), 2048 envs, 8 epochs x 1 minibatch,
importance loss on; fixed learning rate and no value clipping."""

from agents import network_config, ppo_config
from envs import env_config
from mjx_parkour import config


def get_config() -> config.TrainConfig:
    return config.TrainConfig(
        name="moe_dense",
        env=env_config.EnvConfig(num_envs=2048),
        network=network_config.NetworkConfig(
            actor="moe", num_experts=5, top_k=None, importance_coef=0.01
        ),
        ppo=ppo_config.PPOConfig(
            num_epochs=8, num_minibatches=1, schedule="fixed", clip_value_loss=False
        ),
        num_iterations=6000,
    )
