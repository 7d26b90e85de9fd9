"""The contact profile's per-pair counts on hand-made contacts (no env, no compile)."""

import jax.numpy as jnp
import numpy as np

from benchmarks import contact_profile


def test_pair_stats_counts_active_and_distinct_slots():
    # Two pairs of 4 slots; slots 0-3 belong to pair 0, slots 4-7 to pair 1.
    idx = np.arange(8).reshape(2, 4)
    dist = jnp.array([[-0.01, -0.02, 0.5, -0.01, 0.3, 0.3, 0.3, 0.3]])
    pos = jnp.zeros((1, 8, 3)).at[0, 1].set(jnp.array([0.1, 0.0, 0.0]))
    stats = contact_profile.pair_stats(dist, pos, idx)
    np.testing.assert_array_equal(stats["touching"], [[True, False]])
    np.testing.assert_array_equal(stats["active"], [[3, 0]])
    # Slots 0 and 3 are the same point, slot 1 is 10 cm away: two distinct points.
    np.testing.assert_array_equal(stats["distinct"], [[2, 0]])
