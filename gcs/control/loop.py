"""The control loop: every ts one fleet snapshot -> the planner -> velocity setpoints.

Each tick k (mission time t_k = k ts, on the vehicles' clock, :mod:`gcs.mavlink.clock`):

1. the fleet's fresh vehicles (not lost, position younger than ``stale_after``) are
   snapshotted, each position carried along its velocity to the same instant t_k (with
   ``predict``, once the setpoints are sent, the log gets each vehicle flown from its
   sample through the setpoints sent to t_k instead, :meth:`FlockController._nowcast`);
   stale ones are left out of the plan, get no setpoints, and are reported;
2. :func:`planner.runner.plan_tick` gives v* (the scenario supplies obstacles and the
   dcore schedule by mission time);
3. :func:`gcs.control.guard.guard_setpoints` makes every v* finite and no faster than v_max;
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
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planner.braking import brake_guard
from planner.braking import warm_up as warm_braking
from planner.config import FlockConfig
from planner.dynamics import speed_and_yaw
from planner.runner import guidance
from planner.scenario import Scenario
from planner.sparse import warm_up as warm_sparse

from ..mavlink.clock import Clock
from ..mavlink.fleet import Fleet, Vehicle
from ..mavlink.link import Link
from ..mavlink.timesync import median_rtt
from ..record.flightlog import FlightLog, TickRecord
from .config import ControlConfig
from .guard import (
    CAUTION,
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
from .holding import OperatorHold
from .nowcast import Prediction
from .pacing import Pacing
from .predict import Commanded, warm_up
from .response import ResponseModels
from .sending import SetpointSending
from .threads import single_blas_thread

__all__ = ["ControlConfig", "FlockController", "TickHook"]

TickHook = Callable[[int, float, TickRecord], None]
"""``hook(k, mission_t, record)`` after each tick (progress, recording, table, bus)."""


class FlockController(SetpointSending, Prediction, Pacing, OperatorHold):
    """Runs the flock phase (see the module docstring); sending, prediction, pacing and
    the operator's hold are its parts in :mod:`gcs.control.sending`, :mod:`gcs.control.nowcast`,
    :mod:`gcs.control.pacing` and :mod:`gcs.control.holding`."""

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
        self.tick_hooks: list[TickHook] = [] if on_tick is None else [on_tick]
        """Called in turn after each tick (subscribers append themselves)."""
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
        and returns those that refused (:meth:`gcs.flight.mission.Bridge.set_modes`). Without
        it a hold streams zero velocity."""
        self.guard_stats = GuardStats()
        """Planner faults substituted (:mod:`gcs.control.guard`)."""
        self.overrun_stats = OverrunStats()
        """The degradations of late ticks (:func:`gcs.control.guard.overrun_level`)."""
        self._level = ON_TIME
        """The highest level of the degradation episode under way (events)."""
        self._on_time = 0
        """Ticks on time in a row (4 end an episode)."""
        self._degraded_since: float | None = None
        self.commanded = Commanded()
        """The setpoints of the recent ticks (:mod:`gcs.control.predict`)."""
        self.response = ResponseModels()
        """Each vehicle's response model, identified online (:mod:`gcs.control.response`)."""
        if cfg.predict:
            warm_up(self.flock)  # compile the predictor now, not at the first tick
        single_blas_thread()  # the network's products: one thread, not two waiting
        warm_sparse(self.flock)  # the plan's compiled kernels, before the first tick
        if cfg.braking is not None:
            warm_braking()
        self.guidance: tuple[float, float] | None = None
        """An operator's (heading rad, speed m/s) in force (gcs.bus set_velocity), or None."""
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
        """Around each round of sends: the links' batching
        (:meth:`gcs.mavlink.link.LinkManager.batch`, set by the bridge), so the setpoints to one
        address leave a few to a datagram."""
        self._burst: asyncio.Task | None = None
        self._stream_vehicles: list[Vehicle] = []
        self._stream_slots: set[int] = set()
        self._recent: deque[float] = deque(maxlen=20)
        self._slip_reported = 0.0
        self._pace: tuple[float, float] | None = None
        """(wall s, clock s) at the first tick watched in lockstep (:meth:`_watch_slip`)."""
        self._pace_reported = 1.0

    async def run(self, participants: list[Vehicle], t0: float, steps: int) -> FlightLog:
        """Fly ``steps`` ticks with mission time 0 at clock time ``t0``."""
        r = self._start_run(participants, t0, steps)
        # the cyclic GC is held off from a tick's snapshot to its last setpoint (no await
        # in between): a gen-1 or gen-2 collection there lengthened the tick by 1-190 ms
        # (49 vehicles, measured with gc.callbacks), and runs after the sends instead
        collect = gc.isenabled()
        try:
            for k in range(r.first, steps + 1):
                if collect:  # a tick left before its sends
                    gc.enable()
                at = await self._wait_tick(r, k)
                if at is None:
                    if self.stop:
                        break
                    continue
                if collect:
                    gc.disable()
                if not self._tick(r, k, at, collect) or self.stop:
                    break
        finally:
            if collect:
                gc.enable()
            self._end_run(r)
        return self.log

    def _start_run(self, participants: list[Vehicle], t0: float, steps: int) -> _Run:
        sc = self.scenario
        log = FlightLog.empty([v.sysid for v in participants], steps, sc.obstacles, sc.ts)
        log.meta = {"scenario": sc.name, "planner": self.planner.name, "ts": sc.ts,
                    "speedup": self.clock.speedup, "n": len(participants)}
        self.log = log
        self.t0, self.paused, self.running = t0, False, True
        links = list({id(v.link): v.link for v in participants
                      if isinstance(v.link, Link)}.values())
        # a resumed flight (a restarted bridge, t0 in the past) starts at the tick now due,
        # not with mission t = 0's phase; the ticks before it were flown by the first bridge
        now = self.clock.now()
        first = min(steps, max(0, int((now - t0) / sc.ts))) if now > t0 + sc.ts else 0
        r = _Run(participants, t0, steps, first, log,
                 {v.slot: j for j, v in enumerate(participants)}, links,
                 (sum(lk.rx_bytes for lk in links), sum(lk.tx_bytes for lk in links)),
                 time.perf_counter(), time.process_time())
        self.start_stream(participants)
        return r

    def _end_run(self, r: _Run) -> None:
        log = r.log
        self.running = self.paused = False
        log.setpoints_sent = self.sent
        done = log.late[np.isfinite(log.late)]
        log.overrun = {**self.overrun_stats.as_dict(),
                       "late_ms_median": float(np.median(done) * 1e3) if done.size else None,
                       "late_ms_p99": float(np.percentile(done, 99) * 1e3)
                       if done.size else None}
        log.wall_time = time.perf_counter() - r.wall0
        log.cpu_time = time.process_time() - r.cpu0
        log.link_bytes = (sum(lk.rx_bytes for lk in r.links) - r.bytes0[0],
                          sum(lk.tx_bytes for lk in r.links) - r.bytes0[1])
        self.log = log.truncated(max(r.last, 0)) if r.last < r.steps else log

    async def _wait_tick(self, r: _Run, k: int) -> float | None:
        """Wait for tick ``k``'s instant (less the lead, after a short spin), through an
        operator's hold; returns the instant (clock s), or None for a tick not to fly
        (missed: the next is due already; or the flight stopped during a hold)."""
        ts = self.scenario.ts
        t_k = k * ts
        at = r.t0 + t_k
        # in lockstep the simulator waits for the tick: no lead, no spin (a busy
        # wait would never see the lockstep clock move)
        stepped = self.clock.lockstep
        # overrun levels on the wall clock only: in lockstep no tick is late (a
        # late first tick is an airborne start's t0 in the past, not a stall)
        # nor at the first tick flown, on the wall clock either: a resumed or
        # airborne start's first instant is already past by up to ts
        r.degrade = self.cfg.overrun and not stepped and k > r.first
        lead = self.lead if self.cfg.lead and not stepped else 0.0
        spin = 0.0 if stepped else min(self.cfg.spin, 0.04 * ts / self.clock.speedup)
        await self.clock.until(at - lead - self.clock.speedup * spin)
        while not stepped and self.clock.now() < at - lead:  # wake the core
            pass  # (never in lockstep: the lockstep clock cannot move while we spin)
        if self.paused and not self.stop:  # an operator's hold: time stands still
            r.t0 += await self._hold(r.participants, t_k)
            at, self.t0 = r.t0 + t_k, r.t0
            self._pace = None  # the held time is no slow machine (_watch_slip)
            if self.on_retime is not None:
                self.on_retime(r.t0)
            if self.stop:  # land_all or rtl during the hold
                return None
        if 0 < k < r.steps and self.clock.now() >= at + ts - lead:
            r.log.missed_ticks += 1  # the next tick is due already: run that one
            if r.degrade:  # the setpoints in force were planned 2 ts ago
                self._hold_all(k, t_k, self.clock.now() - at)
            return None
        return at

    def _tick(self, r: _Run, k: int, at: float, collect: bool) -> bool:
        """Fly tick ``k`` (instant ``at``): snapshot, plan, guard, send, log. False after
        the final sample (the flight is over)."""
        started = time.perf_counter()
        started_cpu = time.thread_time()
        r.last = k
        t_k = k * self.scenario.ts
        snap = self._snapshot(r, k, t_k, at)
        if snap is None:
            return True
        fresh, stale, cols, vel, data = snap
        if k == r.steps:  # the final sample: desired yaw only, no plan
            self._final_sample(r, k, t_k, cols, data)
            return False
        safe, changed, tick = self._plan(r, k, t_k, at, fresh, stale, vel, data)
        self.commanded.record(self.clock.now(), [v.slot for v in fresh], safe)
        with self.batch():
            now = self.clock.now()
            for j, v in enumerate(fresh):
                sp = safe[j]
                self.targets[v.slot] = sp
                self._send(v, sp, now)
        latency = time.perf_counter() - started
        r.log.tick_cpu[k] = time.thread_time() - started_cpu
        if collect:
            gc.enable()
        self._start_burst(fresh)
        r.log.latency[k] = latency
        self._after_sends(r, k, t_k, at, fresh, cols, data)
        if self.cfg.lead:  # the median of the last 20: one slow tick moves nothing
            self._recent.append(latency * self.clock.speedup)
            self.lead = min(self.cfg.max_lead, float(np.median(self._recent)))
        log = r.log
        log.guarded += int(changed.sum())
        log.delta[k, cols], log.dcore[k] = tick.delta, tick.dcore
        log.obstacle[k] = r.obstacle
        log.v_target[k, cols] = safe
        log.obj1[k, cols], log.obj2[k, cols] = tick.obj1, tick.obj2
        if log.weights.shape[1]:
            log.weights[k, cols[:, None], cols[None, :]] = tick.weights
        data.delta, data.v_target, data.efv = tick.delta, safe, tick.efv
        data.obj1, data.obj2 = tick.obj1, tick.obj2
        self._publish(k, t_k, data)
        return True

    def _publish(self, k: int, t_k: float, record: TickRecord) -> None:
        for hook in self.tick_hooks:
            hook(k, t_k, record)

    def _snapshot(self, r: _Run, k: int, t_k: float, at: float) -> tuple | None:
        """The tick's fresh vehicles and their states at ``at`` (logged): (fresh, stale,
        cols (K,), velocities (K, 2), the tick's record); stale ones reported. None for a
        tick without a plan (nobody fresh, or most of the flock silent: all held)."""
        log = r.log
        self.fleet.check_lost()
        fresh, stale = self.fleet.fresh(r.participants, self.cfg.stale_after)
        for v in stale:
            self.targets.pop(v.slot, None)
            why = "lost" if v.lost else "no fresh position"
            log.stale_reports.append((t_k, v.sysid, why))
            if v.slot not in r.reported:
                r.reported.add(v.slot)
                self.fleet.event("stale", v.sysid, f"vehicle {v.sysid} left out of the "
                                 f"plan at t = {t_k:.1f} s ({why})", "warning")
        for v in fresh:
            if v.slot in r.reported:
                r.reported.discard(v.slot)
                self.fleet.event("fresh", v.sysid, f"vehicle {v.sysid} back in the plan "
                                 f"at t = {t_k:.1f} s")
        silent = [v for v in stale if not v.lost]
        if r.degrade and flock_stalled(len(silent), len(r.participants)):
            # most of the flock silent at once is the bridge (or the clock it shares
            # with them) late, not their links: brake all rather than fly old plans
            for v in silent:
                self.targets[v.slot] = np.zeros(2)
            self._hold_all(k, t_k, self.clock.now() - at)
            return None
        if not fresh:
            return None
        cols = np.fromiter((r.col[v.slot] for v in fresh), dtype=np.intp)
        pos, vel, yaw_hdg = self.fleet.snapshot(fresh, at if self.cfg.extrapolate else None)
        speed, yaw = speed_and_yaw(vel, yaw_hdg)
        log.included[k, cols] = True
        log.positions[k, cols], log.velocities[k, cols] = pos, vel
        log.speed[k, cols], log.yaw[k, cols] = speed, yaw
        data = TickRecord(cols, pos, speed, yaw, fresh=fresh, stale=stale)
        return fresh, stale, cols, vel, data

    def _final_sample(self, r: _Run, k: int, t_k: float, cols: np.ndarray,
                      data: TickRecord) -> None:
        """The last sample: the desired yaw logged, no plan."""
        from planner.heading import desired_yaw
        sc, log = self.scenario, r.log
        pos = data.positions
        dcore, c_delta, r.obstacle = guidance(sc, min(t_k, sc.t_max), pos, r.obstacle,
                                              self.flock)
        log.delta[k, cols], log.dcore[k] = desired_yaw(pos, dcore, c_delta), dcore
        log.obstacle[k] = r.obstacle
        data.delta, data.final = log.delta[k, cols], True
        self._publish(k, t_k, data)

    def _plan(self, r: _Run, k: int, t_k: float, at: float, fresh: list[Vehicle],
              stale: list[Vehicle], vel: np.ndarray, data: TickRecord) -> tuple:
        """The tick's setpoints (K, 2) m/s, safe to send, with the rows the guard changed
        (K,) and the planner's tick: planned from the states predicted to when they act,
        guarded (:mod:`gcs.control.guard`) and degraded by how late the tick is."""
        sc, fl, log = self.scenario, self.flock, r.log
        planned = time.perf_counter()
        # how late the tick is and how old its samples are, before the plan
        ages = sample_ages(at, self.fleet.sample_start(fresh), median_rtt(fresh))
        level = overrun_level(self.clock.now() - at, ages, self.cfg) if r.degrade \
            else ON_TIME
        held = held_vehicles(ages, self.cfg) if r.degrade \
            else np.zeros(len(fresh), dtype=bool)
        margin = self.cfg.caution_margin if level >= CAUTION or held.any() else 0.0
        # late: plan for when these setpoints will act (now and the usual send
        # latency), not for the instant already past
        acts = max(at, self.clock.now() + self.lead) if level >= CAUTION else at
        ppos, pvel, pspeed, pyaw = self._predicted(fresh, acts, fl) if self.cfg.predict \
            else (data.positions, vel, data.speed, data.yaw)
        self.tick_vehicles = fresh
        data.plan_positions, data.plan_velocities, data.plan_yaw = ppos, pvel, pyaw
        guarded = plan_guarded(sc, t_k, ppos, pvel, r.obstacle, self.planner, fl,
                               self.rng, pspeed, pyaw, stats=self.guard_stats)
        tick = guarded.tick
        log.plan_latency[k] = time.perf_counter() - planned
        r.obstacle = tick.obstacle
        safe, changed = guard_setpoints(guarded.v_target, vel, fl.v_max)
        report_substitutions(self.fleet, fresh, guarded.source, t_k, self.guard_stats)
        braking = self.cfg.braking
        shaped = self.response.shaped([v.slot for v in fresh])
        if braking is not None and shaped.any():  # from the state when they act: no lead
            p_act = ppos - np.where(shaped[:, None], pvel * self.cfg.shaped_lead, 0.0) \
                if self.cfg.predict else ppos
            safe, braked = brake_guard(p_act, pvel, safe,
                                       replace(braking, v_max=fl.v_max, tick=fl.ts))
            self.guard_stats.braked += int(braked.sum())
        # the held stay in the plan (its separation keeps the others clear of them)
        safe, cleared = keep_clear(safe, ppos, predicted_holds(self.fleet, stale, at),
                                   radius=5.0 + margin)
        self.guard_stats.cleared += int(cleared.sum())
        report_cleared(self.fleet, fresh, cleared, t_k, self.guard_stats)
        late = self.clock.now() - at
        if r.degrade:
            level = max(level, overrun_level(late, ages, self.cfg))
            safe, _ = guard_setpoints(degrade_setpoints(safe, level, held, self.cfg),
                                      None, fl.v_max)
            self._count_overrun(k, t_k, level, late, ages, held, fresh)
        log.late[k], log.level[k] = late, level
        return safe, changed, tick

    def _after_sends(self, r: _Run, k: int, t_k: float, at: float, fresh: list[Vehicle],
                     cols: np.ndarray, data: TickRecord) -> None:
        """Off the tick's critical path: the log's states nowcast to the tick's instant,
        the prediction's residual, and whether the flight keeps pace."""
        now = self._nowcast(at, self.flock) if self.cfg.predict else None
        if now is not None:
            log = r.log
            pos, vel, speed, yaw = now
            log.positions[k, cols], log.velocities[k, cols] = pos, vel
            log.speed[k, cols], log.yaw[k, cols] = speed, yaw
            data.positions, data.speed, data.yaw = pos, speed, yaw
            residual = self._residual(self.flock)
            log.residual[k, cols] = residual
            data.residual = residual
        self._watch_slip(t_k, len(fresh))


@dataclass
class _Run:
    """The flock phase's state from tick to tick (:meth:`FlockController.run`)."""

    participants: list[Vehicle]
    t0: float
    """Clock time of mission time 0 (moved on by each hold's length)."""
    steps: int
    first: int
    """The first tick flown (a resumed flight's is past 0)."""
    log: FlightLog
    col: dict[int, int]
    """slot -> the vehicle's column in the log."""
    links: list[Link]
    bytes0: tuple[int, int]
    wall0: float
    cpu0: float
    obstacle: int = -1
    """The current obstacle's index (-1: none yet)."""
    last: int = -1
    """The last tick flown."""
    degrade: bool = False
    """The tick being flown may degrade (on the wall clock, past the first tick)."""
    reported: set[int] = field(default_factory=set)
    """Slots reported left out of the plan (until back)."""
