"""The setpoint stream of the control loop: each tick's setpoints sent, a burst of copies,
then resent at ``setpoint_rate`` until the next tick (ArduPilot's GUIDED stops after
GUID_TIMEOUT = 3 s, PX4's OFFBOARD after COM_OF_LOSS_T = 1 s without one).

:class:`SetpointSending` is a part of :class:`gcs.control.loop.FlockController` (a mixin):
it reads the controller's ``clock``, ``cfg`` (:class:`gcs.control.loop.ControlConfig`),
``targets`` (slot -> (2,) m/s), ``batch`` and counts ``sent``.

The resend task is watched: one that fails (an exception, not a cancellation) is a
``task-failed`` error event on the controller's ``fleet`` and is restarted, at most
:data:`STREAM_RESTARTS` times; after that every vehicle of the stream is held (the
operator's hold while flocking, :mod:`gcs.control.holding`; else each to its hold mode
through ``set_modes``, or zero velocity sent once without it). A failed burst is said and
not restarted (the next tick sends anew).
"""

from __future__ import annotations

import asyncio
import logging

import numpy as np

from ..mavlink.fleet import Vehicle
from ..mavlink.link import Link
from ..mavlink.wire import velocity_message

__all__ = ["SetpointSending", "STREAM_RESTARTS"]

log = logging.getLogger("gcs")

STREAM_RESTARTS = 3
"""Restarts of a failed setpoint resend task; at the next failure every vehicle is held."""


def _cause(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


class SetpointSending:
    """Sending, bursts and resends (see the module docstring)."""

    stream_failures = 0
    """Times the resend task failed (restarted up to :data:`STREAM_RESTARTS` times)."""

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
        self._burst.add_done_callback(self._burst_ended)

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
        self._stream = self._spawn_stream()

    def _spawn_stream(self) -> asyncio.Task:
        task = asyncio.ensure_future(self._resend(self._stream_vehicles))
        task.add_done_callback(self._stream_ended)
        return task

    def _task_failed(self, name: str, exc: BaseException, action: str) -> None:
        """One ``task-failed`` error event (the bridge logs it as one ERROR line and keeps
        it); logged here when no fleet or no one listens to it."""
        text = f"background task {name} failed: {_cause(exc)}; {action}"
        log.debug("background task %s failed", name, exc_info=exc)
        if self.fleet is None or not getattr(self.fleet, "event_hooks", None):
            log.error("%s", text)
        if self.fleet is not None:
            self.fleet.event("task-failed", 0, text, "error")

    def _stream_ended(self, task: asyncio.Task) -> None:
        """The resend task ended: a failure is said, then the task restarted or, past
        :data:`STREAM_RESTARTS`, every vehicle of the stream held."""
        if task.cancelled() or task.exception() is None:
            return
        exc = task.exception()
        if task is not self._stream:  # stopped or widened since
            self._task_failed("setpoint resend", exc,
                              "not restarted (the stream was stopped or replaced)")
            return
        self.stream_failures += 1
        if self.stream_failures <= STREAM_RESTARTS:
            self._stream = self._spawn_stream()
            self._task_failed("setpoint resend", exc, f"restarted ({self.stream_failures} "
                              f"of at most {STREAM_RESTARTS})")
            return
        self._stream = None
        self._task_failed("setpoint resend", exc, f"failed {self.stream_failures} times: "
                          "not restarted again, every vehicle held")
        self._hold_unstreamed([v for v in self._stream_vehicles
                               if not getattr(v, "lost", False)])

    def _hold_unstreamed(self, vehicles: list[Vehicle]) -> None:
        """Every vehicle held without a resend stream: flocking, the operator's hold at
        the next tick (hold modes, mission clock stopped); else each to its hold mode now
        (``set_modes``), or zero velocity sent once without it."""
        if self.running:
            self.paused = True
            return
        for v in vehicles:
            self.targets[v.slot] = np.zeros(2)
        if self.set_modes is None:
            with self.batch():
                for v in vehicles:
                    self._send(v, self.targets[v.slot])
            return
        held = asyncio.ensure_future(self.set_modes(vehicles, "hold"))

        def said(t: asyncio.Task) -> None:
            if not t.cancelled() and t.exception() is not None:
                self._task_failed("hold after resend failures", t.exception(),
                                  "the vehicles' setpoint timeouts take over")
        held.add_done_callback(said)
        self._holding = held  # kept: a task nothing refers to may be collected

    def _burst_ended(self, task: asyncio.Task) -> None:
        """A failed burst is said (not restarted: the next tick sends anew)."""
        if not task.cancelled() and task.exception() is not None:
            self._task_failed("setpoint burst", task.exception(),
                              "not restarted (the next tick sends anew)")

    def stop_stream(self) -> None:
        """Stop the resends (the vehicles' setpoint timeouts take over)."""
        for task in (self._stream, self._burst):
            if task is not None:
                task.cancel()
        self._stream = self._burst = None
        self.targets.clear()
