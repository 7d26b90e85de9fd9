"""PPO settings: the PPO, estimator and history-encoder fields of a training config."""

import dataclasses

_SCHEDULES = ("fixed", "adaptive")


@dataclasses.dataclass(frozen=True, kw_only=True)
class PPOConfig:
    """PPO, estimator and history-encoder settings (Extreme Parkour values by default).

    ``joint_grad_clip``: clip the actor's and the critic's gradients by their joint norm, as
    rsl_rl's one optimizer over both does (Extreme Parkour's baselines); off, each is clipped on
    its own (the report's separate critic optimizer). Adam's states are per parameter either way.
    ``dagger_every``: the history encoder is trained on updates where
    ``num_updates % dagger_every == 0`` (Extreme Parkour: every 20th iteration, and those
    iterations' rollouts act with the history latent, see ``ppo.use_history_latent``).
    ``rollout_estimates``: rollouts act on the estimator's priv_explicit and, on DAgger
    iterations, the history latent, as Extreme Parkour's do (``rollout.unroll``); off, on the true
    values, so that the first importance ratio of an update is exactly 1.
    """

    num_epochs: int = 5
    num_minibatches: int = 4
    clip_eps: float = 0.2
    gamma: float = 0.99
    gae_lambda: float = 0.95
    entropy_coef: float = 0.01
    value_coef: float = 1.0
    learning_rate: float = 2e-4
    critic_learning_rate: float = 2e-4
    max_grad_norm: float = 1.0
    joint_grad_clip: bool = False
    schedule: str = "fixed"
    desired_kl: float = 0.01
    clip_value_loss: bool = False
    dual_clip: float | None = None
    estimator_learning_rate: float = 1e-4
    history_learning_rate: float = 2e-4
    priv_reg_coef: float = 0.1
    priv_reg_start_update: int = 2000
    priv_reg_ramp_updates: int = 3000
    normalize_advantage: bool = True
    dagger_every: int = 20
    rollout_estimates: bool = True

    def validate(self) -> None:
        """Raises ValueError naming the valid values of the first bad field."""
        if self.schedule not in _SCHEDULES:
            raise ValueError(f"schedule must be one of {_SCHEDULES}, got {self.schedule!r}")
        for name in ("num_epochs", "num_minibatches", "dagger_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be an int >= 1, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        positive = (
            "clip_eps",
            "learning_rate",
            "critic_learning_rate",
            "max_grad_norm",
            "desired_kl",
            "estimator_learning_rate",
            "history_learning_rate",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("entropy_coef", "value_coef", "priv_reg_coef"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.priv_reg_start_update < 0 or self.priv_reg_ramp_updates < 0:
            raise ValueError("priv_reg_start_update and priv_reg_ramp_updates must be >= 0")
        if self.dual_clip is not None and not self.dual_clip > 1.0:
            raise ValueError(
                f"dual_clip must be None (off) or > 1 (e.g. 3.0), got {self.dual_clip}"
            )
