"""Control law and velocity target v*, paper eqs 3-7 as MODEL.md reads them.

For UAV i with weight vector W^i (length N; W^i_i the self weight):

* u_f  = C_f  sum_j W^i_j (P_j - P_i) ln(d_ij / D_d)                       (eq 4)
* u_av = C_av sum_j W^i_j (V_j - V_i)                                     (eq 5)
* u_c  = C_c  sum_{d_ij <= D_II} (1/d_ij - 1/D_II)^2 (P_i - P_j) / d_ij    (eq 6, no weight)
* u_vf = C_vf W^i_i efv_i                                                 (eq 7)
* u_s  = c_s  sum_{d_ij < d_s} (d_s - d_ij) (P_i - P_j) / d_ij    (separation, beyond
  the paper; c_s = 0 gives MODEL.md's literal law)
* v*_i = u_f + u_av + u_c + u_s + u_vf, and u_i = v*_i - V_i              (eq 3)

where j runs over the neighbours of i (j != i, d_ij <= D_c). v* is linear in W, so the
pairwise part is computed once per snapshot as the interaction tensor A (N, N, 2) with
v*_i = sum_j W^i_j A_ij + (u_c + u_s)_i + C_vf W^i_i efv_i; MOPSO evaluates thousands of candidate
weight vectors against one A. Positions in m, velocities in m/s.
"""

from __future__ import annotations

import numpy as np

from .config import FlockConfig

__all__ = ["pairwise", "interaction_terms", "collision_term", "separation_term",
           "repulsion_term", "velocity_target",
           "velocity_target_candidates", "neighbour_mask"]

_EPS = 1e-9  # m; pairs closer than this have no defined direction and contribute nothing


def pairwise(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offsets ``P_j - P_i`` (N, N, 2) and distances d_ij (N, N), in m."""
    positions = np.asarray(positions, dtype=float)
    offsets = positions[None, :, :] - positions[:, None, :]
    return offsets, np.hypot(offsets[..., 0], offsets[..., 1])


def neighbour_mask(distances: np.ndarray, cfg: FlockConfig) -> np.ndarray:
    """Boolean (N, N): j is a neighbour of i (j != i, d_ij <= D_c)."""
    mask = distances <= cfg.d_c
    np.fill_diagonal(mask, False)
    return mask


def interaction_terms(positions: np.ndarray, velocities: np.ndarray,
                      cfg: FlockConfig) -> np.ndarray:
    """A (N, N, 2), m/s: the weighted part of v*, ``A_ij = C_f (P_j - P_i) ln(d_ij/D_d) +
    C_av (V_j - V_i)`` for neighbours j of i and 0 elsewhere (eqs 4-5 without W)."""
    offsets, dist = pairwise(positions)
    velocities = np.asarray(velocities, dtype=float)
    mask = neighbour_mask(dist, cfg) & (dist > _EPS)
    log_ratio = np.log(np.where(mask, dist, cfg.d_d) / cfg.d_d)
    terms = cfg.c_f * offsets * log_ratio[..., None]
    terms += cfg.c_av * (velocities[None, :, :] - velocities[:, None, :])
    return np.where(mask[..., None], terms, 0.0)


def collision_term(positions: np.ndarray, cfg: FlockConfig) -> np.ndarray:
    """u_c (N, 2), m/s: eq 6, repulsion from every j closer than D_II (no weight)."""
    offsets, dist = pairwise(positions)
    close = (dist <= cfg.d_ii) & (dist > _EPS)
    np.fill_diagonal(close, False)
    safe = np.where(close, dist, 1.0)
    gain = np.where(close, cfg.c_c * (1.0 / safe - 1.0 / cfg.d_ii) ** 2 / safe, 0.0)
    return -(gain[..., None] * offsets).sum(axis=1)  # offsets are P_j - P_i


def separation_term(positions: np.ndarray, cfg: FlockConfig) -> np.ndarray:
    """u_s (N, 2), m/s: c_s sum_{j: d_ij < d_s} (d_s - d_ij) (P_i - P_j) / d_ij, a linear
    push apart of pairs closer than d_s (beyond the paper; 0 when c_s = 0). Eq 6 acts
    only inside D_II: on a 0.5 s sample it fires after a pair has come closer than D_II
    (see docs/model.md, "Separation")."""
    if cfg.c_s == 0.0 or cfg.d_s == 0.0:
        return np.zeros_like(np.asarray(positions, dtype=float))
    offsets, dist = pairwise(positions)
    close = (dist < cfg.d_s) & (dist > _EPS)
    np.fill_diagonal(close, False)
    safe = np.where(close, dist, 1.0)
    gain = np.where(close, cfg.c_s * (cfg.d_s - safe) / safe, 0.0)
    return -(gain[..., None] * offsets).sum(axis=1)  # offsets are P_j - P_i


def repulsion_term(positions: np.ndarray, cfg: FlockConfig) -> np.ndarray:
    """u_c + u_s (N, 2), m/s: the weight-independent part of v* (eq 6 plus separation)."""
    return collision_term(positions, cfg) + separation_term(positions, cfg)


def velocity_target(positions: np.ndarray, velocities: np.ndarray, efv: np.ndarray,
                    weights: np.ndarray, cfg: FlockConfig) -> np.ndarray:
    """v* (N, 2), m/s, for weights (N, N) with row i = W^i (eqs 3-7)."""
    weights = np.asarray(weights, dtype=float)
    a = interaction_terms(positions, velocities, cfg)
    v = np.einsum("ij,ijk->ik", weights, a)
    return v + repulsion_term(positions, cfg) + cfg.c_vf * np.diagonal(weights)[:, None] * efv


def velocity_target_candidates(interaction: np.ndarray, collision: np.ndarray, efv: np.ndarray,
                               candidates: np.ndarray, cfg: FlockConfig) -> np.ndarray:
    """v* for candidate weight vectors: ``candidates`` (N, C, N), C per UAV -> (N, C, 2).

    ``interaction`` from :func:`interaction_terms`, ``collision`` from
    :func:`collision_term`, ``efv`` (N, 2).
    """
    n = candidates.shape[0]
    v = np.einsum("icj,ijk->ick", candidates, interaction)
    self_w = candidates[np.arange(n), :, np.arange(n)]  # (N, C)
    return v + collision[:, None, :] + cfg.c_vf * self_w[..., None] * efv[:, None, :]
