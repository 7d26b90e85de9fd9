"""Domain randomisation ranges and sampling (shared/reference/extreme_parkour.md §10)."""

from __future__ import annotations

import dataclasses

import jax


@dataclasses.dataclass(frozen=True, kw_only=True)
class DomainRandConfig:
    """Domain randomisation ranges (§10). Active only while `EnvState.dr_on` is 1."""

    friction_range: tuple[float, float] = (0.6, 2.0)
    added_mass_kg: tuple[float, float] = (0.0, 3.0)
    com_shift_m: float = 0.2
    motor_strength: tuple[float, float] = (0.8, 1.2)
    push_interval_s: float = 8.0
    push_vel_m_s: float = 0.5
    action_delay: bool = True

    def validate(self) -> None:
        for name in ("friction_range", "added_mass_kg", "motor_strength"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(
                    f"env.dr.{name} must be (low, high) with low <= high, got {(lo, hi)}"
                )
        if self.friction_range[0] <= 0 or self.motor_strength[0] <= 0:
            raise ValueError("env.dr.friction_range and env.dr.motor_strength must be positive")
        if self.com_shift_m < 0 or self.push_vel_m_s < 0 or self.push_interval_s <= 0:
            raise ValueError("env.dr.com_shift_m, push_vel_m_s must be >= 0, push_interval_s > 0")


def sample(key: jax.Array, cfg: DomainRandConfig) -> dict[str, jax.Array]:
    """Per-env DR values for one episode (used only while the env's dr_on is 1)."""
    k = jax.random.split(key, 5)
    u = lambda key, shape, lo_hi: jax.random.uniform(key, shape, minval=lo_hi[0], maxval=lo_hi[1])  # noqa: E731
    mu = u(k[0], (), cfg.friction_range)
    return {
        # MuJoCo takes the floor's friction (it has priority); PhysX averaged the robot's sampled
        # coefficient with the terrain's 1.0, so the floor gets the same average.
        "friction": 0.5 * (mu + 1.0),
        "added_mass": u(k[1], (), cfg.added_mass_kg),
        "com_shift": u(k[2], (3,), (-cfg.com_shift_m, cfg.com_shift_m)),
        "kp_factor": u(k[3], (12,), cfg.motor_strength),
        "kd_factor": u(k[4], (12,), cfg.motor_strength),
    }
