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

__all__ = ["BrakingConfig", "distance_lost", "closing_limit", "brake_guard",
           "brake_guard_reference"]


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
    """m: pairs farther apart than this are not checked (D_c: at 15 m/s each, 30 m/s
    closing needs 21 m at the defaults)."""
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


def brake_guard(positions: np.ndarray, velocities: np.ndarray, v: np.ndarray,
                cfg: BrakingConfig) -> tuple[np.ndarray, np.ndarray]:
    """Velocity targets ``v`` (N, 2) m/s with every pair's commanded closing speed brought
    within its :func:`closing_limit` (``positions`` (N, 2) m and ``velocities`` (N, 2) m/s:
    the state when the targets act); returns (v (N, 2), changed (N,) bool). The pairs
    within ``reach`` are found once (O(N^2) distances, then O(pairs) per pass)."""
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    vel = np.asarray(velocities, dtype=float).reshape(-1, 2)
    out = np.array(v, dtype=float, copy=True).reshape(-1, 2)
    n = len(pos)
    changed = np.zeros(n, dtype=bool)
    if n < 2:
        return out, changed
    i, j = np.triu_indices(n, 1)
    off = pos[j] - pos[i]
    d = np.hypot(off[:, 0], off[:, 1])
    near = (d < cfg.reach) & (d > 1e-9)
    i, j, off, d = i[near], j[near], off[near], d[near]
    if not len(i):
        return out, changed
    unit = off / d[:, None]
    limit = closing_limit(d, np.einsum("pk,pk->p", vel[i] - vel[j], unit), cfg)
    for _ in range(cfg.iterations):
        rel = out[i] - out[j]
        excess = np.einsum("pk,pk->p", rel, unit) - limit
        over = excess > 1e-9
        if not over.any():
            break
        ii, jj = i[over], j[over]
        push = 0.5 * excess[over, None] * unit[over]
        count = np.bincount(ii, minlength=n) + np.bincount(jj, minlength=n)
        delta = np.zeros((n, 2))
        np.add.at(delta, ii, -push)
        np.add.at(delta, jj, push)
        moved = count > 0
        out[moved] += delta[moved] / count[moved, None] * _relax(count[moved])[:, None]
        changed |= moved
        speed = np.hypot(out[:, 0], out[:, 1])
        out *= np.minimum(1.0, cfg.v_max / np.maximum(speed, 1e-12))[:, None]
    return out, changed


def _relax(count: np.ndarray) -> np.ndarray:
    """Over-relaxation of an averaged correction: a vehicle in one active pair takes its
    whole share; in k pairs, the average times min(k, 2) (faster than plain averaging,
    still stable for the handful of pairs a crowded vehicle has)."""
    return np.minimum(count, 2).astype(float)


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
