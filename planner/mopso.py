"""MOPSO over influence weights (paper section 4.1), batched across UAVs and particles.

Every UAV i has its own swarm of ``N_P`` particles, each a candidate weight vector W^i
(length N, W^i_i in the self bounds, the rest in the neighbour bounds). All swarms run as
one computation: positions ``L`` (N, N_P, N), velocities ``S`` (N, N_P, N), objectives
(N, N_P, 2). Per generation:

* S <- a S + r1 (pbest - L) + r2 (gbest - L), r1, r2 ~ U[0, 1] per component, gbest drawn
  uniformly per particle from its UAV's repository REP (eq 14); L <- L + S (eq 15);
* a particle with any component out of bounds is re-initialised: L uniform in the bounds,
  S = 0 (velocities start at 0, as in Coello Coello's MOPSO);
* pbest is replaced when the new position dominates it;
* REP <- non-dominated members of REP and the new positions (Pareto front of all seen).

``generations`` counts evaluated generations, the initial one included (the paper's steps
1-11 with g = 1..M_G). The answer for UAV i is the member of REP with the smallest obj2
(first one on ties). The random draws of a generation are made in a fixed order (r1, r2,
the gbest picks, fresh positions), whole arrays at a time, so the result depends only on
the generator's seed; :mod:`planner.reference` is the per-UAV loop with the same draws.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .config import MopsoConfig
from .pareto import compact, dominates, nondominated

if TYPE_CHECKING:
    from .config import FlockConfig
    from .objectives import Snapshot

__all__ = ["MopsoResult", "weight_bounds", "optimise", "optimise_flock"]

Evaluate = Callable[[np.ndarray], np.ndarray]
"""Maps candidates (N, C, N) to objectives (N, C, 2)."""


@dataclass(frozen=True)
class MopsoResult:
    """Outcome of one MOPSO run for all UAVs.

    weights (N, N): row i the chosen W^i; objectives (N, 2) of those rows;
    repository (N, R, N), repository_objectives (N, R, 2), repository_mask (N, R).
    """

    weights: np.ndarray
    objectives: np.ndarray
    repository: np.ndarray
    repository_objectives: np.ndarray
    repository_mask: np.ndarray


def weight_bounds(n: int, cfg: MopsoConfig) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi), each (N, N): self bounds on the diagonal, neighbour bounds elsewhere."""
    lo = np.full((n, n), cfg.other_weight[0])
    hi = np.full((n, n), cfg.other_weight[1])
    np.fill_diagonal(lo, cfg.self_weight[0])
    np.fill_diagonal(hi, cfg.self_weight[1])
    return lo, hi


def optimise(n: int, evaluate: Evaluate, cfg: MopsoConfig,
             rng: np.random.Generator) -> MopsoResult:
    """Run MOPSO for ``n`` UAVs; ``evaluate`` scores candidates (N, C, N) -> (N, C, 2).

    Every evaluated position is kept in a history (N, M_G * N_P, N); the repository holds
    indices into it, so a generation moves only objectives and indices, not positions.
    """
    lo, hi = weight_bounds(n, cfg)
    npart = cfg.particles
    lo3, hi3, span3 = lo[:, None, :], hi[:, None, :], (hi - lo)[:, None, :]
    shape = (n, npart, n)
    rows = np.arange(n)[:, None]
    history = np.empty((n, cfg.generations * npart, n))
    pos = lo3 + span3 * rng.random(shape)
    vel = np.zeros(shape)
    history[:, :npart] = pos
    obj = evaluate(pos)
    pbest, pbest_obj = pos, obj
    fresh_idx = np.broadcast_to(np.arange(npart), (n, npart))
    rep_mask, rep_idx, rep_obj = compact(nondominated(obj, np.ones((n, npart), bool)),
                                         fresh_idx, obj)
    for g in range(1, cfg.generations):
        r1 = rng.random(shape)
        r2 = rng.random(shape)
        picks = rng.random((n, npart))
        fresh = lo3 + span3 * rng.random(shape)
        count = rep_mask.sum(axis=1)[:, None]
        chosen = np.minimum((picks * count).astype(np.intp), count - 1)
        gbest = history[rows, rep_idx[rows, chosen]]
        vel = cfg.inertia * vel + r1 * (pbest - pos) + r2 * (gbest - pos)
        pos = pos + vel
        out = ((pos < lo3) | (pos > hi3)).any(axis=-1, keepdims=True)
        pos = np.where(out, fresh, pos)
        vel = np.where(out, 0.0, vel)
        history[:, g * npart:(g + 1) * npart] = pos
        obj = evaluate(pos)
        better = dominates(obj, pbest_obj)[..., None]
        pbest = np.where(better, pos, pbest)
        pbest_obj = np.where(better, obj, pbest_obj)
        all_mask = np.concatenate([rep_mask, np.ones((n, npart), bool)], axis=1)
        all_idx = np.concatenate([rep_idx, fresh_idx + g * npart], axis=1)
        all_obj = np.concatenate([rep_obj, obj], axis=1)
        rep_mask, rep_idx, rep_obj = compact(nondominated(all_obj, all_mask), all_idx, all_obj)
    best = np.argmin(np.where(rep_mask, rep_obj[..., 1], np.inf), axis=1)
    repository = history[rows, rep_idx]
    return MopsoResult(weights=repository[np.arange(n), best],
                       objectives=rep_obj[np.arange(n), best], repository=repository,
                       repository_objectives=rep_obj, repository_mask=rep_mask)


def optimise_flock(snapshot: Snapshot, flock: FlockConfig, cfg: MopsoConfig,
                   rng: np.random.Generator) -> MopsoResult:
    """:func:`optimise` for the flocking objectives of ``snapshot``, each generation in
    compiled code (:mod:`planner.swarm_kernels`); the same draws and the same result as
    ``optimise(n, candidate_objectives(snapshot, flock, cfg.snap_prediction), cfg, rng)``,
    its oracle."""
    from . import swarm_kernels as sk
    from .control import interaction_terms, repulsion_term

    n, npart = snapshot.n, cfg.particles
    if not sk.HAVE_NUMBA:  # pragma: no cover
        from .objectives import candidate_objectives

        return optimise(n, candidate_objectives(snapshot, flock, cfg.snap_prediction), cfg, rng)
    f = flock
    v_tol, yaw_tol = (f.v_tol, f.yaw_tol) if cfg.snap_prediction else (0.0, 0.0)
    inter = interaction_terms(snapshot.positions, snapshot.velocities, f)
    coll = repulsion_term(snapshot.positions, f)
    others = snapshot.positions + f.ts * snapshot.velocities
    c = np.ascontiguousarray
    args = (c(inter), c(coll), c(snapshot.positions, dtype=float),
            c(snapshot.velocities, dtype=float), c(snapshot.speed, dtype=float),
            c(snapshot.yaw, dtype=float), c(snapshot.delta, dtype=float),
            c(snapshot.efv, dtype=float), c(snapshot.tracking, dtype=np.bool_), c(others),
            f.c_vf, f.ts / f.substeps, f.substeps, f.v_min, f.v_max, f.lateral_accel_max,
            f.v_e_xy, v_tol, yaw_tol, f.d_c, f.d_d)
    lo, hi = weight_bounds(n, cfg)
    lo3, span3 = lo[:, None, :], (hi - lo)[:, None, :]
    shape = (n, npart, n)
    total = cfg.generations * npart
    history = np.empty((n, total, n))
    pos = lo3 + span3 * rng.random(shape)
    vel = np.zeros(shape)
    history[:, :npart] = pos
    obj = sk.evaluate(pos, *args)
    pbest, pbest_obj = pos.copy(), obj.copy()
    rep_idx = np.zeros((n, total), np.intp)
    rep_obj = np.zeros((n, total, 2))
    rep_count = np.zeros(n, np.intp)
    keep = nondominated(obj, np.ones((n, npart), bool))
    for i in range(n):
        kept = np.flatnonzero(keep[i])
        rep_idx[i, :kept.size], rep_obj[i, :kept.size], rep_count[i] = kept, obj[i, kept], \
            kept.size
    for g in range(1, cfg.generations):
        r1 = rng.random(shape)
        r2 = rng.random(shape)
        picks = rng.random((n, npart))
        fresh = lo3 + span3 * rng.random(shape)
        sk.move(pos, vel, pbest, history, rep_idx, rep_count, r1, r2, picks, fresh, lo, hi,
                cfg.inertia, g * npart)
        obj = sk.evaluate(pos, *args)
        sk.update(pos, obj, pbest, pbest_obj, rep_idx, rep_obj, rep_count, g * npart)
    width = int(rep_count.max())
    mask = np.arange(width)[None, :] < rep_count[:, None]
    rows = np.arange(n)[:, None]
    rep_obj = rep_obj[:, :width]
    best = np.argmin(np.where(mask, rep_obj[..., 1], np.inf), axis=1)
    repository = history[rows, rep_idx[:, :width]]
    return MopsoResult(weights=repository[np.arange(n), best],
                       objectives=rep_obj[np.arange(n), best], repository=repository,
                       repository_objectives=rep_obj, repository_mask=mask)
