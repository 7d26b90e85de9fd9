"""Network sizes of the agents tests: small enough that a MoE compiles in seconds on a CPU."""

SMALL = dict(
    actor_hidden=(16,),
    critic_hidden=(16,),
    gate_hidden=(8,),
    scan_hidden=(8,),
    scan_latent_size=4,
    priv_hidden=(8,),
    latent_size=3,
    history_step_size=5,
    history_channels=(4, 3),
    estimator_hidden=(8,),
)
