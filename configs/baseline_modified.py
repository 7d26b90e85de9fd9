"""The report's modified baseline: MLP actor, 2048 envs, 8 epochs x 4 minibatches, fixed learning
rate (no adaptive KL) and no value clipping, so that it compares directly with the MoE runs."""

from agents import network_config, ppo_config
from envs import env_config
from mjx_parkour import config


def get_config() -> config.TrainConfig:
    return config.TrainConfig(
        name="baseline_modified",
        env=env_config.EnvConfig(num_envs=2048),
        network=network_config.NetworkConfig(actor="mlp"),
        ppo=ppo_config.PPOConfig(
            num_epochs=8,
            num_minibatches=4,
            schedule="fixed",
            clip_value_loss=False,
            joint_grad_clip=True,  # still Cheng's one optimizer over actor and critic
        ),
        num_iterations=6000,
    )
