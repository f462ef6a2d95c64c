"""Vehicle parameters: the ArduPilot or PX4 names the simulator honours.

Each :class:`ParamDef` has a name (at most 16 characters, as PARAM_VALUE allows), a
default, bounds, an integer flag and a *meaning* with a scale to SI units, so the
autopilot logic reads ``store.si("setpoint_timeout")`` whatever the autopilot calls it
(ArduPilot's WPNAV_SPEED is in cm/s, PX4's MPC_XY_CRUISE in m/s).

:class:`ParamProtocol` answers the PARAM_* messages of the MAVLink parameter protocol
from a vehicle's store (a mixin of :class:`sim.vehicle.Vehicle`).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["ParamDef", "ParamStore", "PARAMS", "encode_value", "decode_value", "ParamProtocol",
           "param_name", "profile_sysid"]


@dataclass(frozen=True)
class ParamDef:
    """One parameter: name, default, bounds, whether integer, meaning and SI scale."""

    name: str
    default: float
    lo: float
    hi: float
    integer: bool = False
    meaning: str | None = None
    """Key the autopilot logic reads it by, or None (stored only)."""
    scale: float = 1.0
    """SI value = value * scale."""


_ARDUPILOT = (
    ParamDef("SYSID_THISMAV", 1, 1, 255, True, "sysid"),
    ParamDef("SYSID_MYGCS", 255, 1, 255, True, "gcs_sysid"),
    ParamDef("GUID_TIMEOUT", 3.0, 0.1, 5.0, False, "setpoint_timeout"),
    ParamDef("FS_GCS_ENABLE", 0, 0, 7, True, "gcs_fs_enable"),
    ParamDef("FS_GCS_TIMEOUT", 5.0, 2.0, 120.0, False, "gcs_fs_timeout"),
    ParamDef("WPNAV_SPEED", 1000, 20, 2000, False, "wp_speed", 0.01),
    ParamDef("WPNAV_ACCEL", 250, 50, 500, False, "xy_accel_max", 0.01),
    ParamDef("PSC_JERK_XY", 5.0, 1.0, 20.0, False, "xy_jerk_max"),
    ParamDef("WPNAV_SPEED_UP", 250, 10, 1000, False, "climb_speed", 0.01),
    ParamDef("WPNAV_SPEED_DN", 150, 10, 500, False, "descent_speed", 0.01),
    ParamDef("LAND_SPEED", 50, 30, 200, False, "land_speed", 0.01),
    ParamDef("RTL_ALT", 1500, 200, 300000, False, "rtl_alt", 0.01),
    ParamDef("DISARM_DELAY", 10, 0, 127, True, "disarm_delay"),
    ParamDef("ARMING_CHECK", 1, 0, 0x7FFFFFFF, True, "arming_check"),
)

_PX4 = (
    ParamDef("MAV_SYS_ID", 1, 1, 250, True, "sysid"),
    ParamDef("COM_OF_LOSS_T", 1.0, 0.0, 60.0, False, "setpoint_timeout"),
    ParamDef("NAV_DLL_ACT", 0, 0, 6, True, "gcs_fs_enable"),
    ParamDef("COM_DL_LOSS_T", 10, 5, 300, True, "gcs_fs_timeout"),
    ParamDef("MPC_XY_CRUISE", 5.0, 3.0, 20.0, False, "wp_speed"),
    ParamDef("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, False, "xy_vel_max"),
    ParamDef("MPC_ACC_HOR", 3.0, 2.0, 15.0, False, "xy_accel_max"),
    ParamDef("MPC_JERK_AUTO", 4.0, 1.0, 80.0, False, "xy_jerk_max"),
    ParamDef("MPC_TKO_SPEED", 1.5, 1.0, 5.0, False, "climb_speed"),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, False, "descent_speed"),
    ParamDef("MPC_LAND_SPEED", 0.7, 0.6, 3.0, False, "land_speed"),
    ParamDef("RTL_RETURN_ALT", 60.0, 0.0, 150.0, False, "rtl_alt"),
    ParamDef("MIS_TAKEOFF_ALT", 2.5, 0.0, 200.0, False, "takeoff_alt"),
    ParamDef("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, False, "disarm_delay"),
    ParamDef("COM_ARM_WO_GPS", 1, 0, 2, True, None),
)

PARAMS: dict[str, tuple[ParamDef, ...]] = {"ardupilot": _ARDUPILOT, "px4": _PX4}
"""Parameter definitions by autopilot profile name."""


def encode_value(value: float, integer: bool, profile: str) -> tuple[float, int]:
    """(PARAM_VALUE float, MAV_PARAM_TYPE) of a value.

    ArduPilot sends every value as REAL32; PX4 sends integers as INT32 with the bytes of
    the int in the float field ("bytewise" encoding, as QGroundControl and MAVSDK expect).
    """
    if integer and profile == "px4":
        return struct.unpack("<f", struct.pack("<i", int(value)))[0], \
            mavlink2.MAV_PARAM_TYPE_INT32
    return float(value), mavlink2.MAV_PARAM_TYPE_REAL32


def decode_value(raw: float, param_type: int, integer: bool, profile: str) -> float:
    """Inverse of :func:`encode_value` for a PARAM_SET value."""
    if profile == "px4" and integer and param_type in (
            mavlink2.MAV_PARAM_TYPE_INT32, mavlink2.MAV_PARAM_TYPE_UINT32,
            mavlink2.MAV_PARAM_TYPE_INT16, mavlink2.MAV_PARAM_TYPE_UINT16,
            mavlink2.MAV_PARAM_TYPE_INT8, mavlink2.MAV_PARAM_TYPE_UINT8):
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


class ParamStore:
    """The parameter values of one vehicle (a profile's definitions, in order)."""

    def __init__(self, profile: str, overrides: dict[str, float] | None = None) -> None:
        self.profile = profile
        self.defs: tuple[ParamDef, ...] = PARAMS[profile]
        self._index = {d.name: i for i, d in enumerate(self.defs)}
        self._by_meaning = {d.meaning: d for d in self.defs if d.meaning}
        self.values: dict[str, float] = {d.name: float(d.default) for d in self.defs}
        for name, value in (overrides or {}).items():
            self.values[name] = float(value)

    def __len__(self) -> int:
        return len(self.defs)

    def index(self, name: str) -> int | None:
        """Position of ``name`` in the list, or None if unknown."""
        return self._index.get(name)

    def definition(self, name: str) -> ParamDef | None:
        i = self._index.get(name)
        return None if i is None else self.defs[i]

    def si(self, meaning: str) -> float:
        """The value of the parameter with ``meaning``, in SI units."""
        d = self._by_meaning[meaning]
        return self.values[d.name] * d.scale

    def name_of(self, meaning: str) -> str:
        return self._by_meaning[meaning].name

    def set(self, name: str, value: float) -> str | None:
        """Set ``name``; returns None when done, else why it was refused."""
        d = self.definition(name)
        if d is None:
            return "unknown parameter"
        if not math.isfinite(value):
            return "not a finite number"
        if d.integer:
            value = float(round(value))
        if not d.lo <= value <= d.hi:
            return f"out of range [{d.lo:g}, {d.hi:g}]"
        self.values[name] = float(value)
        return None


def profile_sysid(profile: str) -> str:
    """Name of the sysid parameter of the autopilot ``profile`` ("ardupilot" or "px4")."""
    return "SYSID_THISMAV" if profile == "ardupilot" else "MAV_SYS_ID"


def param_name(raw: Any) -> str:
    """A PARAM_* message's ``param_id`` (bytes or str, null-padded) as a name."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


class ParamProtocol:
    """PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET of :class:`sim.vehicle.Vehicle`
    (a mixin over its ``params``, a :class:`ParamStore`): answered by PARAM_VALUE on the
    asking channel, a change announced on every channel (``emit``)."""

    def _param_value(self, index: int) -> Any:
        d = self.params.defs[index]
        value, ptype = encode_value(self.params.values[d.name], d.integer, self.profile.name)
        return mavlink2.MAVLink_param_value_message(d.name.encode(), value, ptype,
                                                    len(self.params), index)

    def _on_param_request_list(self, msg: Any, channel: Any) -> None:
        for index in range(len(self.params)):
            channel.send(self._param_value(index))

    def _on_param_request_read(self, msg: Any, channel: Any) -> None:
        if msg.param_index >= 0:
            index = msg.param_index if msg.param_index < len(self.params) else None
        else:
            index = self.params.index(param_name(msg.param_id))
        if index is not None:
            channel.send(self._param_value(index))

    def _on_param_set(self, msg: Any, channel: Any) -> None:
        name = param_name(msg.param_id)
        d = self.params.definition(name)
        if d is None:
            self.statustext(f"Param {name} unknown"[:50], mavlink2.MAV_SEVERITY_WARNING)
            return
        value = decode_value(msg.param_value, msg.param_type, d.integer, self.profile.name)
        why = self.params.set(name, value)
        if why is not None:
            self.statustext(f"Param {name}: {why}"[:50], mavlink2.MAV_SEVERITY_WARNING)
        self._set_speeds()
        index = self.params.index(name)
        assert index is not None
        self.emit(self._param_value(index))
