"""Fast MAVLink 2 framing of the bridge's velocity setpoints (bit-identical to pymavlink).

Every vehicle gets a SET_POSITION_TARGET_LOCAL_NED about 14 times a vehicle second (the
10 Hz resends and each tick's burst copies): 3500 a second at 250 vehicles. pymavlink
builds a message object, a header object and a bytearray for each (about 12 us here);
:func:`velocity_frame` packs the one payload the bridge sends (velocity only, type_mask
3527, LOCAL_NED) with a precompiled :class:`struct.Struct`, adds the MAVLink 2 header and
the CRC (pymavlink's compiled ``mcrf4xx`` with the message's CRC_EXTRA): about 1.5 us. As
``sim/wire.py`` does for the simulator's telemetry (which the bridge may not import).
Signed links (``gcs --signing-key``) and a pymavlink without the compiled CRC fall back to
pymavlink's own ``pack``. ``tests/test_gcs_wire.py`` checks the frames byte for byte
against pymavlink, the oracle.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["velocity_frame", "velocity_message", "VELOCITY_MASK"]

M = mavlink2
VELOCITY_MASK = 3527
"""type_mask: position, acceleration, yaw and yaw rate ignored; velocity used."""

_CLS = M.MAVLink_set_position_target_local_ned_message
_PAYLOAD = _CLS.unpacker  # "<IfffffffffffHBBB": the fields in wire order
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_MSGID = _CLS.id
_EXTRA = bytes((_CLS.crc_extra,))
_mcrf4xx = getattr(M, "mcrf4xx", None)
if tuple(_CLS.ordered_fieldnames) != (  # the order the payload below is packed in
        "time_boot_ms", "x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw",
        "yaw_rate", "type_mask", "target_system", "target_component", "coordinate_frame"):
    _mcrf4xx = None  # pragma: no cover - another pymavlink: use its pack


def velocity_message(target_system: int, target_component: int, vn: float, ve: float,
                     time_boot_ms: int = 0) -> Any:
    """The pymavlink message :func:`velocity_frame` frames (the straightforward way)."""
    return _CLS(time_boot_ms & 0xFFFFFFFF, target_system, target_component,
                M.MAV_FRAME_LOCAL_NED, VELOCITY_MASK, 0.0, 0.0, 0.0, vn, ve, 0.0, 0.0, 0.0,
                0.0, 0.0, 0.0)


def velocity_frame(mav: Any, target_system: int, target_component: int, vn: float,
                   ve: float, time_boot_ms: int = 0) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED, LOCAL_NED, velocity only (vn, ve m/s, vd 0), framed
    from ``mav``'s system, component and current ``seq`` (not advanced): the bytes
    ``velocity_message(...).pack(mav)`` gives."""
    if _mcrf4xx is None or mav.signing.sign_outgoing:
        return velocity_message(target_system, target_component, vn, ve,
                                time_boot_ms).pack(mav)
    payload = _PAYLOAD.pack(time_boot_ms & 0xFFFFFFFF, 0.0, 0.0, 0.0, vn, ve, 0.0, 0.0, 0.0,
                            0.0, 0.0, 0.0, VELOCITY_MASK, target_system, target_component,
                            M.MAV_FRAME_LOCAL_NED)
    payload = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2 trims trailing zeros
    body = _HEADER.pack(253, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                        _MSGID & 0xFFFF, _MSGID >> 16) + payload
    return body + _CRC.pack(_mcrf4xx(body[1:] + _EXTRA, 0xFFFF))
