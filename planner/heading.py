"""Desired flocking yaw with the obstacle model, paper eqs 8-10 as MODEL.md reads them.

* core = mean of positions (eq 9), m.
* delta_i = atan2(core + C_delta (cos dcore, sin dcore) - P_i) (eq 8); C_delta = inf gives
  delta_i = dcore for every UAV.
* Obstacle avoidance (eq 10): obstacles are circles (north, east, radius) in m. An obstacle
  is in S_o when it lies ahead of the core along V^e by more than 0 and at most the
  perception range, with lateral offset below R_o + D_l + R_formation. The current obstacle
  is the closest of S_o to the core and stays current until the core has passed its centre
  along V^e. A is the one of Q +- (R_o + D_l + R_formation) m (m the unit normal of V^e)
  closer to the core; dcore = atan2(A - core); with no current obstacle dcore = atan2(V^e).
* efv_i = V^e_xy (cos delta_i, sin delta_i) (eq 7).
"""

from __future__ import annotations

import math

import numpy as np

from .config import FlockConfig

__all__ = ["flock_core", "desired_yaw", "desired_velocity", "formation_radius", "in_view",
           "avoidance_heading"]


def flock_core(positions: np.ndarray) -> np.ndarray:
    """Eq 9: the core (2,), m, mean of positions (N, 2)."""
    return np.asarray(positions, dtype=float).mean(axis=0)


def desired_yaw(positions: np.ndarray, dcore: float, c_delta: float) -> np.ndarray:
    """Eq 8: delta (N,), rad, for the core heading ``dcore`` (rad) and C_delta (m or inf)."""
    positions = np.asarray(positions, dtype=float)
    if math.isinf(c_delta):
        return np.full(positions.shape[0], math.atan2(math.sin(dcore), math.cos(dcore)))
    aim = flock_core(positions) + c_delta * np.array([math.cos(dcore), math.sin(dcore)])
    d = aim[None, :] - positions
    return np.arctan2(d[:, 1], d[:, 0])


def desired_velocity(delta: np.ndarray, cfg: FlockConfig) -> np.ndarray:
    """efv (N, 2), m/s: V^e_xy (cos delta_i, sin delta_i) (eq 7)."""
    return cfg.v_e_xy * np.stack([np.cos(delta), np.sin(delta)], axis=-1)


def _axes(cfg: FlockConfig) -> tuple[np.ndarray, np.ndarray]:
    e = np.asarray(cfg.v_e, dtype=float) / cfg.v_e_xy
    return e, np.array([-e[1], e[0]])


def formation_radius(positions: np.ndarray, cfg: FlockConfig) -> float:
    """R_formation, m: the largest |(P_i - core) . m|, half-width across V^e."""
    positions = np.asarray(positions, dtype=float)
    _, m = _axes(cfg)
    return float(np.max(np.abs((positions - flock_core(positions)) @ m)))


def in_view(positions: np.ndarray, obstacles: np.ndarray, cfg: FlockConfig) -> np.ndarray:
    """Boolean (M,): obstacle k (rows of ``obstacles`` (M, 3)) belongs to S_o."""
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    core = flock_core(positions)
    e, m = _axes(cfg)
    rel = obstacles[:, :2] - core
    ahead, lateral = rel @ e, rel @ m
    envelope = obstacles[:, 2] + cfg.d_l + formation_radius(positions, cfg)
    return (ahead > 0) & (ahead <= cfg.perception) & (np.abs(lateral) < envelope)


def avoidance_heading(positions: np.ndarray, obstacles: np.ndarray, current: int,
                      cfg: FlockConfig) -> tuple[float, int]:
    """Eq 10: (dcore rad, index of the current obstacle or -1).

    ``current`` is the obstacle that was current at the previous tick (-1 for none); it is
    kept while the core has not passed its centre along V^e.
    """
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    core = flock_core(positions)
    e, m = _axes(cfg)
    if not 0 <= current < len(obstacles) or (obstacles[current, :2] - core) @ e <= 0:
        current = -1
        view = np.flatnonzero(in_view(positions, obstacles, cfg))
        if view.size:
            gaps = np.hypot(*(obstacles[view, :2] - core).T)
            current = int(view[np.argmin(gaps)])
    if current < 0:
        return cfg.v_e_yaw, -1
    q, r = obstacles[current, :2], obstacles[current, 2]
    reach = r + cfg.d_l + formation_radius(positions, cfg)
    sides = np.stack([q + reach * m, q - reach * m])
    a = sides[np.argmin(np.hypot(*(sides - core).T))]
    return math.atan2(a[1] - core[1], a[0] - core[0]), current
