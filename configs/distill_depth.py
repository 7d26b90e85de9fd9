"""Phase 2 on this machine: the depth student of a phase-1 run, 1024 envs on the phase-1 grid.

The original's 192 envs and 0.1 m terrain grid are what Isaac Gym's camera sensors allowed. Here
the frames are ray-marched through the env's own 0.05 m height grid, so the student sees the
terrain that the teacher's scandots and the physics use, and the env count is a choice: 1024
envs give 123k labelled steps per Adam step (the original: 23k), and the iteration's batch
(about 0.9 MB an env: frames and observations) and the encoder's backward pass (rematerialised
one frame step at a time) stay a few GB.

  python -m mjx_parkour.distill config=distill_depth teacher=runs/moe_dense-...
"""

from envs import env_config
from mjx_parkour.distill import depth_student


def get_config() -> depth_student.DistillConfig:
    return depth_student.DistillConfig(
        name="distill_depth",
        env=env_config.EnvConfig(num_envs=1024),
        num_iterations=5000,
        iterations_per_chunk=10,
        checkpoint_every=100,
    )
