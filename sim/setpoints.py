"""Setpoints: SET_POSITION_TARGET_* parsed into the vehicle's local frame, and flown.

:meth:`Setpoints.parse_setpoint` turns a SET_POSITION_TARGET_LOCAL_NED or _GLOBAL_INT
into (x, y, z, vx, vy, vz) in the vehicle's local NED frame (m, m/s) and a normalised
type_mask, or refuses it (:class:`SetpointRejected`); :meth:`Setpoints._setpoint` applies
the autopilot's rules (mode, armed, on the ground) and writes the vehicle's row of the
:class:`sim.physics.Fleet`. The type_mask bits are :mod:`sim.typemask`'s.

A mixin of :class:`sim.vehicle.Vehicle`: it uses the vehicle's ``fleet``, ``index``,
``params``, ``profile``, ``mode``, ``geo``, ``home_amsl``, ``target``, ``target_mask``,
``last_setpoint``, ``counters`` and its ``_warn_once`` and ``local_ned``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .physics import HOLD, POS, VEL
from .typemask import (
    IGNORE_ACC,
    IGNORE_POS,
    IGNORE_VEL,
    IGNORE_YAW,
    VX_IGNORE,
    VY_IGNORE,
    VZ_IGNORE,
    X_IGNORE,
    Y_IGNORE,
    Z_IGNORE,
)

__all__ = ["SetpointRejected", "Setpoints", "ABSURD_POSITION"]

M = mavlink2
_LOCAL_FRAMES = {M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                 M.MAV_FRAME_BODY_OFFSET_NED}
_GLOBAL_FRAMES = {
    M.MAV_FRAME_GLOBAL: "amsl", M.MAV_FRAME_GLOBAL_INT: "amsl",
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT: "rel", M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: "rel",
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT: "rel", M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: "rel",
}
ABSURD_POSITION = 1e6
"""Position targets farther than this (m) are refused."""
_ABSURD_VELOCITY = 1e6
"""Velocity setpoints faster than this (m/s) are refused (the model clips the rest)."""


class SetpointRejected(Exception):
    """Internal: why a setpoint message was not used (``reason``)."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


class Setpoints:
    """The SET_POSITION_TARGET_* handlers of :class:`sim.vehicle.Vehicle` (a mixin)."""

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
            climb = ((mask & VZ_IGNORE) == 0 and target[5] < -0.1) or \
                ((mask & Z_IGNORE) == 0 and -target[2] > 0.5)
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
        pos_used = (mask & (X_IGNORE | Y_IGNORE)) == 0
        vel_used = (mask & (VX_IGNORE | VY_IGNORE)) == 0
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
        if (mask & Z_IGNORE) == 0:
            f.vz_mode[i] = False
            f.alt_cmd[i] = -t[2]
        elif (mask & VZ_IGNORE) == 0:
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
        used = _fields_used(mask)
        x_used, z_used, vx_used, vz_used = used
        _check_finite(msg, glob, used)
        here = self.local_ned()
        if glob:
            x, y, z, vx, vy, vz = self._global_target(msg, used)
        else:
            x, y, z, vx, vy, vz = self._local_target(msg, here)
        if x_used and math.hypot(x, y) > ABSURD_POSITION:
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
        norm = mask & (IGNORE_POS | IGNORE_VEL) | IGNORE_ACC | IGNORE_YAW
        return np.array([x, y, z, vx, vy, vz]), norm

    def _global_target(self, msg: Any, used: tuple[bool, bool, bool, bool]) -> tuple[float, ...]:
        """The used fields of a SET_POSITION_TARGET_GLOBAL_INT in the local frame (the rest
        0): (x, y, z, vx, vy, vz) m, m/s."""
        x_used, z_used, vx_used, vz_used = used
        frame = int(msg.coordinate_frame)
        if frame not in _GLOBAL_FRAMES:
            raise SetpointRejected(f"frame {frame} unsupported")
        x = y = z = vx = vy = vz = 0.0
        if x_used:
            ne = self.geo.to_ne(msg.lat_int * 1e-7, msg.lon_int * 1e-7) - self.fleet.home[self.i]
            x, y = float(ne[0]), float(ne[1])
        if z_used:
            alt = float(msg.alt)
            z = -(alt - self.home_amsl if _GLOBAL_FRAMES[frame] == "amsl" else alt)
        if vx_used:
            vx, vy = float(msg.vx), float(msg.vy)
        if vz_used:
            vz = float(msg.vz)
        return x, y, z, vx, vy, vz

    def _local_target(self, msg: Any, here: tuple[float, float, float]) -> tuple[float, ...]:
        """Every field of a SET_POSITION_TARGET_LOCAL_NED in the local frame (body frames
        turned by the yaw, offset frames from ``here``): (x, y, z, vx, vy, vz) m, m/s."""
        frame = int(msg.coordinate_frame)
        if frame not in _LOCAL_FRAMES:
            raise SetpointRejected(f"frame {frame} unsupported")
        x, y, z = float(msg.x), float(msg.y), float(msg.z)
        vx, vy, vz = float(msg.vx), float(msg.vy), float(msg.vz)
        if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            yaw = float(self.fleet.yaw[self.i])
            c, s = math.cos(yaw), math.sin(yaw)
            x, y = c * x - s * y, s * x + c * y
            vx, vy = c * vx - s * vy, s * vx + c * vy
        if frame != M.MAV_FRAME_LOCAL_NED:
            x, y, z = x + here[0], y + here[1], z + here[2]
        return x, y, z, vx, vy, vz


def _fields_used(mask: int) -> tuple[bool, bool, bool, bool]:
    """Whether a type_mask uses (x and y, z, vx and vy, vz); raises
    :class:`SetpointRejected` for what the simulator does not fly."""
    x_used, y_used = (mask & X_IGNORE) == 0, (mask & Y_IGNORE) == 0
    z_used = (mask & Z_IGNORE) == 0
    vx_used, vy_used = (mask & VX_IGNORE) == 0, (mask & VY_IGNORE) == 0
    vz_used = (mask & VZ_IGNORE) == 0
    if x_used != y_used or vx_used != vy_used:
        raise SetpointRejected("x and y must be used together")
    if not (x_used or z_used or vx_used or vz_used):
        if (mask & IGNORE_ACC) != IGNORE_ACC:
            raise SetpointRejected("acceleration targets unsupported")
        if (mask & IGNORE_YAW) != IGNORE_YAW:
            raise SetpointRejected("yaw-only targets unsupported")
        raise SetpointRejected("every field ignored")
    return x_used, z_used, vx_used, vz_used


def _check_finite(msg: Any, glob: bool, used: tuple[bool, bool, bool, bool]) -> None:
    """Raise :class:`SetpointRejected` if a used field of ``msg`` is not finite."""
    x_used, z_used, vx_used, vz_used = used
    values = []
    if x_used:
        values += [msg.lat_int, msg.lon_int] if glob else [msg.x, msg.y]
    if z_used:
        values.append(msg.alt if glob else msg.z)
    if vx_used:
        values += [msg.vx, msg.vy]
    if vz_used:
        values.append(msg.vz)
    if not all(math.isfinite(v) for v in values):
        raise SetpointRejected("non-finite value")
