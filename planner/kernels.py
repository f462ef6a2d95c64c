"""Compiled kernels of the hot path: RK4 integration and the fused MOPSO objectives.

MOPSO integrates every candidate weight vector of every UAV over one sampling interval,
some 10^4 to 10^5 small RK4 integrations per planner tick, where numpy's per-call overhead
dominates. :func:`integrate_fast` is the same arithmetic as
:func:`planner.dynamics.integrate` (the straightforward version, kept as its test oracle),
and :func:`objectives_fast` the same as :func:`planner.objectives.objectives_numpy`,
compiled with numba; without numba the numpy versions are used.
"""

from __future__ import annotations

import math

import numpy as np

from .config import FlockConfig
from .dynamics import integrate, wrap_angle

__all__ = ["integrate_fast", "integrate_candidates", "integrate_rows", "integrate_rows_numpy",
           "integrate_schedule", "objectives_fast", "HAVE_NUMBA"]

try:  # pragma: no cover - exercised by whichever branch the machine has
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    numba = None
    HAVE_NUMBA = False


def _rk4_one(px, py, sp, ya, tx, ty, h, substeps, vmin, vmax, g):  # pragma: no cover
    """One state over ``substeps`` RK4 steps of ``h`` s with target (tx, ty) held."""
    for _ in range(substeps):
        sx = sy = sv = sa = 0.0
        cv, ca = sp, ya
        for stage in range(4):
            ve = min(max(cv, vmin), vmax)
            c, s = math.cos(ca), math.sin(ca)
            ux = tx - ve * c
            uy = ty - ve * s
            dv = ux * c + uy * s
            if (cv >= vmax and dv > 0.0) or (cv <= vmin and dv < 0.0):
                dv = 0.0
            lim = g / ve
            dphi = min(max((uy * c - ux * s) / ve, -lim), lim)
            w = 1.0 if (stage == 0 or stage == 3) else 2.0
            sx += w * (ve * c)
            sy += w * (ve * s)
            sv += w * dv
            sa += w * dphi
            f = 0.5 * h if stage < 2 else h
            cv = sp + f * dv
            ca = ya + f * dphi
        px = px + (h / 6.0) * sx
        py = py + (h / 6.0) * sy
        sp = min(max(sp + (h / 6.0) * sv, vmin), vmax)
        ya = ya + (h / 6.0) * sa
    return px, py, sp, ya


def _wrap(x):  # pragma: no cover - compiled
    return (x + math.pi) % (2.0 * math.pi) - math.pi


def _rk4_flat(p, v, a, vt, h, substeps, vmin, vmax, g):  # pragma: no cover - compiled
    # p (B, 2), v (B,), a (B,): B start states; vt (M, 2) with M a multiple of B: target k
    # starts from state k // (M // B) (so B UAVs x C candidates need no broadcast copies).
    m = vt.shape[0]
    per = m // v.shape[0]
    p_out = np.empty_like(vt)
    v_out = np.empty(m)
    a_out = np.empty(m)
    for k in range(m):
        b = k // per
        px, py, sp, ya = _rk4_one(p[b, 0], p[b, 1], v[b], a[b], vt[k, 0], vt[k, 1], h,
                                  substeps, vmin, vmax, g)
        p_out[k, 0] = px
        p_out[k, 1] = py
        v_out[k] = sp
        a_out[k] = ya
    return p_out, v_out, a_out


def _rk4_rows(p, v, a, vt, d, max_step, vmin, vmax, g):  # pragma: no cover - compiled
    # row k: d[k] s in ceil(d[k] / max_step) equal RK4 steps (at least one) toward vt[k]
    n = v.shape[0]
    p_out = np.empty_like(p)
    v_out = np.empty(n)
    a_out = np.empty(n)
    for k in range(n):
        steps = max(1, int(math.ceil(d[k] / max_step)))
        px, py, sp, ya = _rk4_one(p[k, 0], p[k, 1], v[k], a[k], vt[k, 0], vt[k, 1],
                                  d[k] / steps, steps, vmin, vmax, g)
        p_out[k, 0] = px
        p_out[k, 1] = py
        v_out[k] = sp
        a_out[k] = ya
    return p_out, v_out, a_out


def _rk4_schedule(p, v, a, start, times, targets, end, max_step, vmin, vmax,
                  g):  # pragma: no cover - compiled
    # row k from start[k] to end[k]: target targets[m, k] on [times[m], times[m + 1]) (the
    # last until end[k]); before times[0] or where a target is NaN, the row's own velocity
    n = v.shape[0]
    m = times.shape[0]
    p_out = np.empty_like(p)
    v_out = np.empty(n)
    a_out = np.empty(n)
    for k in range(n):
        px, py, sp, ya = p[k, 0], p[k, 1], v[k], a[k]
        for j in range(m + 1):
            lo = start[k] if j == 0 else max(times[j - 1], start[k])
            hi = end[k] if j == m else min(times[j], end[k])
            d = hi - lo
            if d <= 0.0:
                continue
            if j == 0 or not (math.isfinite(targets[j - 1, k, 0])
                              and math.isfinite(targets[j - 1, k, 1])):
                ve = min(max(sp, vmin), vmax)
                tx, ty = ve * math.cos(ya), ve * math.sin(ya)
            else:
                tx, ty = targets[j - 1, k, 0], targets[j - 1, k, 1]
            steps = max(1, int(math.ceil(d / max_step)))
            px, py, sp, ya = _rk4_one(px, py, sp, ya, tx, ty, d / steps, steps, vmin, vmax, g)
        p_out[k, 0] = px
        p_out[k, 1] = py
        v_out[k] = sp
        a_out[k] = ya
    return p_out, v_out, a_out


def _score(i, px, py, sp, ya, vel, delta, efv, tracking, others, ve_xy, v_tol, yaw_tol,
           d_c, d_d):  # pragma: no cover - compiled
    """Snapping (eq 2) and (obj1, obj2) (eqs 12-13) of UAV i at its predicted state."""
    ya = _wrap(ya)
    if abs(sp - ve_xy) < v_tol:
        sp = ve_xy
    if abs(_wrap(ya - delta[i])) < yaw_tol:
        ya = _wrap(delta[i])
    vx, vy = sp * math.cos(ya), sp * math.sin(ya)
    if tracking[i]:
        o1 = -(vx * efv[i, 0] + vy * efv[i, 1]) / (2.0 * math.hypot(efv[i, 0], efv[i, 1]))
    else:
        o1 = abs(efv[i, 0] - vx) + abs(efv[i, 1] - vy)
    o2 = 0.0
    for j in range(others.shape[0]):
        if j == i:
            continue
        d = math.hypot(px - others[j, 0], py - others[j, 1])
        if d <= d_c:
            o2 += abs(d_d - d) + (abs(vx - vel[j, 0]) + abs(vy - vel[j, 1]))
    return o1, o2


def _objectives_flat(pos, vel, speed, yaw, delta, efv, tracking, others, vt, h, substeps,
                     vmin, vmax, g, ve_xy, v_tol, yaw_tol, d_c, d_d):  # pragma: no cover
    # pos, vel, efv, others (N, 2); speed, yaw, delta (N,); tracking (N,) bool;
    # vt (N, C, 2) -> objectives (N, C, 2): eqs 1-2 over ts, snapping, eqs 12-13.
    n, cand = vt.shape[0], vt.shape[1]
    out = np.empty((n, cand, 2))
    for i in range(n):
        for c in range(cand):
            px, py, sp, ya = _rk4_one(pos[i, 0], pos[i, 1], speed[i], yaw[i], vt[i, c, 0],
                                      vt[i, c, 1], h, substeps, vmin, vmax, g)
            out[i, c, 0], out[i, c, 1] = _score(i, px, py, sp, ya, vel, delta, efv, tracking,
                                                others, ve_xy, v_tol, yaw_tol, d_c, d_d)
    return out


if HAVE_NUMBA:
    _rk4_one = numba.njit(cache=True, inline="always")(_rk4_one)
    _wrap = numba.njit(cache=True, inline="always")(_wrap)
    _score = numba.njit(cache=True, inline="always")(_score)
    _rk4_compiled = numba.njit(cache=True)(_rk4_flat)
    _rk4_rows_compiled = numba.njit(cache=True)(_rk4_rows)
    _rk4_schedule_compiled = numba.njit(cache=True)(_rk4_schedule)
    _objectives_compiled = numba.njit(cache=True)(_objectives_flat)


def integrate_fast(positions: np.ndarray, speed: np.ndarray, yaw: np.ndarray,
                   v_target: np.ndarray, cfg: FlockConfig, duration: float | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Same contract and result as :func:`planner.dynamics.integrate` (any batch shape)."""
    if not HAVE_NUMBA:
        return integrate(positions, speed, yaw, v_target, cfg, duration)
    shape = np.broadcast_shapes(np.shape(speed), np.shape(yaw), np.shape(v_target)[:-1])
    h = (cfg.ts if duration is None else duration) / cfg.substeps
    positions = np.broadcast_to(positions, shape + (2,))
    speed, yaw = np.broadcast_to(speed, shape), np.broadcast_to(yaw, shape)
    v_target = np.broadcast_to(v_target, shape + (2,))
    p, v, a = _rk4_compiled(
        np.ascontiguousarray(positions, dtype=float).reshape(-1, 2),
        np.ascontiguousarray(speed, dtype=float).reshape(-1),
        np.ascontiguousarray(yaw, dtype=float).reshape(-1),
        np.ascontiguousarray(v_target, dtype=float).reshape(-1, 2),
        h, cfg.substeps, cfg.v_min, cfg.v_max, cfg.lateral_accel_max)
    return p.reshape(shape + (2,)), v.reshape(shape), wrap_angle(a.reshape(shape))


def integrate_rows_numpy(positions: np.ndarray, speed: np.ndarray, yaw: np.ndarray,
                         v_target: np.ndarray, durations: np.ndarray, cfg: FlockConfig,
                         max_step: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq 1 for K rows, each over its own ``durations`` (K,) s toward its held target:
    positions (K, 2) m, speed (K,) m/s, yaw (K,) rad, v_target (K, 2) m/s. RK4 (the
    arithmetic of :func:`planner.dynamics.integrate`) in equal steps of at most
    ``max_step`` s per row; V_xy clipped to [V_min, V_max] after each. Returns (positions,
    speed, yaw), yaw not wrapped. The straightforward version of :func:`integrate_rows`
    (its test oracle): every row takes the largest row's step count."""
    from .dynamics import derivative
    p = np.array(positions, dtype=float).reshape(-1, 2)
    v = np.array(speed, dtype=float).reshape(-1)
    a = np.array(yaw, dtype=float).reshape(-1)
    vt = np.asarray(v_target, dtype=float).reshape(-1, 2)
    d = np.clip(np.asarray(durations, dtype=float).reshape(-1), 0.0, None)
    if not len(d):
        return p, v, a
    n = max(1, math.ceil(float(d.max()) / max_step))
    h = d / n
    for _ in range(n):
        p1, v1, a1 = derivative(v, a, vt, cfg)
        p2, v2, a2 = derivative(v + 0.5 * h * v1, a + 0.5 * h * a1, vt, cfg)
        p3, v3, a3 = derivative(v + 0.5 * h * v2, a + 0.5 * h * a2, vt, cfg)
        p4, v4, a4 = derivative(v + h * v3, a + h * a3, vt, cfg)
        p = p + (h / 6.0)[:, None] * (p1 + 2.0 * p2 + 2.0 * p3 + p4)
        v = np.clip(v + (h / 6.0) * (v1 + 2.0 * v2 + 2.0 * v3 + v4), cfg.v_min, cfg.v_max)
        a = a + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return p, v, a


def integrate_rows(positions: np.ndarray, speed: np.ndarray, yaw: np.ndarray,
                   v_target: np.ndarray, durations: np.ndarray, cfg: FlockConfig,
                   max_step: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Same contract as :func:`integrate_rows_numpy`, compiled; each row takes its own
    step count (``ceil(duration / max_step)``), so results agree to the integration
    error, not bit for bit."""
    if not HAVE_NUMBA:
        return integrate_rows_numpy(positions, speed, yaw, v_target, durations, cfg, max_step)
    d = np.clip(np.ascontiguousarray(durations, dtype=float).reshape(-1), 0.0, None)
    return _rk4_rows_compiled(
        np.ascontiguousarray(positions, dtype=float).reshape(-1, 2),
        np.ascontiguousarray(speed, dtype=float).reshape(-1),
        np.ascontiguousarray(yaw, dtype=float).reshape(-1),
        np.ascontiguousarray(v_target, dtype=float).reshape(-1, 2), d, float(max_step),
        cfg.v_min, cfg.v_max, cfg.lateral_accel_max)


def integrate_schedule(positions: np.ndarray, speed: np.ndarray, yaw: np.ndarray,
                       start: np.ndarray, times: np.ndarray, targets: np.ndarray,
                       end: float | np.ndarray, cfg: FlockConfig, max_step: float = 0.1
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Eq 1 for K rows, row k from ``start[k]`` to ``end`` s (one instant, or (K,) one
    per row) through a schedule of held targets: ``targets[m]`` (M, K, 2) m/s from
    ``times[m]`` (M,) s ascending until the next (the last until ``end``); before
    ``times[0]``, or where a target is NaN, the row's own velocity (straight flight).
    Each piece in equal RK4 steps of at most ``max_step`` s. Returns (positions (K, 2),
    speed (K,), yaw (K,), not wrapped), or None without numba (then
    :func:`integrate_rows` piece by piece is the way, and the oracle:
    :func:`gcs.control.predict.propagate` does exactly that)."""
    if not HAVE_NUMBA:
        return None
    v = np.ascontiguousarray(speed, dtype=float).reshape(-1)
    return _rk4_schedule_compiled(
        np.ascontiguousarray(positions, dtype=float).reshape(-1, 2), v,
        np.ascontiguousarray(yaw, dtype=float).reshape(-1),
        np.ascontiguousarray(start, dtype=float).reshape(-1),
        np.ascontiguousarray(times, dtype=float).reshape(-1),
        np.ascontiguousarray(targets, dtype=float).reshape(len(times), len(v), 2),
        np.ascontiguousarray(np.broadcast_to(np.asarray(end, dtype=float), v.shape)),
        float(max_step), cfg.v_min, cfg.v_max, cfg.lateral_accel_max)


def integrate_candidates(positions: np.ndarray, speed: np.ndarray, yaw: np.ndarray,
                         v_target: np.ndarray, cfg: FlockConfig
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate each of N start states (positions (N, 2), speed, yaw (N,)) under each of
    its C candidate targets ``v_target`` (N, C, 2) over ts; returns (N, C, 2), (N, C),
    (N, C). Equal to :func:`integrate_fast` on the broadcast states, without the copies."""
    n, c = v_target.shape[:2]
    if not HAVE_NUMBA:
        return integrate(np.broadcast_to(positions[:, None], (n, c, 2)),
                         np.broadcast_to(speed[:, None], (n, c)),
                         np.broadcast_to(yaw[:, None], (n, c)), v_target, cfg)
    p, v, a = _rk4_compiled(np.ascontiguousarray(positions, dtype=float),
                            np.ascontiguousarray(speed, dtype=float),
                            np.ascontiguousarray(yaw, dtype=float),
                            np.ascontiguousarray(v_target, dtype=float).reshape(-1, 2),
                            cfg.ts / cfg.substeps, cfg.substeps, cfg.v_min, cfg.v_max,
                            cfg.lateral_accel_max)
    return p.reshape(n, c, 2), v.reshape(n, c), wrap_angle(a.reshape(n, c))


def objectives_fast(snap, v_target: np.ndarray, cfg: FlockConfig,
                    snapping: bool = True) -> np.ndarray | None:
    """(N, C, 2) objectives of candidate targets ``v_target`` (N, C, 2) for the snapshot
    ``snap`` (a :class:`planner.objectives.Snapshot`), fused in one compiled loop; None
    without numba (callers then use the numpy path, which is this one's test oracle).
    ``snapping`` False scores the unsnapped state (zero tolerances never snap)."""
    if not HAVE_NUMBA:
        return None
    v_tol, yaw_tol = (cfg.v_tol, cfg.yaw_tol) if snapping else (0.0, 0.0)
    others = snap.positions + cfg.ts * snap.velocities
    f = np.ascontiguousarray
    return _objectives_compiled(
        f(snap.positions, dtype=float), f(snap.velocities, dtype=float),
        f(snap.speed, dtype=float), f(snap.yaw, dtype=float), f(snap.delta, dtype=float),
        f(snap.efv, dtype=float), f(snap.tracking, dtype=np.bool_), f(others, dtype=float),
        f(v_target, dtype=float), cfg.ts / cfg.substeps, cfg.substeps, cfg.v_min, cfg.v_max,
        cfg.lateral_accel_max, cfg.v_e_xy, v_tol, yaw_tol, cfg.d_c, cfg.d_d)
