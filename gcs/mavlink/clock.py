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

With ``lockstep`` (the built-in simulator in lockstep, :mod:`gcs.mavlink.lockstep`) the clock is
the simulator's: it stands still between the simulator's reports (:meth:`Clock.advance`)
and every :meth:`Clock.until` waits for the report that reaches its time, so a tick is
never late however slowly the machine runs. :meth:`Clock.next_deadline` tells the
lockstep driver how far the simulator may step before the bridge has something to do.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math
import time

__all__ = ["Clock"]

_BUCKET = 0.25
"""Wall s per bucket of offset samples."""
_EPS = 2e-6
"""Lockstep: a time within 2 us of the simulator's counts as reached (its reports and
the grants are whole microseconds)."""


class Clock:
    """``now()``: vehicle seconds since the bridge started (monotonic)."""

    def __init__(self, speedup: float = 1.0, follow: bool = False,
                 lockstep: bool = False) -> None:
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
        self.lockstep = lockstep
        """The clock is the simulator's reports (see the module docstring)."""
        self.origin: float | None = None
        """Lockstep: the simulator's time (s since its boot) at the bridge's time 0."""
        self._t = 0.0
        self._waiters: list[tuple[float, int, asyncio.Future]] = []
        self._seq = itertools.count()
        self._polls: list[asyncio.Future] = []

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
        if self.lockstep:
            return self._t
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
            if self.lockstep:
                if self._t + _EPS >= t:
                    return
                fut = asyncio.get_running_loop().create_future()
                heapq.heappush(self._waiters, (t, next(self._seq), fut))
                await fut
                continue
            left = t - self.now()
            if left <= 0:
                return
            await asyncio.sleep(left / self.speedup)

    # ------------------------------------------------------------------ lockstep
    def advance(self, sim_time: float) -> None:
        """Lockstep: the simulator reports ``sim_time`` (s since its boot) reached; wake
        every :meth:`until` whose time has come."""
        if self.origin is None:
            self.origin = sim_time
        t = sim_time - self.origin
        if t > self._t:
            self._t = t
        w = self._waiters
        while w and (w[0][0] <= self._t + _EPS or w[0][2].done()):
            fut = heapq.heappop(w)[2]
            if not fut.done():
                fut.set_result(None)
        self._wake_polls()

    def _wake_polls(self) -> None:
        polls, self._polls = self._polls, []
        for fut in polls:
            if not fut.done():
                fut.set_result(None)

    def next_deadline(self) -> float | None:
        """Lockstep: the earliest time an :meth:`until` waits for (None: none waits)."""
        w = self._waiters
        while w and w[0][2].done():  # cancelled sleeps
            heapq.heappop(w)
        return w[0][0] if w else None

    def leave_lockstep(self) -> None:
        """Run on the (scaled) wall clock from the time reached: the simulator is gone."""
        if not self.lockstep:
            return
        self.lockstep = False
        self.follow = False
        self.wall0 = time.monotonic() - self._t / self.speedup
        self._offset = 0.0
        self._last = self._t
        for _, _, fut in self._waiters:
            if not fut.done():
                fut.set_result(None)
        self._waiters.clear()
        self._wake_polls()

    def wall_now(self) -> float:
        """Seconds for command timeouts: the monotonic clock, or in lockstep the vehicles'
        own seconds. A command then times out after as much of the vehicle's time at any
        speedup as at real time (at 10x a 1 s timeout is not 10 s of the vehicle's, past
        ArduCopter's 10 s auto-disarm), so a lossy flight is the same flight at any speedup,
        and a stalled machine times nothing out."""
        return self._t if self.lockstep else time.monotonic()

    async def wait_for(self, aw, timeout: float):
        """``asyncio.wait_for(aw, timeout)``, ``timeout`` in :meth:`wall_now` seconds."""
        if not self.lockstep:
            return await asyncio.wait_for(aw, timeout)
        task = asyncio.ensure_future(aw)
        timer = asyncio.ensure_future(self.sleep(timeout))
        try:
            await asyncio.wait({task, timer}, return_when=asyncio.FIRST_COMPLETED)
        except asyncio.CancelledError:
            task.cancel()
            raise
        finally:
            timer.cancel()
        if task.done():
            return task.result()
        task.cancel()
        raise TimeoutError

    async def poll(self, wall: float = 0.01) -> None:
        """Wait a moment before looking again: ``wall`` s, or in lockstep until the
        simulator's next report (so what is seen then is the same on any machine)."""
        if self.lockstep:
            fut = asyncio.get_running_loop().create_future()
            self._polls.append(fut)
            await fut
        else:
            await asyncio.sleep(wall)
