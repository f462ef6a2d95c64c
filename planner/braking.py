"""The braking guard: each pair's commanded closing speed kept to what braking can undo.

The paper's law (eqs 3-7) assumes eq 1's unit-gain response: a UAV flies its target
velocity at once, so its collision and separation terms need to act only once a pair is
close. A multicopter autopilot slews its velocity at a limited acceleration (ArduCopter's
WPNAV_ACCEL, PX4's MPC_ACC_HOR, with a jerk limit and a lag on top), so two vehicles
commanded towards each other keep closing long after the law asks them apart. This guard
works on the velocity targets the law gives (beyond the paper, like the separation term).

For each pair (i, j) closer than ``reach``, with unit vector n_ij from i to j, distance d,
closing speed now c0 = (V_i - V_j) . n_ij and commanded closing speed c = (v_i - v_j) .
n_ij, the pair's closing speed is modelled along n_ij as the autopilots fly it: c0 for the
reaction time t_r, then slewed towards c for one planner tick T (at a_up, the worst
case, if c closes faster; at a if slower), then (the next tick's setpoint, which may
brake) slewed down at a until the pair stops closing. :func:`distance_lost` is the
largest distance the pair closes over that profile; the guard requires

    distance_lost(c0, c) <= d - d_safe   and   distance_lost(c, c) <= d - d_safe

so that whatever the next tick asks, the pair can still stop short of ``d_safe`` (one
tick's command with a braking fallback, as a backup-set barrier does), and the command
is one the pair could brake from even once it flies it (a command far from the state
keeps the autopilot accelerating towards it for seconds, and undoing an acceleration
takes the jerk limit's time as well). Inside ``d_safe``
the allowance is negative: the pair must open by ``separate`` (d_safe - d) m over the
profile. :func:`closing_limit` finds the largest such c by bisection (the loss grows with
c). A pair over its limit shares the excess e equally: v_i -= e/2 n_ij, v_j += e/2 n_ij
(reciprocal, as ORCA splits a velocity obstacle); the corrections of all pairs are
applied together, averaged over each vehicle's active pairs, ``iterations`` times (a
Jacobi projection), each pass capping the speed at ``v_max``. Pairs within their limit
are untouched, so a flock at its desired spacing flies the law exactly.

Arrays: positions (N, 2) m, velocities (N, 2) m/s. Pure: no state, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError

__all__ = ["BrakingConfig", "distance_lost", "closing_limit", "closing_limits_fast",
           "brake_guard", "brake_guard_reference", "warm_up"]

try:  # pragma: no cover - exercised by whichever branch the machine has
    import numba
except ImportError:  # pragma: no cover
    numba = None


@dataclass(frozen=True)
class BrakingConfig:
    """The braking guard's settings (:func:`brake_guard`)."""

    accel: float = 10.0
    """a_up, m/s^2: how fast a pair's closing speed can grow, the worst case: both vehicles
    at the 5 m/s^2 the bridge raises each one's acceleration limit to (WPNAV_ACCEL's
    maximum), towards each other."""
    decel: float = 2.5
    """a, m/s^2: how fast a pair's closing speed is sure to fall when it brakes: half of
    one vehicle's 5 m/s^2 (two vehicles give up to twice one's, but ArduCopter's corner
    rule leaves 1/sqrt(2) of it across the setpoint and the jerk limit ramps it in)."""
    reaction: float = 0.3
    """t_r, s: from the setpoint's instant to the slew (the autopilot's 0.2 s lag and the
    jerk limit's ramp, 0.1 s at 20 m/s^3 for 2.5 m/s^2)."""
    tick: float = 0.5
    """T, s: how long a command is flown before the next can brake (the planner's ts)."""
    d_safe: float = 3.0
    """m: the distance a pair must be able to stop short of: D_II (2 m) and 1 m for the
    prediction's error."""
    separate: float = 0.1
    """Fraction of its depth inside ``d_safe`` a pair must open over the profile (the law's
    own separation and collision terms push it out; from rest a profile opens at most
    a T^2 / 2 = 0.31 m)."""
    reach: float = 20.0
    """m: pairs farther apart than this are not checked: the law's neighbour radius D_c.
    At the defaults a pair 20 m apart may be commanded to close at 7.4 m/s (flown
    steadily); one closing faster from farther out is limited once within reach, or sent
    apart at V_max if it cannot stop by then."""
    v_max: float = 15.0
    """Speed cap, m/s, applied after each pass (V_max)."""
    iterations: int = 10
    """Jacobi passes over the pairs."""

    def __post_init__(self) -> None:
        for name in ("accel", "decel", "d_safe", "reach", "v_max"):
            x = getattr(self, name)
            if not (math.isfinite(x) and x > 0):
                raise ConfigError(name, x, "a finite number > 0")
        for name in ("reaction", "tick", "separate"):
            x = getattr(self, name)
            if not (math.isfinite(x) and x >= 0):
                raise ConfigError(name, x, "a finite number >= 0")
        if not (isinstance(self.iterations, int) and 1 <= self.iterations <= 100):
            raise ConfigError("iterations", self.iterations, "an int from 1 to 100")


def _profile(c0: np.ndarray, c: np.ndarray, cfg: BrakingConfig
             ) -> tuple[np.ndarray, np.ndarray]:
    """(peak, net), m: the largest distance closed over the profile (>= 0, its start
    counts) and the distance closed at its end (negative: opened)."""
    c0, c = np.broadcast_arrays(np.asarray(c0, dtype=float), np.asarray(c, dtype=float))
    a, t_r, big_t = cfg.decel, cfg.reaction, cfg.tick
    rate = np.where(c > c0, cfg.accel, a)
    tau = np.minimum(big_t, np.abs(c - c0) / rate)
    slope = np.sign(c - c0) * rate
    c1 = c0 + slope * tau
    run = c0 * t_r  # the lag: flat at c0
    peak = np.maximum(0.0, run)
    for start, m, dur in ((c0, slope, tau), (c1, np.zeros_like(c1), big_t - tau),
                          (c1, np.full_like(c1, -a), np.maximum(c1, 0.0) / a)):
        # inside a segment the distance peaks where the closing speed falls through 0
        turn = (start > 0) & (m < 0) & (start < -m * dur)
        at_zero = run + start * start / np.where(turn, -2.0 * m, 1.0)
        run = run + start * dur + 0.5 * m * dur * dur
        peak = np.maximum(peak, np.where(turn, np.maximum(run, at_zero), run))
    return peak, run


def distance_lost(c0: np.ndarray, c: np.ndarray, cfg: BrakingConfig) -> np.ndarray:
    """The largest distance, m (>= 0), a pair closes from closing speed ``c0`` commanded to
    ``c`` (m/s, broadcast): c0 for t_r, slewed towards c for T (at a_up if c is faster,
    else at a), then slewed down at a until it stops closing."""
    return _profile(c0, c, cfg)[0]


def closing_limit(d: np.ndarray, c0: np.ndarray, cfg: BrakingConfig) -> np.ndarray:
    """The largest commanded closing speed, m/s, of pairs ``d`` apart (m) closing at ``c0``
    now (m/s; broadcast): :func:`distance_lost` within d - d_safe from c0 and from c itself
    (as if the pair already closed at its command: a command is never one a pair could
    not brake from, whatever its speed now); inside d_safe, both profiles must end opened
    by ``separate`` times the depth. inf where any command passes; -2 v_max where even
    that fails (open as hard as it can)."""
    d, c0 = np.broadcast_arrays(np.asarray(d, dtype=float), np.asarray(c0, dtype=float))
    inside = d < cfg.d_safe
    room = np.where(inside, -cfg.separate * (cfg.d_safe - d), d - cfg.d_safe)

    def ok(c: np.ndarray) -> np.ndarray:
        peak, net = _profile(c0, c, cfg)
        steady_peak, steady_net = _profile(c, c, cfg)
        return (np.where(inside, net, peak) <= room) & \
            (np.where(inside, steady_net, steady_peak) <= room)

    lo = np.full(d.shape, -2.0 * cfg.v_max)
    hi = np.full(d.shape, 2.0 * cfg.v_max)
    free = ok(hi)
    for _ in range(40):  # to 2^-40 of 4 v_max
        mid = 0.5 * (lo + hi)
        good = ok(mid)
        lo, hi = np.where(good, mid, lo), np.where(good, hi, mid)
    return np.where(free, np.inf, lo)


def _segment(run: float, peak: float, start: float, m: float, dur: float
             ) -> tuple[float, float]:  # pragma: no cover - compiled
    """One linear stretch of the closing speed (from ``start``, slope ``m``, ``dur`` s):
    the distance closed after it and the peak so far."""
    end = run + start * dur + 0.5 * m * dur * dur
    if start > 0.0 and m < 0.0 and start < -m * dur:
        return end, max(peak, end, run + start * start / (-2.0 * m))
    return end, max(peak, end)


def _passes(c0: float, c: float, room: float, inside: bool, a_up: float, a: float,
            t_r: float, big_t: float) -> bool:  # pragma: no cover - compiled
    """:func:`closing_limit`'s test for one command ``c`` (both profiles)."""
    for start in (c0, c):
        rate = a_up if c > start else a
        slope = a_up if c > start else (-a if c < start else 0.0)
        tau = min(big_t, abs(c - start) / rate)
        c1 = start + slope * tau
        run = start * t_r
        peak = max(0.0, run)
        run, peak = _segment(run, peak, start, slope, tau)
        run, peak = _segment(run, peak, c1, 0.0, big_t - tau)
        run, peak = _segment(run, peak, c1, -a, max(c1, 0.0) / a)
        if (run if inside else peak) > room:
            return False
    return True


def _limits(d: np.ndarray, c0: np.ndarray, a_up: float, a: float, t_r: float, big_t: float,
            d_safe: float, separate: float, v_max: float) -> np.ndarray:  # pragma: no cover
    """:func:`closing_limit`, pair by pair (compiled when numba is there)."""
    out = np.empty(len(d))
    for p in range(len(d)):
        inside = d[p] < d_safe
        room = -separate * (d_safe - d[p]) if inside else d[p] - d_safe
        lo, hi = -2.0 * v_max, 2.0 * v_max
        if _passes(c0[p], hi, room, inside, a_up, a, t_r, big_t):
            out[p] = np.inf
            continue
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if _passes(c0[p], mid, room, inside, a_up, a, t_r, big_t):
                lo = mid
            else:
                hi = mid
        out[p] = lo
    return out


if numba is not None:
    _segment = numba.njit(cache=True, inline="always")(_segment)
    _passes = numba.njit(cache=True)(_passes)
    _limits = numba.njit(cache=True)(_limits)


def closing_limits_fast(d: np.ndarray, c0: np.ndarray, cfg: BrakingConfig) -> np.ndarray:
    """:func:`closing_limit` for 1-D arrays ``d``, ``c0``, compiled (the numpy version is
    its test oracle; :func:`brake_guard` calls the same kernel)."""
    return _limits(np.ascontiguousarray(d, dtype=float), np.ascontiguousarray(c0, dtype=float),
                   cfg.accel, cfg.decel, cfg.reaction, cfg.tick, cfg.d_safe, cfg.separate,
                   cfg.v_max)


def warm_up() -> None:
    """Compile the kernels now (a first tick would otherwise wait for them)."""
    brake_guard(np.array([[0.0, 0.0], [4.0, 0.0]]), np.zeros((2, 2)),
                np.array([[5.0, 0.0], [-5.0, 0.0]]), BrakingConfig())


def _guard(pos: np.ndarray, vel: np.ndarray, out: np.ndarray, reach: float, a_up: float,
           a: float, t_r: float, big_t: float, d_safe: float, separate: float, v_max: float,
           iterations: int) -> np.ndarray:  # pragma: no cover - compiled
    """:func:`brake_guard`'s passes on ``out`` (N, 2), in place; returns ``changed``."""
    n = len(pos)
    changed = np.zeros(n, dtype=np.bool_)
    pairs = 0
    for p in range(n):
        for q in range(p + 1, n):
            d = math.hypot(pos[q, 0] - pos[p, 0], pos[q, 1] - pos[p, 1])
            if 1e-9 < d < reach:
                pairs += 1
    ii = np.empty(pairs, dtype=np.int64)
    jj = np.empty(pairs, dtype=np.int64)
    ux = np.empty(pairs)
    uy = np.empty(pairs)
    dist = np.empty(pairs)
    c0 = np.empty(pairs)
    k = 0
    for p in range(n):
        for q in range(p + 1, n):
            ox, oy = pos[q, 0] - pos[p, 0], pos[q, 1] - pos[p, 1]
            d = math.hypot(ox, oy)
            if 1e-9 < d < reach:
                ii[k], jj[k], ux[k], uy[k], dist[k] = p, q, ox / d, oy / d, d
                c0[k] = (vel[p, 0] - vel[q, 0]) * ux[k] + (vel[p, 1] - vel[q, 1]) * uy[k]
                k += 1
    limit = _limits(dist, c0, a_up, a, t_r, big_t, d_safe, separate, v_max)
    delta = np.zeros((n, 2))
    count = np.zeros(n, dtype=np.int64)
    for _ in range(iterations):
        delta[:] = 0.0
        count[:] = 0
        active = False
        for k in range(pairs):
            p, q = ii[k], jj[k]
            excess = (out[p, 0] - out[q, 0]) * ux[k] + (out[p, 1] - out[q, 1]) * uy[k] \
                - limit[k]
            if excess > 1e-9:
                active = True
                delta[p, 0] -= 0.5 * excess * ux[k]
                delta[p, 1] -= 0.5 * excess * uy[k]
                delta[q, 0] += 0.5 * excess * ux[k]
                delta[q, 1] += 0.5 * excess * uy[k]
                count[p] += 1
                count[q] += 1
        if not active:
            break
        for p in range(n):
            if count[p]:
                out[p, 0] += delta[p, 0] / count[p] * min(count[p], 2)
                out[p, 1] += delta[p, 1] / count[p] * min(count[p], 2)
                changed[p] = True
            speed = math.hypot(out[p, 0], out[p, 1])
            if speed > v_max:
                out[p, 0] *= v_max / speed
                out[p, 1] *= v_max / speed
    return changed


if numba is not None:
    _guard = numba.njit(cache=True)(_guard)


def brake_guard(positions: np.ndarray, velocities: np.ndarray, v: np.ndarray,
                cfg: BrakingConfig) -> tuple[np.ndarray, np.ndarray]:
    """Velocity targets ``v`` (N, 2) m/s with every pair's commanded closing speed brought
    within its :func:`closing_limit` (``positions`` (N, 2) m and ``velocities`` (N, 2) m/s:
    the state when the targets act); returns (v (N, 2), changed (N,) bool). Compiled
    (:func:`brake_guard_reference` is the same pair by pair in Python, its test oracle):
    0.42 ms for paper-49's 49 vehicles with noisy targets, on a machine at load 4-6 (the
    numpy version of the passes took 15.6 ms there)."""
    pos = np.ascontiguousarray(np.asarray(positions, dtype=float).reshape(-1, 2))
    vel = np.ascontiguousarray(np.asarray(velocities, dtype=float).reshape(-1, 2))
    out = np.array(v, dtype=float, copy=True).reshape(-1, 2)
    changed = _guard(pos, vel, out, cfg.reach, cfg.accel, cfg.decel, cfg.reaction, cfg.tick,
                     cfg.d_safe, cfg.separate, cfg.v_max, cfg.iterations)
    return out, np.asarray(changed, dtype=bool)


def brake_guard_reference(positions: np.ndarray, velocities: np.ndarray, v: np.ndarray,
                          cfg: BrakingConfig) -> tuple[np.ndarray, np.ndarray]:
    """:func:`brake_guard` written pair by pair, the test oracle."""
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    vel = np.asarray(velocities, dtype=float).reshape(-1, 2)
    out = np.array(v, dtype=float, copy=True).reshape(-1, 2)
    n = len(pos)
    changed = np.zeros(n, dtype=bool)
    for _ in range(cfg.iterations):
        delta = np.zeros((n, 2))
        count = np.zeros(n, dtype=int)
        for a in range(n):
            for b in range(a + 1, n):
                off = pos[b] - pos[a]
                d = math.hypot(off[0], off[1])
                if not (1e-9 < d < cfg.reach):
                    continue
                u = off / d
                c0 = float((vel[a] - vel[b]) @ u)
                excess = float((out[a] - out[b]) @ u) - float(closing_limit(d, c0, cfg))
                if excess > 1e-9:
                    delta[a] -= 0.5 * excess * u
                    delta[b] += 0.5 * excess * u
                    count[a] += 1
                    count[b] += 1
        if not count.any():
            break
        for a in range(n):
            if count[a]:
                out[a] += delta[a] / count[a] * min(count[a], 2)
                changed[a] = True
        speed = np.hypot(out[:, 0], out[:, 1])
        out *= np.minimum(1.0, cfg.v_max / np.maximum(speed, 1e-12))[:, None]
    return out, changed
