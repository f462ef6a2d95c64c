"""Latency compensation: each vehicle's state when the tick's setpoint reaches it.

Over a link with delay, a tick plans from positions that are old (the uplink) and its
setpoints act late (the downlink). The flock's separation term closes a loop through
both: at 200 ms each way the 49-UAV crossing of eq 23 collided (docs/reliability.md).
The bridge knows what it commanded in between, so it plans from a prediction (a Smith
predictor): the last measured state, flown forward through the setpoints already sent,
with the planner's own model of the airframe (eq 1, :func:`planner.dynamics.derivative`).

Clocks. A vehicle stamps a sample with its own time ``time_boot`` (s since boot). A
setpoint sent at bridge clock time ``s`` acts from vehicle time ``s + phi``, where
``phi`` = (vehicle clock - bridge clock) + downlink delay. MAVLink's TIMESYNC measures
``phi`` directly: the bridge sends ts1 = its clock, the vehicle answers with tc1 = its
own clock on arrival, so ``phi = tc1 - ts1`` (no symmetric-delay assumption). ``phi``
is one way (the downlink), so its jitter is the jitter the setpoints meet too, and it
comes in spikes no recent reply foretells: the estimate is the mean of the last 8
replies less the largest and the smallest (one wild reply moves nothing). On the
simulator's 200 ms links that predicted the next reply best of the filters tried (rms
error 26-60 ms at speedup 10, 6 ms at real time) and moved least between replies; the
minimum of the last 3, NTP's filter for a round trip's asymmetric queueing, took every
setpoint for the fastest one (13-21 ms early) and jumped by up to 380 ms when a spike
aged out (docs/reliability.md). A sample
taken at vehicle time ``tau`` is therefore overtaken by setpoints sent from bridge time
``tau - phi`` on, and the new setpoint, sent at ``end``, is the first that sees the
state at ``end`` (bridge clock) - the instant :func:`propagate` predicts.

Pure numpy, no I/O: :class:`gcs.mavlink.timesync.TimeSync` keeps one vehicle's clock
samples, :class:`Commanded` the setpoints sent at recent ticks, :func:`propagate` flies the model.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from planner.config import FlockConfig
from planner.dynamics import velocity_of, wrap_angle
from planner.kernels import integrate_rows, integrate_schedule

__all__ = ["Commanded", "propagate", "warm_up", "MAX_WINDOW", "MAX_BACK"]

MAX_WINDOW = 2.0
"""Longest prediction, s: a sample older than this is flown forward only this far (the
control loop leaves a vehicle out of the plan after ``stale_after`` = 1 s anyway)."""
MAX_BACK = 0.5
"""Longest carry backwards, s (a sample newer than the instant asked for: a resumed or
airborne start whose mission time 0 is already past)."""


class Commanded:
    """The setpoints the control loop sent at its recent ticks, by fleet slot.

    ``record(t, slots, v)``: at bridge clock ``t`` s the vehicles in ``slots`` (K,) were
    sent ``v`` (K, 2) m/s (held until the next record). ``clear()`` forgets them (after a
    hold: the vehicles flew their hold mode, not these)."""

    def __init__(self, keep: int = 8) -> None:
        self._ticks: deque[tuple[float, np.ndarray]] = deque(maxlen=keep)
        """(t, (slots + 1, 2) m/s by slot, NaN for slots not sent one)."""

    def record(self, t: float, slots, v: np.ndarray) -> None:
        idx = np.fromiter(slots, dtype=np.intp)
        dense = np.full((int(idx.max()) + 1 if len(idx) else 0, 2), np.nan)
        dense[idx] = np.asarray(v, dtype=float).reshape(-1, 2)
        self._ticks.append((float(t), dense))

    def clear(self) -> None:
        self._ticks.clear()

    def __len__(self) -> int:
        return len(self._ticks)

    def history(self, slots, since: float = -math.inf) -> tuple[np.ndarray, np.ndarray]:
        """(times (M,) s ascending, targets (M, K, 2) m/s, NaN where a slot was not sent
        one at that tick) for the vehicles in ``slots`` (K,): the ticks held at or after
        ``since`` s (the last one before it and every later one)."""
        idx = np.fromiter(slots, dtype=np.intp)
        ticks = list(self._ticks)
        first = 0
        for m, (t, _) in enumerate(ticks):
            if t <= since:
                first = m
        ticks = ticks[first:]
        times = np.array([t for t, _ in ticks], dtype=float)
        targets = np.full((len(ticks), len(idx), 2), np.nan)
        for m, (_, dense) in enumerate(ticks):
            ok = idx < len(dense)
            targets[m, ok] = dense[idx[ok]]
        return times, targets


def propagate(positions: np.ndarray, speed: np.ndarray, yaw: np.ndarray, start: np.ndarray,
              times: np.ndarray, targets: np.ndarray, end: float | np.ndarray,
              cfg: FlockConfig, max_step: float = 0.1, piecewise: bool = False
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fly each vehicle from its own sample to ``end`` through the setpoints sent.

    ``positions`` (K, 2) m, ``speed`` (K,) m/s, ``yaw`` (K,) rad: the samples; ``start``
    (K,) s: bridge clock time from which setpoints sent act on each sample (``time_boot
    - phi``); ``times`` (M,) s ascending and ``targets`` (M, K, 2) m/s: setpoint
    ``targets[m]`` sent at ``times[m]``, held until ``times[m + 1]`` (the last until
    ``end``); ``end``: one clock time s, or (K,) one per vehicle. Before ``times[0]``,
    and for a NaN target, a vehicle keeps its velocity. A vehicle slower than V_min
    (hovering, not yet flocking; eq 1 does not hold there) flies straight at its sampled
    velocity. Each window is at most :data:`MAX_WINDOW` s; a sample newer than ``end`` is
    carried back straight, at most :data:`MAX_BACK` s. RK4 on eq 1 in steps of at most
    ``max_step`` s: one compiled call (:func:`planner.kernels.integrate_schedule`), or with
    ``piecewise`` (and without numba) :func:`planner.kernels.integrate_rows` once per
    setpoint interval, the straightforward version kept as its oracle; returns (positions
    (K, 2), speed (K,), yaw (K,)) at ``end``.
    """
    p = np.array(positions, dtype=float).reshape(-1, 2)
    v = np.array(speed, dtype=float).reshape(-1)
    a = np.array(yaw, dtype=float).reshape(-1)
    end = np.broadcast_to(np.asarray(end, dtype=float), v.shape)
    start = np.maximum(np.asarray(start, dtype=float).reshape(-1), end - MAX_WINDOW)
    times = np.asarray(times, dtype=float).reshape(-1)
    targets = np.asarray(targets, dtype=float).reshape(len(times), len(p), 2)
    slow = v < cfg.v_min * 0.9
    back = ~slow & (start > end)
    straight = slow | back  # outside eq 1 (slow), or a sample newer than ``end``
    if straight.any():
        d = np.clip(end[straight] - start[straight], -MAX_BACK, None)
        p[straight] += velocity_of(v[straight], a[straight]) * d[:, None]
    model = ~straight
    if not model.any():
        return p, v, wrap_angle(a)
    fast = None if piecewise else integrate_schedule(
        p[model], v[model], a[model], start[model], times, targets[:, model], end[model],
        cfg, max_step)
    if fast is not None:
        p[model], v[model], a[model] = fast
        return p, v, wrap_angle(a)
    pm, vm, am, s0, e0 = p[model], v[model], a[model], start[model], end[model]
    bounds = np.concatenate([[-math.inf], times, [math.inf]])
    for j in range(len(bounds) - 1):
        lo, hi = np.maximum(bounds[j], s0), np.minimum(bounds[j + 1], e0)
        d = np.clip(hi - lo, 0.0, None)
        if not (d > 0.0).any():
            continue
        own = velocity_of(vm, am)
        vt = own if j == 0 else targets[j - 1][model]
        vt = np.where(np.isfinite(vt).all(axis=1)[:, None], vt, own)
        go = d > 0.0  # a row this interval does not reach is left as it is
        pm[go], vm[go], am[go] = integrate_rows(pm[go], vm[go], am[go], vt[go], d[go], cfg,
                                                max_step)
    p[model], v[model], a[model] = pm, vm, am
    return p, v, wrap_angle(a)


def warm_up(cfg: FlockConfig | None = None) -> None:
    """One tiny prediction, so the compiled kernel is built (about 1 s the first time on a
    machine, then cached) before a flight's first tick rather than during it."""
    propagate(np.zeros((1, 2)), np.array([10.0]), np.zeros(1), np.zeros(1), np.zeros(1),
              np.array([[[10.0, 0.0]]]), 0.2, cfg or FlockConfig())
