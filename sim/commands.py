"""MAVLink commands of the simulated autopilot: COMMAND_LONG / COMMAND_INT (and SET_MODE)
dispatched by command number through :data:`COMMANDS`, each handler returning the
MAV_RESULT of its COMMAND_ACK.

A handler is ``handler(vehicle, channel, params, frame, msg) -> MAV_RESULT``: ``params``
the seven float params (COMMAND_INT's x, y as floats), ``frame`` COMMAND_INT's frame or
None; messages it asks for (MESSAGE_INTERVAL, AUTOPILOT_VERSION, a requested message)
go in ``vehicle._after_ack`` and follow the ACK on the same channel. A mixin of
:class:`sim.vehicle.Vehicle`; state changes go through its flight logic
(:mod:`sim.flight`: ``arm``, ``set_mode``, ``_start_takeoff``).

Neither autopilot deduplicates a resent command (``confirmation`` is not read): each is
answered from the vehicle's state then, as ArduCopter 4.7 and PX4 1.15 answer it. A refusal
carries a STATUSTEXT only where the real autopilot sends one: ArduCopter sends none with a
refused NAV_TAKEOFF or in-flight disarm; PX4 sends a refused mode change's text only to
compid 190 and its "Switching to ... is currently not available" at most once a second
(``printRejectMode()``, Commander.cpp). PX4 answers the SET_MODE message with a
COMMAND_ACK for MAV_CMD_DO_SET_MODE; ArduCopter does not answer it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .physics import POS
from .setpoints import ABSURD_POSITION
from .typemask import POSITION_MASK

__all__ = ["Commands", "COMMANDS", "FORCE_MAGIC"]

M = mavlink2
FORCE_MAGIC = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces arming/disarming."""
MISSION_PLANNER_COMPID = 190
"""PX4 sends a refused mode change's text only to this sender compid (Commander.cpp)."""
_REJECT_PERIOD = 1.0
"""PX4 ``printRejectMode()``: at most one text per this many simulated s."""


class Commands:
    """The command handlers of :class:`sim.vehicle.Vehicle` (a mixin)."""

    def _on_command_long(self, msg: Any, channel: Any) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, channel, msg.command, p, None)

    def _on_command_int(self, msg: Any, channel: Any) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(msg, channel, msg.command, p, msg.frame)

    def _command(self, msg: Any, channel: Any, command: int, p: tuple, frame: int | None
                 ) -> None:
        self.counters["commands"] += 1
        handler = COMMANDS.get(command)
        if handler is None:
            self._ack(channel, msg, command, M.MAV_RESULT_UNSUPPORTED)
            return
        self._after_ack: list[Any] = []
        result = handler(self, channel, p, frame, msg)
        self._ack(channel, msg, command, result)
        for out in self._after_ack:  # messages a command asked for follow its ACK
            channel.send(out)
        self._after_ack = []

    def _ack(self, channel: Any, msg: Any, command: int, result: int) -> int:
        channel.send(M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                   msg.get_srcComponent()))
        if result not in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS):
            self.counters["commands_refused"] += 1
        return result

    def _refuse(self, text: str | None, severity: int = M.MAV_SEVERITY_WARNING) -> int:
        """The profile's refusal result, with the STATUSTEXT ``text`` (None or "": none)."""
        if text:
            self.statustext(text, severity)
        return self.profile.refuse_result

    def _reject_mode(self, name: str) -> int:
        """PX4 ``printRejectMode()``: TEMPORARILY_REJECTED, the text at most once a second."""
        last = self._warned.get("reject_mode")
        if last is None or self.now - last >= _REJECT_PERIOD:
            self._warned["reject_mode"] = self.now
            self.statustext(f"Switching to {name} is currently not available\t",
                            M.MAV_SEVERITY_CRITICAL)
        return M.MAV_RESULT_TEMPORARILY_REJECTED

    def _cmd_arm(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        if not math.isfinite(p[0]):  # unused params may be NaN (MAVSDK sends NaN)
            return M.MAV_RESULT_DENIED
        force = math.isfinite(p[1]) and int(round(p[1])) == FORCE_MAGIC
        why = self.arm(p[0] > 0.5, force=force)
        if why is None:
            return M.MAV_RESULT_ACCEPTED
        if not why:  # refused with no text (ArduCopter's in-flight disarm)
            return self._refuse(None)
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
        return self._mode_by_number(number, msg)

    def _mode_by_number(self, number: int, msg: Any) -> int:
        mode = self.profile.decode(number)
        if mode is None:
            self.statustext(f"Unknown mode {number}", M.MAV_SEVERITY_WARNING)
            return M.MAV_RESULT_FAILED if self.profile.name == "ardupilot" \
                else M.MAV_RESULT_UNSUPPORTED
        why = self.set_mode(mode)
        if why is None:
            return M.MAV_RESULT_ACCEPTED
        if self.profile.name == "px4":  # Commander.cpp: the text only for Mission Planner
            if msg.get_srcComponent() == MISSION_PLANNER_COMPID:
                return self._reject_mode(mode.name)
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        return self._refuse(f"Mode change to {mode.name} failed: {why}"[:50])

    def _on_set_mode(self, msg: Any, channel: Any) -> None:
        """SET_MODE: ArduCopter sends no ACK (``handle_set_mode()``); PX4 makes it a
        DO_SET_MODE command and ACKs it with command 176 (mavlink_receiver.cpp)."""
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self._mode_by_number(int(msg.custom_mode), msg)
        else:
            result = M.MAV_RESULT_DENIED
        if self.profile.name == "px4":
            self.counters["commands"] += 1
            self._ack(channel, msg, M.MAV_CMD_DO_SET_MODE, result)

    def _cmd_takeoff(self, channel: Any, p: tuple, frame: Any, msg: Any) -> int:
        """MAV_CMD_NAV_TAKEOFF, param7 the altitude (ArduCopter: m above home; PX4: m AMSL,
        NaN = MIS_TAKEOFF_ALT above home on the ground, above the vehicle in the air)."""
        if self.profile.name == "ardupilot":
            return self._takeoff_ardupilot(p)
        return self._takeoff_px4(p)

    def _takeoff_ardupilot(self, p: tuple) -> int:
        """``Mode::do_user_takeoff_U_m()`` (takeoff.cpp) and
        ``ModeGuided::do_user_takeoff_start_m()``: every refusal is FAILED with no text;
        while ``land_complete`` (spool-up included) a resend is accepted again."""
        if not self.armed or not self.land_complete:  # "can't takeoff again!"
            return self._refuse(None)
        if self.mode.kind != "guided" or not self.ekf_ready:
            return self._refuse(None)
        alt = p[6]
        if not math.isfinite(alt) or not 0.0 < alt <= 1000.0:
            return self._refuse(None)
        self._start_takeoff(float(alt))
        return M.MAV_RESULT_ACCEPTED

    def _takeoff_px4(self, p: tuple) -> int:
        """Commander.cpp's NAV_TAKEOFF: a switch to Takeoff, accepted disarmed (it waits for
        the arming), on the ground and in the air (``Takeoff::on_active()`` re-sets the
        target; one below the vehicle: "Already higher than takeoff altitude", it holds)."""
        alt = p[6]
        here = float(self.fleet.alt[self.i])
        if math.isfinite(alt):
            rel = alt - self.home_amsl
        else:
            rel = self.params.si("takeoff_alt") + (0.0 if self.land_complete else here)
        if rel > 1000.0:
            return self._refuse("Takeoff denied: bad altitude")
        if self.armed and not self.ekf_ready:
            return self._reject_mode("Takeoff")
        if rel <= here or rel <= 0.0:  # navigator/takeoff.cpp set_takeoff_position()
            self.statustext("Already higher than takeoff altitude\t", M.MAV_SEVERITY_CRITICAL)
            if self.land_complete:  # no climb
                return M.MAV_RESULT_ACCEPTED
            rel = here
        self.takeoff_alt = float(rel)
        mode = self.profile.mode(self.profile.takeoff_mode or "AUTO.TAKEOFF")
        if self.mode.name == mode.name:
            if self.armed:
                self._start_takeoff(self.takeoff_alt)
            return M.MAV_RESULT_ACCEPTED
        why = self.set_mode(mode)
        return M.MAV_RESULT_ACCEPTED if why is None else self._reject_mode("Takeoff")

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
        if math.hypot(x, y) > ABSURD_POSITION or not -10000.0 <= z <= 0.5:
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
        self.target_mask = POSITION_MASK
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


COMMANDS: dict[int, Callable[..., int]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: Commands._cmd_arm,
    M.MAV_CMD_DO_SET_MODE: Commands._cmd_set_mode,
    M.MAV_CMD_NAV_TAKEOFF: Commands._cmd_takeoff,
    M.MAV_CMD_NAV_LAND: Commands._cmd_land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: Commands._cmd_rtl,
    M.MAV_CMD_DO_REPOSITION: Commands._cmd_reposition,
    M.MAV_CMD_DO_CHANGE_SPEED: Commands._cmd_change_speed,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: Commands._cmd_set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: Commands._cmd_get_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: Commands._cmd_request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Commands._cmd_capabilities,
}
"""Handler of each MAV_CMD (any other is acknowledged MAV_RESULT_UNSUPPORTED)."""
