"""Flight logic of the simulated autopilot: mode switches and the motions they start,
arming, and the timers (start-up, takeoff and landing progress, RTL, setpoint timeout,
GCS failsafe, auto-disarm).

A mixin of :class:`sim.vehicle.Vehicle` (the mode tables are :mod:`sim.modes`): it writes
the vehicle's row of the :class:`sim.physics.Fleet` (``motion``, altitude and position
targets, speed limits) and the vehicle's ``mode``, ``armed``, ``flying``, ``target`` /
``target_mask``, ``rtl_phase`` and ``gcs_failsafe``; :meth:`FlightLogic.update` runs the
timers at the simulated time ``clock()`` s.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .airframe import limits_si
from .modes import Mode
from .physics import GROUND, HOLD, LAND, POS, TAKEOFF
from .typemask import IGNORE_POS, IGNORE_VEL, POSITION_MASK, VELOCITY_ALTITUDE_MASK

__all__ = ["FlightLogic"]

M = mavlink2


class FlightLogic:
    """Modes, arming and timers of :class:`sim.vehicle.Vehicle` (a mixin)."""

    # ------------------------------------------------------------------ motion helpers
    def _hold(self) -> None:
        f, i = self.fleet, self.i
        if not self.flying:
            f.motion[i] = GROUND
            return
        f.motion[i] = HOLD
        f.alt_cmd[i] = max(f.alt[i], 0.5)
        f.vz_mode[i] = False
        self._target_hold()

    def _target_hold(self) -> None:
        x, y, z = self.local_ned()
        self.target[:] = (x, y, z, 0.0, 0.0, 0.0)
        self.target_mask = POSITION_MASK

    def _set_speeds(self) -> None:
        f, i = self.fleet, self.i
        f.climb[i] = self.params.si("climb_speed")
        f.descent[i] = self.params.si("descent_speed")
        f.vel_lim[i], f.acc_lim[i], f.jerk_lim[i] = limits_si(self.params)

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: Mode) -> str | None:
        """Switch to ``mode``; returns None when done, else the reason it was refused."""
        kind = mode.kind
        if kind == "auto":
            return "no mission"
        if not self.ekf_ready and kind in ("guided", "hold", "rtl", "takeoff"):
            return "need position estimate"
        if kind == "guided" and self.profile.name == "px4" and not self._setpoint_stream():
            return "no offboard setpoint stream"
        if kind == "takeoff" and not self.armed:
            return "not armed"
        previous = self.mode
        self.mode = mode
        self.rtl_phase = ""
        self._set_speeds()
        if mode.name != previous.name:
            self.statustext(f"Mode {mode.name}")
        if kind == "guided":
            if self.profile.name == "px4" and self.last_setpoint is not None:
                self._apply_target()
            else:
                self._hold()
        elif kind in ("hold", "manual"):
            self._hold()
        elif kind == "land":
            self._start_land()
        elif kind == "rtl":
            self._start_rtl()
        elif kind == "takeoff":
            self._start_takeoff(self.takeoff_alt or self.params.si("takeoff_alt"))
        return None

    def _setpoint_stream(self) -> bool:
        """PX4's offboard signal: the last setpoint is younger than COM_OF_LOSS_T (one
        setpoint then the switch, as MAVSDK's offboard.start() does, is enough)."""
        return self.last_setpoint is not None and \
            self.now - self.last_setpoint <= self.params.si("setpoint_timeout")

    def _start_land(self) -> None:
        f, i = self.fleet, self.i
        if not self.flying:
            f.motion[i] = GROUND
            return
        f.motion[i] = LAND
        f.vz_mode[i] = True
        f.vz_cmd[i] = -self.params.si("descent_speed")
        self._target_hold()

    def _start_rtl(self) -> None:
        f, i = self.fleet, self.i
        if not self.flying:
            f.motion[i] = GROUND
            return
        self.rtl_phase = "climb"
        f.motion[i] = HOLD
        f.vz_mode[i] = False
        f.alt_cmd[i] = max(f.alt[i], self.params.si("rtl_alt"))
        self._target_hold()

    def _start_takeoff(self, alt: float) -> None:
        f, i = self.fleet, self.i
        self.flying = True
        self.takeoff_alt = alt
        f.motion[i] = TAKEOFF
        f.vz_mode[i] = False
        f.alt_cmd[i] = alt
        self._set_speeds()
        x, y, _ = self.local_ned()
        self.target[:] = (x, y, -alt, 0.0, 0.0, 0.0)
        self.target_mask = POSITION_MASK

    def start_airborne(self, alt: float, velocity: np.ndarray) -> None:
        """Start in the air at home, ``alt`` m up, armed, in the guided mode, flying the
        horizontal ``velocity`` (2,) m/s at constant altitude as if that setpoint had just
        arrived (it expires like any other: GUID_TIMEOUT / COM_OF_LOSS_T)."""
        f, i = self.fleet, self.i
        f.place(i, f.home[i], alt, velocity)
        self.armed = True
        self.flying = True
        self.mode = self.profile.mode(self.profile.guided_mode)
        self._set_speeds()
        target = np.array([0.0, 0.0, -alt, velocity[0], velocity[1], 0.0])
        self._record_setpoint(target, VELOCITY_ALTITUDE_MASK)
        self._apply_target()

    # ------------------------------------------------------------------ arming
    def arm(self, arm: bool, force: bool = False) -> str | None:
        """Arm or disarm; None when done, else the refusal text (PreArm style)."""
        ardu = self.profile.name == "ardupilot"
        if arm:
            if self.armed:
                return None
            checks = self.params.si("arming_check") != 0 if ardu else True
            if not self.ekf_ready and checks and not force:
                if ardu:
                    return "PreArm: Need Position Estimate"
                self.statustext("Preflight Fail: no position estimate",
                                M.MAV_SEVERITY_CRITICAL)
                return "Arming denied: Resolve system health failures first"  # 51: 2 chunks
            if not self.mode.armable:
                return "Arm: Mode not armable" if ardu else \
                    "Arming denied: not possible in this mode"
            self.armed = True
            self.armed_at = self.now
            self.statustext("Arming motors" if ardu else "Armed by external command")
            return None
        if not self.armed:
            return None
        if self.flying and not force:
            return "Disarm: vehicle is flying" if ardu else "Disarming denied: not landed"
        self._disarm("Disarming motors" if ardu else "Disarmed by external command")
        return None

    def _disarm(self, text: str) -> None:
        f, i = self.fleet, self.i
        if self.flying and f.alt[i] > 0.3:
            self.statustext("Disarmed in flight: vehicle fell", M.MAV_SEVERITY_CRITICAL)
        self.armed = False
        self.flying = False
        f.motion[i] = GROUND
        f.alt[i] = 0.0
        f.vz[i] = 0.0
        f.speed[i] = 0.0
        self.statustext(text)

    # ------------------------------------------------------------------ timers
    def update(self) -> None:
        """Advance the timers to ``clock()``; called a few times per simulated second."""
        now = self.now
        f, i = self.fleet, self.i
        if not self.ekf_ready and now >= self.ekf_delay:
            self._on_ekf_ready(announce=True)
        motion = int(f.motion[i])
        kind = self.mode.kind
        if motion == TAKEOFF and f.alt[i] >= self.takeoff_alt - 0.1:
            if self.profile.takeoff_mode and kind == "takeoff":
                self.set_mode(self.profile.mode(self.profile.hold_mode))
            else:
                self._hold()
            f.alt_cmd[i] = self.takeoff_alt
        elif motion == LAND:
            if f.alt[i] > 10.0:
                f.vz_cmd[i] = -self.params.si("descent_speed")
            else:
                f.vz_cmd[i] = -self.params.si("land_speed")
            if f.alt[i] <= 0.0:
                self.flying = False
                f.motion[i] = GROUND
                if self.armed:
                    self._disarm("Landed: disarming")
        if self.rtl_phase:
            self._update_rtl()
        # setpoint timeout
        if kind == "guided" and self.last_setpoint is not None and not self.setpoint_expired:
            timeout = self.params.si("setpoint_timeout")
            velocity_like = (self.target_mask & IGNORE_VEL) != IGNORE_VEL or \
                (self.target_mask & IGNORE_POS) == IGNORE_POS
            px4 = self.profile.name == "px4"
            if now - self.last_setpoint > timeout and (px4 or velocity_like):
                self.setpoint_expired = True
                self.counters["setpoint_timeouts"] += 1
                if px4:
                    self.statustext("Failsafe: offboard lost, holding", M.MAV_SEVERITY_WARNING)
                    self.set_mode(self.profile.mode(self.profile.hold_mode))
                elif self.flying:
                    self.statustext("Guided: setpoint timeout, holding", M.MAV_SEVERITY_INFO)
                    self._hold()
        self._update_gcs_failsafe(now)
        # auto-disarm on the ground
        delay = self.params.si("disarm_delay")
        if self.armed and not self.flying and delay > 0 and now - self.armed_at > delay:
            self._disarm("Auto disarm: not flying" if self.profile.name == "ardupilot"
                         else "Disarmed: takeoff timeout")

    def _on_ekf_ready(self, announce: bool) -> None:
        self.ekf_ready = True
        if announce:
            self.statustext("EKF3 IMU0 is using GPS" if self.profile.name == "ardupilot"
                            else "Home position set")
            home = self.encode(M.MAVLINK_MSG_ID_HOME_POSITION, self) if self.encode else None
            if home is not None:
                self.emit(home)

    def _update_rtl(self) -> None:
        f, i = self.fleet, self.i
        if self.rtl_phase == "climb" and f.alt[i] >= f.alt_cmd[i] - 0.5:
            self.rtl_phase = "return"
            f.motion[i] = POS
            f.pos_cmd[i] = f.home[i]
            f.speed_cmd[i] = self.params.si("wp_speed")
            self.target[:2] = 0.0
        elif self.rtl_phase == "return":
            d = float(np.hypot(*(f.pos[i] - f.home[i])))
            if d < 1.0 and f.speed[i] < 0.5:
                self.rtl_phase = ""
                self._start_land()

    def _update_gcs_failsafe(self, now: float) -> None:
        enable = int(self.params.si("gcs_fs_enable"))
        if not enable or self.last_gcs_heartbeat is None:
            return
        lost = now - self.last_gcs_heartbeat > self.params.si("gcs_fs_timeout")
        if lost and not self.gcs_failsafe and self.armed and self.flying:
            self.gcs_failsafe = True
            self.statustext("GCS Failsafe", M.MAV_SEVERITY_CRITICAL)
            p = self.profile
            if p.name == "ardupilot":
                action = p.land_mode if enable in (5, 7) else p.rtl_mode
            else:
                action = {1: p.hold_mode, 2: p.rtl_mode}.get(enable, p.land_mode)
            self.set_mode(p.mode(action))
        elif not lost and self.gcs_failsafe:
            self.gcs_failsafe = False
            self.statustext("GCS Failsafe Cleared")
