"""The simulator's truth of who touches whom, every physics step, in one compiled loop.

:func:`sim.physics.contacts` builds (N, N) offset and distance arrays every physics step
(50 Hz): at 250 vehicles an eighth of the simulator's CPU, quadratic in N with numpy's
temporaries. :func:`contact_pairs` returns the same facts - the airborne pairs
closer than two body radii (3-D), the closest airborne pair's distance, the airborne
vehicles overlapping an obstacle - from one pass over the pairs without temporaries
(numba; every pair is still visited, so the closest pair is exact at any spacing), and
the touching pairs as an index list instead of a matrix. :func:`sim.physics.contacts`
stays as its oracle (``tests/test_sim_contacts.py``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["contact_pairs", "warm_up", "ContactWatch"]


def _pairs_py(pos, alt, airborne, limit2):  # pragma: no cover - compiled below
    n = pos.shape[0]
    best = math.inf
    count = 0
    cap = 64
    out = np.empty((cap, 2), dtype=np.int64)
    for i in range(n):
        if not airborne[i]:
            continue
        xi, yi, zi = pos[i, 0], pos[i, 1], alt[i]
        for j in range(i + 1, n):
            if not airborne[j]:
                continue
            dx = xi - pos[j, 0]
            dy = yi - pos[j, 1]
            dz = zi - alt[j]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best:
                best = d2
            if d2 < limit2:
                if count == cap:
                    grown = np.empty((2 * cap, 2), dtype=np.int64)
                    grown[:cap] = out
                    out = grown
                    cap *= 2
                out[count, 0] = i
                out[count, 1] = j
                count += 1
    return out[:count], best


try:  # pragma: no cover - whichever the machine has
    import numba

    _pairs = numba.njit(cache=True)(_pairs_py)
except ImportError:  # pragma: no cover
    _pairs = _pairs_py


def contact_pairs(pos: np.ndarray, alt: np.ndarray, airborne: np.ndarray, radius: float,
                  obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """What :func:`sim.physics.contacts` gives, the pairs as a list: (pairs (P, 2) int,
    i < j ascending, the airborne pairs closer than 2 ``radius`` in 3-D; obstacle (N, M)
    bool; the smallest 3-D distance between two airborne vehicles, m, inf with fewer
    than two)."""
    p = np.ascontiguousarray(pos, dtype=float).reshape(-1, 2)
    z = np.ascontiguousarray(alt, dtype=float).reshape(-1)
    air = np.ascontiguousarray(airborne, dtype=np.bool_).reshape(-1)
    pairs, best = _pairs(p, z, air, (2.0 * radius) ** 2)
    closest = float(np.sqrt(best)) if math.isfinite(best) else math.inf
    if len(obstacles):
        o = np.asarray(obstacles, dtype=float)
        od = np.hypot(p[:, None, 0] - o[None, :, 0], p[:, None, 1] - o[None, :, 1])
        obst = air[:, None] & (od < o[None, :, 2] + radius)
    else:
        obst = np.zeros((len(p), 0), dtype=bool)
    return pairs, obst, closest


def warm_up() -> None:
    """Build (or load from numba's cache) the compiled pass now, at the simulator's start,
    not at the first step with two vehicles airborne (seconds on a busy machine: long
    enough for the ground station to lose every vehicle)."""
    contact_pairs(np.zeros((2, 2)), np.ones(2), np.ones(2, dtype=bool), 0.25, np.zeros((0, 3)))


class ContactWatch:
    """Who touches whom from one physics step to the next: each contact is news once, at
    the step it starts (``obstacles`` (M, 3) north m, east m, radius m; ``radius`` m, a
    vehicle's body)."""

    def __init__(self, n: int, obstacles: np.ndarray, radius: float) -> None:
        self.obstacles = obstacles
        self.radius = radius
        self.touching: set[tuple[int, int]] = set()
        """Slot pairs (i < j) touching at the last step (:func:`contact_pairs`)."""
        self.touching_obst = np.zeros((n, len(obstacles)), dtype=bool)
        """(N, M) the vehicles overlapping each obstacle at the last step."""

    def update(self, pos: np.ndarray, alt: np.ndarray, airborne: np.ndarray
               ) -> tuple[list[tuple[int, int]], list[tuple[Any, Any]], float]:
        """This step's news from ``pos`` (N, 2) m, ``alt`` (N,) m, ``airborne`` (N,) bool:
        (the vehicle pairs that started touching, in order; the (vehicle, obstacle)
        pairs that did; the smallest 3-D distance between two airborne vehicles, m, inf
        with fewer than two)."""
        if not airborne.any():
            self.touching = set()
            self.touching_obst[:] = False
            return [], [], math.inf
        pairs, obst, closest = contact_pairs(pos, alt, airborne, self.radius, self.obstacles)
        touching = set(map(tuple, pairs.tolist())) if len(pairs) else set()
        started = sorted(touching - self.touching)
        self.touching = touching
        started_obst: list[tuple[Any, Any]] = []
        if obst.size:
            started_obst = list(zip(*np.nonzero(obst & ~self.touching_obst), strict=True))
            self.touching_obst = obst
        return started, started_obst, closest
