"""Telemetry: encoding the fleet state as MAVLink messages, and per-link stream rates.

Units on the wire (MAVLink common.xml): GLOBAL_POSITION_INT lat/lon in 1e-7 deg, alt and
relative_alt in mm, vx/vy/vz in cm/s (NED, vz positive down), hdg in cdeg; GPS_RAW_INT
alt in mm, vel in cm/s, cog in cdeg; ATTITUDE angles in rad and rad/s; LOCAL_POSITION_NED
in m and m/s relative to the vehicle's own origin (its home); VFR_HUD m/s, heading deg,
alt m AMSL, climb m/s up.

:class:`Telemetry` computes one :class:`Snapshot` of the whole fleet per physics step
(vectorised, with the optional GPS noise), and encodes a message of one vehicle from it.
:class:`StreamTable` holds the message intervals of one vehicle on one channel.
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

from .geo import FlatEarth
from .physics import GRAVITY, Fleet

__all__ = ["DEFAULT_RATES", "PX4_RATES", "ARDUPILOT_RATES", "ARDUCOPTER_SR_DEFAULTS",
           "ARDUCOPTER_PORT_RATES",
           "STREAM_GROUPS", "Snapshot", "StreamTable", "Telemetry", "SENSORS", "EVENT_ID",
           "MODES_MONITOR_ID", "default_rates", "statustext_messages"]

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

DEFAULT_RATES: dict[int, float] = {
    MSG["HEARTBEAT"]: 1.0,
    MSG["SYS_STATUS"]: 1.0,
    MSG["GPS_RAW_INT"]: 2.0,
    MSG["GLOBAL_POSITION_INT"]: 10.0,
    MSG["LOCAL_POSITION_NED"]: 10.0,
    MSG["ATTITUDE"]: 10.0,
    MSG["VFR_HUD"]: 4.0,
    MSG["HOME_POSITION"]: 0.5,
    MSG["EXTENDED_SYS_STATE"]: 1.0,
    MSG["POSITION_TARGET_LOCAL_NED"]: 4.0,
}
"""What the simulator streams of itself (SYSTEM_TIME: on request only): every message a
ground station can ask for by MAV_CMD_SET_MESSAGE_INTERVAL 0 (the default) on any
profile, and the rates of the ``--autopilot ardupilot`` profile before issue 14's
:data:`ARDUPILOT_RATES` (a stream table made without ``defaults``)."""

MODES_MONITOR_ID = 437
"""AVAILABLE_MODES_MONITOR (common.xml's standard modes; ArduPilot's ap_message
MSG_AVAILABLE_MODES_MONITOR): newer than pymavlink 2.4.50's ardupilotmega dialect."""

PX4_RATES: dict[int, float] = {
    **DEFAULT_RATES,
    MSG["GPS_RAW_INT"]: 1.0,
    MSG["GLOBAL_POSITION_INT"]: 5.0,
    MSG["LOCAL_POSITION_NED"]: 50.0,
    MSG["POSITION_TARGET_LOCAL_NED"]: 50.0,
    MSG["ATTITUDE_TARGET"]: 50.0,
    MSG["SERVO_OUTPUT_RAW"]: 50.0,
    EVENT_ID: 2.0,
}
"""PX4's defaults (its onboard link as PX4 1.15 SITL streams it: about 225 messages/s per
vehicle, LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED, ATTITUDE_TARGET and
SERVO_OUTPUT_RAW at 50 Hz, EVENTs now and then)."""


def default_rates(autopilot: str) -> dict[int, float]:
    """The default stream rates of ``autopilot`` (``ardupilot`` or ``px4``), Hz by id."""
    return PX4_RATES if autopilot == "px4" else ARDUPILOT_RATES

STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (MSG["SYS_STATUS"], MSG["GPS_RAW_INT"],
                                        MSG["POSITION_TARGET_LOCAL_NED"]),
    M.MAV_DATA_STREAM_POSITION: (MSG["GLOBAL_POSITION_INT"], MSG["LOCAL_POSITION_NED"]),
    M.MAV_DATA_STREAM_EXTRA1: (MSG["ATTITUDE"],),
    M.MAV_DATA_STREAM_EXTRA2: (MSG["VFR_HUD"],),
    M.MAV_DATA_STREAM_EXTRA3: (MSG["EXTENDED_SYS_STATE"], MSG["SYSTEM_TIME"]),
}
"""REQUEST_DATA_STREAM groups (ArduPilot's SRn_ layout, reduced to what is simulated)."""
STREAM_GROUPS[M.MAV_DATA_STREAM_ALL] = tuple(m for g in list(STREAM_GROUPS.values()) for m in g)

ARDUCOPTER_SR_DEFAULTS: dict[str, float] = {
    "RAW_SENS": 0.0, "EXT_STAT": 0.0, "RC_CHAN": 0.0, "RAW_CTRL": 0.0, "POSITION": 0.0,
    "EXTRA1": 0.0, "EXTRA2": 0.0, "EXTRA3": 0.0, "PARAMS": 0.0, "ADSB": 0.0}
"""ArduCopter's SRx_ (MAVx_) stream rates, Hz: ArduPilot's GCS_MAVLink_Parameters.cpp
defaults every AP_MAV_DEFAULT_STREAM_RATE_* to 0 for a Copter build (read from ArduPilot
master, 4.7-dev, the reference's firmware; Sub, Rover and Plane differ). A Copter port
streams nothing but its HEARTBEAT until a ground station asks (MAVProxy and Mission
Planner ask at connect; the bridge asks by SET_MESSAGE_INTERVAL)."""

_SR_GROUPS = {"EXT_STAT": (MSG["SYS_STATUS"], MSG["GPS_RAW_INT"]),
              "RC_CHAN": (MSG["SERVO_OUTPUT_RAW"],),
              "POSITION": (MSG["GLOBAL_POSITION_INT"], MSG["LOCAL_POSITION_NED"]),
              "EXTRA1": (MSG["ATTITUDE"],), "EXTRA2": (MSG["VFR_HUD"],),
              "EXTRA3": (MSG["SYSTEM_TIME"],)}
"""The simulated messages of each SRx_ group (ArduPilot's STREAM_*_msgs lists)."""

ARDUCOPTER_PORT_RATES: dict[int, float] = {
    MSG["HEARTBEAT"]: 1.0,
    **{m: hz for g, hz in ARDUCOPTER_SR_DEFAULTS.items() if hz > 0 for m in _SR_GROUPS.get(g, ())},
    MODES_MONITOR_ID: 1.0,
}
"""What an ArduCopter port streams by its SRx_ defaults: the HEARTBEAT (1 Hz on every port)
and nothing of :data:`ARDUCOPTER_SR_DEFAULTS`; with AVAILABLE_MODES_MONITOR once a second
(the rate is the simulator's, not read from ArduPilot). Not the profile's default: 10 tests
of the simulator's link, faults and signing expect telemetry unasked (docs/sim.md); a bridge
flight on it was measured (it asks for what it uses)."""

ARDUPILOT_RATES: dict[int, float] = {**DEFAULT_RATES, MODES_MONITOR_ID: 1.0}
"""The ArduPilot profile's defaults: :data:`DEFAULT_RATES` (about 43 messages/s, the
simulator's own set, not ArduCopter's zero SRx_ defaults: see :data:`ARDUCOPTER_PORT_RATES`)
and AVAILABLE_MODES_MONITOR (id 437) once a second: a message id the bridge's dialect
lacks, so its unknown-id counting and stream turn-off are exercised on ArduPilot too."""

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


class StreamTable:
    """Message intervals of one vehicle on one channel, and when each is next due.

    Intervals are simulated seconds; a rate above the physics rate is served once per
    physics step.
    """

    def __init__(self, phase: float = 0.0, supported: set[int] | None = None,
                 clock: Callable[[], float] | None = None,
                 defaults: dict[int, float] | None = None) -> None:
        self.defaults = DEFAULT_RATES if defaults is None else defaults
        """Default rates, Hz by message id (what MAV_CMD_SET_MESSAGE_INTERVAL 0 restores)."""
        self.supported = (set(DEFAULT_RATES) | {MSG["SYSTEM_TIME"]}) if supported is None \
            else set(supported)
        self.clock = clock or (lambda: 0.0)
        self.phase = phase % 1.0
        """Fraction of each interval by which this table's messages are staggered."""
        now = self.clock()
        self.intervals: dict[int, float] = {k: 1.0 / v for k, v in self.defaults.items()
                                            if k in self.supported}
        self.next_due: dict[int, float] = {k: now + self.phase * iv
                                           for k, iv in self.intervals.items()}
        self.earliest = min(self.next_due.values(), default=math.inf)

    def interval_us(self, msgid: int) -> int:
        """MESSAGE_INTERVAL value: us, -1 disabled, 0 not available."""
        if msgid not in self.supported:
            return 0
        iv = self.intervals.get(msgid)
        return -1 if iv is None else int(round(iv * 1e6))

    def set_interval(self, msgid: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: us > 0 sets, -1 disables, 0 restores the default.
        Returns False for a message this simulator cannot stream."""
        if msgid not in self.supported or not math.isfinite(interval_us):
            return False
        iv: float | None
        if interval_us < 0:
            iv = None
        elif interval_us == 0:
            rate = self.defaults.get(msgid)
            iv = None if rate is None else 1.0 / rate
        else:
            iv = max(interval_us * 1e-6, 1e-4)
        if iv is None:
            self.intervals.pop(msgid, None)
            self.next_due.pop(msgid, None)
        else:
            self.intervals[msgid] = iv
            self.next_due[msgid] = self.clock() + self.phase * min(iv, 1.0)
        self._recompute()
        return True

    def set_group(self, stream_id: int, rate_hz: float, start: bool) -> bool:
        """REQUEST_DATA_STREAM: set (or stop) every message of a group."""
        group = STREAM_GROUPS.get(stream_id)
        if group is None or not math.isfinite(rate_hz):
            return False
        for msgid in group:
            if start and rate_hz > 0:
                self.set_interval(msgid, 1e6 / rate_hz)
            else:
                self.set_interval(msgid, -1)
        return True

    def _recompute(self) -> None:
        self.earliest = min(self.next_due.values(), default=math.inf)

    def due(self, now: float) -> list[int]:
        """Message ids due at ``now`` (their next due time advanced)."""
        if now < self.earliest:
            return []
        out = []
        nd = self.next_due
        for msgid, t in nd.items():
            if now >= t:
                out.append(msgid)
                iv = self.intervals[msgid]
                t += iv
                if t <= now:  # fell behind (or rate above the physics rate): skip ahead
                    t = now + iv
                nd[msgid] = t
        self._recompute()
        return out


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
