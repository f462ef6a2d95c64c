"""The tick's control law over neighbour pairs: linear in N instead of quadratic.

:func:`planner.runner.plan_tick` computes v* (eqs 3-7 with the separation term) and the
chosen weights' objectives (eqs 11-13) from dense (N, N, 2) pairwise arrays, built five
times a tick: at 250 UAVs that is most of the bridge's tick (the tick latency
grew x3.5 from 100 to 200 vehicles), at 1000 about a second. Every term of the law is
zero beyond D_c (the neighbour radius; D_II and d_s are inside it), and obj2 counts
only neighbours within D_c of the predicted position, so only pairs closer than D_c
(for obj2: D_c plus how far the two can fly in one ts) contribute. :func:`plan_tick_sparse`
is :func:`planner.runner.plan_tick` computed over those pairs, found with a k-d tree
(:class:`scipy.spatial.cKDTree`) and summed in one compiled loop (numba): the same
result to rounding (the pairs' terms are the dense ones, summed in another order; the
dense version is this one's test oracle, ``tests/test_sparse_law.py``). Without numba, or
for a snapshot with a non-finite position or velocity (the bridge's guard then decides),
it is :func:`plan_tick` itself.
"""

from __future__ import annotations

import math

import numpy as np

from .config import FlockConfig
from .control import _EPS, velocity_target
from .kernels import HAVE_NUMBA
from .objectives import Snapshot, candidate_objectives, predict
from .runner import Tick, plan_tick, tick_snapshot

__all__ = ["neighbour_pairs", "nearest_k", "velocity_target_sparse", "objectives_sparse",
           "plan_tick_sparse", "warm_up"]


def neighbour_pairs(positions: np.ndarray, radius: float) -> np.ndarray:
    """(P, 2) int: every unordered pair (i < j) of rows of ``positions`` (N, 2) closer than
    ``radius`` m (a little more: the tree's distance and ours may round apart, so the
    kernels test each pair's distance themselves), sorted by (i, j)."""
    from scipy.spatial import cKDTree
    p = np.ascontiguousarray(positions, dtype=float).reshape(-1, 2)
    if len(p) < 2:
        return np.zeros((0, 2), dtype=np.intp)
    r = radius * (1.0 + 1e-9) + 1e-9
    pairs = cKDTree(p).query_pairs(r, output_type="ndarray").astype(np.intp, copy=False)
    if len(pairs):
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    return pairs.reshape(-1, 2)


def nearest_k(positions: np.ndarray, k: int) -> np.ndarray:
    """:func:`planner.nn.neighbourhood_indices` by a k-d tree: ``(N, k)`` int, row i = i,
    then its k-1 nearest other UAVs by squared distance (computed as that function does),
    ascending, ties by index; finite positions, 1 <= k <= N. The tree offers each row
    k + 2 candidates; a row whose k-th distance is not clearly inside the last
    candidate's (a tie or near-tie at the edge), or that misses itself (more than k + 1
    UAVs on one point), is computed in full instead."""
    from scipy.spatial import cKDTree
    p = np.ascontiguousarray(positions, dtype=float).reshape(-1, 2)
    n = len(p)
    m = min(n, k + 2)
    dist, idx = cKDTree(p).query(p, k=m)
    idx = np.asarray(idx, dtype=np.intp).reshape(n, m)
    dist = np.asarray(dist, dtype=float).reshape(n, m)
    rows = np.arange(n)
    dx = p[:, 0, None] - p[idx, 0]
    dy = p[:, 1, None] - p[idx, 1]
    d2 = dx * dx + dy * dy
    me = idx == rows[:, None]
    d2[me] = -1.0
    order = np.lexsort((idx, d2))  # by d2, ties by index, along each row
    out = np.take_along_axis(idx, order[:, :k], axis=1)
    kth = np.take_along_axis(d2, order[:, k - 1:k], axis=1)[:, 0]
    ok = me.any(axis=1)
    if m < n:  # every UAV not offered is at least the last candidate's distance away
        ok &= kth < dist[:, -1] ** 2 * (1.0 - 1e-9)
    for i in np.flatnonzero(~ok):
        ex = p[i, 0] - p[:, 0]
        ey = p[i, 1] - p[:, 1]
        row = ex * ex + ey * ey
        row[i] = -1.0
        out[i] = np.argsort(row, kind="stable")[:k]
    return out


def _law_pairs_py(pos, vel, efv, w, pairs, c_f, c_av, c_c, c_s, c_vf, d_c, d_d, d_ii,
                  d_s):  # pragma: no cover - compiled below; run in Python without numba
    """v* (N, 2) over ``pairs``: the terms of :func:`planner.control.velocity_target`,
    pair by pair (A_ji = -A_ij exactly, offsets and velocity gaps being negated)."""
    n = pos.shape[0]
    v = np.zeros((n, 2))
    uc = np.zeros((n, 2))
    us = np.zeros((n, 2))
    for q in range(pairs.shape[0]):
        i, j = pairs[q, 0], pairs[q, 1]
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        d = math.hypot(dx, dy)
        if not d > _EPS:
            continue
        if d <= d_c:
            lr = math.log(d / d_d)
            ax = c_f * dx * lr + c_av * (vel[j, 0] - vel[i, 0])
            ay = c_f * dy * lr + c_av * (vel[j, 1] - vel[i, 1])
            v[i, 0] += w[i, j] * ax
            v[i, 1] += w[i, j] * ay
            v[j, 0] += w[j, i] * -ax
            v[j, 1] += w[j, i] * -ay
        if d <= d_ii:
            g = c_c * (1.0 / d - 1.0 / d_ii) ** 2 / d
            uc[i, 0] -= g * dx
            uc[i, 1] -= g * dy
            uc[j, 0] += g * dx
            uc[j, 1] += g * dy
        if c_s != 0.0 and d_s != 0.0 and d < d_s:
            g = c_s * (d_s - d) / d
            us[i, 0] -= g * dx
            us[i, 1] -= g * dy
            us[j, 0] += g * dx
            us[j, 1] += g * dy
    out = np.empty((n, 2))
    for i in range(n):
        s = c_vf * w[i, i]
        out[i, 0] = v[i, 0] + (uc[i, 0] + us[i, 0]) + s * efv[i, 0]
        out[i, 1] = v[i, 1] + (uc[i, 1] + us[i, 1]) + s * efv[i, 1]
    return out


def _obj2_pairs_py(p_next, v_next, others, vel, pairs, d_c, d_d
                   ):  # pragma: no cover - compiled below
    """obj2 (N,) over ``pairs`` (eq 13), both directions of each."""
    n = p_next.shape[0]
    o = np.zeros(n)
    for q in range(pairs.shape[0]):
        i, j = pairs[q, 0], pairs[q, 1]
        for a, b in ((i, j), (j, i)):
            d = math.hypot(p_next[a, 0] - others[b, 0], p_next[a, 1] - others[b, 1])
            if d <= d_c:
                o[a] += abs(d_d - d) + (abs(v_next[a, 0] - vel[b, 0])
                                        + abs(v_next[a, 1] - vel[b, 1]))
    return o


if HAVE_NUMBA:  # pragma: no cover - the branch the machine has
    import numba

    _law_pairs = numba.njit(cache=True, fastmath=False)(_law_pairs_py)
    _obj2_pairs = numba.njit(cache=True, fastmath=False)(_obj2_pairs_py)
else:  # pragma: no cover
    _law_pairs, _obj2_pairs = _law_pairs_py, _obj2_pairs_py


def _finite(*xs: np.ndarray) -> bool:
    return all(bool(np.isfinite(x).all()) for x in xs)


def velocity_target_sparse(positions: np.ndarray, velocities: np.ndarray, efv: np.ndarray,
                           weights: np.ndarray, cfg: FlockConfig,
                           pairs: np.ndarray | None = None) -> np.ndarray:
    """:func:`planner.control.velocity_target` over the pairs closer than D_c (``pairs``
    from :func:`neighbour_pairs` with at least that radius, or found here); finite
    inputs only (the caller falls back to the dense law otherwise)."""
    f = np.ascontiguousarray
    pos = f(positions, dtype=float).reshape(-1, 2)
    if pairs is None:
        pairs = neighbour_pairs(pos, _law_radius(cfg))
    return _law_pairs(pos, f(velocities, dtype=float).reshape(-1, 2),
                      f(efv, dtype=float).reshape(-1, 2), f(weights, dtype=float),
                      f(pairs, dtype=np.intp).reshape(-1, 2), cfg.c_f, cfg.c_av, cfg.c_c,
                      cfg.c_s, cfg.c_vf, cfg.d_c, cfg.d_d, cfg.d_ii, cfg.d_s)


def _law_radius(cfg: FlockConfig) -> float:
    return max(cfg.d_c, cfg.d_ii, cfg.d_s)


def _obj2_radius(snap: Snapshot, cfg: FlockConfig) -> float:
    """Pairs farther apart than this cannot come within D_c of each other's prediction:
    the predicted UAV moves at most ts V_max (eq 1 clips the speed), its neighbour ts |V|."""
    vmax = float(np.max(np.hypot(snap.velocities[:, 0], snap.velocities[:, 1]), initial=0.0))
    return cfg.d_c + cfg.ts * (cfg.v_max + vmax)


def objectives_sparse(snap: Snapshot, v_target: np.ndarray, cfg: FlockConfig,
                      snapping: bool = True, pairs: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(obj1, obj2), each (N,), for ONE target per UAV ``v_target`` (N, 2): what
    :func:`planner.objectives.objectives` gives for ``v_target[:, None, :]``, with obj2
    summed over the pairs within :func:`_obj2_radius` (``pairs``, or found here)."""
    vt = np.asarray(v_target, dtype=float).reshape(-1, 1, 2)
    p_next, v_next = predict(snap, vt, cfg, snapping)
    p_next, v_next = p_next[:, 0], v_next[:, 0]
    efv = snap.efv
    efv_norm = np.linalg.norm(efv, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        track = -(v_next * efv).sum(-1) / (2.0 * efv_norm)
    hold = np.abs(efv - v_next).sum(-1)
    obj1 = np.where(snap.tracking, track, hold)
    if pairs is None:
        pairs = neighbour_pairs(snap.positions, _obj2_radius(snap, cfg))
    f = np.ascontiguousarray
    others = snap.positions + cfg.ts * snap.velocities
    obj2 = _obj2_pairs(f(p_next, dtype=float), f(v_next, dtype=float), f(others, dtype=float),
                       f(snap.velocities, dtype=float), f(pairs, dtype=np.intp).reshape(-1, 2),
                       cfg.d_c, cfg.d_d)
    return obj1, obj2


def plan_tick_sparse(scenario, t: float, positions: np.ndarray, velocities: np.ndarray,
                     obstacle: int, planner, cfg: FlockConfig, rng: np.random.Generator,
                     speed: np.ndarray | None = None, yaw: np.ndarray | None = None) -> Tick:
    """:func:`planner.runner.plan_tick` with v* and the objectives over neighbour pairs
    (the module docstring): same arguments, same :class:`~planner.runner.Tick` to rounding.
    The planner's weights are still asked for as the dense (N, N) matrix."""
    positions = np.asarray(positions, dtype=float)
    velocities = np.asarray(velocities, dtype=float)
    if not HAVE_NUMBA or not _finite(positions, velocities) or len(positions) < 2:
        return plan_tick(scenario, t, positions, velocities, obstacle, planner, cfg, rng,
                         speed, yaw)
    snap_, dcore, c_delta, obstacle = tick_snapshot(scenario, t, positions, velocities,
                                                    obstacle, cfg, speed, yaw)
    delta, efv = snap_.delta, snap_.efv
    weights = planner.weights(snap_, cfg, rng)
    w = np.asarray(weights, dtype=float)
    if w.shape != (len(positions),) * 2 or not np.isfinite(w).all():
        # a faulty planner: the dense law with its weights (NaN rows, or its error)
        v_target = velocity_target(positions, velocities, efv, weights, cfg)
        objs = candidate_objectives(snap_, cfg)(weights[:, None, :])[:, 0, :]
        return Tick(v_target, weights, delta, efv, objs[:, 0], objs[:, 1], dcore, c_delta,
                    obstacle)
    # one tree query for both: the obj2 radius is the larger (D_c + ts (V_max + |V|))
    pairs = neighbour_pairs(positions, max(_law_radius(cfg), _obj2_radius(snap_, cfg)))
    v_target = velocity_target_sparse(positions, velocities, efv, w, cfg, pairs)
    obj1, obj2 = objectives_sparse(snap_, v_target, cfg, pairs=pairs)
    return Tick(v_target, weights, delta, efv, obj1, obj2, dcore, c_delta, obstacle)


def warm_up(cfg: FlockConfig | None = None) -> None:
    """Build (or load from numba's cache) the compiled kernels now: a first tick that
    compiles them stalls for seconds on a busy machine (the bridge calls this before its
    flight, as :func:`gcs.control.predict.warm_up`)."""
    cfg = cfg or FlockConfig()
    pos = np.array([[0.0, 0.0], [5.0, 0.0]])
    vel = np.array([[10.0, 0.0], [10.0, 1.0]])
    pairs = neighbour_pairs(pos, cfg.d_c)
    velocity_target_sparse(pos, vel, vel, np.eye(2), cfg, pairs)
    _obj2_pairs(pos, vel, pos, vel, pairs, cfg.d_c, cfg.d_d)
