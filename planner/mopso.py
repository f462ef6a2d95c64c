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

import numpy as np

from .config import MopsoConfig
from .pareto import compact, dominates, nondominated

__all__ = ["MopsoResult", "weight_bounds", "optimise"]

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
    """Run MOPSO for ``n`` UAVs; ``evaluate`` scores candidates (N, C, N) -> (N, C, 2)."""
    lo, hi = weight_bounds(n, cfg)
    lo3, hi3, span3 = lo[:, None, :], hi[:, None, :], (hi - lo)[:, None, :]
    shape = (n, cfg.particles, n)
    pos = lo3 + span3 * rng.random(shape)
    vel = np.zeros(shape)
    obj = evaluate(pos)
    pbest, pbest_obj = pos, obj
    rep_mask, rep, rep_obj = compact(nondominated(obj, np.ones(obj.shape[:2], bool)), pos, obj)
    rows = np.arange(n)[:, None]
    for _ in range(cfg.generations - 1):
        r1 = rng.random(shape)
        r2 = rng.random(shape)
        picks = rng.random((n, cfg.particles))
        fresh = lo3 + span3 * rng.random(shape)
        count = rep_mask.sum(axis=1)
        gbest = rep[rows, np.minimum((picks * count[:, None]).astype(int), count[:, None] - 1)]
        vel = cfg.inertia * vel + r1 * (pbest - pos) + r2 * (gbest - pos)
        pos = pos + vel
        out = ((pos < lo3) | (pos > hi3)).any(axis=-1, keepdims=True)
        pos = np.where(out, fresh, pos)
        vel = np.where(out, 0.0, vel)
        obj = evaluate(pos)
        better = dominates(obj, pbest_obj)[..., None]
        pbest = np.where(better, pos, pbest)
        pbest_obj = np.where(better, obj, pbest_obj)
        all_mask = np.concatenate([rep_mask, np.ones(obj.shape[:2], bool)], axis=1)
        all_pos = np.concatenate([rep, pos], axis=1)
        all_obj = np.concatenate([rep_obj, obj], axis=1)
        rep_mask, rep, rep_obj = compact(nondominated(all_obj, all_mask), all_pos, all_obj)
    best = np.argmin(np.where(rep_mask, rep_obj[..., 1], np.inf), axis=1)
    return MopsoResult(weights=rep[np.arange(n), best], objectives=rep_obj[np.arange(n), best],
                       repository=rep, repository_objectives=rep_obj, repository_mask=rep_mask)
