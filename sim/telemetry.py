"""Telemetry: encoding the fleet state as MAVLink messages, and per-link stream rates.

Units on the wire (MAVLink common.xml): GLOBAL_POSITION_INT lat/lon in 1e-7 deg, alt and
relative_alt in mm, vx/vy/vz in cm/s (NED, vz positive down), hdg in cdeg; GPS_RAW_INT
alt in mm, vel in cm/s, cog in cdeg; ATTITUDE angles in rad and rad/s; LOCAL_POSITION_NED
in m and m/s relative to the vehicle's own origin (its home); VFR_HUD m/s, heading deg,
alt m AMSL, climb m/s up.

:class:`Telemetry` computes one :class:`Snapshot` of the whole fleet per physics step
(vectorised, with the optional GPS noise), and encodes a message of one vehicle from it;
:data:`MSG` names the ids of the messages simulated, with two the ardupilotmega dialect
lacks (:class:`EventMessage`, :class:`ModesMonitorMessage`). When each is sent is
:mod:`sim.streams`'.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from planner.geo import FlatEarth

from .physics import GRAVITY, Fleet

__all__ = ["MSG", "Snapshot", "Telemetry", "SENSORS", "EVENT_ID", "MODES_MONITOR_ID",
           "EventMessage", "ModesMonitorMessage", "statustext_messages"]

M = mavlink2
MSG = {
    "HEARTBEAT": M.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": M.MAVLINK_MSG_ID_SYS_STATUS,
    "GPS_RAW_INT": M.MAVLINK_MSG_ID_GPS_RAW_INT,
    "GLOBAL_POSITION_INT": M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "LOCAL_POSITION_NED": M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "ATTITUDE": M.MAVLINK_MSG_ID_ATTITUDE,
    "VFR_HUD": M.MAVLINK_MSG_ID_VFR_HUD,
    "HOME_POSITION": M.MAVLINK_MSG_ID_HOME_POSITION,
    "EXTENDED_SYS_STATE": M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "POSITION_TARGET_LOCAL_NED": M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "SYSTEM_TIME": M.MAVLINK_MSG_ID_SYSTEM_TIME,
    "ATTITUDE_TARGET": M.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    "SERVO_OUTPUT_RAW": M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
}
EVENT_ID = 410
"""EVENT (common.xml, PX4's events interface): newer than the ardupilotmega dialect of
pymavlink 2.4.50, so a receiver on that dialect cannot decode it (it is not corrupt)."""

MODES_MONITOR_ID = 437
"""AVAILABLE_MODES_MONITOR (common.xml's standard modes; ArduPilot's ap_message
MSG_AVAILABLE_MODES_MONITOR): newer than pymavlink 2.4.50's ardupilotmega dialect."""

SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_PREARM_CHECK)
"""SYS_STATUS sensor bits reported present and enabled (GPS and pre-arm healthy once the
position estimate is ready)."""


_BODY_RATES_IGNORED = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                       | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                       | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
"""ATTITUDE_TARGET type_mask: the attitude only (0b111)."""


@dataclass
class Snapshot:
    """The fleet's reported state at one instant, as Python lists over vehicles."""

    step: int
    time_boot_ms: int
    lat_e7: list[int]
    lon_e7: list[int]
    alt_mm: list[int]
    rel_mm: list[int]
    vn: list[float]
    ve: list[float]
    vup: list[float]
    vn_cm: list[int]
    ve_cm: list[int]
    vd_cm: list[int]
    speed: list[float]
    yaw: list[float]
    hdg_cdeg: list[int]
    roll: list[float]
    pitch: list[float]
    yaw_rate: list[float]
    x: list[float]
    y: list[float]
    z: list[float]
    alt_amsl: list[float]


class Telemetry:
    """Encoder of every streamed message from the fleet state.

    ``home_amsl`` (N,) m; ``gps_noise`` m (standard deviation of white noise added to
    the reported horizontal position); ``step`` returns the current physics step count
    (snapshots are cached per step).
    """

    def __init__(self, fleet: Fleet, geo: FlatEarth, home_amsl: np.ndarray,
                 step: Callable[[], int], gps_noise: float = 0.0,
                 rng: np.random.Generator | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        self.fleet = fleet
        self._clock = clock or (lambda: step() * fleet.airframe.dt)
        self.geo = geo
        self.home_amsl = np.asarray(home_amsl, dtype=float)
        self.home_lat, self.home_lon = geo.to_latlon(fleet.home)
        self._step = step
        self.gps_noise = float(gps_noise)
        self.rng = rng or np.random.default_rng(0)
        self._snap: Snapshot | None = None
        self._encoders: dict[int, Callable[[Any, Snapshot], Any]] = {
            MSG["HEARTBEAT"]: self.heartbeat,
            MSG["SYS_STATUS"]: self.sys_status,
            MSG["GPS_RAW_INT"]: self.gps_raw_int,
            MSG["GLOBAL_POSITION_INT"]: self.global_position_int,
            MSG["LOCAL_POSITION_NED"]: self.local_position_ned,
            MSG["ATTITUDE"]: self.attitude,
            MSG["VFR_HUD"]: self.vfr_hud,
            MSG["HOME_POSITION"]: self.home_position,
            MSG["EXTENDED_SYS_STATE"]: self.extended_sys_state,
            MSG["POSITION_TARGET_LOCAL_NED"]: self.position_target_local_ned,
            MSG["SYSTEM_TIME"]: self.system_time,
            MSG["ATTITUDE_TARGET"]: self.attitude_target,
            MSG["SERVO_OUTPUT_RAW"]: self.servo_output_raw,
            EVENT_ID: self.event,
            MODES_MONITOR_ID: self.modes_monitor,
        }

    @property
    def supported(self) -> set[int]:
        return set(self._encoders)

    def snapshot(self) -> Snapshot:
        """The state of the current step (computed once per step)."""
        step = self._step()
        if self._snap is not None and self._snap.step == step:
            return self._snap
        f = self.fleet
        pos = f.pos
        if self.gps_noise > 0:
            pos = pos + self.rng.normal(0.0, self.gps_noise, pos.shape)
        lat, lon = self.geo.to_latlon(pos)
        vel = f.velocity
        alt_amsl = self.home_amsl + f.alt
        local = pos - f.home
        hdg = np.degrees(f.yaw) % 360.0
        roll = np.arctan2(f.speed * f.yaw_rate, GRAVITY)
        pitch = -np.arctan2(f.accel, GRAVITY)
        cm = np.clip(np.round(np.stack([vel[:, 0], vel[:, 1], -f.vz]) * 100.0), -32768, 32767
                     ).astype(np.int64)
        self._snap = Snapshot(
            step=step, time_boot_ms=int(self._clock() * 1000.0),
            vn_cm=cm[0].tolist(), ve_cm=cm[1].tolist(), vd_cm=cm[2].tolist(),
            lat_e7=np.round(lat * 1e7).astype(np.int64).tolist(),
            lon_e7=np.round(lon * 1e7).astype(np.int64).tolist(),
            alt_mm=np.round(alt_amsl * 1000.0).astype(np.int64).tolist(),
            rel_mm=np.round(f.alt * 1000.0).astype(np.int64).tolist(),
            vn=vel[:, 0].tolist(), ve=vel[:, 1].tolist(), vup=f.vz.tolist(),
            speed=f.speed.tolist(), yaw=f.yaw.tolist(),
            hdg_cdeg=(np.round(hdg * 100.0).astype(np.int64) % 36000).tolist(),
            roll=roll.tolist(), pitch=pitch.tolist(), yaw_rate=f.yaw_rate.tolist(),
            x=local[:, 0].tolist(), y=local[:, 1].tolist(), z=(-f.alt).tolist(),
            alt_amsl=alt_amsl.tolist(),
        )
        return self._snap

    def encode(self, msgid: int, vehicle: Any) -> Any:
        """Message ``msgid`` of ``vehicle`` now (a pymavlink message object), or None
        (unknown, or not available yet)."""
        enc = self._encoders.get(msgid)
        if enc is None:
            return None
        out = enc(vehicle, self.snapshot())
        return None if out is None else out[0](*out[1])

    def fields(self, msgid: int, vehicle: Any, snap: Snapshot) -> tuple[type, tuple] | None:
        """(message class, constructor arguments) of ``msgid`` for ``vehicle`` from ``snap``,
        or None: the fast path for :func:`sim.wire.pack_fields`."""
        enc = self._encoders.get(msgid)
        return None if enc is None else enc(vehicle, snap)

    # -------------------------------------------------------------- encoders
    def heartbeat(self, v: Any, s: Snapshot) -> Any:
        return _m(M.MAVLink_heartbeat_message, M.MAV_TYPE_QUADROTOR, v.profile.mav_autopilot,
                                           v.base_mode, v.mode.number, v.system_status, 3)

    def sys_status(self, v: Any, s: Snapshot) -> Any:
        health = SENSORS if v.ekf_ready else SENSORS & ~(M.MAV_SYS_STATUS_SENSOR_GPS
                                                         | M.MAV_SYS_STATUS_PREARM_CHECK)
        health |= M.MAV_SYS_STATUS_GEOFENCE  # as ArduPilot: healthy while not breached
        return _m(M.MAVLink_sys_status_message, SENSORS, SENSORS, health, 150, 12600,
                                            1000 if v.armed else 100, 100, 0, 0, 0, 0, 0, 0)

    def gps_raw_int(self, v: Any, s: Snapshot) -> Any:
        i = v.index
        t_us = int(v.now * 1e6)
        if not v.ekf_ready:
            return _m(M.MAVLink_gps_raw_int_message, t_us, M.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535,
                                                 65535, 65535, 65535, 0)
        vel_cms = int(round(s.speed[i] * 100.0))
        cog = s.hdg_cdeg[i] if vel_cms > 0 else 65535
        return _m(M.MAVLink_gps_raw_int_message, t_us, M.GPS_FIX_TYPE_3D_FIX, s.lat_e7[i],
                  s.lon_e7[i], s.alt_mm[i], 80, 120, vel_cms, cog, 12, s.alt_mm[i], 500, 800,
                  200, 0, 0)

    def global_position_int(self, v: Any, s: Snapshot) -> Any:
        if not v.ekf_ready:
            return None
        i = v.index
        return _m(M.MAVLink_global_position_int_message, s.time_boot_ms, s.lat_e7[i],
                  s.lon_e7[i], s.alt_mm[i], s.rel_mm[i], s.vn_cm[i], s.ve_cm[i], s.vd_cm[i],
                  s.hdg_cdeg[i])

    def local_position_ned(self, v: Any, s: Snapshot) -> Any:
        if not v.ekf_ready:
            return None
        i = v.index
        return _m(M.MAVLink_local_position_ned_message, s.time_boot_ms, s.x[i], s.y[i], s.z[i],
                                                    s.vn[i], s.ve[i], -s.vup[i])

    def attitude(self, v: Any, s: Snapshot) -> Any:
        i = v.index
        return _m(M.MAVLink_attitude_message, s.time_boot_ms, s.roll[i], s.pitch[i], s.yaw[i],
                                          0.0, 0.0, s.yaw_rate[i])

    def attitude_target(self, v: Any, s: Snapshot) -> Any:
        i = v.index
        cr, sr = math.cos(s.roll[i] / 2), math.sin(s.roll[i] / 2)
        cp, sp = math.cos(s.pitch[i] / 2), math.sin(s.pitch[i] / 2)
        cy, sy = math.cos(s.yaw[i] / 2), math.sin(s.yaw[i] / 2)
        q = [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
             cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]
        return _m(M.MAVLink_attitude_target_message, s.time_boot_ms, _BODY_RATES_IGNORED, q,
                  0.0, 0.0, s.yaw_rate[i], 0.5 if v.flying else 0.0)

    def servo_output_raw(self, v: Any, s: Snapshot) -> Any:
        pwm = 1500 if v.flying else (1100 if v.armed else 900)
        return _m(M.MAVLink_servo_output_raw_message, s.time_boot_ms * 1000, 0,
                  pwm, pwm, pwm, pwm, 0, 0, 0, 0)

    def event(self, v: Any, s: Snapshot) -> Any:
        return _m(EventMessage, 0, 0, 0x10000 + v.sysid, s.time_boot_ms, s.step & 0xFFFF,
                  0x66, bytes(40))

    def modes_monitor(self, v: Any, s: Snapshot) -> Any:
        return _m(ModesMonitorMessage, 1)  # the set of modes never changes

    def vfr_hud(self, v: Any, s: Snapshot) -> Any:
        i = v.index
        throttle = 0 if not v.armed else (15 if not v.flying else 50)
        return _m(M.MAVLink_vfr_hud_message, s.speed[i], s.speed[i], s.hdg_cdeg[i] // 100, throttle,
                                         s.alt_amsl[i], s.vup[i])

    def home_position(self, v: Any, s: Snapshot) -> Any:
        if not v.ekf_ready:
            return None
        i = v.index
        return _m(M.MAVLink_home_position_message,
                  int(round(float(self.home_lat[i]) * 1e7)),
                  int(round(float(self.home_lon[i]) * 1e7)),
                  int(round(float(self.home_amsl[i]) * 1000.0)), 0.0, 0.0, 0.0,
                  [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(v.now * 1e6))

    def extended_sys_state(self, v: Any, s: Snapshot) -> Any:
        return _m(M.MAVLink_extended_sys_state_message, M.MAV_VTOL_STATE_UNDEFINED, v.landed_state)

    def position_target_local_ned(self, v: Any, s: Snapshot) -> Any:
        if not v.ekf_ready:
            return None
        t = v.target
        return _m(M.MAVLink_position_target_local_ned_message, v.time_boot_ms,
                  M.MAV_FRAME_LOCAL_NED, v.target_mask, float(t[0]), float(t[1]),
                  float(t[2]), float(t[3]), float(t[4]), float(t[5]), 0.0, 0.0, 0.0,
                  0.0, 0.0)

    def system_time(self, v: Any, s: Snapshot) -> Any:
        return _m(M.MAVLink_system_time_message, int(time.time() * 1e6), v.time_boot_ms)


def _m(cls: type, *args: Any) -> tuple[type, tuple]:
    return cls, args


def statustext_messages(text: str, severity: int, chunked: bool, last_id: int
                        ) -> tuple[int, list[Any]]:
    """STATUSTEXT message(s) of ``text``: (the id used, the messages).

    ``chunked`` (PX4): a text longer than 50 bytes goes out in 50-byte chunks with the
    MAVLink 2 extension ``id`` (``last_id`` + 1, 1..65535, never 0) and ``chunk_seq``
    0, 1, ...; a chunk shorter than 50 bytes (null-padded on the wire) ends the text.
    Otherwise (ArduPilot here) the text is cut at 50 bytes, ``id`` 0.
    """
    raw = text.encode()
    if len(raw) <= 50 or not chunked:
        return last_id, [M.MAVLink_statustext_message(severity, raw[:50])]
    tid = last_id % 65535 + 1
    return tid, [M.MAVLink_statustext_message(severity, raw[k:k + 50], tid, k // 50)
                 for k in range(0, len(raw), 50)]


class EventMessage(M.MAVLink_message):
    """EVENT (id 410, common.xml), which pymavlink 2.4.50's dialect lacks: framed by
    pymavlink's own MAVLink 2 code with EVENT's CRC_EXTRA (160), so a parser that knows
    EVENT decodes it and one that does not reports an unknown message id."""

    id = EVENT_ID
    msgname = "EVENT"
    fieldnames = ["destination_component", "destination_system", "id", "event_time_boot_ms",
                  "sequence", "log_levels", "arguments"]
    ordered_fieldnames = ["id", "event_time_boot_ms", "sequence", "destination_component",
                          "destination_system", "log_levels", "arguments"]
    array_lengths = [0, 0, 0, 0, 0, 0, 40]
    crc_extra = 160
    unpacker = struct.Struct("<IIHBBB40s")

    def __init__(self, destination_component: int, destination_system: int, event_id: int,
                 event_time_boot_ms: int, sequence: int, log_levels: int,
                 arguments: bytes) -> None:
        super().__init__(EVENT_ID, "EVENT")
        self._fieldnames = self.fieldnames
        self.destination_component, self.destination_system = destination_component, \
            destination_system
        self.event_id, self.event_time_boot_ms, self.sequence = event_id, \
            event_time_boot_ms, sequence
        self.log_levels, self.arguments = log_levels, arguments

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(
            self.event_id, self.event_time_boot_ms, self.sequence, self.destination_component,
            self.destination_system, self.log_levels, self.arguments), force_mavlink1)


class ModesMonitorMessage(M.MAVLink_message):
    """AVAILABLE_MODES_MONITOR (id 437), which pymavlink 2.4.50's dialect lacks: framed with
    its CRC_EXTRA (30, computed as mavgen does from its one field ``uint8_t seq``)."""

    id = MODES_MONITOR_ID
    msgname = "AVAILABLE_MODES_MONITOR"
    fieldnames = ordered_fieldnames = ["seq"]
    array_lengths = [0]
    crc_extra = 30
    unpacker = struct.Struct("<B")

    def __init__(self, seq: int) -> None:
        super().__init__(MODES_MONITOR_ID, "AVAILABLE_MODES_MONITOR")
        self._fieldnames = self.fieldnames
        self.seq = seq

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(self.seq), force_mavlink1)
