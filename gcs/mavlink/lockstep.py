"""The bridge's side of lockstep with the built-in simulator (``--lockstep``).

The wire (two 12-byte datagrams beside MAVLink on the same UDP socket, ``b"FLKS"`` +
``struct.pack("<BQ", kind, microseconds)``) is described in the simulator's
``sim/lockstep.py``; it is repeated here, not imported (``gcs`` never imports ``sim``):

* the simulator **reports** (kind 1) the simulated time it reached, after every frame
  due by then; the bridge's :class:`~gcs.mavlink.clock.Clock` jumps to it (:meth:`Clock.advance`)
  and the tasks whose time came run (the tick plans and sends its setpoints). With
  several simulators the clock jumps once all have reported, to the earliest time
  reached, once the tasks woken by the frames read before the report have run (so
  that frames and report read together or apart give the same flight); a report that
  does not move it (a simulator ahead of another, or a repeat) wakes nothing, so no
  task acts at a clock time that depends on which simulator's report came first (a
  repeat is answered with the last grant again);
* once nothing is left to run, the bridge **grants** (kind 2) the next stretch: up to
  the earliest time one of its tasks waits for (:meth:`Clock.next_deadline`), at most
  ``quantum`` s on. A setpoint sent at t therefore acts from the simulator's step after
  t on any machine, however long the tick took.

A simulator that stops reporting for ``timeout`` wall s (it died, or hangs): the bridge
leaves lockstep with one line (the clock runs on the wall clock from the time reached;
the vehicles' HEARTBEATs have stopped, so they are lost 3 s later and the mission ends
as for any lost link).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import struct
import time
from typing import Any

from .clock import Clock

__all__ = ["MAGIC", "Lockstep"]

log = logging.getLogger("gcs.mavlink.lockstep")

MAGIC = b"FLKS"
_REPORT, _GRANT = 1, 2
_FORMAT = struct.Struct("<BQ")
_SIZE = len(MAGIC) + _FORMAT.size


class Lockstep:
    """Grants simulated time to the simulator(s) that report on the bridge's links.

    ``quantum``: the longest grant, vehicle s (how late the bridge can notice a frame
    that needs an answer, e.g. a COMMAND_ACK). ``timeout``: wall s without a report
    after a grant before lockstep is given up; ``first_timeout``: wall s to wait for
    the first report (the simulator is starting).
    """

    def __init__(self, clock: Clock, quantum: float = 0.1, timeout: float = 10.0,
                 first_timeout: float = 60.0, peers: int = 1) -> None:
        if not clock.lockstep:
            raise ValueError("the clock must be a lockstep clock")
        if peers < 1:
            raise ValueError(f"peers must be at least 1 ({peers} given)")
        self.clock = clock
        self.quantum = quantum
        self.timeout = timeout
        self.first_timeout = first_timeout
        self.peers = peers
        """Simulators to wait for (one per link with ``gcs --sitl`` above 250 vehicles):
        the clock moves only once every one has reported, to the earliest time reached."""
        self.reports = 0
        """Reports received (repeats included)."""
        self.grants = 0
        """Grants sent."""
        self.gave_up: str | None = None
        """Why lockstep ended, if it did."""
        self._peer: tuple[Any, Any] | None = None
        self._reached: dict[tuple[int, Any], tuple[Any, Any, float, float]] = {}
        """(id(link), addr) -> (link, addr, simulated s reached, monotonic s of its report)."""
        self._sim_t = 0.0
        self._started = False
        """Every simulator has reported once (the clock has started)."""
        self._last_grant: bytes | None = None
        self._pending = False
        self._last_report = time.monotonic()
        self._watch: asyncio.Task | None = None

    def start(self) -> None:
        """Start the watchdog (on the running loop)."""
        self._watch = asyncio.ensure_future(self._watchdog())

    def close(self) -> None:
        if self._watch is not None:
            self._watch.cancel()

    def on_datagram(self, link: Any, data: bytes, addr: Any) -> bool:
        """A link's raw datagram: handle it if it is a lockstep report (True)."""
        if len(data) != _SIZE or not data.startswith(MAGIC):
            return False
        kind, us = _FORMAT.unpack_from(data, len(MAGIC))
        if kind != _REPORT or not self.clock.lockstep:
            return kind == _GRANT  # a grant (our own echo?) is never MAVLink either
        self.reports += 1
        now = time.monotonic()
        key = (id(link), addr)
        before = self._reached.get(key)
        reached = us / 1e6 if before is None else max(before[2], us / 1e6)
        self._reached[key] = (link, addr, reached, now)
        self._peer = (link, addr)
        if len(self._reached) < self.peers:
            return True  # the clock waits for every simulator's first report
        self._last_report = min(r[3] for r in self._reached.values())
        t = max(self._sim_t, min(r[2] for r in self._reached.values()))
        if self._started and t <= self._sim_t:
            # the clock does not move: one simulator ahead of another, or a repeat (its
            # grant may be lost: send it again). Nothing runs, so no task can act at a
            # clock time that depends on which report came first.
            if reached <= self._sim_t and self._last_grant is not None and not self._pending:
                link.send_bytes(self._last_grant, addr)
            return True
        self._started = True
        self._sim_t = t
        if not self._pending:
            self._pending = True
            asyncio.ensure_future(self._advance_and_grant())
        return True

    @staticmethod
    async def _idle() -> None:
        """Return once every task that can run now has run to its next wait."""
        loop = asyncio.get_running_loop()
        for _ in range(1000):
            await asyncio.sleep(0)
            if not getattr(loop, "_ready", ()):  # nothing else runnable now
                break

    async def _advance_and_grant(self) -> None:
        """Move the clock to the time reached, then grant the next stretch.

        The clock moves only once the tasks woken by the frames read before the report
        (an ACK, a PARAM_VALUE) have run to their next wait, at the time they were sent
        in: whether the simulator's frames and its report came in one read of the
        socket or in two then changes nothing. Then the tasks whose time came run, and
        once nothing is left to run, the grant goes out."""
        try:
            await self._idle()
            if self.clock.lockstep:
                self.clock.advance(self._sim_t)
            await self._idle()
        finally:
            self._pending = False
        if not self.clock.lockstep or self._peer is None:
            return
        origin = self.clock.origin or 0.0
        now = self._sim_t
        nxt = self.clock.next_deadline()
        until = now + self.quantum if nxt is None else min(nxt + origin, now + self.quantum)
        until = max(until, now + 1e-6)  # the simulator rounds up to its next step
        us = math.ceil(until * 1e6 - 1e-3)  # whole microseconds, never short of ``until``
        grant = self._last_grant = MAGIC + _FORMAT.pack(_GRANT, us)
        for link, addr, _, _ in self._reached.values():  # absolute: a repeat is harmless
            link.send_bytes(grant, addr)
        self.grants += 1

    async def _watchdog(self) -> None:
        with contextlib.suppress(asyncio.CancelledError):
            while self.clock.lockstep:
                await asyncio.sleep(0.5)
                limit = self.timeout if self.reports else self.first_timeout
                if len(self._reached) < self.peers:  # still waiting for a first report
                    limit = self.first_timeout
                if time.monotonic() - self._last_report > limit:
                    self.gave_up = (f"lockstep: {self._silent()} for {limit:g} wall s; "
                                    "the bridge runs on the wall clock from here")
                    log.error("%s", self.gave_up)
                    self.clock.leave_lockstep()

    def _silent(self) -> str:
        """Who stopped the clock: the simulator(s) without a report, or the stalest one."""
        if not self.reports:
            return "the simulator sent no report"
        if len(self._reached) < self.peers:
            return (f"{self.peers - len(self._reached)} of {self.peers} simulators sent no "
                    "report")
        if self.peers == 1:
            return "the simulator stopped reporting"
        _, addr, _, _ = min(self._reached.values(), key=lambda r: r[3])
        return f"the simulator at {addr} stopped reporting"

    def stats(self) -> dict:
        """Counters for the bridge's summary."""
        return {"reports": self.reports, "grants": self.grants, "gave_up": self.gave_up}
