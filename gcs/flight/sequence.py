"""Each vehicle's steps of the flight sequence (:mod:`gcs.flight.mission`): **prepare** (the
guided mode and arming, retried every ``arm_retry`` s until ``arm_timeout`` with the
autopilot's STATUSTEXT reason kept; NAV_TAKEOFF to the altitude, param7 above home on
ArduPilot and AMSL on PX4; PX4's OFFBOARD once a setpoint stream runs), a **mode** for a
role (guided, hold, land, rtl) on many vehicles at once, and the **end** (land, RTL or
hold, then the wait until every vehicle is disarmed).

:class:`VehicleSteps` is a part of :class:`gcs.flight.mission.Bridge` (a mixin): it uses the
bridge's ``clock``, ``fleet``, ``mission``, ``controller``, ``reports``, ``refusals``,
``arming`` and its ``_command``.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from ..mavlink.commands import Outcome, mode_params
from ..mavlink.fleet import Vehicle
from ..record import progress

__all__ = ["VehicleSteps", "VehicleReport"]


@dataclass
class VehicleReport:
    """What happened to one vehicle."""

    sysid: int
    autopilot: str
    flew: bool = False
    """Took part in the flock phase."""
    failure: str | None = None
    """Why it did not fly (the refusal with the autopilot's reason)."""
    arm_attempts: int = 0
    lost: int = 0
    """Times it was marked lost."""
    landed: bool = False
    outcomes: list[Outcome] = field(default_factory=list)


_IN_AIR = (M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_TAKEOFF)


def _airborne(v: Vehicle, alt: float) -> bool:
    """Off the ground: EXTENDED_SYS_STATE says in the air or taking off (where sent), or
    armed and more than 0.5 m above home."""
    return v.landed_state in _IN_AIR or (v.armed and alt > 0.5)


class VehicleSteps:
    """Prepare, modes and the end, per vehicle (see the module docstring)."""

    # ------------------------------------------------------------------ 3. prepare
    async def _arm(self, v: Vehicle, rep: VehicleReport) -> bool:
        """Guided mode (ArduPilot; PX4 switches to OFFBOARD later) and arm, both retried
        every ``arm_retry`` s until ``arm_timeout``: a vehicle not ready yet (no position
        estimate) refuses either with a STATUSTEXT reason, kept for the report."""
        deadline = self.clock.now() + self.mission.arm_timeout
        guided, params = mode_params(v.autopilot, "guided")
        self.arming.add(v.sysid)
        try:
            return await self._arm_retries(v, rep, deadline, guided, params)
        finally:
            self.arming.discard(v.sysid)

    async def _arm_retries(self, v: Vehicle, rep: VehicleReport, deadline: float,
                           guided: str, params: tuple) -> bool:
        mc = self.mission
        step, last = "arming", None
        while True:
            if v.autopilot != "px4" and v.mode != guided:
                step = f"mode {guided}"
                last = await self._command(v, M.MAV_CMD_DO_SET_MODE, *params)
            if last is None or last.ok or step == "arming":
                step = "arming"
                rep.arm_attempts += 1
                last = await self._command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
                if last.ok or v.armed:  # judged by its HEARTBEAT: an ACK may have been lost
                    return True
            if self.clock.now() + mc.arm_retry > deadline:
                break
            if self.refusals.note(v.sysid, last.reason or f"{step} {last.describe()}"):
                self.refusals.hold(v.sysid, f"{step} {last.describe()}", self.clock.now(),
                                   "; retrying (repeats not shown)")
            await self.clock.sleep(mc.arm_retry)
            step = "arming"
        rep.failure = (f"{step} refused for {mc.arm_timeout:g} s ({rep.arm_attempts} arming "
                       f"attempts): {last.describe()}")
        return False

    async def _prepare(self, v: Vehicle, altitude: float) -> bool:
        rep = self.reports[v.sysid]
        ap = v.autopilot
        if not await self._arm(v, rep):
            return False
        if ap == "px4":
            amsl = (v.home_amsl or 0.0) + altitude
            params = (-1, 0, 0, math.nan, math.nan, math.nan, amsl)
        else:
            params = (0, 0, 0, math.nan, 0, 0, altitude)
        out = await self._command(v, M.MAV_CMD_NAV_TAKEOFF, *params)
        if out.result is None and v.armed and not await self._taking_off(v):
            # no ACK to any try and not climbing: the commands themselves may all have been
            # lost; a vehicle still armed on the ground is asked once more
            out = await self._command(v, M.MAV_CMD_NAV_TAKEOFF, *params)
        if not out.ok and not await self._taking_off(v):
            rep.failure = f"takeoff refused: {out.describe()}"
            await self._abandon(v)
            return False
        start = self.clock.now()
        deadline = start + self.mission.takeoff_timeout
        while self.fleet.alt[v.slot] < altitude - max(0.5, 0.05 * altitude):
            # disarmed on the ground 5 s after the takeoff (its HEARTBEATs say so; 1 Hz,
            # some lost on a lossy link): it will not climb. A vehicle climbing is judged by
            # its altitude, whatever a late HEARTBEAT says
            grounded = not v.armed and self.fleet.alt[v.slot] <= 0.5
            if self.clock.now() > deadline or v.lost or grounded and \
                    self.clock.now() > start + 5.0:
                rep.failure = (f"did not reach {altitude:g} m within "
                               f"{self.mission.takeoff_timeout:g} s "
                               f"(at {self.fleet.alt[v.slot]:.1f} m, {v.mode}, "
                               f"{'armed' if v.armed else 'disarmed'})")
                await self._finish_one(v, "land")
                return False
            await self.clock.sleep(0.1)
        return True

    async def _taking_off(self, v: Vehicle, grace: float = 3.0) -> bool:
        """Whether ``v``'s state shows its takeoff under way, within ``grace`` s: the
        vehicle is judged by its state, not by the ACK of the last try (a NAV_TAKEOFF
        resent after its ACK was lost is refused by a vehicle already climbing)."""
        deadline = self.clock.now() + grace
        while True:
            if _airborne(v, self.fleet.alt[v.slot]):
                return True
            if self.clock.now() >= deadline or not v.armed or v.lost:
                return False
            await self.clock.sleep(0.1)

    async def _abandon(self, v: Vehicle) -> None:
        """A vehicle that will not join the flock: landed if it is off the ground (never
        left in the air outside the plan), else disarmed."""
        if _airborne(v, self.fleet.alt[v.slot]):
            self.fleet.event("landing-one", v.sysid, f"vehicle {v.sysid} is off the ground "
                             "and will not fly with the flock: landing it", "warning")
            await self._finish_one(v, "land")
        else:
            await self._command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)

    async def prepare(self, vehicles: list[Vehicle]) -> list[Vehicle]:
        """Mode, arm, take off every vehicle concurrently; returns those that made it."""
        mc = self.mission
        alts = {v.sysid: mc.altitude + i * mc.altitude_step for i, v in enumerate(vehicles)}
        waiting = asyncio.ensure_future(progress.arm_wait(self, vehicles))
        try:
            results = await asyncio.gather(*(self._prepare(v, alts[v.sysid])
                                             for v in vehicles))
        finally:
            waiting.cancel()
        ok = [v for v, good in zip(vehicles, results, strict=True) if good]
        self.fleet.event("airborne", 0, f"airborne: {len(ok)} of {len(vehicles)} vehicles "
                         f"at {mc.altitude:g} m" + (f" (+{mc.altitude_step:g} m each)"
                                                   if mc.altitude_step else ""))
        for v, good in zip(vehicles, results, strict=True):
            if not good:
                self.fleet.event("refused", v.sysid, f"vehicle {v.sysid} will not fly: "
                                 f"{self.reports[v.sysid].failure}", "error")
        px4 = [v for v in ok if v.autopilot == "px4"]
        for v in await self.set_modes(px4, "guided"):  # OFFBOARD, after 1 s of setpoints
            rep = self.reports[v.sysid]
            rep.failure = (f"mode {mode_params('px4', 'guided')[0]} refused: "
                           f"{rep.outcomes[-1].describe()}")
            self.fleet.event("refused", v.sysid, f"vehicle {v.sysid} will not fly: "
                             f"{rep.failure}", "error")
            ok.remove(v)
            await self._finish_one(v, "land")
        return ok

    async def set_modes(self, vehicles: list[Vehicle], role: str) -> list[Vehicle]:
        """The mode of ``role`` ("guided", "hold", ...) on every vehicle not in it yet,
        concurrently; PX4's OFFBOARD only after a second of setpoints (zero velocity to a
        vehicle not being sent one; the stream goes on, and widens to every participant
        when the flight starts). Returns the vehicles that refused (each an event; the
        outcome is the last in its report)."""
        ctl = self.controller
        todo = [(v, *mode_params(v.autopilot, role)) for v in vehicles]
        todo = [(v, name, params) for v, name, params in todo if v.mode != name]
        px4 = [v for v, _, _ in todo if role == "guided" and v.autopilot == "px4"]
        if px4:  # OFFBOARD engages only with a setpoint stream running
            for v in px4:
                ctl.targets.setdefault(v.slot, np.zeros(2))
            ctl.start_stream(px4)  # a stream running already (mid-flight) covers them
            await self.clock.sleep(1.0)
        stopping = role in ("hold", "brake", "land", "rtl")  # resent fast: see stop_resend
        outs = await asyncio.gather(*(self._set_mode(v, name, params, stopping)
                                      for v, name, params in todo))
        refused = []
        for (v, name, _), out in zip(todo, outs, strict=True):
            if not out.ok and v.mode != name:
                refused.append(v)
                self.fleet.event("refused", v.sysid, f"vehicle {v.sysid}: mode {name} "
                                 f"refused: {out.describe()}", "error")
        return refused

    async def _set_mode(self, v: Vehicle, name: str, params: tuple, stopping: bool,
                        rounds: int = 2, grace: float = 2.0) -> Outcome:
        """DO_SET_MODE to ``name``, judged by the vehicle's HEARTBEAT: a mode it shows
        within ``grace`` s is taken whatever the ACKs said; a command that got no ACK at
        all (every try or every answer lost) is sent again, ``rounds`` in all."""
        for _ in range(rounds):
            out = await self._command(v, M.MAV_CMD_DO_SET_MODE, *params, stopping=stopping)
            if out.ok:
                return out
            deadline = self.clock.now() + grace
            while v.mode != name and self.clock.now() < deadline and not v.lost:
                await self.clock.sleep(0.1)
            if v.mode == name or out.result is not None:
                return out
        return out

    # ------------------------------------------------------------------ 5. land
    async def _finish_one(self, v: Vehicle, how: str) -> None:
        """``how`` ("land", "rtl", "hold") for one vehicle at the end; a hold (mode
        LOITER, AUTO.LOITER: judged by the vehicle's HEARTBEAT too) that is refused is an
        error event naming the vehicle and the refusal."""
        if how == "hold":
            name, params = mode_params(v.autopilot, "hold")
            out = await self._set_mode(v, name, params, stopping=True)
            if not out.ok and v.mode != name:
                self.fleet.event("refused", v.sysid, f"vehicle {v.sysid}: hold at the end "
                                 f"refused (mode {name}): {out.describe()}", "error")
            return
        if how == "land":
            out = await self._command(v, M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, 0, 0, 0,
                                      stopping=True)
        elif how == "rtl":
            out = await self._command(v, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, stopping=True)
        else:
            out = Outcome(v.sysid, 0, None, 0)
        if not out.ok:  # fall back to the mode itself
            role = {"land": "land", "rtl": "rtl"}.get(how, "hold")
            _, params = mode_params(v.autopilot, role)
            await self._command(v, M.MAV_CMD_DO_SET_MODE, *params, stopping=True)

    async def finish(self, vehicles: list[Vehicle]) -> None:
        """``on_exit`` for every vehicle, then wait for them to disarm (land, rtl)."""
        how = self.mission.on_exit
        self.controller.stop_stream()
        doing = {"land": "landing", "rtl": "returning to launch"}.get(how, "holding")
        self.fleet.event("landing", 0, f"{doing} {len(vehicles)} vehicles")
        for v in vehicles:
            if v.lost:
                self.fleet.event("not-commanded", v.sysid, f"vehicle {v.sysid} is lost: "
                                 f"cannot {how} it (its own failsafes apply)", "error")
        vehicles = [v for v in vehicles if not v.lost]
        await asyncio.gather(*(self._finish_one(v, how) for v in vehicles))
        if how == "hold":
            return
        deadline = self.clock.now() + self.mission.land_timeout
        while self.clock.now() < deadline:
            flying = [v for v in vehicles if v.armed and not v.lost]
            if not flying:
                break
            await self.clock.sleep(0.25)
        for v in vehicles:
            self.reports[v.sysid].landed = not v.armed
            if v.armed:
                self.fleet.event("not-landed", v.sysid, f"vehicle {v.sysid} still armed "
                                 f"after {self.mission.land_timeout:g} s", "error")
        self.fleet.event("landed-all", 0, f"landed: {sum(not v.armed for v in vehicles)} of "
                         f"{len(vehicles)} vehicles disarmed")
