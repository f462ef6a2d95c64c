"""Fast MAVLink 2 framing of the bridge's velocity setpoints (bit-identical to pymavlink).

Every vehicle gets a SET_POSITION_TARGET_LOCAL_NED about 14 times a vehicle second (the
10 Hz resends and each tick's burst copies): 3500 a second at 250 vehicles. pymavlink
builds a message object, a header object and a bytearray for each (about 12 us here);
:func:`velocity_frame` packs the one payload the bridge sends (velocity only, type_mask
3527, LOCAL_NED) with a precompiled :class:`struct.Struct`, adds the MAVLink 2 header and
the CRC (pymavlink's compiled ``mcrf4xx`` with the message's CRC_EXTRA): about 1.5 us. As
``sim/wire.py`` does for the simulator's telemetry (which the bridge may not import).

The other way, every vehicle's GLOBAL_POSITION_INT (10 Hz each, most of what the bridge
receives) costs pymavlink's parser about 30 us (a Python loop over the frame's header,
a message object, ...). :func:`parse_datagram` splits a datagram into its MAVLink 2
frames by their length bytes, decodes each clean unsigned GLOBAL_POSITION_INT itself
(the CRC checked, the payload unpacked with pymavlink's own struct into a small
:class:`Position`) and hands every other frame, in order, to the link's pymavlink
parser; anything it does not recognise as a whole frame (MAVLink 1, garbage, a frame
cut short, bytes the parser still holds) goes to the parser from there on, so what
pymavlink would have made of it is unchanged.
Signed links (``gcs --signing-key``) and a pymavlink without the compiled CRC fall back to
pymavlink's own ``pack``. ``tests/test_gcs_wire.py`` checks the frames byte for byte
against pymavlink, the oracle.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["velocity_frame", "velocity_message", "VELOCITY_MASK", "Position", "parse_datagram"]

M = mavlink2
VELOCITY_MASK = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
"""type_mask 3527: position, acceleration, yaw and yaw rate ignored; velocity used."""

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


_GPI = M.MAVLink_global_position_int_message
_GPI_ID = _GPI.id
_GPI_EXTRA = bytes((_GPI.crc_extra,))
_GPI_UNPACK = _GPI.unpacker.unpack  # "<IiiiihhhH", 28 bytes
_GPI_UNPACK_FROM = _GPI.unpacker.unpack_from
_GPI_LEN = _GPI.unpacker.size
_GPI_ORDER = ("time_boot_ms", "lat", "lon", "alt", "relative_alt", "vx", "vy", "vz", "hdg")
_FAST_GPI = _mcrf4xx is not None and tuple(_GPI.ordered_fieldnames) == _GPI_ORDER


class Position:
    """A GLOBAL_POSITION_INT decoded by :func:`parse_datagram`: its fields and the parts of
    pymavlink's message interface the bridge uses."""

    __slots__ = ("time_boot_ms", "lat", "lon", "alt", "relative_alt", "vx", "vy", "vz",
                 "hdg", "_sys", "_comp", "_seq")

    def __init__(self, fields: tuple, sysid: int, compid: int, seq: int) -> None:
        (self.time_boot_ms, self.lat, self.lon, self.alt, self.relative_alt, self.vx,
         self.vy, self.vz, self.hdg) = fields
        self._sys, self._comp, self._seq = sysid, compid, seq

    def get_msgId(self) -> int:  # noqa: N802 (pymavlink's names)
        return _GPI_ID

    def get_type(self) -> str:
        return "GLOBAL_POSITION_INT"

    def get_srcSystem(self) -> int:  # noqa: N802
        return self._sys

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._comp

    def get_seq(self) -> int:
        return self._seq

    def __repr__(self) -> str:
        return "GLOBAL_POSITION_INT {" + ", ".join(
            f"{k} : {getattr(self, k)}" for k in _GPI_ORDER) + "}"


def parse_datagram(parser: Any, data: bytes) -> list:
    """The messages of one datagram, in order: clean unsigned GLOBAL_POSITION_INT frames
    decoded here, everything else by ``parser`` (a pymavlink ``MAVLink``; see the module
    docstring). Raises what ``parser.parse_buffer`` raises."""
    if not _FAST_GPI:
        return parser.parse_buffer(data) or []
    out: list = []
    o, n = 0, len(data)
    view = memoryview(data)
    crc16 = _mcrf4xx
    while o < n:
        if n - o < 12 or data[o] != 253 or parser.buf_len():
            break
        length = data[o + 1]
        size = 12 + length + (13 if data[o + 2] & 1 else 0)
        if o + size > n:
            break
        if data[o + 7] == _GPI_ID and not (data[o + 8] or data[o + 9] or data[o + 2]) \
                and length <= _GPI_LEN:
            end = o + size
            if crc16(_GPI_EXTRA, crc16(view[o + 1:end - 2], 0xFFFF)) == \
                    data[end - 2] | data[end - 1] << 8:
                if length == _GPI_LEN:
                    fields = _GPI_UNPACK_FROM(data, o + 10)
                else:  # MAVLink 2 trims trailing zeros
                    fields = _GPI_UNPACK(bytes(view[o + 10:end - 2]) + bytes(_GPI_LEN - length))
                out.append(Position(fields, data[o + 5], data[o + 6], data[o + 4]))
                o = end
                continue
        msgs = parser.parse_buffer(data[o:o + size])
        if msgs:
            out.extend(msgs)
        o += size
    if o < n:
        msgs = parser.parse_buffer(data[o:])
        if msgs:
            out.extend(msgs)
    return out
