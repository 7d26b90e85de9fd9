"""Extreme Parkour's PPO unchanged: 6144 envs, 5 epochs x 4 minibatches, adaptive KL, clipped
value loss and one gradient clip over actor and critic. Domain randomisation starts at
dr_start_iteration (8000, the report's reading), after these 6000 iterations; Extreme Parkour's
code randomises the physics from the start: add dr_start_iteration=0 for that."""

from agents import network_config, ppo_config
from envs import env_config
from mjx_parkour import config


def get_config() -> config.TrainConfig:
    return config.TrainConfig(
        name="baseline",
        env=env_config.EnvConfig(num_envs=6144),
        network=network_config.NetworkConfig(actor="mlp"),
        ppo=ppo_config.PPOConfig(
            num_epochs=5,
            num_minibatches=4,
            schedule="adaptive",
            clip_value_loss=True,
            joint_grad_clip=True,  # rsl_rl's one optimizer over actor and critic
        ),
        num_iterations=6000,
    )
