"""A stand-in for the env's state in the host-loop tests that skip the env: its leaves and the
(empty) metrics that checkpoints leave out, as parkour_env.EnvState has."""

import flax.struct
import jax


@flax.struct.dataclass
class EnvState:
    obs: jax.Array
    metrics: dict = flax.struct.field(default_factory=dict)
