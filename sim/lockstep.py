"""Lockstep with one ground station: simulated time advances only as far as it allows.

Beside MAVLink, on the shared link's own UDP socket (so a grant arrives after every
frame its sender sent before it, and a report after every telemetry frame), two
12-byte datagrams, ``b"FLKS"`` + ``struct.pack("<BQ", kind, microseconds)``:

* kind 1, **report** (simulator -> ground station): simulated time ``t`` reached, every
  frame due by ``t`` sent;
* kind 2, **grant** (ground station -> simulator): step on up to time ``t``.

The simulator steps (at most ``speedup`` times the wall clock) to the granted time,
reports, and waits. Frames that arrive while it waits act from the next step, so what a
vehicle sees depends on simulated time only, never on how fast either process ran.
Datagrams can be lost on a busy machine: a waiting simulator repeats its report every
``REPEAT`` wall s, and a grant is absolute (a repeated one is harmless).

Not MAVLink: a MAVLink parser takes these bytes for garbage (neither 0xFD nor 0xFE
starts them), so a ground station that does not know lockstep sees BAD_DATA, not a
message. ArduPilot's and PX4's SITL lockstep likewise lives beside MAVLink, between the
autopilot and its physics (JSON/FDM sensor frames, the HIL_SENSOR/HIL_ACTUATOR_CONTROLS
loop).
"""

from __future__ import annotations

import math
import struct
import sys
import time

__all__ = ["MAGIC", "REPORT", "GRANT", "REPEAT", "pack", "unpack", "Lockstep"]

MAGIC = b"FLKS"
REPORT = 1
GRANT = 2
_FORMAT = struct.Struct("<BQ")
REPEAT = 0.2
"""Wall s between repeats of a report nobody answered."""


def pack(kind: int, t: float) -> bytes:
    """A lockstep datagram of ``kind`` (REPORT or GRANT) for simulated time ``t`` s."""
    return MAGIC + _FORMAT.pack(kind, max(0, round(t * 1e6)))


def unpack(data: bytes) -> tuple[int, float] | None:
    """(kind, t s) of a lockstep datagram; None if ``data`` is not one."""
    if len(data) != len(MAGIC) + _FORMAT.size or not data.startswith(MAGIC):
        return None
    kind, us = _FORMAT.unpack_from(data, len(MAGIC))
    return (kind, us / 1e6) if kind in (REPORT, GRANT) else None


class Lockstep:
    """The simulator's side: the granted step, when to report, when to give up.

    ``dt``: physics step, s. ``timeout``: wall s without a grant (once one came) after
    which the simulator leaves lockstep and runs free (its vehicles' setpoint timeouts
    then act, as with any lost ground station); ``first_timeout``: the same before the
    first grant (the ground station may still be starting).
    """

    def __init__(self, dt: float, timeout: float = 10.0, first_timeout: float = 60.0) -> None:
        self.dt = dt
        self.timeout = timeout
        self.first_timeout = first_timeout
        self.granted = 0
        """Steps the simulator may reach."""
        self.grants = 0
        """Grants received (repeats included)."""
        self.reports = 0
        """Reports sent (repeats included)."""
        self.waits = 0
        """Times the simulator had to wait for a grant."""
        self.active = True
        """False once the ground station was given up (the simulator runs free)."""
        self.gave_up: str | None = None
        """Why lockstep ended, if it did."""
        self._last_grant = time.monotonic()
        self._reported_at = -1
        self._report_wall = 0.0

    def on_datagram(self, data: bytes) -> bool:
        """Handle ``data`` if it is a lockstep datagram (True), else False."""
        got = unpack(data)
        if got is None:
            return False
        kind, t = got
        if kind == GRANT:
            self.grants += 1
            self._last_grant = time.monotonic()
            step = math.ceil(t / self.dt - 1e-6)  # the step that reaches t
            if step > self.granted:
                self.granted = step
        return True

    def report_due(self, steps: int) -> bool:
        """True if a report of ``steps`` should be sent now (first time at this step, or
        a repeat after ``REPEAT`` wall s); counts it."""
        now = time.monotonic()
        first = steps != self._reported_at
        if first or now - self._report_wall >= REPEAT:
            self.waits += first
            self._reported_at, self._report_wall = steps, now
            self.reports += 1
            return True
        return False

    def check_alive(self) -> None:
        """Leave lockstep (one line on stderr) if no grant came in time."""
        limit = self.timeout if self.grants else self.first_timeout
        if self.active and time.monotonic() - self._last_grant > limit:
            self.active = False
            who = "no grant from the ground station" if not self.grants else \
                "the ground station stopped granting"
            self.gave_up = f"lockstep: {who} for {limit:g} wall s; running free " \
                "(the vehicles' setpoint timeouts act)"
            print(self.gave_up, file=sys.stderr, flush=True)

    def stats(self) -> dict:
        """Counters for the simulator's summary."""
        return {"lockstep_grants": self.grants, "lockstep_reports": self.reports,
                "lockstep_waits": self.waits, "lockstep_gave_up": self.gave_up}
