"""The control loop: every ts one fleet snapshot -> the planner -> velocity setpoints.

Each tick k (mission time t_k = k ts, on the vehicles' clock, :mod:`gcs.clock`):

1. the fleet's fresh vehicles (not lost, position younger than ``stale_after``) are
   snapshotted, each position carried along its velocity to the same instant t_k (with
   ``predict``, once the setpoints are sent, the log gets each vehicle flown from its
   sample through the setpoints sent to t_k instead, :meth:`FlockController._nowcast`);
   stale ones are left out of the plan, get no setpoints, and are reported;
2. :func:`planner.runner.plan_tick` gives v* (the scenario supplies obstacles and the
   dcore schedule by mission time);
3. :func:`gcs.guard.guard_setpoints` makes every v* finite and no faster than v_max;
4. each vehicle gets SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED, velocity only
   (type_mask 3527: vx, vy, vz used, vz = 0), resent at ``setpoint_rate`` Hz between
   ticks (ArduPilot's GUIDED stops after GUID_TIMEOUT = 3 s, PX4's OFFBOARD after
   COM_OF_LOSS_T = 1 s without one).

The tick starts ``lead`` s before t_k, ``lead`` being the measured snapshot-to-last-send
latency (so the setpoints reach the vehicles at t_k, not after it), after a short
busy-wait that wakes the core (``ControlConfig.spin``). Latency from the
snapshot to the last setpoint sent is measured every tick (wall seconds).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.config import FlockConfig
from planner.dynamics import speed_yaw_of, velocity_of
from planner.runner import guidance
from planner.scenario import Scenario
from planner.sparse import warm_up as warm_sparse

from .clock import Clock
from .errors import GcsConfigError
from .fleet import Fleet, Vehicle
from .flightlog import FlightLog
from .guard import (
    CAUTION,
    HOLD,
    ON_TIME,
    GuardStats,
    OverrunStats,
    degrade_setpoints,
    flock_stalled,
    guard_setpoints,
    held_vehicles,
    keep_clear,
    overrun_level,
    plan_guarded,
    predicted_holds,
    report_cleared,
    report_substitutions,
    sample_ages,
)
from .link import Link
from .predict import MAX_WINDOW, Commanded, median_rtt, warm_up
from .response import ResponseModels
from .threads import single_blas_thread
from .wire import velocity_message

__all__ = ["ControlConfig", "FlockController", "TickHook"]

@dataclass(frozen=True)
class ControlConfig:
    """Settings of the control loop (vehicle seconds throughout)."""

    setpoint_rate: float = 10.0
    """Setpoints per vehicle second to each vehicle (resends between ticks), Hz."""
    burst: int = 3
    """Copies of each tick's new setpoint, ``burst_gap`` apart, before the resends take
    over (1: just the one): on a lossy link a lost copy would leave the vehicle on the
    previous setpoint for a resend period, which the prediction does not know; three
    copies at 30 % loss make that 2.7 % of ticks instead of 30 %."""
    burst_gap: float = 0.02
    """Vehicle s between the copies of a burst."""
    stale_after: float = 1.0
    """A position older than this (s) leaves its vehicle out of the plan."""
    extrapolate: bool = True
    """Carry each position along its velocity to the tick's instant."""
    predict: bool = True
    shaped_lead: float = 0.6
    """s: a vehicle predicted with a shaped response (an autopilot's acceleration-limited
    velocity control, :mod:`gcs.response`) is planned from its predicted position carried
    this much further along its velocity: the planner's law assumes eq 1's unit-gain
    response, and a slower one closes its loops late (paper-49 closed loop on the
    arducopter airframe at 5 m/s^2, 20 m/s^3: closest pair 2.35 m without, 3.60 m with
    0.6 s; from rest 1.03 / 3.15 m: python -m sim.closedloop, docs/reliability.md)."""
    """Plan from each vehicle's state predicted to the instant the tick's setpoint acts
    (:mod:`gcs.predict`: the sample flown forward through the setpoints already sent,
    over the delay TIMESYNC measures) instead of the snapshot."""
    lead: bool = True
    """Start each tick early by the measured latency."""
    max_lead: float = 0.05
    """Largest lead, s."""
    spin: float = 0.02
    """Wall s the loop busy-waits before each tick (at most 4 % of a tick): a core idle
    for half a second is slow to wake, and at real time the planner's p99 measured here
    was 6.9 ms after a plain sleep, 5.6 ms after a 5 ms spin, 3.2 ms after 20 ms."""
    overrun: bool = True
    """Degrade on purpose when the bridge is late (real time, no lockstep;
    docs/reliability.md "Overruns"): the levels below, by :func:`gcs.guard.overrun_level`.
    False flies every plan however late (the behaviour before issue 15)."""
    late_caution: float = 0.05
    """Vehicle s the tick's sends may be past its instant before the tick is flown at
    CAUTION (planned for the instant the late setpoints will act rather than the one
    past, the flock slowed, a wider berth to silent vehicles): the lead (at most
    ``max_lead``, the same 0.05 s) puts the sends at the instant on an idle machine, so
    later than this the bridge was starved."""
    late_hold: float = 0.5
    """Vehicle s past the instant after which the tick's plan is not flown: every vehicle
    is sent zero velocity (brakes) until the next tick. One ts: a plan sent that late was
    made for states a whole tick old."""
    age_caution: float = 0.5
    """Vehicle s: a median sample age at the tick's instant (the downlink taken off,
    :func:`gcs.guard.sample_ages`) above this flies the tick at CAUTION. One ts; the
    samples come at 10 Hz, so on time the median is about 0.1 s plus the uplink."""
    age_hold: float = 1.0
    """Vehicle s: a vehicle whose own sample is older than this at the tick's instant (two
    ts) is sent zero velocity (it brakes) instead of its row of the plan; it stays in the
    plan as the others' neighbour."""
    caution_margin: float = 2.0
    """m added at CAUTION (or with a vehicle held) to the radius the setpoints keep clear
    of silent vehicles (5 m, :func:`gcs.guard.keep_clear`): a tick up to ts late with
    relative velocities of 4 m/s is 2 m of error. Not to the flock's separation radius
    d_s: the closed loop on the arducopter airframe keeps 2.35 m at d_s = 6 m and 1.75 m
    at 8 m (a stiffer loop on a slower actuator, docs/reliability.md section 9)."""
    caution_speed: float = 0.8
    """Factor on the flock's common velocity at CAUTION (the mean setpoint; each vehicle's
    difference from it, the separation and collision pushes, is kept whole, so no
    relative velocity is made or weakened by it): a late flock reaches obstacles and new
    phases later, at 8 m/s rather than 10."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.setpoint_rate) and 1.0 <= self.setpoint_rate <= 100.0):
            raise GcsConfigError("--setpoint-rate", self.setpoint_rate, "1 to 100 Hz")
        if not (isinstance(self.burst, int) and 1 <= self.burst <= 10):
            raise GcsConfigError("--setpoint-burst", self.burst, "1 to 10 copies")
        if not (math.isfinite(self.burst_gap) and 0.0 < self.burst_gap <= 0.1):
            raise GcsConfigError("burst_gap", self.burst_gap, "0 to 0.1 s")
        if not (math.isfinite(self.stale_after) and 0.05 <= self.stale_after <= 60.0):
            raise GcsConfigError("--stale-after", self.stale_after, "0.05 to 60 s")
        if not (math.isfinite(self.spin) and 0.0 <= self.spin <= 0.1):
            raise GcsConfigError("spin", self.spin, "0 to 0.1 s")
        if not (math.isfinite(self.max_lead) and 0.0 <= self.max_lead <= 1.0):
            raise GcsConfigError("max_lead", self.max_lead, "0 to 1 s")
        if not (math.isfinite(self.shaped_lead) and 0.0 <= self.shaped_lead <= 2.0):
            raise GcsConfigError("shaped_lead", self.shaped_lead, "0 to 2 s")
        for name, lo, hi, unit in (("late_caution", 0.0, 10.0, "s"),
                                   ("late_hold", 0.0, 10.0, "s"),
                                   ("age_caution", 0.0, 10.0, "s"),
                                   ("age_hold", 0.0, 10.0, "s"),
                                   ("caution_margin", 0.0, 10.0, "m"),
                                   ("caution_speed", 0.1, 1.0, "(a factor)")):
            x = getattr(self, name)
            if not (isinstance(x, (int, float)) and math.isfinite(x) and lo <= x <= hi):
                raise GcsConfigError(name, x, f"{lo:g} to {hi:g} {unit}")
        if self.late_hold < self.late_caution:
            raise GcsConfigError("late_hold", self.late_hold,
                                 f"at least late_caution = {self.late_caution:g} s")
        if self.age_hold < self.age_caution:
            raise GcsConfigError("age_hold", self.age_hold,
                                 f"at least age_caution = {self.age_caution:g} s")


TickHook = Callable[[int, float, dict], None]
"""``hook(k, mission_t, data)`` after each tick (recording, table)."""


class FlockController:
    """Runs the flock phase (see the module docstring)."""

    def __init__(self, fleet: Fleet, clock: Clock, scenario: Scenario, planner: Any,
                 flock: FlockConfig, cfg: ControlConfig, rng: np.random.Generator,
                 on_tick: TickHook | None = None) -> None:
        self.fleet = fleet
        self.clock = clock
        self.scenario = scenario
        self.planner = planner
        self.flock = flock.replace(ts=scenario.ts) if flock.ts != scenario.ts else flock
        self.cfg = cfg
        self.rng = rng
        self.on_tick = on_tick
        self.targets: dict[int, np.ndarray] = {}
        """slot -> the setpoint (2,) being resent."""
        self.sent = 0
        self.lead = 0.0
        self.log: FlightLog | None = None
        self.stop = False
        """Set to end the flight at the next tick."""
        self.paused = False
        """Set by :meth:`hold`: every participant is sent zero velocity and the mission
        clock stops until :meth:`resume`."""
        self.running = False
        """True while :meth:`run` flies the flock phase."""
        self.t0: float | None = None
        """Clock time of mission time 0 (moved on by each hold's length)."""
        self.on_retime: Callable[[float], None] | None = None
        """``hook(t0)`` when a hold has moved mission time 0 (the resume state file)."""
        self.set_modes: Callable[[list[Vehicle], str], Awaitable[list[Vehicle]]] | None = None
        """``await hook(vehicles, role)`` puts them in the role's mode ("hold", "guided")
        and returns those that refused (:meth:`gcs.mission.Bridge.set_modes`). Without
        it a hold streams zero velocity."""
        self.guard_stats = GuardStats()
        """Planner faults substituted (:mod:`gcs.guard`)."""
        self.overrun_stats = OverrunStats()
        """The degradations of late ticks (:func:`gcs.guard.overrun_level`)."""
        self._level = ON_TIME
        """The highest level of the degradation episode under way (events)."""
        self._on_time = 0
        """Ticks on time in a row (4 end an episode)."""
        self._degraded_since: float | None = None
        self.commanded = Commanded()
        """The setpoints of the recent ticks (:mod:`gcs.predict`)."""
        self.response = ResponseModels()
        """Each vehicle's response model, identified online (:mod:`gcs.response`)."""
        if cfg.predict:
            warm_up(self.flock)  # compile the predictor now, not at the first tick
        single_blas_thread()  # the network's products: one thread, not two waiting (issue 17)
        warm_sparse(self.flock)  # the plan's compiled kernels, before the first tick
        self.tick_vehicles: list[Vehicle] = []
        """The vehicles (rows) the tick being planned plans."""
        self.prediction_s: list[float] = []
        """Per tick, the median vehicle's prediction window (s): how far ahead it planned."""
        self._inputs: tuple | None = None
        """The last :meth:`_predicted` call's samples and setpoints (for :meth:`_nowcast`)."""
        self._previous: tuple[np.ndarray, ...] | None = None
        """The samples of the tick before, dense by slot (positions (S, 2), speed, yaw,
        start (S,), NaN start where none): what :meth:`_residual` flies forward."""
        self.residuals: list[float] = []
        """Every prediction residual measured (m, :meth:`_residual`)."""
        self._stream: asyncio.Task | None = None
        self.batch: Callable[[], contextlib.AbstractContextManager] = contextlib.nullcontext
        """Around each round of sends: the links' batching (:meth:`gcs.link.LinkManager.batch`,
        set by the bridge), so the setpoints to one address leave a few to a datagram."""
        self._burst: asyncio.Task | None = None
        self._stream_vehicles: list[Vehicle] = []
        self._stream_slots: set[int] = set()
        self._recent: deque[float] = deque(maxlen=20)
        self._slip_reported = 0.0
        self._pace: tuple[float, float] | None = None
        """(wall s, clock s) at the first tick watched in lockstep (:meth:`_watch_slip`)."""
        self._pace_reported = 1.0

    # ------------------------------------------------------------------ sending
    def _send(self, v: Vehicle, sp: np.ndarray, now: float | None = None) -> None:
        """One velocity setpoint to ``v`` (``now``: the clock, read once per round of
        sends by the caller). On a bridge link it is framed by :mod:`gcs.wire` (the
        bytes pymavlink would give, without its objects); a stand-in vehicle with only
        ``send(msg)`` gets the pymavlink message."""
        now = self.clock.now() if now is None else now
        link = getattr(v, "link", None)
        if isinstance(link, Link):
            link.send_velocity(v.addr, v.sysid, v.compid, float(sp[0]), float(sp[1]),
                               int(now * 1000))
        else:
            v.send(velocity_message(v.sysid, v.compid, float(sp[0]), float(sp[1]),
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

    # ------------------------------------------------------------------ hold, resume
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

    # ------------------------------------------------------------------ ticks
    def _predicted(self, fresh: list[Vehicle], at: float, fl: FlockConfig
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(positions (K, 2), velocities (K, 2), speed (K,), yaw (K,)) of ``fresh`` at
        clock time ``at``, predicted from their last samples (:func:`gcs.predict.propagate`)."""
        pos, vel, hdg = self.fleet.snapshot(fresh)
        speed, course = speed_yaw_of(vel)
        yaw = np.where(speed > 0.5, course, hdg)
        start = self.fleet.sample_start(fresh)
        slots = [v.slot for v in fresh]  # since: back to the shaped model's kept state too
        times, targets = self.commanded.history(slots, since=self.response.since(slots, start)
                                                if len(start) else 0.0)
        self.prediction_s.append(float(np.median(np.clip(at - start, 0.0, None))))
        self._inputs = (fresh, pos, speed, yaw, start, times, targets)
        p, s, a = self._fly(fresh, pos, speed, yaw, start, times, targets, at, fl)
        vel = velocity_of(s, a)
        if self.cfg.shaped_lead > 0:  # a slower airframe: plan further ahead
            shaped = self.response.shaped([v.slot for v in fresh])
            p = p + np.where(shaped[:, None], vel * self.cfg.shaped_lead, 0.0)
        return p, vel, s, a

    def _fly(self, vehicles: list[Vehicle], *args: Any) -> tuple[np.ndarray, ...]:
        """:func:`gcs.predict.propagate` with each vehicle's own response model."""
        return self.response.propagate(np.fromiter((v.slot for v in vehicles), dtype=np.intp,
                                                   count=len(vehicles)),
                                       [getattr(v, "autopilot", "") for v in vehicles], *args)

    def _nowcast(self, at: float, fl: FlockConfig
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """(positions, velocities, speed, yaw) of the last :meth:`_predicted` vehicles at
        the instant clock time ``at`` itself (not when a setpoint sent then acts): the same
        flight through the setpoints, to ``at`` less half the median TIMESYNC round trip
        (the downlink, taken as half of it). For the log: a sample that came late is
        placed where the vehicle was, not carried from its arrival. None before a plan."""
        if self._inputs is None:
            return None
        fresh, pos, speed, yaw, start, times, targets = self._inputs
        rtt = median_rtt(fresh)
        end = at - (0.5 * rtt if rtt is not None else 0.0)
        p, s, a = self._fly(fresh, pos, speed, yaw, start, times, targets, end, fl)
        return p, velocity_of(s, a), s, a

    def _residual(self, fl: FlockConfig) -> np.ndarray | None:
        """(K,) m for the last :meth:`_predicted` vehicles: how far each one's new sample
        lies from the prediction of it, made from its sample of the tick before flown
        through the setpoints sent to the new sample's own instant (NaN for a vehicle
        without a new sample or an earlier one within :data:`gcs.predict.MAX_WINDOW`).
        The predictor's error over one tick, as measured: near 0 where eq 1 is the
        airframe and TIMESYNC the delay; it grows with a wrong delay, lost setpoints or
        an airframe that flies otherwise. None before a plan."""
        if self._inputs is None:
            return None
        fresh, pos, speed, yaw, start = self._inputs[:5]
        slots = np.fromiter((v.slot for v in fresh), dtype=np.intp)
        out = np.full(len(fresh), np.nan)
        size = int(slots.max()) + 1 if len(slots) else 0
        prev = self._previous or (np.empty((0, 2)),) + (np.empty(0),) * 3
        grow = max(0, size - len(prev[3]))  # a vehicle joined (or the first tick): NaN rows
        prev = tuple(np.concatenate([x, np.full((grow,) + x.shape[1:], np.nan)])
                     for x in prev)
        p0, v0, a0, s0 = (x[slots] for x in prev)
        new = np.isfinite(s0) & (start > s0 + 1e-6) & (start - s0 <= MAX_WINDOW)
        if new.any():
            times, targets = self.commanded.history(slots[new], since=float(s0[new].min()))
            movers = [v for v, k in zip(fresh, new, strict=True) if k]
            q, _, _ = self._fly(movers, p0[new], v0[new], a0[new], s0[new], times, targets,
                                start[new], fl)
            out[new] = np.hypot(*(q - pos[new]).T)
            self.residuals.extend(out[new].tolist())
            self.response.observe(slots[new], [getattr(v, "autopilot", "") for v in movers],
                                  p0[new],
                                  velocity_of(v0[new], a0[new]), s0[new],
                                  velocity_of(speed[new], yaw[new]), start[new], times,
                                  targets, fl.v_max)
        # a start from the arrival (before the first TIMESYNC reply) is no base to measure
        timed = np.fromiter((v.timesync.phi is not None for v in fresh), dtype=bool,
                            count=len(fresh))
        for x, y in zip(prev, (pos, speed, yaw, np.where(timed, start, np.nan)), strict=True):
            x[slots] = y
        self._previous = prev
        return out

    # ------------------------------------------------------------------ overruns
    def _watch_slip(self, t_k: float, n: int, wall: float | None = None) -> None:
        """Report, while flying, a simulator that cannot keep its speedup (issue 17: an N
        the machine cannot hold is never silently slowed). On the wall clock the bridge's
        clock follows the simulator's (:class:`gcs.clock.Clock` ``follow``), so the
        mission slows with it: one warning each time the slip has grown by another 0.5
        vehicle s. In lockstep a slow machine slows the whole flight: one warning each
        time the pace since the first tick (mission s per wall s, over at least 10 wall
        s) has fallen another 10 % below the speedup."""
        if getattr(self.clock, "lockstep", False):
            wall = time.monotonic() if wall is None else wall
            now = self.clock.now()
            if self._pace is None:
                self._pace = (wall, now)
                return
            w0, c0 = self._pace
            if wall - w0 < 10.0:
                return
            pace = (now - c0) / (wall - w0) / self.clock.speedup
            if pace < 0.95 and pace < self._pace_reported - 0.1:
                self._pace_reported = pace
                self.fleet.event("slip", 0, f"lockstep at t = {t_k:.1f} s: the flight runs at "
                                 f"{pace * self.clock.speedup:.2f}x of {self.clock.speedup:g}x "
                                 f"(this machine cannot keep up with {n} vehicles; the "
                                 "flight slows, its outcome does not change)", "warning")
            return
        slip = float(getattr(self.clock, "slip", 0.0) or 0.0)
        if slip < self._slip_reported + 0.5:
            return
        self._slip_reported = slip
        self.fleet.event("slip", 0, f"simulator slipping at t = {t_k:.1f} s: its clock is "
                         f"{slip:.1f} s behind (it cannot keep speedup "
                         f"{self.clock.speedup:g} with {n} vehicles on this machine; the "
                         "mission slows with it)", "warning")

    def _hold_all(self, k: int, t_k: float, late: float) -> None:
        """A tick missed (more than ts late): the setpoints in force were planned from
        states two ticks old, so every vehicle being streamed is sent zero velocity (it
        brakes) until the next tick flies (issue 15, :data:`gcs.guard.HOLD`)."""
        vehicles = [v for v in self._stream_vehicles if v.slot in self.targets]
        with self.batch():
            now = self.clock.now()
            for v in vehicles:
                self.targets[v.slot] = np.zeros(2)
                self._send(v, self.targets[v.slot], now)
        if vehicles:
            self.commanded.record(self.clock.now(), [v.slot for v in vehicles],
                                  np.zeros((len(vehicles), 2)))
        if self.log is not None and k < len(self.log.late):
            self.log.late[k], self.log.level[k] = late, HOLD
        st = self.overrun_stats
        st.hold_ticks += 1
        st.late_max_s = max(st.late_max_s, late)
        self._report_level(t_k, HOLD, late, math.nan, 0)

    def _count_overrun(self, k: int, t_k: float, level: int, late: float, ages: np.ndarray,
                       held: np.ndarray, fresh: list[Vehicle]) -> None:
        """Count one tick's degradations (:class:`gcs.guard.OverrunStats`) and report a
        change of level as one event."""
        st = self.overrun_stats
        st.late_max_s = max(st.late_max_s, late)
        if ages.size:
            st.age_max_s = max(st.age_max_s, float(np.nanmax(ages)))
        if level == CAUTION:
            st.caution_ticks += 1
        elif level >= HOLD:
            st.hold_ticks += 1
        n_held = int(held.sum()) if level < HOLD else 0
        st.held_vehicles += n_held
        age = float(np.median(ages)) if ages.size else math.nan
        self._report_level(t_k, level, late, age, n_held,
                           [v.sysid for v, h in zip(fresh, held, strict=True) if h])

    def _report_level(self, t_k: float, level: int, late: float, age: float, n_held: int,
                      sysids: list[int] | None = None) -> None:
        """One event when the tick's degradation rises (from on time, or to a higher
        level), one when it is back on time (4 ticks in a row: a flapping level is one
        episode, not an event a tick)."""
        from .fleet import sysid_ranges
        eff = max(level, CAUTION if n_held else ON_TIME)
        self._on_time = self._on_time + 1 if eff == ON_TIME else 0
        if eff > self._level:
            if self._level == ON_TIME:
                self.overrun_stats.episodes += 1
                self._degraded_since = t_k
            what = {CAUTION: f"caution (planned for the late sends, the flock's speed "
                             f"x{self.cfg.caution_speed:g}, silent vehicles kept "
                             f"{self.cfg.caution_margin:g} m further clear)",
                    HOLD: "hold (zero velocity to every vehicle, the plan not flown)"}[eff]
            if level < HOLD and n_held:
                what += f"; vehicles {sysid_ranges(sysids or [])} held (samples older than " \
                        f"{self.cfg.age_hold:g} s)"
            ages = "" if not math.isfinite(age) else f", median sample {age * 1e3:.0f} ms old"
            self.fleet.event("overrun", 0, f"late at t = {t_k:.1f} s: sends {late * 1e3:.0f} "
                             f"ms past the tick{ages}: {what}", "warning")
            self._level = eff
        elif self._level > ON_TIME and self._on_time >= 4:  # 2 s on time: the episode ends
            since = self._degraded_since if self._degraded_since is not None else t_k
            self.fleet.event("overrun", 0, f"back on time at t = {t_k:.1f} s (degraded "
                             f"since t = {since:.1f} s)")
            self._level = ON_TIME

    async def run(self, participants: list[Vehicle], t0: float, steps: int) -> FlightLog:
        """Fly ``steps`` ticks with mission time 0 at clock time ``t0``."""
        sc, fl, ts = self.scenario, self.flock, self.scenario.ts
        log = FlightLog.empty([v.sysid for v in participants], steps, sc.obstacles, ts)
        log.meta = {"scenario": sc.name, "planner": getattr(self.planner, "name", "?"),
                    "ts": ts, "speedup": self.clock.speedup, "n": len(participants)}
        self.log = log
        self.t0, self.paused, self.running = t0, False, True
        col = {v.slot: j for j, v in enumerate(participants)}
        obstacle = -1
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        links = list({id(v.link): v.link for v in participants
                      if isinstance(getattr(v, "link", None), Link)}.values())
        bytes0 = (sum(lk.rx_bytes for lk in links), sum(lk.tx_bytes for lk in links))
        self.start_stream(participants)
        last = -1
        reported: set[int] = set()
        # a resumed flight (a restarted bridge, t0 in the past) starts at the tick now due,
        # not with mission t = 0's phase; the ticks before it were flown by the first bridge
        first = min(steps, max(0, int((self.clock.now() - t0) / ts))) if self.clock.now() \
            > t0 + ts else 0
        # the cyclic GC is held off from a tick's snapshot to its last setpoint (no await
        # in between): a collection there took 1-9 ms (gen 1) and 50-190 ms (gen 2) at
        # 49 vehicles, and runs after the sends instead
        collect = gc.isenabled()
        try:
            for k in range(first, steps + 1):
                if collect:  # a tick left by a `continue` before its sends
                    gc.enable()
                sc, fl = self.scenario, self.flock  # an operator may change them (gcs.bus)
                t_k = k * ts
                at = t0 + t_k
                # in lockstep the simulator waits for the tick: no lead, no spin (a busy
                # wait would never see the lockstep clock move)
                stepped = getattr(self.clock, "lockstep", False)
                # overrun levels on the wall clock only: in lockstep no tick is late (a
                # late first tick is an airborne start's t0 in the past, not a stall)
                # nor at the first tick flown, on the wall clock either: a resumed or
                # airborne start's first instant is already past by up to ts
                degrade = self.cfg.overrun and not stepped and k > first
                lead = self.lead if self.cfg.lead and not stepped else 0.0
                spin = 0.0 if stepped else min(self.cfg.spin, 0.04 * ts / self.clock.speedup)
                await self.clock.until(at - lead - self.clock.speedup * spin)
                while not stepped and self.clock.now() < at - lead:  # wake the core
                    pass  # (never in lockstep: the lockstep clock cannot move while we spin)
                if self.paused and not self.stop:  # an operator's hold: time stands still
                    t0 += await self._hold(participants, t_k)
                    at, self.t0 = t0 + t_k, t0
                    self._pace = None  # the held time is no slow machine (_watch_slip)
                    sc, fl = self.scenario, self.flock  # changed while held, maybe
                    if self.on_retime is not None:
                        self.on_retime(t0)
                    if self.stop:  # land_all or rtl during the hold
                        break
                if 0 < k < steps and self.clock.now() >= at + ts - lead:
                    log.missed_ticks += 1  # the next tick is due already: run that one
                    if degrade:  # the setpoints in force were planned 2 ts ago
                        self._hold_all(k, t_k, self.clock.now() - at)
                    continue
                if collect:
                    gc.disable()
                started = time.perf_counter()
                started_cpu = time.thread_time()
                last = k
                self.fleet.check_lost()
                fresh, stale = self.fleet.fresh(participants, self.cfg.stale_after)
                for v in stale:
                    self.targets.pop(v.slot, None)
                    why = "lost" if v.lost else "no fresh position"
                    log.stale_reports.append((t_k, v.sysid, why))
                    if v.slot not in reported:
                        reported.add(v.slot)
                        self.fleet.event("stale", v.sysid, f"vehicle {v.sysid} left out of the "
                                         f"plan at t = {t_k:.1f} s ({why})", "warning")
                for v in fresh:
                    if v.slot in reported:
                        reported.discard(v.slot)
                        self.fleet.event("fresh", v.sysid, f"vehicle {v.sysid} back in the plan "
                                         f"at t = {t_k:.1f} s")
                silent = [v for v in stale if not v.lost]
                if degrade and flock_stalled(len(silent), len(participants)):
                    # most of the flock silent at once is the bridge (or the clock it shares
                    # with them) late, not their links: brake all rather than fly old plans
                    for v in silent:
                        self.targets[v.slot] = np.zeros(2)
                    self._hold_all(k, t_k, self.clock.now() - at)
                    continue
                if not fresh:
                    continue
                cols = np.fromiter((col[v.slot] for v in fresh), dtype=np.intp)
                pos, vel, yaw_hdg = self.fleet.snapshot(
                    fresh, at if self.cfg.extrapolate else None)
                speed, course = speed_yaw_of(vel)
                yaw = np.where(speed > 0.5, course, yaw_hdg)
                log.included[k, cols] = True
                log.positions[k, cols], log.velocities[k, cols] = pos, vel
                log.speed[k, cols], log.yaw[k, cols] = speed, yaw
                data: dict = {"fresh": fresh, "stale": stale, "positions": pos,
                              "speed": speed, "yaw": yaw, "cols": cols}
                if k == steps:  # the final sample: desired yaw only, no plan
                    from planner.heading import desired_yaw
                    dcore, c_delta, obstacle = guidance(sc, min(t_k, sc.t_max), pos,
                                                        obstacle, fl)
                    log.delta[k, cols], log.dcore[k] = desired_yaw(pos, dcore, c_delta), dcore
                    log.obstacle[k] = obstacle
                    data.update(delta=log.delta[k, cols], final=True)
                    if self.on_tick is not None:
                        self.on_tick(k, t_k, data)
                    break
                planned = time.perf_counter()
                # issue 15: how late the tick is and how old its samples are, before the plan
                ages = sample_ages(at, self.fleet.sample_start(fresh), median_rtt(fresh))
                level = overrun_level(self.clock.now() - at, ages, self.cfg) \
                    if degrade else ON_TIME
                held = held_vehicles(ages, self.cfg) if degrade \
                    else np.zeros(len(fresh), dtype=bool)
                margin = self.cfg.caution_margin if level >= CAUTION or held.any() else 0.0
                # late: plan for when these setpoints will act (now and the usual send
                # latency), not for the instant already past
                acts = max(at, self.clock.now() + self.lead) if level >= CAUTION else at
                ppos, pvel, pspeed, pyaw = self._predicted(fresh, acts, fl) \
                    if self.cfg.predict else (pos, vel, speed, yaw)
                self.tick_vehicles = fresh
                data.update(plan_positions=ppos, plan_velocities=pvel, plan_yaw=pyaw)
                guarded = plan_guarded(sc, t_k, ppos, pvel, obstacle, self.planner, fl,
                                       self.rng, pspeed, pyaw, stats=self.guard_stats)
                tick = guarded.tick
                log.plan_latency[k] = time.perf_counter() - planned
                obstacle = tick.obstacle
                safe, changed = guard_setpoints(guarded.v_target, vel, fl.v_max)
                report_substitutions(self.fleet, fresh, guarded.source, t_k, self.guard_stats)
                # the held stay in the plan (its separation keeps the others clear of them)
                safe, cleared = keep_clear(safe, ppos, predicted_holds(self.fleet, stale, at),
                                           radius=5.0 + margin)
                self.guard_stats.cleared += int(cleared.sum())
                report_cleared(self.fleet, fresh, cleared, t_k, self.guard_stats)
                late = self.clock.now() - at
                if degrade:
                    level = max(level, overrun_level(late, ages, self.cfg))
                    safe, _ = guard_setpoints(degrade_setpoints(safe, level, held, self.cfg),
                                              None, fl.v_max)
                    self._count_overrun(k, t_k, level, late, ages, held, fresh)
                log.late[k], log.level[k] = late, level
                self.commanded.record(self.clock.now(), [v.slot for v in fresh], safe)
                with self.batch():
                    now = self.clock.now()
                    for j, v in enumerate(fresh):
                        sp = safe[j]
                        self.targets[v.slot] = sp
                        self._send(v, sp, now)
                latency = time.perf_counter() - started
                log.tick_cpu[k] = time.thread_time() - started_cpu
                if collect:
                    gc.enable()
                self._start_burst(fresh)
                log.latency[k] = latency
                now = self._nowcast(at, fl) if self.cfg.predict else None
                if now is not None:  # after the sends: off the tick's critical path
                    pos, vel, speed, yaw = now
                    log.positions[k, cols], log.velocities[k, cols] = pos, vel
                    log.speed[k, cols], log.yaw[k, cols] = speed, yaw
                    data.update(positions=pos, speed=speed, yaw=yaw)
                    residual = self._residual(fl)
                    log.residual[k, cols] = residual
                    data.update(residual=residual)
                self._watch_slip(t_k, len(fresh))
                if self.cfg.lead:  # the median of the last 20: one slow tick moves nothing
                    self._recent.append(latency * self.clock.speedup)
                    self.lead = min(self.cfg.max_lead, float(np.median(self._recent)))
                log.guarded += int(changed.sum())
                log.delta[k, cols], log.dcore[k] = tick.delta, tick.dcore
                log.obstacle[k] = obstacle
                log.v_target[k, cols] = safe
                log.obj1[k, cols], log.obj2[k, cols] = tick.obj1, tick.obj2
                if log.weights.shape[1]:
                    log.weights[k, cols[:, None], cols[None, :]] = tick.weights
                data.update(delta=tick.delta, v_target=safe, obj1=tick.obj1, obj2=tick.obj2,
                            efv=tick.efv, final=False)
                if self.on_tick is not None:
                    self.on_tick(k, t_k, data)
                if self.stop:
                    break
        finally:
            if collect:
                gc.enable()
            self.running = self.paused = False
            log.setpoints_sent = self.sent
            done = log.late[np.isfinite(log.late)]
            log.overrun = {**self.overrun_stats.as_dict(),
                           "late_ms_median": float(np.median(done) * 1e3) if done.size else None,
                           "late_ms_p99": float(np.percentile(done, 99) * 1e3)
                           if done.size else None}
            log.wall_time = time.perf_counter() - wall0
            log.cpu_time = time.process_time() - cpu0
            log.link_bytes = (sum(lk.rx_bytes for lk in links) - bytes0[0],
                              sum(lk.tx_bytes for lk in links) - bytes0[1])
            if last < steps:
                log = log.truncated(max(last, 0))
                self.log = log
        return log
