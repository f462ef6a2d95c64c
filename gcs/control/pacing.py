"""Whether the bridge keeps pace, told while flying: a simulator that
slips below its speedup (or a lockstep flight that runs slower than asked), a tick so
late that the setpoints in force are held at zero, and each tick's overrun level
counted and reported as one event per episode.

:class:`Pacing` is a part of :class:`gcs.control.loop.FlockController` (a mixin): it reads
the controller's ``clock``, ``fleet``, ``cfg``, ``log``, ``targets`` and
``overrun_stats`` and sends through its :class:`gcs.control.sending.SetpointSending`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..mavlink.fleet import Vehicle
from .guard import CAUTION, HOLD, ON_TIME

__all__ = ["Pacing"]


class Pacing:
    """Slip and overrun reporting (see the module docstring)."""

    def _watch_slip(self, t_k: float, n: int, wall: float | None = None) -> None:
        """Report, while flying, a simulator that cannot keep its speedup (an N
        the machine cannot hold is never silently slowed). On the wall clock the bridge's
        clock follows the simulator's (:class:`gcs.mavlink.clock.Clock` ``follow``), so the
        mission slows with it: one warning each time the slip has grown by another 0.5
        vehicle s. In lockstep a slow machine slows the whole flight: one warning each
        time the pace since the first tick (mission s per wall s, over at least 10 wall
        s) has fallen another 10 % below the speedup."""
        if self.clock.lockstep:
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
        slip = float(self.clock.slip)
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
        brakes) until the next tick flies (:data:`gcs.control.guard.HOLD`)."""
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
        """Count one tick's degradations (:class:`gcs.control.guard.OverrunStats`) and report a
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
        from ..mavlink.fleet import sysid_ranges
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
