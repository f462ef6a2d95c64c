"""The bridge's clock: vehicle (mission) seconds, scaled by the simulator's speedup.

Every duration the bridge reasons about - tick period ts, setpoint rate, link-loss and
staleness timeouts, arm and takeoff timeouts - is in vehicle seconds, the clock the
autopilots run on. With a simulator running ``speedup`` times faster than the wall
clock, one vehicle second is ``1 / speedup`` wall seconds, so the same mission is flown
at any speedup. Real vehicles: speedup 1.

A simulator that cannot keep its speedup lets its clock slip. With ``follow`` (used with
``--sitl``, where every vehicle runs on the simulator's one clock) the bridge's clock
follows the vehicles' ``time_boot_ms`` (:meth:`Clock.observe`): the offset between
vehicle time and scaled wall time is estimated as the largest sample over the last
0.25-0.5 wall s (a sample is late by its transport latency, never early), and the clock
never runs backwards - it stalls while the simulator catches up.
"""

from __future__ import annotations

import asyncio
import math
import time

__all__ = ["Clock"]

_BUCKET = 0.25
"""Wall s per bucket of offset samples."""


class Clock:
    """``now()``: vehicle seconds since the bridge started (monotonic)."""

    def __init__(self, speedup: float = 1.0, follow: bool = False) -> None:
        if not speedup > 0:
            raise ValueError("speedup must be > 0")
        self.speedup = float(speedup)
        """Vehicle seconds per wall second."""
        self.follow = follow
        """Follow the vehicles' clock (see the module docstring)."""
        self.wall0 = time.monotonic()
        self._first: float | None = None
        self._offset = 0.0
        self._bucket = -1
        self._cur = -math.inf
        self._prev = -math.inf
        self._last = 0.0
        self.slip = 0.0
        """Vehicle s the followed clock is behind scaled wall time (the simulator's lag)."""

    def _raw(self) -> float:
        return (time.monotonic() - self.wall0) * self.speedup

    def observe(self, vehicle_time: float) -> None:
        """A vehicle's own time (s since its boot) just received."""
        if not self.follow:
            return
        w = time.monotonic() - self.wall0
        theta = vehicle_time - w * self.speedup
        b = int(w / _BUCKET)
        if b != self._bucket:
            self._prev = self._cur if b == self._bucket + 1 else -math.inf
            self._bucket, self._cur = b, theta
        elif theta > self._cur:
            self._cur = theta
        est = max(self._cur, self._prev)
        if self._first is None:
            self._first = est
        self._offset = est - self._first
        self.slip = max(0.0, -self._offset)

    def now(self) -> float:
        """Vehicle seconds since start."""
        t = self._raw() + self._offset
        if t < self._last:
            return self._last
        self._last = t
        return t

    def wall(self, seconds: float) -> float:
        """Wall seconds of ``seconds`` vehicle seconds."""
        return seconds / self.speedup

    async def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` vehicle seconds."""
        await self.until(self.now() + seconds)

    async def until(self, t: float) -> None:
        """Sleep until ``now() >= t``."""
        while True:
            left = t - self.now()
            if left <= 0:
                return
            await asyncio.sleep(left / self.speedup)
