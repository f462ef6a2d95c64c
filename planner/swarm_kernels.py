"""Compiled MOPSO generation for the flocking problem: the production path of
:func:`planner.mopso.optimise_flock`.

Per generation, with the random arrays drawn by numpy exactly as
:func:`planner.mopso.optimise` draws them: :func:`move` (eqs 14-15 and re-initialisation),
:func:`evaluate` (v* of eqs 3-7 fused with the objectives of eqs 12-13), :func:`update`
(pbest and the repository, merged incrementally: a member stays when no member of the
union dominates it, in the same order as the numpy version). :func:`planner.mopso.optimise`
with :func:`planner.weights.candidate_objectives` is the oracle: same seed, same weights.
"""

from __future__ import annotations

import numpy as np

from .kernels import HAVE_NUMBA, _rk4_one, _score

__all__ = ["HAVE_NUMBA", "move", "evaluate", "update"]


def _move(pos, vel, pbest, history, rep_idx, rep_count, r1, r2, picks, fresh, lo, hi,
          inertia, offset):  # pragma: no cover - compiled
    n, npart, dim = pos.shape
    for i in range(n):
        cnt = rep_count[i]
        for p in range(npart):
            k = min(int(picks[i, p] * cnt), cnt - 1)
            src = rep_idx[i, k]
            out = False
            for d in range(dim):
                v = (inertia * vel[i, p, d] + r1[i, p, d] * (pbest[i, p, d] - pos[i, p, d])
                     + r2[i, p, d] * (history[i, src, d] - pos[i, p, d]))
                x = pos[i, p, d] + v
                vel[i, p, d] = v
                pos[i, p, d] = x
                if x < lo[i, d] or x > hi[i, d]:
                    out = True
            if out:
                for d in range(dim):
                    pos[i, p, d] = fresh[i, p, d]
                    vel[i, p, d] = 0.0
            for d in range(dim):
                history[i, offset + p, d] = pos[i, p, d]


def _evaluate(w, inter, coll, pos, vel, speed, yaw, delta, efv, tracking, others, c_vf, h,
              substeps, vmin, vmax, g, ve_xy, v_tol, yaw_tol, d_c, d_d):  # pragma: no cover
    n, cand, dim = w.shape
    out = np.empty((n, cand, 2))
    for i in range(n):
        for c in range(cand):
            tx = 0.0
            ty = 0.0
            for j in range(dim):
                tx += w[i, c, j] * inter[i, j, 0]
                ty += w[i, c, j] * inter[i, j, 1]
            tx = tx + coll[i, 0] + c_vf * w[i, c, i] * efv[i, 0]
            ty = ty + coll[i, 1] + c_vf * w[i, c, i] * efv[i, 1]
            px, py, sp, ya = _rk4_one(pos[i, 0], pos[i, 1], speed[i], yaw[i], tx, ty, h,
                                      substeps, vmin, vmax, g)
            out[i, c, 0], out[i, c, 1] = _score(i, px, py, sp, ya, vel, delta, efv,
                                                tracking, others, ve_xy, v_tol, yaw_tol,
                                                d_c, d_d)
    return out


def _dom(a0, a1, b0, b1):  # pragma: no cover - compiled
    return a0 <= b0 and a1 <= b1 and (a0 < b0 or a1 < b1)


def _update(pos, obj, pbest, pbest_obj, rep_idx, rep_obj, rep_count, offset
            ):  # pragma: no cover - compiled
    n, npart, dim = pos.shape
    keep_new = np.empty(npart, np.bool_)
    for i in range(n):
        for p in range(npart):
            if _dom(obj[i, p, 0], obj[i, p, 1], pbest_obj[i, p, 0], pbest_obj[i, p, 1]):
                pbest_obj[i, p, 0] = obj[i, p, 0]
                pbest_obj[i, p, 1] = obj[i, p, 1]
                for d in range(dim):
                    pbest[i, p, d] = pos[i, p, d]
        cnt = rep_count[i]
        for p in range(npart):  # a new point survives unless a union member dominates it
            ok = True
            for r in range(cnt):
                if _dom(rep_obj[i, r, 0], rep_obj[i, r, 1], obj[i, p, 0], obj[i, p, 1]):
                    ok = False
                    break
            if ok:
                for q in range(npart):
                    if _dom(obj[i, q, 0], obj[i, q, 1], obj[i, p, 0], obj[i, p, 1]):
                        ok = False
                        break
            keep_new[p] = ok
        m = 0
        for r in range(cnt):  # old members survive unless a new point dominates them
            ok = True
            for q in range(npart):
                if _dom(obj[i, q, 0], obj[i, q, 1], rep_obj[i, r, 0], rep_obj[i, r, 1]):
                    ok = False
                    break
            if ok:
                rep_idx[i, m] = rep_idx[i, r]
                rep_obj[i, m, 0] = rep_obj[i, r, 0]
                rep_obj[i, m, 1] = rep_obj[i, r, 1]
                m += 1
        for p in range(npart):
            if keep_new[p]:
                rep_idx[i, m] = offset + p
                rep_obj[i, m, 0] = obj[i, p, 0]
                rep_obj[i, m, 1] = obj[i, p, 1]
                m += 1
        rep_count[i] = m


if HAVE_NUMBA:
    import numba

    move = numba.njit(cache=True)(_move)
    evaluate = numba.njit(cache=True)(_evaluate)
    _dom = numba.njit(cache=True, inline="always")(_dom)
    update = numba.njit(cache=True)(_update)
else:  # pragma: no cover
    move, evaluate, update = _move, _evaluate, _update
