"""The networks' configuration: observation block sizes and the actor, gate and module sizes.

Re-exported by ``agents.networks``, where the networks are built from them.
"""

import dataclasses

_ACTORS = ("mlp", "moe")
_GATE_NOISE = ("linear", "param", "none")
_EVAL_ACTIONS = ("mean", "top")
_MATMUL_PRECISIONS = ("default", "F32_F32_F32", "TF32_TF32_F32", "BF16_BF16_F32")
_ACTIVATION_DTYPES = ("float32", "bfloat16")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ObsLayout:
    """Sizes of the observation blocks, in order proprio, scan, priv_explicit, priv_latent, history.

    The history block holds ``history_len`` proprio frames, oldest first.
    """

    n_proprio: int = 53
    n_scan: int = 132
    n_priv_explicit: int = 9
    n_priv_latent: int = 29
    history_len: int = 10

    @property
    def proprio(self) -> slice:
        """Current proprioception frame."""
        return slice(0, self.n_proprio)

    @property
    def scan(self) -> slice:
        """Scandot heights."""
        return slice(self.proprio.stop, self.proprio.stop + self.n_scan)

    @property
    def priv_explicit(self) -> slice:
        """Privileged explicit state (base velocity), the estimator target."""
        return slice(self.scan.stop, self.scan.stop + self.n_priv_explicit)

    @property
    def priv_latent(self) -> slice:
        """Privileged physics parameters, the priv encoder input."""
        return slice(self.priv_explicit.stop, self.priv_explicit.stop + self.n_priv_latent)

    @property
    def history(self) -> slice:
        """Past proprio frames, oldest first."""
        start = self.priv_latent.stop
        return slice(start, start + self.history_len * self.n_proprio)

    @property
    def obs_size(self) -> int:
        """Length of the whole observation vector (753 by default)."""
        return self.history.stop


@dataclasses.dataclass(frozen=True, kw_only=True)
class NetworkConfig:
    """Actor type, MoE gating and Extreme Parkour module sizes.

    ``importance_ddof``: variance convention of the importance CV^2. 1 (unbiased) matches
    ``torch.Tensor.var()`` and therefore a coefficient tuned in PyTorch; 0 is the population
    variance of TF and ``jnp.var``. At one-hot collapse CV^2 = N (ddof 1) or N - 1 (ddof 0).
    ``gate_noise_floor`` is added to the softplus noise std, as in tensor2tensor (0.01).
    ``matmul_precision``: the dot algorithm of every network matmul and convolution, forward
    and backward (operand types and accumulator, see jax.lax.DotAlgorithmPreset); "default"
    leaves JAX's choice (TF32 on Hopper GPUs, float32 on CPUs). Params and losses stay
    float32 either way, and so do activations unless ``activation_dtype`` says otherwise; the
    simulator is not affected. TF32_TF32_F32 exists on GPUs only.
    ``activation_dtype``: the dtype that every layer computes in and hands to the next
    ("bfloat16" halves the activations that the backward pass keeps and reads). Params and
    their gradients stay float32; each network's outputs (action means, gate logits, values,
    latents, estimates) are cast back to float32, so the distributions and losses are
    float32 either way.
    """

    actor: str = "mlp"
    num_experts: int = 5
    top_k: int | None = None
    actor_hidden: tuple[int, ...] = (512, 256, 128)
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    gate_hidden: tuple[int, ...] = (256, 128)
    gate_noise: str = "linear"
    gate_noise_floor: float = 0.01
    init_std: float = 1.0
    eval_action: str = "mean"
    importance_coef: float = 0.01
    importance_ddof: int = 1
    load_coef: float = 0.0
    scan_hidden: tuple[int, ...] = (128, 64)
    scan_latent_size: int = 32
    priv_hidden: tuple[int, ...] = (64,)
    latent_size: int = 20
    history_step_size: int = 30
    history_channels: tuple[int, int] = (20, 10)
    estimator_hidden: tuple[int, ...] = (128, 64)
    matmul_precision: str = "default"
    activation_dtype: str = "float32"

    def validate(self) -> None:
        """Raises ValueError naming the valid values of the first bad field."""
        if self.actor not in _ACTORS:
            raise ValueError(f"actor must be one of {_ACTORS}, got {self.actor!r}")
        if self.num_experts < 1:
            raise ValueError(f"num_experts must be >= 1, got {self.num_experts}")
        if self.top_k is not None and not 1 <= self.top_k <= self.num_experts:
            raise ValueError(
                f"top_k must be None (dense) or in 1..num_experts={self.num_experts}, "
                f"got {self.top_k}"
            )
        if self.gate_noise not in _GATE_NOISE:
            raise ValueError(f"gate_noise must be one of {_GATE_NOISE}, got {self.gate_noise!r}")
        if self.eval_action not in _EVAL_ACTIONS:
            raise ValueError(
                f"eval_action must be one of {_EVAL_ACTIONS}, got {self.eval_action!r}"
            )
        if self.matmul_precision not in _MATMUL_PRECISIONS:
            raise ValueError(
                f"matmul_precision must be one of {_MATMUL_PRECISIONS}, "
                f"got {self.matmul_precision!r}"
            )
        if self.activation_dtype not in _ACTIVATION_DTYPES:
            raise ValueError(
                f"activation_dtype must be one of {_ACTIVATION_DTYPES}, "
                f"got {self.activation_dtype!r}"
            )
        if self.importance_ddof not in (0, 1):
            raise ValueError(f"importance_ddof must be one of (0, 1), got {self.importance_ddof}")
        if not self.init_std > 0:
            raise ValueError(f"init_std must be > 0, got {self.init_std}")
        if self.gate_noise_floor < 0:
            raise ValueError(f"gate_noise_floor must be >= 0, got {self.gate_noise_floor}")
        for name in ("importance_coef", "load_coef"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.load_coef > 0 and self.actor == "moe" and not self.has_load_loss:
            raise ValueError(
                "load_coef > 0 needs a sparse noisy gate: top_k in 1..num_experts-1 and "
                f"gate_noise in ('linear', 'param'); got top_k={self.top_k}, "
                f"gate_noise={self.gate_noise!r}"
            )
        for name in ("actor_hidden", "critic_hidden", "gate_hidden", "estimator_hidden"):
            sizes = getattr(self, name)
            if len(sizes) == 0 or min(sizes) < 1:
                raise ValueError(f"{name} must be a non-empty tuple of positive ints, got {sizes}")

    @property
    def has_load_loss(self) -> bool:
        """The smooth load estimator needs k < N and a positive noise std."""
        sparse = self.top_k is not None and self.top_k < self.num_experts
        return self.actor == "moe" and sparse and self.gate_noise != "none"
