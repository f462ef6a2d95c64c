"""Straightforward per-UAV versions of the batched kernels: the test oracles.

Loops over UAVs, neighbours and particles, written to read like the paper. They draw their
random numbers exactly as :func:`planner.mopso.optimise` does (whole arrays per
generation, in the same order), so for the same seed both give the same weights.
Slow by design; use them on small flocks in tests.
"""

from __future__ import annotations

import math

import numpy as np

from .config import FlockConfig, MopsoConfig
from .dynamics import integrate, snap, velocity_of
from .mopso import weight_bounds
from .objectives import Snapshot

__all__ = ["velocity_target_one", "objectives_one", "pareto_front", "optimise_reference"]


def velocity_target_one(i: int, w: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
                        efv: np.ndarray, cfg: FlockConfig) -> np.ndarray:
    """v*_i (2,) for UAV i with weight vector ``w`` (N,), eqs 3-7 (and the separation
    term) term by term."""
    u_f = np.zeros(2)
    u_av = np.zeros(2)
    u_c = np.zeros(2)
    for j in range(len(positions)):
        if j == i:
            continue
        d = math.dist(positions[i], positions[j])
        if d <= cfg.d_c and d > 1e-9:
            u_f += cfg.c_f * w[j] * (positions[j] - positions[i]) * math.log(d / cfg.d_d)
            u_av += cfg.c_av * w[j] * (velocities[j] - velocities[i])
        if d <= cfg.d_ii and d > 1e-9:
            u_c += cfg.c_c * (1 / d - 1 / cfg.d_ii) ** 2 * (positions[i] - positions[j]) / d
        if d < cfg.d_s and d > 1e-9:
            u_c += cfg.c_s * (cfg.d_s - d) * (positions[i] - positions[j]) / d
    u_vf = cfg.c_vf * w[i] * efv[i]
    return u_f + u_av + u_c + u_vf


def objectives_one(i: int, w: np.ndarray, s: Snapshot, cfg: FlockConfig) -> tuple[float, float]:
    """(obj1, obj2) of UAV i for weights ``w`` (N,), eqs 12-13."""
    vt = velocity_target_one(i, w, s.positions, s.velocities, s.efv, cfg)
    p, v, a = integrate(s.positions[i], s.speed[i], s.yaw[i], vt, cfg)
    v, a = snap(v, a, s.delta[i], cfg)
    vel = velocity_of(v, a)
    efv = s.efv[i]
    if s.tracking[i]:
        obj1 = -float(vel @ efv) / (2 * float(np.linalg.norm(efv)))
    else:
        obj1 = float(np.abs(efv - vel).sum())
    obj2 = 0.0
    for j in range(s.n):
        if j == i:
            continue
        pj = s.positions[j] + cfg.ts * s.velocities[j]
        d = math.dist(p, pj)
        if d <= cfg.d_c:
            obj2 += abs(cfg.d_d - d) + float(np.abs(vel - s.velocities[j]).sum())
    return obj1, obj2


def _dominates(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return a[0] <= b[0] and a[1] <= b[1] and (a[0] < b[0] or a[1] < b[1])


def pareto_front(members: list[tuple[np.ndarray, tuple[float, float]]]
                 ) -> list[tuple[np.ndarray, tuple[float, float]]]:
    """Members (position, objectives) that no other member dominates, in their order."""
    return [m for m in members if not any(_dominates(o[1], m[1]) for o in members)]


def optimise_reference(s: Snapshot, cfg: FlockConfig, mcfg: MopsoConfig,
                       rng: np.random.Generator) -> np.ndarray:
    """MOPSO UAV by UAV, particle by particle; returns W (N, N)."""
    n, npart = s.n, mcfg.particles
    lo, hi = weight_bounds(n, mcfg)
    shape = (n, npart, n)
    init = lo[:, None, :] + (hi - lo)[:, None, :] * rng.random(shape)
    draws = []
    for _ in range(mcfg.generations - 1):
        r1, r2 = rng.random(shape), rng.random(shape)
        picks = rng.random((n, npart))
        fresh = lo[:, None, :] + (hi - lo)[:, None, :] * rng.random(shape)
        draws.append((r1, r2, picks, fresh))
    weights = np.zeros((n, n))
    for i in range(n):
        pos = [init[i, p].copy() for p in range(npart)]
        vel = [np.zeros(n) for _ in range(npart)]
        obj = [objectives_one(i, x, s, cfg) for x in pos]
        pbest, pbest_obj = list(pos), list(obj)
        rep = pareto_front(list(zip(pos, obj, strict=True)))
        for r1, r2, picks, fresh in draws:
            for p in range(npart):
                g = rep[min(int(picks[i, p] * len(rep)), len(rep) - 1)][0]
                vel[p] = (mcfg.inertia * vel[p] + r1[i, p] * (pbest[p] - pos[p])
                          + r2[i, p] * (g - pos[p]))
                pos[p] = pos[p] + vel[p]
                if np.any(pos[p] < lo[i]) or np.any(pos[p] > hi[i]):
                    pos[p], vel[p] = fresh[i, p].copy(), np.zeros(n)
                obj[p] = objectives_one(i, pos[p], s, cfg)
                if _dominates(obj[p], pbest_obj[p]):
                    pbest[p], pbest_obj[p] = pos[p], obj[p]
            rep = pareto_front(rep + list(zip(pos, obj, strict=True)))
        weights[i] = min(rep, key=lambda m: m[1][1])[0]
    return weights
