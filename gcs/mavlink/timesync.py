"""MAVLink TIMESYNC: each vehicle's clock offset plus downlink delay, and its round trip.

A vehicle stamps a sample with its own time ``time_boot`` (s since boot). A setpoint sent
at bridge clock time ``s`` acts from vehicle time ``s + phi``, where ``phi`` = (vehicle
clock - bridge clock) + downlink delay. TIMESYNC measures ``phi`` directly: the bridge
sends ts1 = its clock, the vehicle answers with tc1 = its own clock on arrival, so
``phi = tc1 - ts1`` (no symmetric-delay assumption). How the control loop uses ``phi`` to
predict each vehicle's state: :mod:`gcs.control.predict`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = ["TimeSync", "median_rtt"]


@dataclass
class TimeSync:
    """One vehicle's TIMESYNC samples: ``phi`` (s, see the module docstring) and the round
    trip (s), the last ``keep`` of each."""

    keep: int = 8
    phis: deque = field(default_factory=deque)
    rtts: deque = field(default_factory=deque)
    _phi: float | None = field(default=None, repr=False)
    """The estimate, computed once per reply (read per vehicle on every tick)."""
    _rtt: tuple[float, float] | None = field(default=None, repr=False)
    """(smallest, largest) recent round trip, s, computed once per reply."""

    def add(self, tc1_ns: int, ts1_ns: int, now: float) -> bool:
        """Record a reply (tc1, ts1 in ns, ``now`` the bridge clock s on arrival). Returns
        False (and records nothing) for a reply that is not ours or is implausible."""
        if tc1_ns <= 0 or ts1_ns <= 0:
            return False
        sent = ts1_ns * 1e-9
        rtt = now - sent
        # a reply within the same instant (lockstep: the simulator answers before the
        # bridge's clock moves) reads the request's 1 ns stamp offset as a round trip of -1 ns
        if not (-1e-6 <= rtt <= 10.0):
            return False
        rtt = max(rtt, 0.0)
        for q, x in ((self.phis, tc1_ns * 1e-9 - sent), (self.rtts, rtt)):
            q.append(x)
            while len(q) > self.keep:
                q.popleft()
        x = sorted(self.phis)
        if len(x) >= 3:
            x = x[1:-1]
        self._phi = sum(x) / len(x)
        self._rtt = (min(self.rtts), max(self.rtts))
        return True

    @property
    def phi(self) -> float | None:
        """The estimate of phi, s: the mean of the recent samples less the largest and the
        smallest (from 3 samples on), or None before a reply."""
        return self._phi

    @property
    def rtt(self) -> float | None:
        """The smallest recent round trip, s, or None."""
        return None if self._rtt is None else self._rtt[0]

    @property
    def rtt_max(self) -> float | None:
        """The largest recent round trip, s, or None."""
        return None if self._rtt is None else self._rtt[1]


def median_rtt(vehicles) -> float | None:
    """Median over ``vehicles`` (each with a ``timesync``) of their smallest recent round
    trip, s; None before any reply."""
    rtts = [v.timesync.rtt for v in vehicles if v.timesync.rtt is not None]
    return float(np.median(rtts)) if rtts else None
