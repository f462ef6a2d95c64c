"""The self weight of a UAV with no neighbour within D_c, solved exactly (docs/network.md).

A UAV i with no other UAV within D_c has no u_f or u_av term (eqs 4-5 sum over neighbours)
and no u_c or separation term (they act inside D_II and d_s < D_c), so its velocity target is
``v*_i = C_vf W^i_i efv_i`` (eq 7): its weight row matters only through the self weight, and
MOPSO's problem for it (eqs 11-13) is one-dimensional. It is solved here on a grid of
self weights with MOPSO's own rule: the candidates not dominated in (obj1, obj2), and of
those the one with the smallest obj2 (section 4.1); a tie goes to the smaller obj1, then the
smaller weight. obj2 still counts a UAV that comes within D_c at the predicted next state.

In straight tracking (efv_i = V^e, no obstacle) obj1 = sum_k |efv_ik - V'_ik| is smallest
where the next velocity is efv_i: for a UAV already flying efv_i the answer is W^i_i = 1.
While turning or avoiding, obj1 = -(V'_i . efv_i) / (2 |efv_i|) rewards speed along efv_i and
the answer is the upper bound, as MOPSO gives.

The network never saw such a UAV in training (the train scenario's five UAVs start within D_c
of each other and stay close), and extrapolates: a leading UAV whose neighbours had fallen
20-37 m behind was given W^i_i = 1.098 and flew 11 m/s, away from the flock, for the rest of
the mission. Shapes: positions (N, 2) m, velocities (N, 2) m/s.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .config import FlockConfig
from .objectives import Snapshot, predict, score_next
from .pareto import nondominated

__all__ = ["GRID", "isolated_rows", "isolated_self_weights"]

SMALL = 96
"""Up to this many UAVs :func:`isolated_rows` compares all pairs; above, a k-d tree."""

GRID = 201
"""Self weights tried between the bounds (a step of 0.0005 for the paper's [1, 1.1])."""


def isolated_rows(positions: np.ndarray, cfg: FlockConfig) -> np.ndarray:
    """``(M,)`` int: the UAVs with no other UAV within ``cfg.d_c`` (the law's neighbour
    rule, ``d_ij <= D_c``): all pairs up to ``SMALL`` UAVs, a k-d tree above."""
    p = np.asarray(positions, dtype=np.float64)
    n = p.shape[0]
    finite = np.isfinite(p).all(axis=1)
    if n < 2:
        return np.flatnonzero(finite)
    q = np.where(finite[:, None], p, 0.0)
    if n <= SMALL:  # all pairs: cheaper than building a tree
        dx = q[:, 0, None] - q[None, :, 0]
        dy = q[:, 1, None] - q[None, :, 1]
        near = dx * dx + dy * dy <= cfg.d_c * cfg.d_c
        np.fill_diagonal(near, False)
        return np.flatnonzero(finite & ~near.any(axis=1))
    # the nearest other UAV (k = 2: the first hit is the UAV itself); inf when it is
    # farther than D_c (nextafter: the bound is strict, the law's rule is d_ij <= D_c)
    bound = float(np.nextafter(cfg.d_c, np.inf))
    dist, _ = cKDTree(q).query(q, k=2, distance_upper_bound=bound)
    return np.flatnonzero(finite & np.isinf(dist[:, 1]))


def isolated_self_weights(snapshot: Snapshot, rows: np.ndarray, cfg: FlockConfig,
                          bounds: tuple[float, float], snapping: bool = False,
                          grid: int = GRID) -> np.ndarray:
    """``(M,)`` self weights of the isolated UAVs ``rows`` by MOPSO's rule on a grid of
    ``grid`` weights in ``bounds``; ``snapping`` as ``MopsoConfig.snap_prediction`` (the
    default network's labels score the unsnapped state)."""
    rows = np.asarray(rows, dtype=np.intp)
    if rows.size == 0:
        return np.zeros(0)
    w = np.linspace(bounds[0], bounds[1], grid)  # (C,)
    sub = Snapshot(snapshot.positions[rows], snapshot.velocities[rows], snapshot.speed[rows],
                   snapshot.yaw[rows], snapshot.delta[rows], snapshot.efv[rows],
                   snapshot.tracking[rows])
    v_target = cfg.c_vf * w[None, :, None] * sub.efv[:, None, :]  # (M, C, 2)
    p_next, v_next = predict(sub, v_target, cfg, snapping)
    obj1, obj2 = score_next(snapshot, rows, p_next, v_next, cfg)  # (M, C) each
    return w[_mopso_choice(obj1, obj2)]


def _mopso_choice(obj1: np.ndarray, obj2: np.ndarray) -> np.ndarray:
    """(M,) per row of ``obj1``, ``obj2`` (M, C): the index of the non-dominated candidate
    with the smallest obj2 (then obj1, then the first)."""
    front = nondominated(np.stack([obj1, obj2], axis=-1), np.ones(obj1.shape, dtype=bool))
    o1, o2 = np.where(front, obj1, np.inf), np.where(front, obj2, np.inf)
    index = np.broadcast_to(np.arange(obj1.shape[1]), obj1.shape)
    return np.lexsort((index, o1, o2), axis=-1)[:, 0]
