"""The flight sequence: discover, stream setup, mode, arm, take off, flock, land.

:class:`Bridge` owns the links, the fleet, the clock and the controller, all on one
asyncio loop. :meth:`Bridge.fly` runs the sequence:

1. **discover** - wait until ``expect`` vehicles have sent a HEARTBEAT and a position
   (:class:`VehiclesMissingError` naming the missing sysids after ``expect_timeout``),
   and while it waits asking each ArduPilot vehicle heard that neither streams positions
   nor has answered a command yet for its position stream, at most once a second (an
   ArduCopter port streams nothing unasked; the streams step, started on each vehicle's
   discovery, sets the rates: :meth:`Fleet.ask_positions`);
2. **streams** - MAV_CMD_SET_MESSAGE_INTERVAL on each vehicle's own link
   (GLOBAL_POSITION_INT at ``position_rate``, the rest slow, unused ones off), falling
   back to REQUEST_DATA_STREAM when the command is unsupported or unanswered;
3. **prepare**, per vehicle and concurrently - ArduPilot: mode GUIDED, arm, NAV_TAKEOFF
   (param7 = altitude above home); PX4: arm, NAV_TAKEOFF (param7 = AMSL altitude),
   later OFFBOARD once a setpoint stream runs. Arming is retried every
   ``arm_retry`` s until ``arm_timeout`` with the autopilot's STATUSTEXT reason
   kept; a vehicle that still refuses, or does not reach its altitude within
   ``takeoff_timeout``, is reported and left on the ground (landed if it took off) while
   the rest fly on;
4. **flock** - :class:`gcs.control.loop.FlockController` for the scenario's duration;
5. **land** (or RTL or hold: ``on_exit``) - and wait until every vehicle is disarmed.

With ``airborne`` the vehicles are already flying in their guided mode: steps 3 and the
takeoff are skipped and mission time 0 is the vehicles' boot time (the simulator's
``--airborne`` start, in which t = 0 is the scenario's initial state).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from planner.config import FlockConfig
from planner.scenario import Scenario

from ..control.loop import ControlConfig, FlockController
from ..errors import GcsConfigError, VehiclesMissingError
from ..mavlink.clock import Clock
from ..mavlink.commands import Outcome, command, mode_name, mode_params
from ..mavlink.fleet import Event, Fleet, Vehicle, sysid_ranges
from ..mavlink.link import LinkManager
from ..mavlink.lockstep import Lockstep
from ..mavlink.speedlimit import SpeedLimits
from ..mavlink.streams import silence_unused
from ..record import progress
from ..record.flightlog import FlightLog, TickRecord
from . import resume
from .sequence import VehicleReport, VehicleSteps
from .supervise import TASK_RESTARTS, cause, failure, watch

__all__ = ["MissionConfig", "MISSION_LIMITS", "VehicleReport", "FlightResult", "Bridge",
           "STREAMS"]

M = mavlink2
log = logging.getLogger("gcs")

STREAMS: dict[int, float] = {
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
    M.MAVLINK_MSG_ID_VFR_HUD: 0.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 0.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.0,
}
"""Requested rates, Hz of vehicle time (0: off; the bridge uses only positions, modes and
landed state, and at 10x every message costs ten times). GLOBAL_POSITION_INT is set by
``position_rate``."""


MISSION_LIMITS: dict[str, tuple[float, float]] = {
    "expect": (1, 1000), "expect_timeout": (0.1, 3600), "altitude": (1, 1000),
    "altitude_step": (0, 100), "arm_timeout": (0, 3600), "arm_retry": (0.05, 60),
    "takeoff_timeout": (1, 3600), "land_timeout": (1, 3600), "position_rate": (1, 100),
    "command_timeout": (0.01, 60), "command_retries": (0, 20), "stop_resend": (0.01, 10),
    "duration": (0.1, 1e6),
}
"""Each numeric setting's range, inclusive (s, Hz, m; a MAVLink system id is 8 bits, so
one link carries at most 250 vehicles): the one place these limits are written
(``gcs``'s parser takes them from here)."""

_FLAGS = {"altitude": "--alt", "altitude_step": "--alt-step", "arm_retry": "arm_retry",
          "stop_resend": "stop_resend"}


@dataclass(frozen=True)
class MissionConfig:
    """Settings of the flight sequence (durations in vehicle seconds unless noted)."""

    expect: int = 1
    """Vehicles to wait for before anything else."""
    expect_sysids: tuple[int, ...] = ()
    """Sysids expected (for the message naming missing ones); default 1..expect."""
    expect_timeout: float = 20.0
    """Wall seconds to wait for the expected vehicles."""
    altitude: float = 20.0
    """Takeoff altitude above home, m."""
    altitude_step: float = 0.0
    """Vehicle i (by sysid order) flies at altitude + i * step, m."""
    arm_timeout: float = 60.0
    """Keep retrying to arm this long, s."""
    arm_retry: float = 1.0
    """Between two arming attempts, s."""
    takeoff_timeout: float = 60.0
    """Time to reach the takeoff altitude, s."""
    land_timeout: float = 120.0
    """Time for every vehicle to land and disarm, s."""
    on_exit: str = "land"
    """"land", "rtl" or "hold" after the flock phase (and on Ctrl-C)."""
    airborne: bool = False
    """Vehicles already fly in their guided mode; mission time 0 is their boot."""
    position_rate: float = 10.0
    """GLOBAL_POSITION_INT rate requested, Hz."""
    position_wait: float = 3.0
    """After discovery, wait this long for every vehicle's first position, s."""
    command_timeout: float = 1.0
    """Wall seconds to wait for a COMMAND_ACK before a resend."""
    command_retries: int = 3
    """Resends of an unanswered command."""
    stop_resend: float = 0.02
    """Vehicle s between resends of a command that stops a vehicle (land, RTL, hold): a
    vehicle that misses it flies on at flock speed while the others brake, closing on the
    one ahead by 10 m/s x its lateness, so it is resent every 0.02 s until ACKed (for as
    long as ``command_timeout`` x (``command_retries`` + 1) in all; at least 5 wall ms
    apart), not after ``command_timeout``. At 0.1 s, 30 % loss each way and 200 ms, one
    paper-49 landing of 67 brought a pair to 0.83 m (docs/reliability.md)."""
    duration: float | None = None
    """Flock-phase length, s (default: the scenario's t_max)."""

    def __post_init__(self) -> None:
        for name, (lo, hi) in MISSION_LIMITS.items():
            value = getattr(self, name)
            if value is None and name == "duration":
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value)
                    and lo <= value <= hi):
                flag = _FLAGS.get(name, "--" + name.replace("_", "-"))
                raise GcsConfigError(flag, value, f"{lo:g} to {hi:g}")
        if self.on_exit not in ("land", "rtl", "hold"):
            raise GcsConfigError("--on-exit", self.on_exit, "land, rtl or hold")


@dataclass
class FlightResult:
    """Everything :meth:`Bridge.fly` learned."""

    reports: dict[int, VehicleReport]
    log: FlightLog | None
    events: list[Event]
    link_stats: dict
    interrupted: bool = False


class Bridge(VehicleSteps):
    """Links + fleet + clock + controller on the running loop."""

    def __init__(self, urls: list[str], scenario: Scenario, planner: Any,
                 mission: MissionConfig, control: ControlConfig, *, sysid: int = 255,
                 speedup: float = 1.0, origin: tuple[float, float] | None = None,
                 seed: int = 0, flock: FlockConfig | None = None, recorder: Any = None,
                 table: Any = None, follow_clock: bool = False,
                 lockstep: bool = False, lockstep_timeout: float = 10.0,
                 lockstep_peers: int = 1) -> None:
        self.clock = Clock(speedup, follow=follow_clock and not lockstep, lockstep=lockstep)
        self.lockstep = Lockstep(self.clock, timeout=lockstep_timeout,
                                 first_timeout=6 * lockstep_timeout,
                                 peers=lockstep_peers) if lockstep else None
        """Lockstep with the simulator (:mod:`gcs.mavlink.lockstep`), or None."""
        self.scenario = scenario
        self.mission = mission
        self.recorder = recorder
        self.table = table
        # woken by each PARAM_VALUE on the wall clock; in lockstep they look at the clock's
        # 0.05 s grid instead, so a flight's steps do not depend on which datagrams one
        # read of the socket brought together (a reply and the simulator's report)
        self.limits = SpeedLimits(self.clock.now, self.clock.sleep,
                                  notified=not self.clock.lockstep)
        """Speed limit parameters raised for the flight and put back (gcs/mavlink/speedlimit.py)."""
        self.fleet = Fleet(self.clock, origin, lost_after=3.0, mode_name=mode_name,
                           on_event=self._on_event, position_rate=mission.position_rate,
                           on_param=self.limits.heard)
        self.links = LinkManager(urls, sysid, self._on_message)
        if self.lockstep is not None:
            for link in self.links.links:
                link.on_raw = self.lockstep.on_datagram
        self.flock = (flock or FlockConfig()).replace(ts=scenario.ts)
        self.controller = FlockController(self.fleet, self.clock, scenario, planner,
                                          self.flock, control, np.random.default_rng(seed),
                                          on_tick=self._on_tick)
        self.controller.batch = self.links.batch
        # a resend task that keeps failing holds the vehicles (gcs/control/sending.py),
        # before the flock phase too (PX4's stream before OFFBOARD, a take-over)
        self.controller.set_modes = self.set_modes
        self.reports: dict[int, VehicleReport] = {}
        self._tasks: list[asyncio.Task] = []
        self._streams_set: set[tuple] = set()
        self.interrupted = False
        self.t0: float | None = None
        """Clock time of mission time 0, once the flock phase has one."""
        self.refusals = progress.RefusalLog(name_ids=sysid_ranges)
        """Refusals heard while arming, counted per (vehicle, reason), each reason's first
        line said once for the vehicles that give it together."""
        self.arming: set[int] = set()
        """Sysids retrying to arm now."""
        self.pairs = progress.PairWatch(self.flock.d_ii)
        self.progress: progress.FlightProgress | None = None
        self._streams_done = 0
        self._streams_ok = 0
        self.task_failures: list[Event] = []
        """Every background task that failed (``task-failed`` events, in order): the
        setpoint resends, the bus command server, the heartbeat, watch and timesync, a
        vehicle's stream setup."""
        self._restarts: dict[str, int] = {}
        self._closed = False

    # ------------------------------------------------------------------ plumbing
    def _on_message(self, link: Any, addr: Any, msg: Any) -> None:
        v = self.fleet.handle(link, addr, msg)
        if v is not None and v.sysid not in self.reports:
            self.reports[v.sysid] = VehicleReport(v.sysid, v.autopilot)
            task = asyncio.ensure_future(self._setup_streams(v))
            task.add_done_callback(functools.partial(self._stream_set, v))
            self._tasks.append(task)

    def _stream_set(self, v: Vehicle, task: asyncio.Future) -> None:
        """A vehicle's stream setup ended: counted as set only if it succeeded (a failed
        one is a ``task-failed`` event with its cause); once ``expect`` have ended, the
        ``streams`` event says on how many of them the streams were set."""
        if task.cancelled():  # the bridge closing: nothing to count
            return
        self._streams_done += 1
        exc = failure(task)
        if exc is not None:
            self.fleet.event("task-failed", v.sysid, f"vehicle {v.sysid}: stream setup task "
                             f"failed: {cause(exc)}; it streams at the autopilot's own rates",
                             "warning")
            log.debug("vehicle %d: stream setup", v.sysid, exc_info=exc)
        else:
            self._streams_ok += 1
        if self._streams_done == self.mission.expect:
            done, ok = self._streams_done, self._streams_ok
            self.fleet.event("streams", 0, f"telemetry streams set on {ok} vehicles"
                             if ok == done else
                             f"telemetry streams set on {ok} of {done} vehicles",
                             "info" if ok == done else "warning")

    def _on_event(self, ev: Event) -> None:
        if ev.kind == "task-failed":
            self.task_failures.append(ev)
        if ev.kind == "mode" and self.controller.running and ev.sysid in self.reports \
                and not ev.text.endswith(mode_params(self.reports[ev.sysid].autopilot,
                                                     "guided")[0]):
            ev = replace(ev, level="warning")  # out of the flight's mode while flocking
        if not progress.log_event(ev, self.refusals, self.arming):
            return
        if ev.kind == "lost" and ev.sysid in self.reports:
            self.reports[ev.sysid].lost += 1
        if self.recorder is not None:
            self.recorder.event(ev.t, ev)

    def _on_tick(self, k: int, t: float, data: TickRecord) -> None:
        progress.watch_tick(self, k, t, data)
        if self.recorder is not None:
            self.recorder.tick(t, data, self.flock)
        if self.table is not None:
            self.table.update(self, t)

    async def open(self) -> None:
        """Open every link (raises LinkOpenError) and start the GCS HEARTBEAT."""
        await self.links.open()
        if self.lockstep is not None:
            self.lockstep.start()
        self._start("heartbeat", self._heartbeat)
        self._start("watch", self._watch)
        self._start("timesync", self._timesync)

    def _start(self, name: str, factory: Any) -> asyncio.Task:
        """Run ``factory()`` as background task ``name``, restarted when it fails (at most
        ``TASK_RESTARTS`` times, each a ``task-failed`` event)."""
        task = asyncio.ensure_future(factory())
        self._tasks.append(task)
        watch(task, name, functools.partial(self._restart, factory))
        return task

    def _restart(self, factory: Any, name: str, exc: BaseException) -> None:
        """Background task ``name`` failed with ``exc``: said, and restarted unless the
        bridge is closing or it has failed too often."""
        n = self._restarts[name] = self._restarts.get(name, 0) + 1
        if self._closed:
            action = "not restarted (the bridge is closing)"
        elif n > TASK_RESTARTS:
            action = f"not restarted again (failed {n} times)"
        else:
            action = f"restarted ({n} of at most {TASK_RESTARTS})"
        self.note_task_failure(name, exc, action)
        if not self._closed and n <= TASK_RESTARTS:
            self._start(name, factory)

    def note_task_failure(self, name: str, exc: BaseException, action: str) -> Event:
        """Say that background task ``name`` failed with ``exc`` and what was done
        (``action``): one ``task-failed`` error event (logged as one ERROR line, kept in
        :attr:`task_failures` and the flight's events); the traceback at DEBUG."""
        log.debug("background task %s failed", name, exc_info=exc)
        return self.fleet.event("task-failed", 0, f"background task {name} failed: "
                                f"{cause(exc)}; {action}", "error")

    def close(self) -> None:
        """Stop the background tasks (none is restarted after this), the resends and the
        links."""
        self._closed = True
        for t in self._tasks:
            t.cancel()
        if self.lockstep is not None:
            self.lockstep.close()
        self.controller.stop_stream()
        self.links.close()

    async def _heartbeat(self) -> None:
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                         M.MAV_STATE_ACTIVE, 3)
        while True:
            self.links.broadcast(hb)
            await self.clock.sleep(1.0)

    async def _timesync(self) -> None:
        """A TIMESYNC request to every vehicle once a vehicle second (ts1 = the bridge's
        clock, ns): their replies measure each link's delay (:mod:`gcs.control.predict`)."""
        while True:
            self.links.broadcast(M.MAVLink_timesync_message(0, int(self.clock.now() * 1e9)
                                                            + 1))
            await self.clock.sleep(1.0)

    async def _watch(self) -> None:
        while True:
            self.fleet.check_lost()
            if self.table is not None and self.controller.log is None:
                self.table.update(self, None)
            progress.poll_progress(self)
            await self.clock.sleep(0.25)

    def stop_timing(self) -> tuple[float, int]:
        """(s per attempt on :meth:`gcs.mavlink.clock.Clock.wall_now`, resends) of a stopping
        command (``MissionConfig.stop_resend``; at least 5 wall ms, the same total wait as
        any other command)."""
        mc = self.mission
        if self.clock.lockstep:  # vehicle s: 5 wall ms are 0.005 x speedup of them
            every = max(mc.stop_resend, 0.005 * self.clock.speedup)
        else:
            every = max(0.005, self.clock.wall(mc.stop_resend))
        total = mc.command_timeout * (mc.command_retries + 1)
        return every, max(mc.command_retries, math.ceil(total / every) - 1)

    async def _command(self, v: Vehicle, cmd: int, *params: float,
                       stopping: bool = False) -> Outcome:
        timeout, retries = self.stop_timing() if stopping else \
            (self.mission.command_timeout, self.mission.command_retries)
        out = await command(v, self.clock, cmd, params, timeout=timeout, retries=retries)
        if v.sysid in self.reports:
            self.reports[v.sysid].outcomes.append(out)
        return out

    async def _setup_streams(self, v: Vehicle) -> None:
        rates = dict(STREAMS)
        rates[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] = self.mission.position_rate
        first = True
        for msgid, hz in rates.items():
            interval = 1e6 / hz if hz > 0 else -1.0
            out = await self._command(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, interval)
            if first and out.result in (None, M.MAV_RESULT_UNSUPPORTED):
                log.info("vehicle %d: SET_MESSAGE_INTERVAL %s; using REQUEST_DATA_STREAM",
                         v.sysid, out.describe())
                for stream, rate in ((M.MAV_DATA_STREAM_POSITION, self.mission.position_rate),
                                     (M.MAV_DATA_STREAM_EXTENDED_STATUS, 1.0),
                                     (M.MAV_DATA_STREAM_EXTRA3, 1.0)):
                    v.send(M.MAVLink_request_data_stream_message(
                        v.target, v.compid, stream, int(round(rate)), 1))
                return
            first = False
        await silence_unused(v, self._command, self.clock.sleep, self.clock.now)

    # ------------------------------------------------------------------ 1. discover
    async def discover(self) -> list[Vehicle]:
        """Wait for ``expect`` vehicles (HEARTBEAT), then up to ``position_wait`` s more for
        their positions (a vehicle without a position estimate still takes part: its
        arming is refused with the reason); returns them by sysid."""
        mc = self.mission
        loop = asyncio.get_running_loop()
        deadline = loop.time() + mc.expect_timeout
        while True:
            ready = [v for v in self.fleet.by_slot if not v.lost]
            if len(ready) >= mc.expect:
                break
            if loop.time() > deadline:
                seen = sorted(v.sysid for v in ready)
                wanted = mc.expect_sysids or tuple(range(1, mc.expect + 1))
                missing = [s for s in wanted if s not in seen]
                raise VehiclesMissingError(mc.expect, seen, missing, mc.expect_timeout)
            self.fleet.ask_positions(ready, self.clock.now())
            await self.clock.poll()
        wait_until = self.clock.now() + mc.position_wait
        while not all(v.has_position for v in ready) and self.clock.now() < wait_until:
            self.fleet.ask_positions(ready, self.clock.now())
            await self.clock.poll()
        silent = [v.sysid for v in ready if not v.has_position]
        if silent:  # one line for all (a fleet still warming up sends none)
            self.fleet.event("no-position", silent[0], f"{len(silent)} of {len(ready)} "
                             f"vehicles send no position yet: sysids {sysid_ranges(silent)}",
                             "warning")
        return sorted(ready, key=lambda v: v.sysid)

    # ------------------------------------------------------------------ the flight
    async def fly(self) -> FlightResult:
        """The whole sequence (links must be open)."""
        vehicles = await self.discover()
        self.fleet.event("discovered-all", 0, f"discovered {len(vehicles)} vehicles: sysids "
                         f"{sysid_ranges(v.sysid for v in vehicles)}")
        if self.recorder is not None:
            self.recorder.setup(self.scenario, [v.sysid for v in vehicles])
        flying: list[Vehicle] = []
        flight_log = None
        raising: asyncio.Future | None = None
        state_file = resume.state_path([ep.url for ep in self.links.endpoints],
                                       self.scenario.name, [v.sysid for v in vehicles])
        try:
            resumed = None if self.mission.airborne else \
                resume.resume_t0(self, vehicles, state_file)
            if resumed is not None:  # a restarted bridge: the fleet is already flying
                self.t0, flying = resumed
                for v in vehicles:
                    if v not in flying:
                        self.reports[v.sysid].failure = ("on the ground when the bridge "
                                                         "started: left out of the resumed "
                                                         "flight")
                await resume.take_over(self, flying)
            elif self.mission.airborne:
                flying = vehicles
                offsets = sorted(v.boot_offset for v in vehicles if math.isfinite(v.boot_offset))
                self.t0 = offsets[len(offsets) // 2] if offsets else self.clock.now()
            else:
                flying = await self.prepare(vehicles)
                if not flying:
                    self.fleet.event("abort", 0, "no vehicle is ready to fly", "error")
                    return self._result(None)
                await self._raise_limits(flying)  # before t0: the exchanges take time
                self.t0 = self.clock.now() + 0.05
            if not self.limits.changes:  # airborne or resumed: fly at once, raise alongside
                raising = asyncio.ensure_future(self._raise_limits(flying))
            for v in flying:
                self.reports[v.sysid].flew = True
            if self.recorder is not None:
                self.recorder.start(self.t0)
            duration = self.mission.duration or self.scenario.t_max
            steps = int(math.ceil(duration / self.scenario.ts - 1e-9))
            self.fleet.event("flock", 0, f"flocking {len(flying)} vehicles for {duration:g} s "
                             f"({steps} ticks of {self.scenario.ts:g} s)")
            self.progress = progress.FlightProgress(duration)
            ids = [v.sysid for v in vehicles]  # the flight's, grounded ones included
            resume.save(state_file, self, flying, self.t0, ids)

            def retimed(t0: float) -> None:  # an operator's hold stopped the mission clock
                self.t0 = t0
                resume.save(state_file, self, flying, t0, ids)

            self.controller.on_retime, self.controller.set_modes = retimed, self.set_modes
            flight_log = await self.controller.run(flying, self.t0, steps)
            resume.clear(state_file)
        except asyncio.CancelledError:
            self.interrupted = True
            self.controller.stop_stream()
            flight_log = self.controller.log
            self.fleet.event("interrupted", 0, f"interrupted: {self.mission.on_exit} "
                             "every vehicle", "warning")
        finally:
            airborne = [v for v in vehicles if v in flying or v.armed]
            if airborne:
                with contextlib.suppress(asyncio.CancelledError):
                    await self.finish(airborne)
            with contextlib.suppress(asyncio.CancelledError):  # Ctrl-C too
                if raising is not None:
                    await raising
                await self.limits.restore_all([v for v in vehicles if not v.lost])
        return self._result(flight_log)

    async def _raise_limits(self, flying: list[Vehicle]) -> None:
        """Speed, acceleration and jerk limits up for the flight (gcs/mavlink/speedlimit.py)."""
        for line in await self.limits.raise_all(flying, self.flock.v_max):
            self.fleet.event("speed-limit", 0, line, "warning")

    def _result(self, flight_log: FlightLog | None) -> FlightResult:
        return FlightResult(self.reports, flight_log, list(self.fleet.events),
                            self.links.stats(), self.interrupted)


