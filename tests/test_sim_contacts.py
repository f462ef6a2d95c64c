"""sim.contacts: the compiled contact pass against sim.physics.contacts (the
dense oracle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.contacts import contact_pairs
from sim.physics import contacts


@pytest.mark.parametrize("n", [1, 2, 7, 60, 300])
def test_contact_pairs_are_the_dense_contacts(n):
    rng = np.random.default_rng(n)
    obstacles = np.array([[5.0, 5.0, 3.0], [40.0, -10.0, 6.0]])
    for trial in range(10):
        pos = rng.uniform(-30, 30, (n, 2)) * (0.2 if trial % 2 else 1.0)
        alt = rng.uniform(19, 21, n)
        airborne = rng.random(n) > (0.0 if trial % 3 else 0.3)
        if trial == 4 and n > 1:
            pos[1], alt[1] = pos[0], alt[0]  # two on one point
        obs = obstacles if trial % 4 else np.zeros((0, 3))
        want_pairs, want_obst, want_closest = contacts(pos, alt, airborne, 0.25, obs)
        pairs, obst, closest = contact_pairs(pos, alt, airborne, 0.25, obs)
        i, j = np.nonzero(np.triu(want_pairs))
        np.testing.assert_array_equal(pairs.reshape(-1, 2), np.stack([i, j], axis=1))
        np.testing.assert_array_equal(obst, want_obst)
        assert closest == want_closest or (math.isinf(closest) and math.isinf(want_closest))
