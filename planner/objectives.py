"""Objectives obj1 and obj2 of a candidate weight vector, paper eqs 11-13 (MODEL.md).

For candidate W^i, v*_i is integrated over ts with the UAV dynamics (snapping included) to
the predicted next state (P'_i, V'_i); neighbours are predicted at constant velocity,
P'_j = P_j + ts V_j, V'_j = V_j. Then

* obj1 (eq 12) = -(V'_i . efv_i) / (2 |efv_i|) while tracking or avoiding (efv_i != V^e or
  S_o not empty), else sum_k |efv_ik - V'_ik|;   m/s
* obj2 (eq 13) = sum over j != i with |P'_i - P'_j| <= D_c of
  | D_d - |P'_i - P'_j| | + sum_k |V'_ik - V'_jk|.   m + m/s
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import FlockConfig
from .control import interaction_terms, repulsion_term, velocity_target_candidates
from .dynamics import snap, velocity_of
from .kernels import integrate_candidates, objectives_fast

__all__ = ["Snapshot", "predict", "objectives", "objectives_numpy", "tracking_flags",
           "candidate_objectives", "score_next"]


@dataclass(frozen=True)
class Snapshot:
    """The flock at one tick, with its desired yaw: what every planner plans from.

    positions (N, 2) m, velocities (N, 2) m/s, speed (N,) m/s, yaw (N,) rad,
    delta (N,) rad (eq 8), efv (N, 2) m/s (eq 7), tracking (N,) bool (obj1's first case).
    """

    positions: np.ndarray
    velocities: np.ndarray
    speed: np.ndarray
    yaw: np.ndarray
    delta: np.ndarray
    efv: np.ndarray
    tracking: np.ndarray

    @property
    def n(self) -> int:
        """Number of UAVs."""
        return int(self.positions.shape[0])


def tracking_flags(efv: np.ndarray, avoiding: bool, cfg: FlockConfig) -> np.ndarray:
    """(N,) bool: efv_i != V^e (beyond 1e-9 m/s) or an obstacle is being avoided."""
    off = np.abs(np.asarray(efv) - np.asarray(cfg.v_e)).max(axis=-1) > 1e-9
    return off | bool(avoiding)


def predict(snap_: Snapshot, v_target: np.ndarray, cfg: FlockConfig, snapping: bool = True
            ) -> tuple[np.ndarray, np.ndarray]:
    """Predicted next state of UAV i for each candidate target ``v_target`` (N, C, 2).

    Returns P' (N, C, 2) m and V' (N, C, 2) m/s; ``snapping`` False leaves out eq 2's snap.
    """
    p, v, a = integrate_candidates(snap_.positions, snap_.speed, snap_.yaw, v_target, cfg)
    if snapping:
        v, a = snap(v, a, snap_.delta[:, None], cfg)
    return p, velocity_of(v, a)


def objectives(snap_: Snapshot, v_target: np.ndarray, cfg: FlockConfig, snapping: bool = True
               ) -> tuple[np.ndarray, np.ndarray]:
    """(obj1, obj2), each (N, C), for candidate targets ``v_target`` (N, C, 2).

    ``snapping`` False scores the unsnapped predicted state (``MopsoConfig.snap_prediction``).
    Uses the compiled kernel when numba is present, else :func:`objectives_numpy`."""
    fused = objectives_fast(snap_, v_target, cfg, snapping)
    if fused is None:
        return objectives_numpy(snap_, v_target, cfg, snapping)
    return fused[..., 0], fused[..., 1]


def objectives_numpy(snap_: Snapshot, v_target: np.ndarray, cfg: FlockConfig,
                     snapping: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """:func:`objectives` in plain numpy broadcasting (the compiled kernel's oracle)."""
    p_next, v_next = predict(snap_, v_target, cfg, snapping)
    return score_next(snap_, np.arange(snap_.n), p_next, v_next, cfg)


def score_next(snap_: Snapshot, rows: np.ndarray, p_next: np.ndarray, v_next: np.ndarray,
               cfg: FlockConfig) -> tuple[np.ndarray, np.ndarray]:
    """(obj1, obj2), each (M, C), of UAVs ``rows`` (M,) of ``snap_`` at their predicted next
    states P' ``p_next`` and V' ``v_next`` (M, C, 2), every other UAV of ``snap_`` predicted
    at constant velocity."""
    efv = snap_.efv[rows][:, None, :]
    efv_norm = np.linalg.norm(snap_.efv[rows], axis=-1)[:, None]
    track = -(v_next * efv).sum(-1) / (2.0 * efv_norm)
    hold = np.abs(efv - v_next).sum(-1)
    obj1 = np.where(snap_.tracking[rows][:, None], track, hold)

    others_p = snap_.positions + cfg.ts * snap_.velocities  # (N, 2), constant velocity
    diff = p_next[:, :, None, :] - others_p[None, None, :, :]  # (M, C, N, 2)
    dist = np.hypot(diff[..., 0], diff[..., 1])
    near = dist <= cfg.d_c
    near[np.arange(len(rows)), :, rows] = False  # not itself
    vel_gap = np.abs(v_next[:, :, None, :] - snap_.velocities[None, None, :, :]).sum(-1)
    obj2 = np.where(near, np.abs(cfg.d_d - dist) + vel_gap, 0.0).sum(-1)
    return obj1, obj2


def candidate_objectives(snapshot: Snapshot, cfg: FlockConfig, snapping: bool = True):
    """A function scoring candidate weights (N, C, N) -> objectives (N, C, 2) on ``snapshot``
    (the pairwise terms are computed once here, not per candidate; ``snapping`` as in
    :func:`planner.objectives.objectives`)."""
    inter = interaction_terms(snapshot.positions, snapshot.velocities, cfg)
    coll = repulsion_term(snapshot.positions, cfg)

    def evaluate(candidates: np.ndarray) -> np.ndarray:
        vt = velocity_target_candidates(inter, coll, snapshot.efv, candidates, cfg)
        o1, o2 = objectives(snapshot, vt, cfg, snapping)
        return np.stack([o1, o2], axis=-1)

    return evaluate
