"""The control loop's prediction: each vehicle's state flown from its last sample through
the setpoints already sent to the instant a tick's setpoints act (:meth:`_predicted`),
to the tick's own instant for the log (:meth:`_nowcast`), and the residual of the
prediction one tick later (:meth:`_residual`), with each vehicle's response model
(:mod:`gcs.control.response`, :mod:`gcs.control.predict`).

:class:`Prediction` is a part of :class:`gcs.control.loop.FlockController` (a mixin): it
reads the controller's ``fleet``, ``cfg``, ``commanded``, ``response`` and keeps
``prediction_s``, ``residuals``, ``_inputs`` and ``_previous``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planner.config import FlockConfig
from planner.dynamics import speed_and_yaw, velocity_of

from ..mavlink.fleet import Vehicle
from ..mavlink.timesync import median_rtt
from .predict import MAX_WINDOW

__all__ = ["Prediction"]


class Prediction:
    """Predicted states, the nowcast and the residual (see the module docstring)."""

    def _predicted(self, fresh: list[Vehicle], at: float, fl: FlockConfig
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(positions (K, 2), velocities (K, 2), speed (K,), yaw (K,)) of ``fresh`` at
        clock time ``at``, predicted from their last samples
        (:func:`gcs.control.predict.propagate`)."""
        pos, vel, hdg = self.fleet.snapshot(fresh)
        speed, yaw = speed_and_yaw(vel, hdg)
        start = self.fleet.sample_start(fresh)
        slots = [v.slot for v in fresh]  # since: back to the shaped model's kept state too
        times, targets = self.commanded.history(slots, since=self.response.since(slots, start)
                                                if len(start) else 0.0)
        self.prediction_s.append(float(np.median(np.clip(at - start, 0.0, None))))
        self._inputs = (fresh, pos, speed, yaw, start, times, targets)
        p, s, a = self._fly(fresh, pos, speed, yaw, start, times, targets, at, fl)
        vel = velocity_of(s, a)
        if self.cfg.shaped_lead > 0:  # a slower airframe: plan further ahead
            shaped = self.response.shaped([v.slot for v in fresh])
            p = p + np.where(shaped[:, None], vel * self.cfg.shaped_lead, 0.0)
        return p, vel, s, a

    def _fly(self, vehicles: list[Vehicle], *args: Any) -> tuple[np.ndarray, ...]:
        """:func:`gcs.control.predict.propagate` with each vehicle's own response model."""
        return self.response.propagate(np.fromiter((v.slot for v in vehicles), dtype=np.intp,
                                                   count=len(vehicles)),
                                       [v.autopilot for v in vehicles], *args)

    def _nowcast(self, at: float, fl: FlockConfig
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """(positions, velocities, speed, yaw) of the last :meth:`_predicted` vehicles at
        the instant clock time ``at`` itself (not when a setpoint sent then acts): the same
        flight through the setpoints, to ``at`` less half the median TIMESYNC round trip
        (the downlink, taken as half of it). For the log: a sample that came late is
        placed where the vehicle was, not carried from its arrival. None before a plan."""
        if self._inputs is None:
            return None
        fresh, pos, speed, yaw, start, times, targets = self._inputs
        rtt = median_rtt(fresh)
        end = at - (0.5 * rtt if rtt is not None else 0.0)
        p, s, a = self._fly(fresh, pos, speed, yaw, start, times, targets, end, fl)
        return p, velocity_of(s, a), s, a

    def _residual(self, fl: FlockConfig) -> np.ndarray | None:
        """(K,) m for the last :meth:`_predicted` vehicles: how far each one's new sample
        lies from the prediction of it, made from its sample of the tick before flown
        through the setpoints sent to the new sample's own instant (NaN for a vehicle
        without a new sample or an earlier one within :data:`gcs.control.predict.MAX_WINDOW`).
        The predictor's error over one tick, as measured: near 0 where eq 1 is the
        airframe and TIMESYNC the delay; it grows with a wrong delay, lost setpoints or
        an airframe that flies otherwise. None before a plan."""
        if self._inputs is None:
            return None
        fresh, pos, speed, yaw, start = self._inputs[:5]
        slots = np.fromiter((v.slot for v in fresh), dtype=np.intp)
        out = np.full(len(fresh), np.nan)
        size = int(slots.max()) + 1 if len(slots) else 0
        prev = self._previous or (np.empty((0, 2)),) + (np.empty(0),) * 3
        grow = max(0, size - len(prev[3]))  # a vehicle joined (or the first tick): NaN rows
        prev = tuple(np.concatenate([x, np.full((grow,) + x.shape[1:], np.nan)])
                     for x in prev)
        p0, v0, a0, s0 = (x[slots] for x in prev)
        new = np.isfinite(s0) & (start > s0 + 1e-6) & (start - s0 <= MAX_WINDOW)
        if new.any():
            times, targets = self.commanded.history(slots[new], since=float(s0[new].min()))
            movers = [v for v, k in zip(fresh, new, strict=True) if k]
            q, _, _ = self._fly(movers, p0[new], v0[new], a0[new], s0[new], times, targets,
                                start[new], fl)
            out[new] = np.hypot(*(q - pos[new]).T)
            self.residuals.extend(out[new].tolist())
            self.response.observe(slots[new], [v.autopilot for v in movers],
                                  p0[new],
                                  velocity_of(v0[new], a0[new]), s0[new],
                                  velocity_of(speed[new], yaw[new]), start[new], times,
                                  targets, fl.v_max)
        # a start from the arrival (before the first TIMESYNC reply) is no base to measure
        timed = np.fromiter((v.timesync.phi is not None for v in fresh), dtype=bool,
                            count=len(fresh))
        for x, y in zip(prev, (pos, speed, yaw, np.where(timed, start, np.nan)), strict=True):
            x[slots] = y
        self._previous = prev
        return out
