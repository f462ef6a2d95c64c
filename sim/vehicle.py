"""The autopilot of one simulated vehicle: its state, its outputs and the dispatch of what
it receives.

Pure logic, no sockets: :meth:`Vehicle.handle` takes a decoded pymavlink message and the
*channel* it came on (any object with ``send(msg)`` and ``streams``, a
:class:`sim.streams.StreamTable`); replies go back on that channel, events
(STATUSTEXT, PARAM_VALUE after a change) go to every channel through ``emit``.
:meth:`Vehicle.update` runs the timers (start-up, takeoff and landing progress, setpoint
timeout, GCS failsafe, auto-disarm) at the simulated time ``clock()`` s.

The handlers are grouped by concern, each a mixin of :class:`Vehicle`: modes, arming and
timers in :mod:`sim.flight`, commands in :mod:`sim.commands`, setpoints in
:mod:`sim.setpoints`, parameters in :mod:`sim.params`; :data:`_HANDLERS` maps each
message id to its handler.

The vehicle's physical state is row ``index`` of a shared :class:`sim.physics.Fleet`;
the autopilot only writes that row's motion and targets.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from planner.geo import FlatEarth

from .commands import FORCE_MAGIC, Commands
from .flight import FlightLogic
from .modes import AutopilotProfile, Mode
from .params import ParamProtocol, ParamStore, profile_sysid
from .physics import LAND, TAKEOFF, Fleet
from .setpoints import SetpointRejected, Setpoints
from .telemetry import statustext_messages
from .typemask import IGNORE_ALL

__all__ = ["Vehicle", "FORCE_MAGIC", "SetpointRejected"]

M = mavlink2
_WARN_PERIOD = 5.0
"""Minimum simulated seconds between two identical warning STATUSTEXTs."""


class Vehicle(FlightLogic, Commands, Setpoints, ParamProtocol):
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
        self.params = ParamStore(profile.name,
                                 {profile_sysid(profile.name): sysid, **(params or {})})
        self.mode: Mode = profile.mode(profile.boot_mode)
        self.armed = False
        self.flying = False
        """Not landed (a takeoff sets it at once; see ``liftoff_at``)."""
        self.liftoff_at: float | None = None
        """Simulated s at which a takeoff's spool-up ends and it leaves the ground (None:
        no takeoff spooling up); until then ``land_complete`` is still true."""
        self.ekf_ready = self.ekf_delay <= 0
        self.armed_at = 0.0
        self.silent = False
        """A killed vehicle: no telemetry out, nothing in (fault hook)."""
        self.last_setpoint: float | None = None
        self.setpoint_expired = False
        self.target_mask = IGNORE_ALL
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
        """Messages the command being handled asked for (:mod:`sim.commands`)."""
        self.rx_t = 0.0
        """Simulated time at which the message being handled was received, s."""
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
        """EXTENDED_SYS_STATE landed_state: ON_GROUND through a takeoff's spool-up, then
        TAKEOFF while it climbs, then IN_AIR (LANDING while landing)."""
        motion = int(self.fleet.motion[self.i])
        if self.land_complete:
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

    def report_collision(self, what: str) -> None:
        """Called by the simulator when this vehicle starts touching ``what``."""
        self.counters["collisions"] += 1
        self.statustext(f"Collision with {what}"[:50], M.MAV_SEVERITY_CRITICAL)

    # ------------------------------------------------------------------ input
    def handle(self, msg: Any, channel: Any, rx_t: float | None = None) -> None:
        """React to one decoded message received on ``channel`` at the simulated time
        ``rx_t`` s (None: now; what TIMESYNC answers)."""
        if self.silent:
            return
        handler = _HANDLERS.get(msg.get_msgId())
        if handler is not None:
            self.rx_t = self.now if rx_t is None else rx_t
            handler(self, msg, channel)

    def _on_heartbeat(self, msg: Any, channel: Any) -> None:
        if msg.type == M.MAV_TYPE_GCS or msg.get_srcSystem() == self._gcs_sysid():
            self.last_gcs_heartbeat = self.now

    def _gcs_sysid(self) -> int:
        try:
            return int(self.params.si("gcs_sysid"))
        except KeyError:
            return 255

    def _on_request_data_stream(self, msg: Any, channel: Any) -> None:
        channel.streams.set_group(int(msg.req_stream_id), float(msg.req_message_rate),
                                  bool(msg.start_stop))

    def _on_mission_request_list(self, msg: Any, channel: Any) -> None:
        channel.send(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                     0, msg.mission_type))

    def _on_timesync(self, msg: Any, channel: Any) -> None:
        if msg.tc1 == 0:  # tc1: the time of the receipt
            channel.send(M.MAVLink_timesync_message(int(self.rx_t * 1e9), msg.ts1))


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
