"""The autopilot of one simulated vehicle: arming, modes, commands, setpoints, failsafes.

Pure logic, no sockets: :meth:`Vehicle.handle` takes a decoded pymavlink message and the
*channel* it came on (any object with ``send(msg)`` and ``streams``, a
:class:`sim.telemetry.StreamTable`); replies go back on that channel, events
(STATUSTEXT, PARAM_VALUE after a change) go to every channel through ``emit``.
:meth:`Vehicle.update` runs the timers (start-up, takeoff and landing progress, setpoint
timeout, GCS failsafe, auto-disarm) at the simulated time ``clock()`` s.

The vehicle's physical state is row ``index`` of a shared :class:`sim.physics.Fleet`;
the autopilot only writes that row's motion and targets.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .airframe import limits_si
from .geo import FlatEarth
from .modes import AutopilotProfile, Mode
from .params import ParamStore, decode_value, encode_value
from .physics import GROUND, HOLD, LAND, POS, TAKEOFF, VEL, Fleet
from .telemetry import statustext_messages

__all__ = ["Vehicle", "FORCE_MAGIC", "SetpointRejected"]

M = mavlink2
FORCE_MAGIC = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces arming/disarming."""

_IGNORE_POS = 0b111
_IGNORE_VEL = 0b111000
_IGNORE_ACC = 0b111000000
_LOCAL_FRAMES = {M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                 M.MAV_FRAME_BODY_OFFSET_NED}
_GLOBAL_FRAMES = {
    M.MAV_FRAME_GLOBAL: "amsl", M.MAV_FRAME_GLOBAL_INT: "amsl",
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT: "rel", M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: "rel",
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT: "rel", M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: "rel",
}
_ABSURD_POSITION = 1e6
"""Position targets farther than this (m) are refused."""
_ABSURD_VELOCITY = 1e6
"""Velocity setpoints faster than this (m/s) are refused (the model clips the rest)."""
_WARN_PERIOD = 5.0
"""Minimum simulated seconds between two identical warning STATUSTEXTs."""


class SetpointRejected(Exception):
    """Internal: why a setpoint message was not used (``reason``)."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


class Vehicle:
    """One MAVLink system (sysid, component 1) flying row ``index`` of ``fleet``."""

    def __init__(self, index: int, sysid: int, fleet: Fleet, profile: AutopilotProfile,
                 geo: FlatEarth, home_amsl: float, clock: Callable[[], float],
                 emit: Callable[[Any], None], *, ekf_delay: float = 3.0,
                 params: dict[str, float] | None = None,
                 encode: Callable[[int, Vehicle], Any] | None = None) -> None:
        self.index = index
        self.sysid = sysid
        self.fleet = fleet
        self.profile = profile
        self.geo = geo
        self.home_amsl = float(home_amsl)
        """Home altitude above mean sea level, m."""
        self.clock = clock
        self._emit = emit
        self.encode = encode
        """``encode(msgid, vehicle)`` -> message or None (telemetry on request)."""
        self.ekf_delay = float(ekf_delay)
        self.params = ParamStore(profile.name, {profile_sysid(profile): sysid, **(params or {})})
        self.mode: Mode = profile.mode(profile.boot_mode)
        self.armed = False
        self.flying = False
        self.ekf_ready = self.ekf_delay <= 0
        self.armed_at = 0.0
        self.silent = False
        """A killed vehicle: no telemetry out, nothing in (fault hook)."""
        self.last_setpoint: float | None = None
        self.setpoint_expired = False
        self.target_mask = 0xFFF
        self.target_frame = M.MAV_FRAME_LOCAL_NED
        self.target = np.zeros(6)
        """(x, y, z, vx, vy, vz) of the setpoint being flown, vehicle-local NED."""
        self.last_gcs_heartbeat: float | None = None
        self.gcs_failsafe = False
        self.takeoff_alt = 0.0
        self.rtl_phase = ""
        self.land_requested = False
        self.counters: dict[str, int] = {
            "setpoints": 0, "setpoints_ignored": 0, "setpoints_nonfinite": 0,
            "commands": 0, "commands_refused": 0, "collisions": 0, "setpoint_timeouts": 0,
        }
        self._warned: dict[str, float] = {}
        self._text_id = 0
        """Id of the last chunked STATUSTEXT (PX4)."""
        self._after_ack: list[Any] = []
        self._set_speeds()
        if self.ekf_ready:
            self._on_ekf_ready(announce=False)

    # ------------------------------------------------------------------ state views
    @property
    def i(self) -> int:
        return self.index

    @property
    def now(self) -> float:
        return self.clock()

    @property
    def time_boot_ms(self) -> int:
        return int(self.clock() * 1000.0)

    @property
    def base_mode(self) -> int:
        """HEARTBEAT base_mode flags."""
        flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode.kind in ("guided", "auto", "rtl", "land", "takeoff", "hold"):
            flags |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode.kind == "manual":
            flags |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            flags |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    @property
    def system_status(self) -> int:
        if not self.ekf_ready:
            return M.MAV_STATE_BOOT
        if self.gcs_failsafe:
            return M.MAV_STATE_CRITICAL
        return M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY

    @property
    def landed_state(self) -> int:
        motion = int(self.fleet.motion[self.i])
        if not self.flying:
            return M.MAV_LANDED_STATE_ON_GROUND
        if motion == TAKEOFF:
            return M.MAV_LANDED_STATE_TAKEOFF
        if motion == LAND:
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def local_ned(self) -> tuple[float, float, float]:
        """Position relative to this vehicle's home (its EKF origin), NED m."""
        f = self.fleet
        return (float(f.pos[self.i, 0] - f.home[self.i, 0]),
                float(f.pos[self.i, 1] - f.home[self.i, 1]), float(-f.alt[self.i]))

    # ------------------------------------------------------------------ outputs
    def emit(self, msg: Any) -> None:
        """Send ``msg`` on every channel of this vehicle."""
        self._emit(msg)

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        """Send ``text`` (PX4 chunks a long one, ArduPilot truncates it: telemetry.py)."""
        self._text_id, msgs = statustext_messages(text, severity, self.profile.name == "px4",
                                                  self._text_id)
        for m in msgs:
            self.emit(m)

    def _warn_once(self, key: str, text: str, severity: int = M.MAV_SEVERITY_WARNING) -> None:
        last = self._warned.get(key)
        if last is None or self.now - last >= _WARN_PERIOD:
            self._warned[key] = self.now
            self.statustext(text, severity)

    def _ack(self, channel: Any, msg: Any, command: int, result: int) -> int:
        channel.send(M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                   msg.get_srcComponent()))
        if result not in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS):
            self.counters["commands_refused"] += 1
        return result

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
        self.target_mask = 0b110111111000  # position only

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
        self.target_mask = 0b110111111000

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
            velocity_like = (self.target_mask & _IGNORE_VEL) != _IGNORE_VEL or \
                (self.target_mask & _IGNORE_POS) == _IGNORE_POS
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

    def report_collision(self, what: str) -> None:
        """Called by the simulator when this vehicle starts touching ``what``."""
        self.counters["collisions"] += 1
        self.statustext(f"Collision with {what}"[:50], M.MAV_SEVERITY_CRITICAL)

    # ------------------------------------------------------------------ input
    def handle(self, msg: Any, channel: Any) -> None:
        """React to one decoded message received on ``channel``."""
        if self.silent:
            return
        handler = _HANDLERS.get(msg.get_msgId())
        if handler is not None:
            handler(self, msg, channel)

    def _on_heartbeat(self, msg: Any, channel: Any) -> None:
        if msg.type == M.MAV_TYPE_GCS or msg.get_srcSystem() == self._gcs_sysid():
            self.last_gcs_heartbeat = self.now

    def _gcs_sysid(self) -> int:
        try:
            return int(self.params.si("gcs_sysid"))
        except KeyError:
            return 255

    def _on_command_long(self, msg: Any, channel: Any) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, channel, msg.command, p, None)

    def _on_command_int(self, msg: Any, channel: Any) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(msg, channel, msg.command, p, msg.frame)

    def _command(self, msg: Any, channel: Any, command: int, p: tuple, frame: int | None
                 ) -> None:
        self.counters["commands"] += 1
        handler = _COMMANDS.get(command)
        if handler is None:
            self._ack(channel, msg, command, M.MAV_RESULT_UNSUPPORTED)
            return
        self._after_ack: list[Any] = []
        result = handler(self, channel, p, frame, msg)
        self._ack(channel, msg, command, result)
        for out in self._after_ack:  # messages a command asked for follow its ACK
            channel.send(out)
        self._after_ack = []

    def _refuse(self, text: str, severity: int = M.MAV_SEVERITY_WARNING) -> int:
        self.statustext(text, severity)
        return self.profile.refuse_result

    def _cmd_arm(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        if not math.isfinite(p[0]):  # unused params may be NaN (MAVSDK sends NaN)
            return M.MAV_RESULT_DENIED
        force = math.isfinite(p[1]) and int(round(p[1])) == FORCE_MAGIC
        why = self.arm(p[0] > 0.5, force=force)
        if why is None:
            return M.MAV_RESULT_ACCEPTED
        # ArduPilot and PX4 send arming-check failures as CRITICAL
        return self._refuse(why, M.MAV_SEVERITY_CRITICAL)

    def _cmd_set_mode(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return M.MAV_RESULT_DENIED
        if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED
        if self.profile.name == "px4":
            sub = int(p[2]) if math.isfinite(p[2]) else 0
            number = (int(p[1]) << 16) | (sub << 24)
        else:
            number = int(p[1])
        return self._mode_by_number(number)

    def _mode_by_number(self, number: int) -> int:
        mode = self.profile.decode(number)
        if mode is None:
            self.statustext(f"Unknown mode {number}", M.MAV_SEVERITY_WARNING)
            return M.MAV_RESULT_FAILED if self.profile.name == "ardupilot" \
                else M.MAV_RESULT_UNSUPPORTED
        why = self.set_mode(mode)
        if why is None:
            return M.MAV_RESULT_ACCEPTED
        return self._refuse(f"Mode change to {mode.name} failed: {why}"[:50])

    def _on_set_mode(self, msg: Any, channel: Any) -> None:
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._mode_by_number(int(msg.custom_mode))

    def _cmd_takeoff(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        ardu = self.profile.name == "ardupilot"
        if not self.ekf_ready:
            return self._refuse("Takeoff: need position estimate")
        if not self.armed:
            return self._refuse("Takeoff: vehicle not armed" if ardu
                                else "Takeoff denied: disarmed")
        if self.flying:
            return self._refuse("Takeoff: already flying")
        if ardu:
            if self.mode.kind != "guided":
                return self._refuse("Takeoff: not in GUIDED")
            alt = p[6]
            if not math.isfinite(alt) or not 0.0 < alt <= 1000.0:
                return self._refuse("Takeoff: bad altitude")
            self._start_takeoff(float(alt))
            return M.MAV_RESULT_ACCEPTED
        # PX4: param7 is AMSL; NaN means MIS_TAKEOFF_ALT above home
        alt = p[6]
        rel = alt - self.home_amsl if math.isfinite(alt) else self.params.si("takeoff_alt")
        if not 0.0 < rel <= 1000.0:
            return self._refuse("Takeoff denied: bad altitude")
        self.takeoff_alt = float(rel)
        why = self.set_mode(self.profile.mode(self.profile.takeoff_mode or "AUTO.TAKEOFF"))
        return M.MAV_RESULT_ACCEPTED if why is None else self._refuse(f"Takeoff: {why}")

    def _cmd_land(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        why = self.set_mode(self.profile.mode(self.profile.land_mode))
        return M.MAV_RESULT_ACCEPTED if why is None else self._refuse(f"Land: {why}")

    def _cmd_rtl(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        why = self.set_mode(self.profile.mode(self.profile.rtl_mode))
        return M.MAV_RESULT_ACCEPTED if why is None else self._refuse(f"RTL: {why}")

    def _cmd_reposition(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        """MAV_CMD_DO_REPOSITION: fly to (param5 lat, param6 lon, param7 alt) and hold there
        (COMMAND_INT: x, y in 1e-7 deg). NaN lat/lon keeps the position, NaN alt the
        altitude; param1 > 0 is the ground speed, m/s."""
        if not self.flying or not self.armed:
            return self._refuse("Reposition: not flying")
        f, i = self.fleet, self.i
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None and frame in (M.MAV_FRAME_GLOBAL_INT,
                                           M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                           M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            lat, lon = lat * 1e-7, lon * 1e-7
        amsl = frame in (None, M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
        x, y, z = self.local_ned()
        if math.isfinite(lat) and math.isfinite(lon):
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return M.MAV_RESULT_DENIED
            ne = self.geo.to_ne(lat, lon) - f.home[i]
            x, y = float(ne[0]), float(ne[1])
        if math.isfinite(alt):
            z = -(alt - self.home_amsl) if amsl else -alt
        if math.hypot(x, y) > _ABSURD_POSITION or not -10000.0 <= z <= 0.5:
            return M.MAV_RESULT_DENIED
        mode = self.profile.guided_mode if self.profile.name == "ardupilot" \
            else self.profile.hold_mode
        if self.mode.name != mode:
            why = self.set_mode(self.profile.mode(mode))
            if why is not None:
                return self._refuse(f"Reposition: {why}")
        speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else self.params.si("wp_speed")
        f.motion[i] = POS
        f.pos_cmd[i] = f.home[i] + (x, y)
        f.speed_cmd[i] = min(speed, 50.0)
        f.vz_mode[i] = False
        f.alt_cmd[i] = -z
        self.target[:] = (x, y, z, 0.0, 0.0, 0.0)
        self.target_mask = 0b110111111000
        self.last_setpoint = None  # a position target does not expire
        return M.MAV_RESULT_ACCEPTED

    def _cmd_change_speed(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        """MAV_CMD_DO_CHANGE_SPEED: param2 m/s becomes the position-target speed."""
        if not (math.isfinite(p[1]) and 0.0 < p[1] <= 50.0):
            return M.MAV_RESULT_DENIED
        name = self.params.name_of("wp_speed")
        d = self.params.definition(name)
        assert d is not None
        why = self.params.set(name, min(max(p[1] / d.scale, d.lo), d.hi))
        if why is not None:
            return self._refuse(f"Change speed: {why}")
        if self.fleet.motion[self.i] == POS:
            self.fleet.speed_cmd[self.i] = self.params.si("wp_speed")
        return M.MAV_RESULT_ACCEPTED

    def _cmd_set_message_interval(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return M.MAV_RESULT_DENIED
        ok = channel.streams.set_interval(int(p[0]), p[1])
        return M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED

    def _cmd_get_message_interval(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        if not math.isfinite(p[0]):
            return M.MAV_RESULT_DENIED
        msgid = int(p[0])
        self._after_ack.append(M.MAVLink_message_interval_message(
            msgid, channel.streams.interval_us(msgid)))
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        if not math.isfinite(p[0]):
            return M.MAV_RESULT_DENIED
        msgid = int(p[0])
        if msgid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._after_ack.append(self.autopilot_version())
            return M.MAV_RESULT_ACCEPTED
        out = self.encode(msgid, self) if self.encode else None
        if out is None:
            return M.MAV_RESULT_FAILED
        self._after_ack.append(out)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_capabilities(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        self._after_ack.append(self.autopilot_version())
        return M.MAV_RESULT_ACCEPTED

    def autopilot_version(self) -> Any:
        caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
        if self.profile.name == "px4":
            caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (15 << 16) | (0 << 8) | 255
        else:
            version = (4 << 24) | (6 << 16) | (0 << 8) | 255
        return M.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.sysid, [0] * 18)

    # ------------------------------------------------------------------ streams
    def _on_request_data_stream(self, msg: Any, channel: Any) -> None:
        channel.streams.set_group(int(msg.req_stream_id), float(msg.req_message_rate),
                                  bool(msg.start_stop))

    # ------------------------------------------------------------------ params
    def _param_value(self, index: int) -> Any:
        d = self.params.defs[index]
        value, ptype = encode_value(self.params.values[d.name], d.integer, self.profile.name)
        return M.MAVLink_param_value_message(d.name.encode(), value, ptype, len(self.params),
                                             index)

    def _on_param_request_list(self, msg: Any, channel: Any) -> None:
        for index in range(len(self.params)):
            channel.send(self._param_value(index))

    def _on_param_request_read(self, msg: Any, channel: Any) -> None:
        if msg.param_index >= 0:
            index = msg.param_index if msg.param_index < len(self.params) else None
        else:
            index = self.params.index(_param_name(msg.param_id))
        if index is not None:
            channel.send(self._param_value(index))

    def _on_param_set(self, msg: Any, channel: Any) -> None:
        name = _param_name(msg.param_id)
        d = self.params.definition(name)
        if d is None:
            self.statustext(f"Param {name} unknown"[:50], M.MAV_SEVERITY_WARNING)
            return
        value = decode_value(msg.param_value, msg.param_type, d.integer, self.profile.name)
        why = self.params.set(name, value)
        if why is not None:
            self.statustext(f"Param {name}: {why}"[:50], M.MAV_SEVERITY_WARNING)
        self._set_speeds()
        index = self.params.index(name)
        assert index is not None
        self.emit(self._param_value(index))

    # ------------------------------------------------------------------ missions etc.
    def _on_mission_request_list(self, msg: Any, channel: Any) -> None:
        channel.send(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                     0, msg.mission_type))

    def _on_timesync(self, msg: Any, channel: Any) -> None:
        if msg.tc1 == 0:  # tc1: the time of the receipt (``rx_t``, set by the simulator)
            rx_t = getattr(msg, "rx_t", None)
            t = self.now if rx_t is None else rx_t
            channel.send(M.MAVLink_timesync_message(int(t * 1e9), msg.ts1))

    # ------------------------------------------------------------------ setpoints
    def _on_set_position_target_local_ned(self, msg: Any, channel: Any) -> None:
        self._setpoint(msg, glob=False)

    def _on_set_position_target_global_int(self, msg: Any, channel: Any) -> None:
        self._setpoint(msg, glob=True)

    def _setpoint(self, msg: Any, glob: bool) -> None:
        try:
            target, mask = self.parse_setpoint(msg, glob)
        except SetpointRejected as why:
            self.counters["setpoints_ignored"] += 1
            if why.reason == "non-finite value":
                self.counters["setpoints_nonfinite"] += 1
            self._warn_once("sp:" + why.reason, f"Setpoint ignored: {why.reason}"[:50])
            return
        ardu = self.profile.name == "ardupilot"
        if self.mode.kind != "guided":
            if ardu:
                self.counters["setpoints_ignored"] += 1
                self._warn_once("sp:mode", f"Setpoint ignored: mode {self.mode.name}"[:50])
                return
            # PX4 keeps the stream (it is what lets OFFBOARD engage) but does not fly it.
            self._record_setpoint(target, mask)
            return
        if not self.armed:
            self.counters["setpoints_ignored"] += 1
            self._warn_once("sp:armed", "Setpoint ignored: not armed")
            return
        if not self.flying:
            climb = ((mask & 0b100000) == 0 and target[5] < -0.1) or \
                ((mask & 0b100) == 0 and -target[2] > 0.5)
            if ardu or not climb:
                self.counters["setpoints_ignored"] += 1
                self._warn_once("sp:ground", "Setpoint ignored: take off first")
                if not ardu:
                    self._record_setpoint(target, mask)
                return
            self.flying = True  # PX4 offboard takes off on an upward setpoint
        self._record_setpoint(target, mask)
        self._apply_target()

    def _record_setpoint(self, target: np.ndarray, mask: int) -> None:
        self.counters["setpoints"] += 1
        self.target[:] = target
        self.target_mask = mask
        self.last_setpoint = self.now
        self.setpoint_expired = False

    def _apply_target(self) -> None:
        """Fly ``self.target`` / ``self.target_mask`` (already validated)."""
        f, i = self.fleet, self.i
        t, mask = self.target, self.target_mask
        pos_used = (mask & 0b11) == 0
        vel_used = (mask & 0b11000) == 0
        if pos_used:
            f.motion[i] = POS
            f.pos_cmd[i] = f.home[i] + t[:2]
            sp = self.params.si("wp_speed")
            if vel_used:
                sp = max(sp, float(np.hypot(t[3], t[4])))
            f.speed_cmd[i] = sp
        elif vel_used:
            f.motion[i] = VEL
            f.v_cmd[i] = t[3:5]
        else:
            f.motion[i] = HOLD
        if (mask & 0b100) == 0:
            f.vz_mode[i] = False
            f.alt_cmd[i] = -t[2]
        elif (mask & 0b100000) == 0:
            if not f.vz_mode[i] and f.alt[i] < 0.3:
                f.alt_cmd[i] = f.alt[i]
            f.vz_mode[i] = True
            f.vz_cmd[i] = -t[5]
        else:
            f.vz_mode[i] = False

    def parse_setpoint(self, msg: Any, glob: bool) -> tuple[np.ndarray, int]:
        """(x, y, z, vx, vy, vz) in this vehicle's local NED frame (m, m/s) and the
        normalised type_mask of a SET_POSITION_TARGET_* message; raises
        :class:`SetpointRejected`."""
        mask = int(msg.type_mask)
        x_used, y_used, z_used = (mask & 1) == 0, (mask & 2) == 0, (mask & 4) == 0
        vx_used, vy_used, vz_used = (mask & 8) == 0, (mask & 16) == 0, (mask & 32) == 0
        if x_used != y_used or vx_used != vy_used:
            raise SetpointRejected("x and y must be used together")
        if not (x_used or z_used or vx_used or vz_used):
            if (mask & _IGNORE_ACC) != _IGNORE_ACC:
                raise SetpointRejected("acceleration targets unsupported")
            if (mask & 0b110000000000) != 0b110000000000:
                raise SetpointRejected("yaw-only targets unsupported")
            raise SetpointRejected("every field ignored")
        frame = int(msg.coordinate_frame)
        used = []
        if x_used:
            used += [msg.lat_int, msg.lon_int] if glob else [msg.x, msg.y]
        if z_used:
            used.append(msg.alt if glob else msg.z)
        if vx_used:
            used += [msg.vx, msg.vy]
        if vz_used:
            used.append(msg.vz)
        if not all(math.isfinite(v) for v in used):
            raise SetpointRejected("non-finite value")
        f, i = self.fleet, self.i
        x = y = z = vx = vy = vz = 0.0
        here = self.local_ned()
        if glob:
            if frame not in _GLOBAL_FRAMES:
                raise SetpointRejected(f"frame {frame} unsupported")
            if x_used:
                ne = self.geo.to_ne(msg.lat_int * 1e-7, msg.lon_int * 1e-7) - f.home[i]
                x, y = float(ne[0]), float(ne[1])
            if z_used:
                alt = float(msg.alt)
                z = -(alt - self.home_amsl if _GLOBAL_FRAMES[frame] == "amsl" else alt)
            if vx_used:
                vx, vy = float(msg.vx), float(msg.vy)
            if vz_used:
                vz = float(msg.vz)
        else:
            if frame not in _LOCAL_FRAMES:
                raise SetpointRejected(f"frame {frame} unsupported")
            x, y, z = float(msg.x), float(msg.y), float(msg.z)
            vx, vy, vz = float(msg.vx), float(msg.vy), float(msg.vz)
            if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
                c, s = math.cos(float(f.yaw[i])), math.sin(float(f.yaw[i]))
                x, y = c * x - s * y, s * x + c * y
                vx, vy = c * vx - s * vy, s * vx + c * vy
            if frame != M.MAV_FRAME_LOCAL_NED:
                x, y, z = x + here[0], y + here[1], z + here[2]
        if x_used and math.hypot(x, y) > _ABSURD_POSITION:
            raise SetpointRejected("position too far")
        if z_used and not -10000.0 <= z <= 0.5:
            raise SetpointRejected("altitude out of range")
        if (vx_used and math.hypot(vx, vy) > _ABSURD_VELOCITY) or \
                (vz_used and abs(vz) > _ABSURD_VELOCITY):
            raise SetpointRejected("velocity out of range")
        if not x_used:
            x, y = here[0], here[1]
        if not z_used:
            z = here[2]
        if not vx_used:
            vx = vy = 0.0
        if not vz_used:
            vz = 0.0
        norm = mask & (_IGNORE_POS | _IGNORE_VEL) | _IGNORE_ACC | 0b110000000000
        return np.array([x, y, z, vx, vy, vz]), norm


def profile_sysid(profile: AutopilotProfile) -> str:
    """Name of the sysid parameter of ``profile``."""
    return "SYSID_THISMAV" if profile.name == "ardupilot" else "MAV_SYS_ID"


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


_HANDLERS: dict[int, Callable[[Vehicle, Any, Any], None]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: Vehicle._on_heartbeat,
    M.MAVLINK_MSG_ID_COMMAND_LONG: Vehicle._on_command_long,
    M.MAVLINK_MSG_ID_COMMAND_INT: Vehicle._on_command_int,
    M.MAVLINK_MSG_ID_SET_MODE: Vehicle._on_set_mode,
    M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: Vehicle._on_request_data_stream,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: Vehicle._on_param_request_list,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: Vehicle._on_param_request_read,
    M.MAVLINK_MSG_ID_PARAM_SET: Vehicle._on_param_set,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: Vehicle._on_mission_request_list,
    M.MAVLINK_MSG_ID_TIMESYNC: Vehicle._on_timesync,
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: Vehicle._on_set_position_target_local_ned,
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: Vehicle._on_set_position_target_global_int,
}

_COMMANDS: dict[int, Callable[..., int]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: Vehicle._cmd_arm,
    M.MAV_CMD_DO_SET_MODE: Vehicle._cmd_set_mode,
    M.MAV_CMD_NAV_TAKEOFF: Vehicle._cmd_takeoff,
    M.MAV_CMD_NAV_LAND: Vehicle._cmd_land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: Vehicle._cmd_rtl,
    M.MAV_CMD_DO_REPOSITION: Vehicle._cmd_reposition,
    M.MAV_CMD_DO_CHANGE_SPEED: Vehicle._cmd_change_speed,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: Vehicle._cmd_set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: Vehicle._cmd_get_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: Vehicle._cmd_request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Vehicle._cmd_capabilities,
}
