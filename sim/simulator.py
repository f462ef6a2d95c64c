"""The simulator: N vehicles, their links and one simulated clock on one asyncio loop.

:class:`SimConfig` (:mod:`sim.config`) says what to simulate; :class:`Simulator` builds
the :class:`~sim.physics.Fleet`, one :class:`~sim.vehicle.Vehicle` per sysid, the
:class:`~sim.telemetry.Telemetry` encoder and the links, then :meth:`Simulator.run` steps
physics at ``airframe.rate`` Hz of simulated time, the autopilots at ``autopilot_rate`` Hz
and sends whatever telemetry is due. Simulated time runs ``speedup`` times faster than
the wall clock; after a stall the loop catches up (up to 0.25 wall s of simulated time
at once), beyond that the simulated clock slows (measured as ``achieved_speedup``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import deque
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from planner.geo import FlatEarth

from .airframe import DEFAULT_AIRFRAME, airframe_named
from .config import SimConfig, grid_positions
from .contacts import ContactWatch
from .contacts import warm_up as warm_contacts
from .faults import Faults
from .link import Channel, SharedUdpLink, VehicleTcpServer, VehicleUdpLink, new_parser
from .lockstep import REPEAT, REPORT, Lockstep, pack
from .modes import profile_named
from .physics import GROUND, Fleet
from .signing import SigningGate, signing_time
from .streams import StreamTable, default_rates
from .telemetry import Telemetry
from .vehicle import Vehicle
from .wire import parse_datagram

__all__ = ["Simulator", "SimConfig"]

M = mavlink2
_GOLDEN = 0.6180339887498949


class Simulator:
    """N vehicles, their links and the simulated clock (see the module docstring)."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        self.profile = profile_named(cfg.autopilot)
        self.geo = FlatEarth(cfg.home[0], cfg.home[1])
        n = cfg.n
        homes = np.asarray(cfg.positions, dtype=float) if cfg.positions is not None \
            else grid_positions(n, cfg.spacing)
        self.fleet = Fleet(homes, cfg.airframe)
        self.airframe = airframe_named(cfg.airframe_name or DEFAULT_AIRFRAME[cfg.autopilot],
                                       cfg.autopilot)
        """The airframe profile every vehicle flies."""
        self.fleet.set_airframe(self.airframe)
        self.obstacles = np.asarray(cfg.obstacles, dtype=float).reshape(-1, 3)
        self.steps = 0
        self.t = 0.0
        """Simulated time since boot, s."""
        self.faults = Faults(cfg.faults, cfg.speedup)
        self.telemetry = Telemetry(self.fleet, self.geo, np.full(n, cfg.home[2]),
                                   lambda: self.steps, cfg.faults.gps_noise,
                                   np.random.default_rng(cfg.faults.seed + 1), self._clock)
        self.channels: list[list[Channel]] = [[] for _ in range(n)]
        self.vehicles: list[Vehicle] = []
        for i in range(n):
            self.vehicles.append(Vehicle(
                i, cfg.sysid_offset + i + 1, self.fleet, self.profile, self.geo, cfg.home[2],
                self._clock, self._emitter(i), ekf_delay=0.0 if cfg.airborne else cfg.ekf_delay,
                params=dict(cfg.params), encode=self.telemetry.encode))
        self.by_sysid = {v.sysid: v for v in self.vehicles}
        self._kills = sorted(((t, s) for s, t in cfg.faults.kills), reverse=True)
        self._revives = sorted(((t, s) for s, t in cfg.faults.revives), reverse=True)
        self.contacts = ContactWatch(n, self.obstacles, cfg.airframe.body_radius)
        """Who touches whom (collisions are counted and reported when they start)."""
        warm_contacts()  # compiled (or loaded) now, not at the first airborne step
        self.links: list[Any] = []
        self._shared: list[SharedUdpLink] = []
        self._sent_closed = 0
        self._inbox: deque[tuple] = deque()
        self._clock_map: tuple[float, float] | None = None
        self._step0 = 0
        self.parsers: dict[tuple[int, Any], Any] = {}
        self.stats = {"received": 0, "bad_data": 0, "parse_errors": 0, "collisions": 0,
                      "lag_events": 0, "min_distance_m": math.inf, "min_distance_at_s": None}
        """Counters; ``min_distance_m``: the smallest 3-D distance between two airborne
        vehicles at any physics step (the truth a bridge's samples approximate), reached
        at simulated time ``min_distance_at_s``."""
        self.signing = SigningGate(cfg.signing_key) if cfg.signing_key is not None else None
        """The signature check of every received frame (None: signing off); its
        ``counters`` say what was accepted and rejected."""
        self._update_every = max(1, round(cfg.airframe.rate / cfg.autopilot_rate))
        self.wall_start = 0.0
        self.wall_elapsed = 0.0
        self.cpu_elapsed = 0.0
        self.lockstep = Lockstep(cfg.airframe.dt, cfg.lockstep_timeout,
                                 6 * cfg.lockstep_timeout) if cfg.lockstep else None
        """The lockstep state (None: free running)."""
        self._granted = asyncio.Event()
        if self.lockstep is not None:
            self.faults.use_steps(lambda: self.steps, cfg.airframe.dt)
        if cfg.airborne:
            self._start_airborne()

    # ------------------------------------------------------------------ setup
    def _clock(self) -> float:
        return self.t

    def _emitter(self, i: int) -> Any:
        channels = self.channels[i]

        def emit(msg: Any) -> None:
            for ch in channels:
                ch.send(msg)
        return emit

    def _start_airborne(self) -> None:
        cfg = self.cfg
        vel = np.asarray(cfg.velocities, dtype=float) if cfg.velocities is not None \
            else np.zeros((cfg.n, 2))
        for i, v in enumerate(self.vehicles):
            v.start_airborne(cfg.airborne_alt, vel[i])

    def _new_channel(self, vehicle: Vehicle, name: str, write: Any) -> Channel:
        phase = (vehicle.index * _GOLDEN) % 1.0
        streams = StreamTable(phase, self.telemetry.supported, self._clock,
                              default_rates(self.cfg.autopilot, self.cfg.airborne))
        ch = Channel(vehicle, name, write, self.faults, streams)
        if self.cfg.signing_key is not None:
            sig = ch.mav.signing
            sig.secret_key = self.cfg.signing_key
            sig.sign_outgoing = True
            sig.link_id = len(self.channels[vehicle.index]) & 0xFF
            sig.timestamp = signing_time()
        self.channels[vehicle.index].append(ch)
        return ch

    def _drop_channel(self, ch: Channel) -> None:
        ch.closed = True
        self._sent_closed += ch.sent
        lst = self.channels[ch.vehicle.index]
        if ch in lst:
            lst.remove(ch)

    async def open(self) -> None:
        """Bind every link (raises :class:`PortInUseError` naming the port)."""
        cfg = self.cfg
        host = cfg.bind_host
        try:
            shared = ([cfg.gcs] if cfg.gcs is not None else []) + list(cfg.extra_gcs)
            for k, dest in enumerate(shared):
                bind = cfg.shared_bind if k == 0 else (cfg.shared_bind[0], 0)
                link = SharedUdpLink(dest, bind, self.receive)
                await link.open()
                self.links.append(link)
                self._shared.append(link)
                for v in self.vehicles:
                    link.channels[v.sysid] = self._new_channel(v, f"shared{k}", link.write)
            for v in self.vehicles:
                if cfg.udp_base is not None:
                    ul = VehicleUdpLink(v.sysid, (host, cfg.udp_base + v.index), self.receive)
                    await ul.open()
                    self.links.append(ul)
                    ul.channel = self._new_channel(v, f"udp:{cfg.udp_base + v.index}", ul.write)
                if cfg.udp_out_base is not None:
                    uo = VehicleUdpLink(v.sysid, (host, 0), self.receive,
                                        dest=(host, cfg.udp_out_base + v.index))
                    await uo.open()
                    self.links.append(uo)
                    uo.channel = self._new_channel(v, f"udpout:{cfg.udp_out_base + v.index}",
                                                   uo.write)
                if cfg.tcp_base is not None:
                    port = cfg.tcp_base + 10 * v.index

                    def connect(conn: Any, v: Vehicle = v, port: int = port) -> Channel:
                        return self._new_channel(v, f"tcp:{port}", conn.write)
                    srv = VehicleTcpServer(v.sysid, (host, port), self.receive, connect,
                                           self._drop_channel)
                    await srv.open()
                    self.links.append(srv)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for link in self.links:
            link.close()
        self.links.clear()
        self._shared.clear()

    # ------------------------------------------------------------------ input
    def receive(self, link: Any, addr: Any, data: bytes, channels: dict[int, Channel]) -> None:
        """Bytes from ``addr`` on ``link``: parse, then hand each message to its vehicle."""
        ls = self.lockstep
        if ls is not None and self.links and link is self.links[0] and ls.on_datagram(data):
            self._granted.set()
            return
        faults = self.faults
        if faults.cfg.loss and faults.drop(data, inbound=True):
            return
        if ls is not None and ls.active and self._clock_map is not None:
            # in lockstep: from the next step on (after the latency, in steps)
            self._inbox.append((self.steps + faults.delay_steps, link, addr, data, channels))
            return
        if faults.delay > 0:
            asyncio.get_running_loop().call_later(faults.delay, self._arrive, link, addr, data,
                                                  channels)
        else:
            self._arrive(link, addr, data, channels)

    def _arrive(self, link: Any, addr: Any, data: bytes, channels: dict[int, Channel]) -> None:
        """While :meth:`run` runs, input is stamped with the physics step of its arrival
        and handled just before that step's successor, in order with the simulated clock
        (a setpoint takes effect at the step it arrived in, however the loop batches
        steps); otherwise it is handled at once."""
        if self._clock_map is None:
            self._parse(link, addr, data, channels)
            return
        wall0, k_dt = self._clock_map
        steps = (asyncio.get_running_loop().time() - wall0) * k_dt
        # the fraction of its step at which it came: the receipt time, (arrival + frac) dt
        self._inbox.append((self._step0 + int(steps), link, addr, data, channels,
                            steps - int(steps)))

    def _handle_inbox(self, upto: int) -> None:
        inbox = self._inbox
        dt = self.cfg.airframe.dt
        while inbox and inbox[0][0] <= upto:
            arrival, link, addr, data, channels, *frac = inbox.popleft()
            # lockstep: (arrival + 0) dt = the step's time, self.t (plus the latency)
            self._parse(link, addr, data, channels, (arrival + (frac[0] if frac else 0.0)) * dt)

    def _parse(self, link: Any, addr: Any, data: bytes, channels: dict[int, Channel],
               rx_t: float | None = None) -> None:
        """Parse ``data`` and dispatch its messages; ``rx_t``: the simulated time it was
        received, s (what TIMESYNC answers; None: now)."""
        key = (id(link), addr)
        parser = self.parsers.get(key)
        if parser is None:
            if len(self.parsers) > 4096:
                self.parsers.clear()
            parser = self.parsers[key] = new_parser()
        try:
            msgs = parse_datagram(parser, data) if self.signing is None \
                else parser.parse_buffer(data) or ()
        except Exception:  # robust parsing should not raise; never let a peer crash us
            self.stats["parse_errors"] += 1
            self.parsers.pop(key, None)
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.stats["bad_data"] += 1
                continue
            if self.signing is not None and not self.signing.check(msg):
                continue
            self.stats["received"] += 1
            self.dispatch(msg, channels, rx_t)

    def dispatch(self, msg: Any, channels: dict[int, Channel], rx_t: float | None = None
                 ) -> None:
        """Deliver ``msg``, received at the simulated time ``rx_t`` s (None: now), to the
        vehicle(s) it targets among ``channels`` (by sysid)."""
        target = getattr(msg, "target_system", 0)
        comp = getattr(msg, "target_component", 0)
        if comp not in (0, 1):
            return
        if target == 0:
            chans = list(channels.values())
        else:
            ch = channels.get(target)
            if ch is None:
                return
            chans = [ch]
        for ch in chans:
            try:
                ch.vehicle.handle(msg, ch, rx_t)
            except Exception as exc:  # a bug must not take the fleet down; report it
                self.stats["parse_errors"] += 1
                ch.vehicle.statustext(f"Internal error: {type(exc).__name__}"[:50],
                                      M.MAV_SEVERITY_ERROR)

    # ------------------------------------------------------------------ clock
    def step(self) -> None:
        """One physics step, the autopilot timers when due, collisions, telemetry (the
        step's frames on a shared link leave together, :meth:`SharedUdpLink.hold`)."""
        for link in self._shared:
            link.hold()
        self.fleet.step()
        self.steps += 1
        self.t = self.steps * self.cfg.airframe.dt
        while self._kills and self._kills[-1][0] <= self.t:
            _, sysid = self._kills.pop()
            v = self.by_sysid.get(sysid)
            if v is not None:
                v.silent = True
        while self._revives and self._revives[-1][0] <= self.t:
            _, sysid = self._revives.pop()
            v = self.by_sysid.get(sysid)
            if v is not None:
                v.silent = False
        if self.steps % self._update_every == 0:
            for v in self.vehicles:
                v.update()
            if self.signing is not None:  # signing timestamps follow the wall clock
                stamp = signing_time()
                for chans in self.channels:
                    for ch in chans:
                        if ch.mav.signing.timestamp < stamp:
                            ch.mav.signing.timestamp = stamp
        self._check_collisions()
        now = self.t
        tel = self.telemetry
        snap = None
        for chans in self.channels:
            for ch in chans:
                if now >= ch.streams.earliest:
                    if snap is None:
                        snap = tel.snapshot()
                    ch.pump(now, tel, snap)
        if self.lockstep is not None:
            self.faults.flush(self.steps)
        for link in self._shared:
            link.release()

    def _check_collisions(self) -> None:
        f = self.fleet
        airborne = (f.motion != GROUND) & (f.alt > 0.3)
        pairs, obstacles, closest = self.contacts.update(f.pos, f.alt, airborne)
        if closest < self.stats["min_distance_m"]:
            self.stats["min_distance_m"] = closest
            self.stats["min_distance_at_s"] = round(self.t, 3)
        for i, j in pairs:
            self.stats["collisions"] += 1
            vi, vj = self.vehicles[i], self.vehicles[j]
            vi.report_collision(f"vehicle {vj.sysid}")
            vj.report_collision(f"vehicle {vi.sysid}")
        for i, k in obstacles:
            self.stats["collisions"] += 1
            self.vehicles[i].report_collision(f"obstacle {k}")

    async def run(self, duration: float | None = None) -> None:
        """Run the simulated clock until ``duration`` (default ``cfg.duration``) simulated
        seconds have passed, or forever; cancel the task to stop."""
        duration = self.cfg.duration if duration is None else duration
        dt = self.cfg.airframe.dt
        k = self.cfg.speedup
        loop = asyncio.get_running_loop()
        # Catch up after a stall of up to 0.25 wall s (other processes hogging the CPU),
        # beyond that let the simulated clock slip; wake up at most every 2 wall ms.
        max_catchup = max(10, int(0.25 * k / dt))
        min_period = 0.002
        wall0 = loop.time()
        self._step0 = self.steps
        self._clock_map = (wall0, k / dt)
        cpu0 = time.process_time()
        self.wall_start = wall0
        end_step = None if duration is None else self.steps + int(round(duration / dt))
        try:
            while end_step is None or self.steps < end_step:
                ls = self.lockstep if self.lockstep is not None and self.lockstep.active \
                    else None
                if ls is not None:
                    todo = await self._lockstep_quantum(ls, end_step, wall0)
                    if todo is None:
                        continue
                else:
                    target = self._step0 + int((loop.time() - wall0) * k / dt)
                    if end_step is not None:
                        target = min(target, end_step)
                    todo = target - self.steps
                    if todo > max_catchup:  # cannot keep up: let the simulated clock slip
                        self.stats["lag_events"] += 1
                        slip = todo - max_catchup
                        self._step0 -= slip
                        self._inbox = deque((max(a - slip, 0), *rest)
                                            for a, *rest in self._inbox)
                        todo = max_catchup
                for _ in range(todo):
                    self._handle_inbox(self.steps)
                    self.step()
                self._handle_inbox(self.steps)
                if ls is not None:
                    continue
                now = loop.time()
                next_wall = max(wall0 + (self.steps + 1 - self._step0) * dt / k,
                                now + min_period)
                await asyncio.sleep(next_wall - now)
        finally:
            self._clock_map = None
            self._handle_inbox(1 << 62)
            self.wall_elapsed = loop.time() - wall0
            self.cpu_elapsed = time.process_time() - cpu0

    async def _lockstep_quantum(self, ls: Lockstep, end_step: int | None,
                                wall0: float) -> int | None:
        """In lockstep: the steps to take now, all at once (None: waited instead).

        A granted stretch is stepped in one go when the wall clock reaches its end (at
        ``speedup``), so nothing from the ground station can arrive in the middle of it:
        what it sends after a report acts from the step after the report, on any machine.
        More than 0.25 wall s behind, the schedule slips rather than race to catch up."""
        goal = ls.granted if end_step is None else min(ls.granted, end_step)
        if self.steps >= goal:
            await self._await_grant(ls)
            return None
        loop = asyncio.get_running_loop()
        k, dt = self.cfg.speedup, self.cfg.airframe.dt
        now = loop.time()
        due = wall0 + (goal - self._step0) * dt / k
        if due - now > 0.0005:
            await asyncio.sleep(due - now)
            return None
        if now - due > 0.25:
            self._step0 = goal - int((now - wall0) * k / dt)
        return goal - self.steps

    async def _await_grant(self, ls: Lockstep) -> None:
        """At the granted step: report it (repeated while unanswered) and wait for the
        next grant, or give the ground station up (:meth:`Lockstep.check_alive`)."""
        if ls.report_due(self.steps):
            self.links[0].write(pack(REPORT, self.t))
        self._granted.clear()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._granted.wait(), REPEAT)
        ls.check_alive()
        if not ls.active:  # running free from here: latency on the wall clock again
            self.faults.use_steps(None)
            if self._clock_map is not None:  # the wall clock maps to this step from now
                wall0, k_dt = self._clock_map
                now = asyncio.get_running_loop().time()
                self._step0 = self.steps - int((now - wall0) * k_dt)

    @property
    def achieved_speedup(self) -> float:
        """Simulated seconds per wall second over the last :meth:`run`."""
        return self.t / self.wall_elapsed if self.wall_elapsed > 0 else 0.0

    def summary(self) -> dict[str, Any]:
        """Counters of the run (for ``--stats`` and the benchmark)."""
        counters: dict[str, int] = {}
        for v in self.vehicles:
            for key, value in v.counters.items():
                counters[key] = counters.get(key, 0) + value
        return {
            "vehicles": len(self.vehicles), "sim_time_s": round(self.t, 3),
            "wall_s": round(self.wall_elapsed, 3),
            "achieved_speedup": round(self.achieved_speedup, 3),
            "cpu_percent": round(100.0 * self.cpu_elapsed / self.wall_elapsed, 1)
            if self.wall_elapsed > 0 else 0.0,
            "sent": self._sent_closed + sum(ch.sent for chans in self.channels for ch in chans),
            "dropped_by_faults": self.faults.dropped, "reordered_by_faults": self.faults.reordered,
            "nonfinite_physics_steps": self.fleet.nonfinite_steps,
            **({f"signing_{k}": v for k, v in self.signing.counters.items()}
               if self.signing is not None else {}),
            **(self.lockstep.stats() if self.lockstep is not None else {}),
            **self.stats, **counters,
            "min_distance_m": round(self.stats["min_distance_m"], 3)
            if math.isfinite(self.stats["min_distance_m"]) else None,
        }
