"""An operator's hold of the flock phase (``hold`` / ``resume`` over the bus, gcs.bus):
every participant to its autopilot's hold mode (LOITER, AUTO.LOITER; zero velocity
streamed to one that refuses), the mission clock stopped, then back to the guided mode
and flocking from the held mission time.

:class:`OperatorHold` is a part of :class:`gcs.control.loop.FlockController` (a mixin): it
sets and reads the controller's ``paused``, ``running`` and ``stop`` and sends through
its :class:`gcs.control.sending.SetpointSending`.
"""

from __future__ import annotations

import numpy as np

from ..mavlink.fleet import Vehicle

__all__ = ["OperatorHold"]


class OperatorHold:
    """Hold and resume (see the module docstring)."""

    def hold(self) -> str | None:
        """Pause the flock phase at the next tick: zero velocity to every participant,
        mission clock stopped. Returns None, or why it cannot (not flocking, ending,
        already holding)."""
        if not self.running:
            return "not flocking"
        if self.stop:
            return "the flock phase is ending"
        if self.paused:
            return "already holding"
        self.paused = True
        return None

    def resume(self) -> str | None:
        """End a hold: flocking continues from the held mission time. Returns None, or
        why it cannot."""
        if not self.paused:
            return "not holding"
        if self.stop:
            return "the flock phase is ending"
        self.paused = False
        return None

    async def _hold(self, participants: list[Vehicle], t_k: float) -> float:
        """Every participant to its hold mode (the autopilot brakes and holds: LOITER,
        AUTO.LOITER) until resumed or stopped, then back to its guided mode; a vehicle
        that refuses the hold mode (or with no ``set_modes``) is streamed zero velocity.
        Returns the clock s held (the mission clock stood still)."""
        start = self.clock.now()
        self.commanded.clear()  # the vehicles fly their hold mode, not these setpoints
        self._previous = None
        self.response.forget_state()
        held = [v for v in participants if not v.lost]
        for v in held:
            self.targets.pop(v.slot, None)
        refused = held if self.set_modes is None else await self.set_modes(held, "hold")
        with self.batch():
            for v in refused:
                self.targets[v.slot] = np.zeros(2)
                self._send(v, self.targets[v.slot])
        self.fleet.event("hold", 0, f"holding at t = {t_k:.1f} s: {len(held) - len(refused)} "
                         f"vehicles in their hold mode, {len(refused)} streamed zero "
                         "velocity; mission clock stopped")
        while self.paused and not self.stop:
            await self.clock.sleep(min(0.1, self.scenario.ts))
            self.fleet.check_lost()
        if not self.stop and self.set_modes is not None:
            back = [v for v in held if not v.lost]
            for v in back:  # what a vehicle flies until the first tick's setpoint
                self.targets[v.slot] = np.zeros(2)
            await self.set_modes(back, "guided")
        took = self.clock.now() - start
        if self.log is not None:
            self.log.holds.append((t_k, took))
        if not self.stop:
            self.fleet.event("resume", 0, f"resuming at t = {t_k:.1f} s after {took:.1f} s "
                             "held")
        return took
