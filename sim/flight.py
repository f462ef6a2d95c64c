"""Flight logic of the simulated autopilot: mode switches and the motions they start,
arming, and the timers (start-up, takeoff and landing progress, RTL, setpoint timeout,
GCS failsafe, auto-disarm).

A mixin of :class:`sim.vehicle.Vehicle` (the mode tables are :mod:`sim.modes`): it writes
the vehicle's row of the :class:`sim.physics.Fleet` (``motion``, altitude and position
targets, speed limits) and the vehicle's ``mode``, ``armed``, ``flying``, ``target`` /
``target_mask``, ``rtl_phase`` and ``gcs_failsafe``; :meth:`FlightLogic.update` runs the
timers at the simulated time ``clock()`` s.

``flying`` is "not landed". A takeoff sets it at once, but the vehicle stays on the ground
through the spool-up (``liftoff_at`` set, ``land_complete`` still true) as both autopilots
do: ArduCopter's ``ap.land_complete`` stays true until ``_AutoTakeoff::run()`` (takeoff.cpp)
sees the throttle ramp lift it (MOT_SPOOL_TIME 0.5 s, then the TKOFF_SLEW_TIME ramp to the
hover throttle: :data:`ARDUCOPTER_LIFTOFF_S`); PX4's land detector reports landed until
the motors, spooled up COM_SPOOLUP_TIME after arming (:data:`PX4_SPOOLUP_S`), give thrust.
A command resent in that window meets a vehicle still on the ground.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .airframe import limits_si
from .modes import Mode
from .physics import GROUND, HOLD, LAND, POS, TAKEOFF
from .typemask import IGNORE_POS, IGNORE_VEL, POSITION_MASK, VELOCITY_ALTITUDE_MASK

__all__ = ["FlightLogic", "ARDUCOPTER_LIFTOFF_S", "PX4_SPOOLUP_S"]

M = mavlink2
ARDUCOPTER_LIFTOFF_S = 1.0
"""ArduCopter GUIDED takeoff: seconds from the accepted NAV_TAKEOFF to lift-off
(land_complete cleared): MOT_SPOOL_TIME 0.5 s plus the throttle ramp to the hover throttle
(TKOFF_SLEW_TIME 2 s to full throttle; a hover throttle near 0.25 takes 0.5 s)."""
PX4_SPOOLUP_S = 1.0
"""PX4 COM_SPOOLUP_TIME, s after arming before a takeoff leaves the ground."""


class FlightLogic:
    """Modes, arming and timers of :class:`sim.vehicle.Vehicle` (a mixin)."""

    # ------------------------------------------------------------------ motion helpers
    @property
    def land_complete(self) -> bool:
        """On the ground: not flying, or a takeoff still spooling up (ArduCopter's
        ``ap.land_complete``, PX4's land detector ``landed``)."""
        return not self.flying or self.liftoff_at is not None

    def _ground(self) -> None:
        """Stay (or stop) on the ground: a takeoff still spooling up is abandoned."""
        self.flying = False
        self.liftoff_at = None
        self.fleet.motion[self.i] = GROUND

    def _hold(self) -> None:
        f, i = self.fleet, self.i
        if self.land_complete:
            self._ground()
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
        """Switch to ``mode``; returns None when done, else the reason it was refused.

        The mode the vehicle is already in is accepted and changes nothing (ArduCopter
        ``Copter::set_mode()`` returns early, mode.cpp; PX4's nav_state does not change): a
        resent mode change does not restart a takeoff, drop a target or reset a hold point.
        PX4 accepts any mode while disarmed (``UserModeIntention::change()``): OFFBOARD
        without a setpoint stream, AUTO.TAKEOFF (which waits for the arming)."""
        kind = mode.kind
        if mode.name == self.mode.name:
            return None
        px4 = self.profile.name == "px4"
        if kind == "auto":
            return "no mission"
        if not self.ekf_ready and kind in ("guided", "hold", "rtl", "takeoff") and \
                not (px4 and not self.armed and kind in ("guided", "takeoff")):
            return "need position estimate"
        if kind == "guided" and px4 and self.armed and not self._setpoint_stream():
            return "no offboard setpoint stream"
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
        elif kind == "takeoff" and self.armed:
            self._start_takeoff(self.takeoff_alt or self.params.si("takeoff_alt"))
        return None

    def _setpoint_stream(self) -> bool:
        """PX4's offboard signal: the last setpoint is younger than COM_OF_LOSS_T (one
        setpoint then the switch, as MAVSDK's offboard.start() does, is enough)."""
        return self.last_setpoint is not None and \
            self.now - self.last_setpoint <= self.params.si("setpoint_timeout")

    def _start_land(self) -> None:
        f, i = self.fleet, self.i
        if self.land_complete:
            self._ground()
            return
        f.motion[i] = LAND
        f.vz_mode[i] = True
        f.vz_cmd[i] = -self.params.si("descent_speed")
        self._target_hold()

    def _start_rtl(self) -> None:
        f, i = self.fleet, self.i
        if self.land_complete:
            self._ground()
            return
        self.rtl_phase = "climb"
        f.motion[i] = HOLD
        f.vz_mode[i] = False
        f.alt_cmd[i] = max(f.alt[i], self.params.si("rtl_alt"))
        self._target_hold()

    def _start_takeoff(self, alt: float) -> None:
        """Climb to ``alt`` m above home; from the ground after the spool-up (a resend
        during the spool-up re-sets the target and keeps the lift-off time)."""
        f, i = self.fleet, self.i
        if self.land_complete:
            if self.liftoff_at is None:
                if self.profile.name == "ardupilot":
                    self.liftoff_at = self.now + ARDUCOPTER_LIFTOFF_S
                else:
                    self.liftoff_at = max(self.now, self.armed_at + PX4_SPOOLUP_S)
            f.motion[i] = GROUND
        else:
            f.motion[i] = TAKEOFF
        self.flying = True
        self.takeoff_alt = alt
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
        """Arm or disarm; None when done, else the refusal text ("" for a refusal the
        autopilot sends no text with). Arming when armed and disarming when disarmed are
        accepted; disarming is refused while not ``land_complete`` (ArduCopter
        ``AP_Arming_Copter::disarm()``, no text; PX4 ``Commander::disarm()``)."""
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
            if not ardu and self.mode.kind == "takeoff":  # PX4 Takeoff waited for the arming
                self._start_takeoff(self.takeoff_alt or self.params.si("takeoff_alt"))
            return None
        if not self.armed:
            return None
        if not self.land_complete and not force:
            return "" if ardu else "Disarming denied: not landed\t"
        self._disarm("Disarming motors" if ardu else "Disarmed by external command")
        return None

    def _disarm(self, text: str) -> None:
        f, i = self.fleet, self.i
        if self.flying and f.alt[i] > 0.3:
            self.statustext("Disarmed in flight: vehicle fell", M.MAV_SEVERITY_CRITICAL)
        self.armed = False
        self._ground()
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
        if self.liftoff_at is not None and now >= self.liftoff_at:
            self.liftoff_at = None  # spooled up: lift-off
            if self.flying and f.motion[i] == GROUND:
                f.motion[i] = TAKEOFF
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
            # PX4's offboard-loss failsafe acts only when armed
            if now - self.last_setpoint > timeout and (velocity_like if not px4
                                                       else self.armed):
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
