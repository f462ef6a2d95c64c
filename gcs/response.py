"""Each vehicle's response to velocity setpoints, identified online, for the predictor.

The paper's airframe (eq 1, unit-gain velocity loop) is what :func:`gcs.predict.propagate`
flies. A multicopter autopilot answers otherwise: ArduCopter's GUIDED and PX4's offboard
velocity control slew the velocity at a limited acceleration (WPNAV_ACCEL 2.5 m/s^2, PX4
MPC_ACC_HOR 3 m/s^2) with a smooth start and end. Two numbers are enough to predict that
over a tick: a time constant ``tau`` and an acceleration limit ``accel_max``,

    dV/dt = (V* - V) / tau, its length limited to accel_max      (V, V* (2,) m/s)

with the speed at most the scenario's V_max. :class:`ResponseModels` keeps, per vehicle
(fleet slot), a score for each candidate (tau, accel_max) of a small grid: at every tick
each candidate flies the vehicle's previous sample to its new one through the setpoints
sent, and its velocity error is added to the score (older ticks fade by ``forget``). The
candidate with the lowest score predicts that vehicle. The start is the autopilot's prior
(ArduPilot: tau 0.7 s, 2.5 m/s^2; PX4: 0.7 s, 3 m/s^2; anything else: eq 1). The
candidate (1 s, unlimited) is eq 1 itself: a vehicle that picks it is flown by
:func:`gcs.predict.propagate` exactly as before (the ideal airframe keeps its predictor).

Pure numpy; arrays (K, 2) m and m/s North/East, (K,) per vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.config import FlockConfig
from planner.dynamics import speed_yaw_of, velocity_of, wrap_angle

from .predict import MAX_BACK, MAX_WINDOW, propagate

__all__ = ["Response", "PRIORS", "CANDIDATES", "ResponseModels", "propagate_lag"]


@dataclass(frozen=True)
class Response:
    """One response model."""

    tau: float
    """Velocity time constant, s (> 0)."""
    accel_max: float
    """Acceleration limit, m/s^2 (> 0; inf: none)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tau) and self.tau > 0):
            raise ValueError(f"tau must be a number > 0 s, not {self.tau!r}")
        if not (self.accel_max > 0):
            raise ValueError(f"accel_max must be > 0 m/s^2, not {self.accel_max!r}")

    @property
    def is_eq1(self) -> bool:
        """The paper's airframe (tau 1 s, no acceleration limit)."""
        return self.tau == 1.0 and math.isinf(self.accel_max)


EQ1 = Response(1.0, math.inf)
PRIORS: dict[str, Response] = {"ardupilot": Response(0.7, 2.5), "px4": Response(0.7, 3.0)}
"""Starting model by autopilot (the autopilots' default acceleration limits); others: eq 1."""
CANDIDATES: tuple[Response, ...] = (EQ1, Response(0.5, math.inf), Response(0.7, math.inf)) + \
    tuple(Response(t, a) for t in (0.35, 0.5, 0.7, 1.0, 1.4)
          for a in (1.5, 2.0, 2.5, 3.0, 4.0, 6.0))
"""The grid identified over (eq 1 first: it wins a tie, e.g. a flight that never reaches
an acceleration limit)."""


def propagate_lag(positions: np.ndarray, vel: np.ndarray, start: np.ndarray,
                  times: np.ndarray, targets: np.ndarray, end: np.ndarray, tau: np.ndarray,
                  accel_max: np.ndarray, v_max: float, step: float = 0.05
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Fly each row from its sample to ``end`` with the lag model.

    ``positions``, ``vel`` (K, 2); ``start``, ``end`` (K,) s bridge clock (as
    :func:`gcs.predict.propagate`: setpoint ``targets[m]`` (M, K, 2) sent at ``times[m]``
    (M,), held until the next; before ``times[0]`` and for NaN, the vehicle keeps its
    velocity); ``tau``, ``accel_max`` (K,); speeds capped at ``v_max`` m/s. The window is
    at most :data:`MAX_WINDOW` s, a sample newer than ``end`` is carried back straight (at
    most :data:`MAX_BACK` s). Heun steps of at most ``step`` s. Returns (positions,
    velocities) at ``end``.
    """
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
    rows = np.arange(len(p))
    n = int(math.ceil(float(np.max(end - t, initial=0.0)) / step - 1e-9))
    for _ in range(n):
        h = np.minimum(step, end - t)
        m = np.searchsorted(times, t + 1e-9, side="right") - 1
        vt = targets[np.maximum(m, 0), rows] if len(times) else v
        keep = (m < 0) | ~np.isfinite(vt).all(axis=1)
        vt = np.where(keep[:, None], v, vt)
        a1 = _accel(v, vt, tau, accel_max)
        v1 = _cap(v + a1 * h[:, None], v_max)
        a2 = _accel(v1, vt, tau, accel_max)
        v2 = _cap(v + 0.5 * (a1 + a2) * h[:, None], v_max)
        p = p + 0.5 * (v + v2) * h[:, None]
        v, t = v2, t + h
    return p, v


def _accel(v: np.ndarray, vt: np.ndarray, tau: np.ndarray, accel_max: np.ndarray
           ) -> np.ndarray:
    a = (vt - v) / tau[:, None]
    n = np.hypot(a[:, 0], a[:, 1])
    return a * np.minimum(1.0, accel_max / np.maximum(n, 1e-12))[:, None]


def _cap(v: np.ndarray, v_max: float) -> np.ndarray:
    n = np.hypot(v[:, 0], v[:, 1])
    return v * np.minimum(1.0, v_max / np.maximum(n, 1e-12))[:, None]


class ResponseModels:
    """The response model of each vehicle (by fleet slot), identified online."""

    def __init__(self, forget: float = 0.9, prior_weight: float = 0.5) -> None:
        if not 0.0 < forget < 1.0:
            raise ValueError(f"forget must be in (0, 1), not {forget!r}")
        self.forget = float(forget)
        """Each tick's score is multiplied by this before the new error is added."""
        self.prior_weight = float(prior_weight)
        """(m/s)^2 of head start the prior gets over the other candidates."""
        self._tau = np.array([c.tau for c in CANDIDATES])
        self._acc = np.array([c.accel_max for c in CANDIDATES])
        self._scores = np.zeros((0, len(CANDIDATES)))
        self._autopilot: list[str] = []

    def _grow(self, slots: np.ndarray, autopilots: list[str]) -> None:
        size = int(slots.max()) + 1 if len(slots) else 0
        if size > len(self._scores):
            self._scores = np.concatenate(
                [self._scores, np.full((size - len(self._scores), len(CANDIDATES)), np.nan)])
            self._autopilot += [""] * (size - len(self._autopilot))
        for s, ap in zip(slots, autopilots, strict=True):
            if np.isnan(self._scores[s, 0]):
                prior = PRIORS.get(ap, EQ1)
                self._scores[s] = self.prior_weight
                self._scores[s, CANDIDATES.index(prior)] = 0.0
                self._autopilot[s] = ap

    def shaped(self, slots) -> np.ndarray:
        """(K,) bool: True where vehicle ``slots[k]`` is predicted with a lag model (an
        autopilot's shaped response), False where with eq 1."""
        return np.fromiter((not self.model(int(s)).is_eq1 for s in slots), dtype=bool,
                           count=len(slots))

    def model(self, slot: int) -> Response:
        """The model vehicle ``slot`` is predicted with."""
        if slot >= len(self._scores) or np.isnan(self._scores[slot, 0]):
            return EQ1
        return CANDIDATES[int(np.argmin(self._scores[slot]))]

    def propagate(self, slots: np.ndarray, autopilots: list[str], positions: np.ndarray,
                  speed: np.ndarray, yaw: np.ndarray, start: np.ndarray, times: np.ndarray,
                  targets: np.ndarray, end: float | np.ndarray, cfg: FlockConfig
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:func:`gcs.predict.propagate` for the vehicles in ``slots`` (K,), each with its
        model: eq 1 where that is the model, :func:`propagate_lag` elsewhere. Same
        arguments and result (positions (K, 2), speed (K,), yaw (K,))."""
        slots = np.asarray(slots, dtype=np.intp)
        self._grow(slots, autopilots)
        models = [self.model(int(s)) for s in slots]
        eq1 = np.fromiter((m.is_eq1 for m in models), dtype=bool, count=len(models))
        p, s, a = propagate(positions, speed, yaw, start, times, targets, end, cfg) \
            if eq1.all() else (np.array(positions, dtype=float).reshape(-1, 2),
                               np.array(speed, dtype=float), np.array(yaw, dtype=float))
        if eq1.all():
            return p, s, a
        endk = np.broadcast_to(np.asarray(end, dtype=float), s.shape)
        if eq1.any():
            q = propagate(p[eq1], s[eq1], a[eq1], start[eq1], times, targets[:, eq1],
                          endk[eq1], cfg)
            p[eq1], s[eq1], a[eq1] = q
        lag = ~eq1
        tau = np.array([m.tau for m, k in zip(models, lag, strict=True) if k])
        acc = np.array([m.accel_max for m, k in zip(models, lag, strict=True) if k])
        pl, vl = propagate_lag(p[lag], velocity_of(s[lag], a[lag]), start[lag], times,
                               targets[:, lag], endk[lag], tau, acc, cfg.v_max)
        sl, yl = speed_yaw_of(vl)
        p[lag], s[lag], a[lag] = pl, sl, np.where(sl > 1e-3, yl, a[lag])
        return p, s, wrap_angle(a)

    def observe(self, slots: np.ndarray, autopilots: list[str], p0: np.ndarray,
                v0: np.ndarray, s0: np.ndarray, v1: np.ndarray, s1: np.ndarray,
                times: np.ndarray, targets: np.ndarray, v_max: float) -> None:
        """Score every candidate on each vehicle's last interval: its sample (``p0``,
        velocity ``v0`` (K, 2), bridge time ``s0`` (K,)) flown to the next sample's time
        ``s1`` through the setpoints (``times``, ``targets`` (M, K, 2)); the error is the
        distance to the new velocity ``v1`` (K, 2), (m/s)^2."""
        slots = np.asarray(slots, dtype=np.intp)
        if not len(slots):
            return
        self._grow(slots, autopilots)
        k, c = len(slots), len(CANDIDATES)
        rep = np.repeat(np.arange(k), c)  # rows vehicle-major: (k0 c0, k0 c1, ...)
        _, v = propagate_lag(p0[rep], v0[rep], s0[rep], times, targets[:, rep], s1[rep],
                             np.tile(self._tau, k), np.tile(self._acc, k), v_max)
        err = np.sum((v - v1[rep]) ** 2, axis=1).reshape(k, c)
        # eq 1 within its speed band is the unit-gain lag: the same error, as it should be
        self._scores[slots] = self._scores[slots] * self.forget + err
