"""Compiled kernel of the hot path: :func:`planner.dynamics.integrate`, element by element.

MOPSO integrates every candidate weight vector of every UAV over one sampling interval,
some 10^4 to 10^5 small RK4 integrations per planner tick, where numpy's per-call overhead
dominates. :func:`integrate_fast` is the same arithmetic as
:func:`planner.dynamics.integrate` (the straightforward version, kept as its test oracle),
compiled with numba; without numba it falls back to the numpy version.
"""

from __future__ import annotations

import math

import numpy as np

from .config import FlockConfig
from .dynamics import integrate, wrap_angle

__all__ = ["integrate_fast", "integrate_candidates", "HAVE_NUMBA"]

try:  # pragma: no cover - exercised by whichever branch the machine has
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    numba = None
    HAVE_NUMBA = False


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
        px, py, sp, ya = p[b, 0], p[b, 1], v[b], a[b]
        tx, ty = vt[k, 0], vt[k, 1]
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
        p_out[k, 0] = px
        p_out[k, 1] = py
        v_out[k] = sp
        a_out[k] = ya
    return p_out, v_out, a_out


if HAVE_NUMBA:
    _rk4_compiled = numba.njit(cache=True, fastmath=False)(_rk4_flat)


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
