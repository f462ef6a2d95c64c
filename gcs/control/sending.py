"""The setpoint stream of the control loop: each tick's setpoints sent, a burst of copies,
then resent at ``setpoint_rate`` until the next tick (ArduPilot's GUIDED stops after
GUID_TIMEOUT = 3 s, PX4's OFFBOARD after COM_OF_LOSS_T = 1 s without one).

:class:`SetpointSending` is a part of :class:`gcs.control.loop.FlockController` (a mixin):
it reads the controller's ``clock``, ``cfg`` (:class:`gcs.control.loop.ControlConfig`),
``targets`` (slot -> (2,) m/s), ``batch`` and counts ``sent``.
"""

from __future__ import annotations

import asyncio

import numpy as np

from ..mavlink.fleet import Vehicle
from ..mavlink.link import Link
from ..mavlink.wire import velocity_message

__all__ = ["SetpointSending"]


class SetpointSending:
    """Sending, bursts and resends (see the module docstring)."""

    def _send(self, v: Vehicle, sp: np.ndarray, now: float | None = None) -> None:
        """One velocity setpoint to ``v`` (``now``: the clock, read once per round of
        sends by the caller). On a bridge link it is framed by :mod:`gcs.mavlink.wire` (the
        bytes pymavlink would give, without its objects); a stand-in vehicle with only
        ``send(msg)`` gets the pymavlink message."""
        now = self.clock.now() if now is None else now
        link = v.link
        if isinstance(link, Link):
            link.send_velocity(v.addr, v.target, v.compid, float(sp[0]), float(sp[1]),
                               int(now * 1000))
        else:
            v.send(velocity_message(v.target, v.compid, float(sp[0]), float(sp[1]),
                                    int(now * 1000)))
        v.setpoint_t = now
        self.sent += 1

    async def _resend(self, participants: list[Vehicle]) -> None:
        period = 1.0 / self.cfg.setpoint_rate
        nxt = self.clock.now()
        while True:
            nxt += period
            await self.clock.until(nxt)
            if self.clock.now() > nxt + 5 * period:  # fell behind: do not burst
                nxt = self.clock.now()
            with self.batch():
                now = self.clock.now()
                for v in participants:
                    sp = self.targets.get(v.slot)
                    if sp is not None:
                        self._send(v, sp, now)

    def _start_burst(self, vehicles: list[Vehicle]) -> None:
        """Send the tick's new setpoints ``burst - 1`` times more, ``burst_gap`` apart
        (:attr:`ControlConfig.burst`); a vehicle whose setpoint has changed since (a hold,
        the next tick) is skipped."""
        if self.cfg.burst <= 1 or not vehicles:
            return
        if self._burst is not None:
            self._burst.cancel()
        sent = {v.slot: self.targets.get(v.slot) for v in vehicles}

        async def burst() -> None:
            t = self.clock.now()
            for c in range(1, self.cfg.burst):
                await self.clock.until(t + c * self.cfg.burst_gap)
                with self.batch():
                    now = self.clock.now()
                    for v in vehicles:
                        sp = self.targets.get(v.slot)
                        if sp is not None and sp is sent[v.slot]:
                            self._send(v, sp, now)
        self._burst = asyncio.ensure_future(burst())

    @property
    def streaming(self) -> bool:
        """True while the resends run."""
        return self._stream is not None and not self._stream.done()

    def start_stream(self, vehicles: list[Vehicle]) -> None:
        """Start resending ``targets`` to ``vehicles`` at the setpoint rate."""
        slots = {v.slot for v in vehicles}
        if self.streaming and slots <= self._stream_slots:
            return  # already resending to all of them
        if self.streaming:  # a stream over fewer (PX4's before OFFBOARD): widen it
            self._stream.cancel()
            vehicles = list({v.slot: v for v in [*self._stream_vehicles, *vehicles]}.values())
        self._stream_vehicles = list(vehicles)
        self._stream_slots = {v.slot for v in vehicles}
        self._stream = asyncio.ensure_future(self._resend(self._stream_vehicles))

    def stop_stream(self) -> None:
        """Stop the resends (the vehicles' setpoint timeouts take over)."""
        for task in (self._stream, self._burst):
            if task is not None:
                task.cancel()
        self._stream = self._burst = None
        self.targets.clear()
