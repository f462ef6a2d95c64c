"""Each vehicle's horizontal speed limit raised to the scenario's V_max (and its
acceleration and jerk limits to what the flock needs), and put back.

The paper's flock flies 5-15 m/s; ArduCopter caps GUIDED velocity setpoints at
WPNAV_SPEED (1000 cm/s by default) and PX4 offboard ones at MPC_XY_VEL_MAX (12 m/s). Before
the flock phase :class:`SpeedLimits` reads each vehicle's limit parameter (PARAM_REQUEST_READ,
answered by PARAM_VALUE), raises one below V_max with PARAM_SET and confirms it by the
PARAM_VALUE the autopilot sends back (an autopilot that refuses answers with the value
unchanged); a vehicle that stays below is reported with the limit it keeps. The
acceleration and jerk limits (WPNAV_ACCEL, PSC_JERK_XY; MPC_ACC_HOR, MPC_JERK_AUTO) are
raised the same way to :data:`FLOCK_ACCEL` and :data:`FLOCK_JERK`. When the flight ends
(Ctrl-C included) every value changed is set back to what it was.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["LIMIT_PARAM", "LIMITS", "FLOCK_ACCEL", "FLOCK_JERK", "LimitChange", "SpeedLimits",
           "param_name"]

M = mavlink2
LIMITS: dict[str, tuple[tuple[str, str, float], ...]] = {
    "ardupilot": (("speed", "WPNAV_SPEED", 0.01), ("accel", "WPNAV_ACCEL", 0.01),
                  ("jerk", "PSC_JERK_XY", 1.0)),
    "px4": (("speed", "MPC_XY_VEL_MAX", 1.0), ("accel", "MPC_ACC_HOR", 1.0),
            ("jerk", "MPC_JERK_AUTO", 1.0)),
}
"""Autopilot -> (kind, horizontal limit parameter, SI units per unit of it) for the speed
(m/s), acceleration (m/s^2) and jerk (m/s^3) limits of velocity control."""
LIMIT_PARAM: dict[str, tuple[str, float]] = {k: v[0][1:] for k, v in LIMITS.items()}
"""Autopilot -> (horizontal speed limit parameter, m/s per unit of it)."""
FLOCK_ACCEL = 5.0
"""m/s^2 the flock needs: with ArduCopter's default 2.5 m/s^2 (PSC_JERK_XY 5 m/s^3) the
paper-49 obstacle crossing flown on the simulator's truth with no link (python -m
sim.closedloop) brought two UAVs to 0.16 m and one into an obstacle (-2.56 m clearance);
at 5 m/s^2 and 20 m/s^3 (WPNAV_ACCEL's and PSC_JERK_XY's maxima) the closest pair kept
2.35 m and the clearance 6.51 m (docs/reliability.md)."""
FLOCK_JERK = 20.0
"""m/s^3 the flock needs (see :data:`FLOCK_ACCEL`)."""


def param_name(raw: Any) -> str:
    """PARAM_VALUE's param_id as a str (bytes or str, null padded)."""
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]


@dataclass
class LimitChange:
    """What was done to one vehicle's speed limit."""

    sysid: int
    name: str
    """The parameter."""
    before: float | None
    """Its value before (parameter units), None if never read."""
    after: float | None
    """Its value confirmed after the raise (parameter units), None if not confirmed."""
    scale: float
    """m/s per parameter unit."""
    restored: bool = False
    """The value before was set back and confirmed."""

    @property
    def settled(self) -> bool:
        """Nothing left to put back (unchanged, or restored)."""
        return self.restored or self.after is None or self.after == self.before

    @property
    def limit_ms(self) -> float | None:
        """The limit the flight flew with, m/s (None: unknown)."""
        value = self.after if self.after is not None else self.before
        return None if value is None else value * self.scale


class SpeedLimits:
    """Raise and restore the speed limit parameter of a fleet's vehicles.

    ``now`` is the bridge's clock (s); ``timeout`` wall-ish seconds of that clock to wait
    for a PARAM_VALUE, ``retries`` resends.
    """

    def __init__(self, now: Callable[[], float], sleep: Callable[[float], Any],
                 timeout: float = 3.0, retries: int = 8, notified: bool = False) -> None:
        self.now, self.sleep = now, sleep
        self.timeout, self.retries = float(timeout), int(retries)
        self.notified = bool(notified)
        """The owner calls :meth:`heard` on each PARAM_VALUE: an exchange waits for that
        (or its timeout) instead of looking every 0.05 s (at 1000 vehicles the looking
        was 20,000 wake-ups a second in an airborne flight's first ticks)."""
        self._waiting: dict[int, list[asyncio.Future]] = {}
        self.changes: dict[tuple[int, str], LimitChange] = {}
        """(sysid, parameter) -> what was done (raised or not)."""

    def speed_limits(self) -> dict[int, float | None]:
        """sysid -> the speed limit flown with, m/s (None: unknown)."""
        speed = {p[0] for p in LIMIT_PARAM.values()}
        return {s: c.limit_ms for (s, n), c in sorted(self.changes.items()) if n in speed}

    async def _exchange(self, v: Any, name: str, send: Callable[[], None],
                        want: float | None = None) -> float | None:
        """Send (PARAM_REQUEST_READ or PARAM_SET), wait for a PARAM_VALUE of ``name``
        heard after the send (``v.params[name]`` = (value, count heard)); with ``want``,
        resend until one carries it or retries run out. Returns the last value heard
        (None: nothing)."""
        value = None
        for _ in range(self.retries + 1):
            t0, n0 = self.now(), v.params.get(name, (0.0, 0))[1]
            send()
            while self.now() - t0 < self.timeout:
                got = v.params.get(name)
                if got is not None and got[1] > n0:
                    value = got[0]
                    if want is None or math.isclose(value, want, rel_tol=1e-6):
                        return value
                    break  # answered with another value: refused (or a stale echo)
                await self._wait(v, self.timeout - (self.now() - t0))
        return value

    def heard(self, v: Any) -> None:
        """A PARAM_VALUE of ``v`` was recorded (``v.params``): wake its exchanges."""
        for fut in self._waiting.pop(id(v), ()):
            if not fut.done():
                fut.set_result(None)

    async def _wait(self, v: Any, left: float) -> None:
        """Until :meth:`heard` for ``v`` or ``left`` clock s; without notification, 0.05 s
        (0.05, not 0.01: 250 exchanges looking at 100 Hz were a third of the bridge's
        CPU in the first seconds of an airborne flight)."""
        if not self.notified:
            await self.sleep(0.05)
            return
        fut = asyncio.get_running_loop().create_future()
        self._waiting.setdefault(id(v), []).append(fut)
        timer = asyncio.ensure_future(self.sleep(max(left, 0.0)))
        try:
            await asyncio.wait({fut, timer}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            timer.cancel()
            if not fut.done():
                fut.cancel()

    async def raise_one(self, v: Any, v_max: float) -> LimitChange | None:
        """Raise ``v``'s limits (speed to ``v_max`` m/s, acceleration and jerk to
        :data:`FLOCK_ACCEL`, :data:`FLOCK_JERK`) where below; returns the speed's change,
        None for an unknown autopilot."""
        spec = LIMITS.get(v.autopilot)
        if spec is None:
            return None
        want = {"speed": v_max, "accel": FLOCK_ACCEL, "jerk": FLOCK_JERK}
        out = [await self._raise(v, name, scale, want[kind]) for kind, name, scale in spec]
        return out[0]

    async def _raise(self, v: Any, name: str, scale: float, goal: float) -> LimitChange:
        """Raise parameter ``name`` of ``v`` to ``goal`` (SI) if below."""
        pid = name.encode()
        before = await self._exchange(v, name, lambda: v.send(
            M.MAVLink_param_request_read_message(v.target, v.compid, pid, -1)))
        change = LimitChange(v.sysid, name, before, None, scale)
        self.changes[(v.sysid, name)] = change
        if before is None or before * scale >= goal - 1e-6:
            change.after = before
            return change
        target = float(goal / scale)
        got = await self._exchange(v, name, lambda: v.send(M.MAVLink_param_set_message(
            v.target, v.compid, pid, target, M.MAV_PARAM_TYPE_REAL32)), want=target)
        change.after = got if got is not None and math.isclose(got, target, rel_tol=1e-6) \
            else None
        return change

    async def raise_all(self, vehicles: list[Any], v_max: float) -> list[str]:
        """Raise every vehicle's limit (concurrently); returns one line per vehicle that
        stays below ``v_max``."""
        changes = await asyncio.gather(*(self.raise_one(v, v_max) for v in vehicles))
        out = []
        for c in changes:
            if c is None:
                continue
            lim = c.limit_ms
            if lim is None:
                out.append(f"vehicle {c.sysid}: {c.name} not read; its speed limit is unknown")
            elif lim < v_max - 1e-6:
                out.append(f"vehicle {c.sysid}: speed limit stays at {lim:g} m/s ({c.name} "
                           f"= {c.before:g}; the flock needs {v_max:g} m/s)")
        return out

    async def restore_all(self, vehicles: list[Any]) -> list[int]:
        """Set back every value raised; returns the sysids confirmed restored."""
        by_sysid = {v.sysid: v for v in vehicles}
        todo = [(by_sysid[s], c) for (s, _), c in self.changes.items()
                if s in by_sysid and c.before is not None and c.after is not None
                and c.after != c.before and not c.restored]

        async def one(v: Any, c: LimitChange) -> int | None:
            before = float(c.before)  # type: ignore[arg-type]
            got = await self._exchange(v, c.name, lambda: v.send(M.MAVLink_param_set_message(
                v.target, v.compid, c.name.encode(), before, M.MAV_PARAM_TYPE_REAL32)),
                want=before)
            if got is not None and math.isclose(got, before, rel_tol=1e-6):
                c.restored = True
                return v.sysid
            return None

        done = await asyncio.gather(*(one(v, c) for v, c in todo))
        return sorted({s for s in done if s is not None})
