"""The bridge's clock: vehicle (mission) seconds, scaled by the simulator's speedup.

Every duration the bridge reasons about - tick period ts, setpoint rate, link-loss and
staleness timeouts, arm and takeoff timeouts - is in vehicle seconds, the clock the
autopilots run on. With a simulator running ``speedup`` times faster than the wall
clock, one vehicle second is ``1 / speedup`` wall seconds, so the same mission is flown
at any speedup. Real vehicles: speedup 1.
"""

from __future__ import annotations

import asyncio
import time

__all__ = ["Clock"]


class Clock:
    """``now()``: vehicle seconds since the bridge started (monotonic)."""

    def __init__(self, speedup: float = 1.0) -> None:
        if not speedup > 0:
            raise ValueError("speedup must be > 0")
        self.speedup = float(speedup)
        """Vehicle seconds per wall second."""
        self.wall0 = time.monotonic()

    def now(self) -> float:
        """Vehicle seconds since start."""
        return (time.monotonic() - self.wall0) * self.speedup

    def wall(self, seconds: float) -> float:
        """Wall seconds of ``seconds`` vehicle seconds."""
        return seconds / self.speedup

    async def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` vehicle seconds."""
        await asyncio.sleep(max(0.0, seconds) / self.speedup)

    async def until(self, t: float) -> None:
        """Sleep until ``now() >= t``."""
        left = t - self.now()
        if left > 0:
            await asyncio.sleep(left / self.speedup)
