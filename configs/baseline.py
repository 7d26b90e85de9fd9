"""Extreme Parkour's PPO unchanged: 6144 envs, 5 epochs x 4 minibatches, adaptive KL and
clipped value loss."""

from agents import networks, ppo
from envs import parkour_env
from mjx_parkour import config


def get_config() -> config.TrainConfig:
    return config.TrainConfig(
        name="baseline",
        env=parkour_env.EnvConfig(num_envs=6144),
        network=networks.NetworkConfig(actor="mlp"),
        ppo=ppo.PPOConfig(
            num_epochs=5, num_minibatches=4, schedule="adaptive", clip_value_loss=True
        ),
        num_iterations=6000,
    )
