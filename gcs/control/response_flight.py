"""How a response model flies vehicles forward through the setpoints sent: the lag model
(:func:`propagate_lag`: dV/dt = (V* - V) / tau, its length at most accel_max) and the
shaped one (:func:`propagate_shaped`: an autopilot's jerk- and acceleration-limited
shaping of the setpoint, then the airframe's lag behind it; compiled, with
:func:`propagate_shaped_numpy` its straightforward oracle). Used by
:class:`gcs.control.response.ResponseModels`.

Pure numpy (and numba where the machine has it); arrays (K, 2) m and m/s North/East,
(K,) per vehicle.
"""

from __future__ import annotations

import math

import numpy as np

from planner.kernels import HAVE_NUMBA

from .predict import MAX_BACK, MAX_WINDOW

if HAVE_NUMBA:  # pragma: no cover - whichever the machine has
    import numba

__all__ = ["propagate_lag", "propagate_shaped", "propagate_shaped_numpy", "warm_up"]


def propagate_lag(positions: np.ndarray, vel: np.ndarray, start: np.ndarray,
                  times: np.ndarray, targets: np.ndarray, end: np.ndarray, tau: np.ndarray,
                  accel_max: np.ndarray, v_max: float, step: float = 0.05
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Fly each row from its sample to ``end`` with the lag model.

    ``positions``, ``vel`` (K, 2); ``start``, ``end`` (K,) s bridge clock (as
    :func:`gcs.control.predict.propagate`: setpoint ``targets[m]`` (M, K, 2) sent at ``times[m]``
    (M,), held until the next; before ``times[0]`` and for NaN, the vehicle keeps its
    velocity); ``tau``, ``accel_max`` (K,); speeds capped at ``v_max`` m/s. The window is
    at most :data:`MAX_WINDOW` s, a sample newer than ``end`` is carried back straight (at
    most :data:`MAX_BACK` s). Heun steps of at most ``step`` s. Returns (positions,
    velocities) at ``end``.
    """
    p, v, t, end, times, targets, n = _window(positions, vel, start, times, targets, end, step)
    rows = np.arange(len(p))
    for _ in range(n):
        h = np.minimum(step, end - t)
        vt = _setpoint(times, targets, t, rows, v)
        a1 = _accel(v, vt, tau, accel_max)
        v1 = _cap(v + a1 * h[:, None], v_max)
        a2 = _accel(v1, vt, tau, accel_max)
        v2 = _cap(v + 0.5 * (a1 + a2) * h[:, None], v_max)
        p = p + 0.5 * (v + v2) * h[:, None]
        v, t = v2, t + h
    return p, v


def propagate_shaped_numpy(positions: np.ndarray, vel: np.ndarray, vel_d: np.ndarray,
                     acc_d: np.ndarray, start: np.ndarray, times: np.ndarray,
                     targets: np.ndarray, end: np.ndarray, lag: np.ndarray,
                     accel_max: np.ndarray, jerk_max: np.ndarray, v_max: float,
                     step: float = 0.05, corner: np.ndarray | None = None
                     ) -> tuple[np.ndarray, ...]:
    """Fly each row from its sample to ``end`` with the shaped model: the autopilot's
    velocity shaping as ArduCopter's AC_PosControl (``shape_vel_accel_xy``) and PX4's
    multicopter position control do it, and the airframe behind it.

    The shaping's hidden state is the desired velocity ``vel_d`` and acceleration
    ``acc_d`` (K, 2): a square-root controller of gain J / A on the velocity error (the
    setpoint, its length capped at ``v_max``, less ``vel_d``) asks an acceleration, its
    length limited to ``accel_max``; ``acc_d`` moves toward it by at most ``jerk_max`` per
    s; ``vel_d`` integrates ``acc_d``. The vehicle's velocity follows ``vel_d`` with the
    first-order lag ``lag`` (K,) s (exact over each step). Other arguments as
    :func:`propagate_lag`; before ``times[0]`` and for NaN the setpoint is ``vel_d`` (the
    vehicle keeps what it was asked). Returns (positions, velocities, vel_d, acc_d) at
    ``end``. ``corner`` (K,) bool, default none: rows shaped as ArduCopter does it
    (sim.airframe's ``arducopter``): the setpoint not capped before the square-root
    controller, the acceleration it asks limited relative to the setpoint's direction
    (a length limit while its component across the setpoint is at least the one along
    it, else the across part capped at ``accel_max`` / sqrt(2) and the along part given
    the rest: ArduPilot's CORNER_ACCELERATION_RATIO), ``vel_d`` held at ``v_max``. The
    straightforward version (numpy over the rows), kept as the oracle of the compiled one.
    """
    p, v, t, end, times, targets, n = _window(positions, vel, start, times, targets, end, step)
    # complex North + i East: a vector's length is abs(), one array operation per line
    zp, zv = p[:, 0] + 1j * p[:, 1], v[:, 0] + 1j * v[:, 1]
    vd = np.array(vel_d, dtype=float).reshape(-1, 2)
    ad = np.array(acc_d, dtype=float).reshape(-1, 2)
    zd, za = vd[:, 0] + 1j * vd[:, 1], ad[:, 0] + 1j * ad[:, 1]
    lag = np.asarray(lag, dtype=float)
    acc = np.asarray(accel_max, dtype=float)
    jerk = np.asarray(jerk_max, dtype=float)
    gain = jerk / acc
    linear = jerk / (gain * gain)
    zt = targets[..., 0] + 1j * targets[..., 1] if len(times) else targets[..., 0]
    rows = np.arange(len(p))
    corner = np.zeros(len(p), dtype=bool) if corner is None \
        else np.broadcast_to(np.asarray(corner, dtype=bool), (len(p),))
    for _ in range(n):
        h = np.minimum(step, end - t)
        raw = _setpoint_z(times, zt, t, rows, zd)
        g = np.abs(raw)
        goal = np.where(corner, raw, raw * np.minimum(1.0, v_max / np.maximum(g, 1e-12)))
        err = goal - zd
        e = np.abs(err)
        far = np.sqrt(2.0 * jerk * np.maximum(e - 0.5 * linear, 0.0))
        c = np.minimum(np.where(e > linear, far, e * gain), e / np.maximum(h, 1e-9))
        want = err * (c / np.maximum(e, 1e-12))
        plain = want * np.minimum(1.0, acc / np.maximum(np.abs(want), 1e-12))
        da = np.where(corner, _corner_z(raw, want, acc), plain) - za
        dn = np.abs(da)
        za = za + da * np.minimum(1.0, jerk * h / np.maximum(dn, 1e-12))
        cap = np.maximum(v_max, np.abs(zd))
        zn = zd + za * h
        zn = zn * np.minimum(1.0, cap / np.maximum(np.abs(zn), 1e-12))
        # v' = (vd - v) / lag with vd linear over the step: exact
        k = -np.expm1(-h / lag)
        r = np.where(h > 0, k * lag / np.maximum(h, 1e-12), 1.0)
        vn = zn + (zv - zd) * (1.0 - k) - (zn - zd) * r
        zp = zp + 0.5 * (zv + vn) * h
        zv, zd, t = vn, zn, t + h
    return (np.stack([zp.real, zp.imag], axis=1), np.stack([zv.real, zv.imag], axis=1),
            np.stack([zd.real, zd.imag], axis=1), np.stack([za.real, za.imag], axis=1))


_CORNER_RATIO = 1.0 / math.sqrt(2.0)
"""ArduPilot's CORNER_ACCELERATION_RATIO (sim.airframe's, the same rule)."""


def _corner_z(u: np.ndarray, a: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """Complex accelerations ``a`` (K,) limited to ``acc`` (K,) relative to the direction
    of the setpoints ``u`` (K,): see :func:`propagate_shaped_numpy` ``corner``."""
    n = np.abs(u)
    unit = u / np.maximum(n, 1e-12)
    along = (np.conj(unit) * a).real
    across = a - unit * along
    across2 = np.abs(across) ** 2
    cap = acc * _CORNER_RATIO
    across = across * np.minimum(1.0, cap / np.maximum(np.abs(across), 1e-12))
    rest = np.sqrt(np.maximum(acc * acc - np.abs(across) ** 2, 0.0))
    cornered = across + unit * np.clip(along, -rest, rest)
    plain = a * np.minimum(1.0, acc / np.maximum(np.abs(a), 1e-12))
    return np.where((n <= 0.0) | (along * along <= across2), plain, cornered)


def _setpoint_z(times, zt, t, rows, keep):
    """:func:`_setpoint` on complex setpoints ``zt`` (M, K)."""
    if not len(times):
        return keep
    m = np.searchsorted(times, t + 1e-9, side="right") - 1
    vt = zt[np.maximum(m, 0), rows]
    return np.where((m < 0) | ~np.isfinite(vt), keep, vt)


def _shaped_kernel(p, v, vd, ad, t, end, times, targets, lag, acc, jerk, corner, v_max,
                   step):  # pragma: no cover - compiled (its oracle: propagate_shaped_numpy)
    """:func:`propagate_shaped_numpy`'s loop one row at a time, in place."""
    m_count = len(times)
    for i in range(len(t)):
        n = int(math.ceil((end[i] - t[i]) / step - 1e-9))
        ti = t[i]
        m = -1
        px, py, vx, vy = p[i, 0], p[i, 1], v[i, 0], v[i, 1]
        dx, dy, axx, ayy = vd[i, 0], vd[i, 1], ad[i, 0], ad[i, 1]
        j, a, lg = jerk[i], acc[i], lag[i]
        gain = j / a
        linear = j / (gain * gain)
        k_full = -math.expm1(-step / lg)  # the lag's factors over a whole step
        r_full = k_full * lg / step
        for _ in range(n):
            h = min(step, end[i] - ti)
            if h == step:
                k, r = k_full, r_full
            else:
                k = -math.expm1(-h / lg)
                r = k * lg / h if h > 0 else 1.0
            while m + 1 < m_count and times[m + 1] <= ti + 1e-9:
                m += 1
            gx, gy = dx, dy  # no setpoint yet, or NaN: the shaped velocity kept
            if m >= 0 and math.isfinite(targets[m, i, 0]) and math.isfinite(targets[m, i, 1]):
                gx, gy = targets[m, i, 0], targets[m, i, 1]
            g = math.sqrt(gx * gx + gy * gy)
            ux, uy = gx, gy  # the setpoint itself (the corner rule's direction)
            if g > v_max and not corner[i]:
                gx, gy = gx * v_max / g, gy * v_max / g
            ex, ey = gx - dx, gy - dy
            e = math.sqrt(ex * ex + ey * ey)
            if e > linear:
                c = math.sqrt(2.0 * j * (e - 0.5 * linear))
            else:
                c = e * gain
            c = min(c, e / max(h, 1e-9))
            f = c / max(e, 1e-12)
            wx, wy = ex * f, ey * f  # the acceleration asked, then limited
            wn = math.sqrt(wx * wx + wy * wy)
            unit = g > 0.0
            if corner[i] and unit:
                ox, oy = ux / g, uy / g
                along = ox * wx + oy * wy
                cx, cy = wx - ox * along, wy - oy * along
                cn = math.sqrt(cx * cx + cy * cy)
                if along * along > cn * cn:  # mostly along: across capped, along the rest
                    cap = a * _CORNER_RATIO
                    if cn > cap:
                        cx, cy, cn = cx * cap / cn, cy * cap / cn, cap
                    rest = math.sqrt(max(a * a - cn * cn, 0.0))
                    along = min(max(along, -rest), rest)
                    wx, wy = cx + ox * along, cy + oy * along
                elif wn > a:
                    wx, wy = wx * a / wn, wy * a / wn
            elif wn > a:
                wx, wy = wx * a / wn, wy * a / wn
            dax, day = wx - axx, wy - ayy
            dn = math.sqrt(dax * dax + day * day)
            if dn > j * h:
                f = j * h / dn
                dax, day = dax * f, day * f
            axx, ayy = axx + dax, ayy + day
            cap = max(v_max, math.sqrt(dx * dx + dy * dy))
            nx, ny = dx + axx * h, dy + ayy * h
            nn = math.sqrt(nx * nx + ny * ny)
            if nn > cap:
                nx, ny = nx * cap / nn, ny * cap / nn
            wx = nx + (vx - dx) * (1.0 - k) - (nx - dx) * r
            wy = ny + (vy - dy) * (1.0 - k) - (ny - dy) * r
            px, py = px + 0.5 * (vx + wx) * h, py + 0.5 * (vy + wy) * h
            vx, vy, dx, dy = wx, wy, nx, ny
            ti += h
        p[i, 0], p[i, 1], v[i, 0], v[i, 1] = px, py, vx, vy
        vd[i, 0], vd[i, 1], ad[i, 0], ad[i, 1] = dx, dy, axx, ayy


if HAVE_NUMBA:
    _shaped_compiled = numba.njit(cache=True)(_shaped_kernel)


def propagate_shaped(positions: np.ndarray, vel: np.ndarray, vel_d: np.ndarray,
                     acc_d: np.ndarray, start: np.ndarray, times: np.ndarray,
                     targets: np.ndarray, end: np.ndarray, lag: np.ndarray,
                     accel_max: np.ndarray, jerk_max: np.ndarray, v_max: float,
                     step: float = 0.05, corner: np.ndarray | None = None
                     ) -> tuple[np.ndarray, ...]:
    """:func:`propagate_shaped_numpy` (its arguments and result), compiled with numba
    where the machine has it."""
    if not HAVE_NUMBA:
        return propagate_shaped_numpy(positions, vel, vel_d, acc_d, start, times, targets,
                                      end, lag, accel_max, jerk_max, v_max, step, corner)
    p, v, t, end, times, targets, _ = _window(positions, vel, start, times, targets, end, step)
    k = len(p)
    vd = np.array(vel_d, dtype=float).reshape(-1, 2).copy()
    ad = np.array(acc_d, dtype=float).reshape(-1, 2).copy()
    def row(x):  # (K,) float64, C order, writable: the one compiled signature
        return np.array(np.broadcast_to(np.asarray(x, dtype=float), (k,)), order="C")

    _shaped_compiled(p, v, vd, ad, row(t), row(end), np.array(times, dtype=float, order="C"),
                     np.array(targets, dtype=float, order="C"), row(lag), row(accel_max),
                     row(jerk_max), np.array(np.broadcast_to(
                         np.asarray(False if corner is None else corner, dtype=np.bool_),
                         (k,)), order="C"), float(v_max), float(step))
    return p, v, vd, ad


def warm_up() -> None:
    """Compile :func:`propagate_shaped` now (not at the first tick)."""
    z = np.zeros((1, 2))
    propagate_shaped(z, z, z, z, np.zeros(1), np.zeros(1), np.zeros((1, 1, 2)), np.ones(1),
                     np.full(1, 0.2), np.full(1, 5.0), np.full(1, 20.0), 15.0)


def _window(positions, vel, start, times, targets, end, step):
    """Shared set-up of the propagations: (p, v, t, end, times, targets, steps)."""
    p = np.array(positions, dtype=float).reshape(-1, 2)
    v = np.array(vel, dtype=float).reshape(-1, 2)
    end = np.broadcast_to(np.asarray(end, dtype=float), (len(p),)).copy()
    t = np.maximum(np.asarray(start, dtype=float).reshape(-1), end - MAX_WINDOW)
    back = t > end
    if back.any():
        p[back] += v[back] * np.clip(end[back] - t[back], -MAX_BACK, None)[:, None]
    t = np.where(back, end, t)
    times = np.asarray(times, dtype=float).reshape(-1)
    targets = np.asarray(targets, dtype=float).reshape(len(times), len(p), 2)
    n = int(math.ceil(float(np.max(end - t, initial=0.0)) / step - 1e-9))
    return p, v, t, end, times, targets, n


def _setpoint(times, targets, t, rows, keep_v):
    """The setpoint in force at ``t`` (K,) for each row; ``keep_v`` before the first one
    and where it is NaN."""
    if not len(times):
        return keep_v
    m = np.searchsorted(times, t + 1e-9, side="right") - 1
    vt = targets[np.maximum(m, 0), rows]
    keep = (m < 0) | ~np.isfinite(vt).all(axis=1)
    return np.where(keep[:, None], keep_v, vt)


def _accel(v: np.ndarray, vt: np.ndarray, tau: np.ndarray, accel_max: np.ndarray
           ) -> np.ndarray:
    a = (vt - v) / tau[:, None]
    n = np.hypot(a[:, 0], a[:, 1])
    return a * np.minimum(1.0, accel_max / np.maximum(n, 1e-12))[:, None]


def _cap(v: np.ndarray, v_max: float) -> np.ndarray:
    n = np.hypot(v[:, 0], v[:, 1])
    return v * np.minimum(1.0, v_max / np.maximum(n, 1e-12))[:, None]
