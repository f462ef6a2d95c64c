"""The flight log: the flock phase's time series as the control loop flew it.

:class:`FlightLog` holds, per tick and per participating vehicle, what the bridge saw,
planned and sent (NaN rows while a vehicle was left out), with the tick's latency, CPU
and overrun level; :meth:`FlightLog.as_run` gives the series
:func:`planner.metrics.summarise` reads (the shape of :class:`planner.runner.RunResult`'s
metrics input), and :func:`planner.metrics.save_run` writes it as a run file.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planner.runner import RunResult

__all__ = ["FlightLog", "TickRecord", "LOG_WEIGHTS_MAX"]

LOG_WEIGHTS_MAX = 100
"""Largest flock whose weight matrices the flight log keeps (above it, an (N, N)
matrix a tick costs more memory than the figures are worth)."""


@dataclass
class FlightLog:
    """Time series of the flock phase, over P participating vehicles (rows NaN while a
    vehicle was left out). K ticks planned, K+1 samples at t = 0, ts, ..., K ts.

    The fields of a :class:`planner.runner.RunResult` (an offline run's series), with the
    same names and units: t (K+1,) mission s; positions (K+1, P, 2) m; velocities
    (K+1, P, 2) m/s; speed, yaw, delta (K+1, P); dcore (K+1,); v_target (K, P, 2) m/s,
    as sent; obj1, obj2 (K, P); weights (K, P, P), empty (K, 0, 0) above
    :data:`LOG_WEIGHTS_MAX` vehicles (the matrix is P^2 a tick, 2.9 GB for a
    1000-vehicle mission); obstacle (K+1,); obstacles (M, 3); wall_time; meta. Then what
    only a live flight has: the sysids, who was in each tick, each tick's latency, cost
    and overrun level. :meth:`as_run` gives the RunResult of the vehicles present
    throughout, which the metrics and the run files take."""

    sysids: list[int]
    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    speed: np.ndarray
    yaw: np.ndarray
    delta: np.ndarray
    dcore: np.ndarray
    v_target: np.ndarray
    weights: np.ndarray
    obj1: np.ndarray
    obj2: np.ndarray
    obstacle: np.ndarray
    included: np.ndarray
    """(K+1, P) bool: the vehicle was in the tick's plan."""
    latency: np.ndarray
    """(K,) wall s from the snapshot to the last setpoint sent."""
    obstacles: np.ndarray
    plan_latency: np.ndarray | None = None
    """(K,) wall s inside plan_tick alone."""
    tick_cpu: np.ndarray | None = None
    """(K,) CPU s the bridge's thread spent from the snapshot to the last setpoint sent (the
    tick's own cost: on a busy machine its wall latency also counts the waits for a core)."""
    residual: np.ndarray | None = None
    """(K, P) m: each vehicle's prediction residual at tick k (NaN where none was
    measured; :meth:`FlockController._residual`)."""
    late: np.ndarray | None = None
    """(K,) vehicle s each tick's sends were past its instant (negative: early, the lead;
    the overrun levels of :func:`gcs.control.guard.overrun_level`)."""
    level: np.ndarray | None = None
    """(K,) the overrun level each tick was flown at (0 on time, 1 caution, 2 hold; -1
    not flown)."""
    overrun: dict = field(default_factory=dict)
    """The degradations counted (:class:`gcs.control.guard.OverrunStats`)."""
    link_bytes: tuple[int, int] = (0, 0)
    """(received, sent) bytes on the participants' links during the flock phase."""
    setpoints_sent: int = 0
    guarded: int = 0
    """Setpoints the guard had to replace or scale."""
    missed_ticks: int = 0
    """Ticks skipped because the loop was more than one ts late."""
    holds: list = field(default_factory=list)
    """(mission t, vehicle s held) for every operator hold: the mission clock stops."""
    stale_reports: list = field(default_factory=list)
    """(mission t, sysid, reason) for every vehicle left out of a tick."""
    wall_time: float = 0.0
    cpu_time: float = 0.0
    """CPU seconds of the bridge's process during the flock phase."""
    meta: dict = field(default_factory=dict)

    @classmethod
    def empty(cls, sysids: list[int], k: int, obstacles: np.ndarray, ts: float) -> FlightLog:
        p = len(sysids)
        nan = np.nan
        wshape = (k, p, p) if p <= LOG_WEIGHTS_MAX else (k, 0, 0)
        return cls(sysids=list(sysids), t=np.arange(k + 1) * ts,
                   positions=np.full((k + 1, p, 2), nan), velocities=np.full((k + 1, p, 2), nan),
                   speed=np.full((k + 1, p), nan), yaw=np.full((k + 1, p), nan),
                   delta=np.full((k + 1, p), nan), dcore=np.full(k + 1, nan),
                   v_target=np.full((k, p, 2), nan), weights=np.full(wshape, nan),
                   obj1=np.full((k, p), nan), obj2=np.full((k, p), nan),
                   obstacle=np.full(k + 1, -1), included=np.zeros((k + 1, p), dtype=bool),
                   latency=np.full(k, nan), obstacles=np.asarray(obstacles, float).reshape(-1, 3),
                   plan_latency=np.full(k, nan), tick_cpu=np.full(k, nan),
                   residual=np.full((k, p), nan),
                   late=np.full(k, nan), level=np.full(k, -1))

    def truncated(self, k: int) -> FlightLog:
        """The log up to sample ``k`` (a flight stopped early)."""
        s1, s0 = slice(0, k + 1), slice(0, k)
        return replace(self, t=self.t[s1], positions=self.positions[s1],
                       velocities=self.velocities[s1], speed=self.speed[s1], yaw=self.yaw[s1],
                       delta=self.delta[s1], dcore=self.dcore[s1], v_target=self.v_target[s0],
                       weights=self.weights[s0], obj1=self.obj1[s0], obj2=self.obj2[s0],
                       obstacle=self.obstacle[s1], included=self.included[s1],
                       latency=self.latency[s0], plan_latency=self.plan_latency[s0],
                       tick_cpu=None if self.tick_cpu is None else self.tick_cpu[s0],
                       residual=self.residual[s0],
                       late=None if self.late is None else self.late[s0],
                       level=None if self.level is None else self.level[s0])

    def executed(self) -> np.ndarray:
        """Samples actually taken (a missed tick leaves its row empty), bool (K+1,)."""
        return self.included.any(axis=1)

    def survivors(self) -> np.ndarray:
        """Columns of the vehicles included at every sample taken."""
        rows = self.executed()
        if not rows.any():
            return np.zeros(0, dtype=np.intp)
        return np.flatnonzero(self.included[rows].all(axis=0))

    def as_run(self) -> RunResult:
        """The survivors' series at the samples taken, as an offline run's
        (:func:`planner.metrics.summarise`, :func:`planner.metrics.save_run`); its meta
        names the survivors' sysids."""
        cols, rows = self.survivors(), self.executed()
        ticks = rows[:len(self.v_target)]
        pick, tpick = np.ix_(rows, cols), np.ix_(ticks, cols)
        w = self.weights[ticks]
        if w.shape[1]:
            w = w[:, cols][:, :, cols]
        return RunResult(
            t=self.t[rows], positions=self.positions[rows][:, cols],
            velocities=self.velocities[rows][:, cols], speed=self.speed[pick],
            yaw=self.yaw[pick], delta=self.delta[pick], dcore=self.dcore[rows],
            v_target=self.v_target[ticks][:, cols], weights=w, obj1=self.obj1[tpick],
            obj2=self.obj2[tpick], obstacle=self.obstacle[rows], obstacles=self.obstacles,
            wall_time=self.wall_time,
            meta=dict(self.meta, sysids=[self.sysids[c] for c in cols]))


@dataclass
class TickRecord:
    """What one tick saw, planned and sent, over its K fresh vehicles, for the tick's
    subscribers (:attr:`gcs.control.loop.FlockController.tick_hooks`: the progress log, the
    recording, the table, the bus). Arrays in the fleet frame, m, m/s, rad."""

    cols: np.ndarray
    """(K,) the vehicles' columns in the flight log."""
    positions: np.ndarray
    """(K, 2) m at the tick's instant (nowcast after the sends where the bridge predicts)."""
    speed: np.ndarray
    """(K,) m/s."""
    yaw: np.ndarray
    """(K,) rad."""
    fresh: list[Any] = field(default_factory=list)
    """The K vehicles (:class:`gcs.mavlink.fleet.Vehicle`)."""
    stale: list[Any] = field(default_factory=list)
    """The participants left out of this tick."""
    final: bool = False
    """The last sample: desired yaw only, nothing planned or sent."""
    delta: np.ndarray | None = None
    """(K,) desired yaw, rad."""
    plan_positions: np.ndarray | None = None
    """(K, 2) m the plan started from (each state predicted to when its setpoint acts)."""
    plan_velocities: np.ndarray | None = None
    plan_yaw: np.ndarray | None = None
    v_target: np.ndarray | None = None
    """(K, 2) m/s as sent."""
    obj1: np.ndarray | None = None
    obj2: np.ndarray | None = None
    efv: np.ndarray | None = None
    residual: np.ndarray | None = None
    """(K,) m: each vehicle's prediction residual (NaN where none was measured)."""
    min_distance: float | None = None
    """m, the tick's closest pair (set by :func:`gcs.record.progress.watch_tick`)."""

    @property
    def sysids(self) -> list[int]:
        return [v.sysid for v in self.fresh]

