"""Fast MAVLink 2 framing of telemetry (bit-identical to pymavlink's ``msg.pack``).

pymavlink builds a message object, a header object and a bytearray per message; for the
few messages streamed at 10 Hz by every vehicle that is most of the simulator's CPU. Here
a message is a pymavlink message *class* plus its constructor arguments (in ``fieldnames``
order); :func:`pack_fields` permutes them to wire order, packs with the class's own
``struct``, trims trailing zeros (MAVLink 2), adds the header and the CRC (with the class's
CRC_EXTRA). Messages with array fields fall back to pymavlink. Unsigned frames only.

Receiving, :func:`parse_datagram` decodes the ground station's velocity setpoints itself
and leaves every other frame to pymavlink's parser, in order.
"""

from __future__ import annotations

import inspect
import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["pack_fields", "Setpoint", "parse_datagram"]

_HEADER = struct.Struct("<BBBBBBBHB")
_STX = mavlink2.PROTOCOL_MARKER_V2
_SIGNED = mavlink2.MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN = mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN
_CRC = struct.Struct("<H")
_mcrf4xx = getattr(mavlink2, "mcrf4xx", None)
_SPECS: dict[type, tuple[Any, ...] | None] = {}


def _spec(cls: type) -> tuple[Any, ...] | None:
    try:
        return _SPECS[cls]
    except KeyError:
        pass
    spec: tuple[Any, ...] | None = None
    if _mcrf4xx is not None and not any(cls.array_lengths):
        perm = tuple(cls.fieldnames.index(name) for name in cls.ordered_fieldnames)
        params = list(inspect.signature(cls.__init__).parameters.values())[1:]
        defaults = tuple(p.default for p in params)  # extension fields have defaults
        identity = perm == tuple(range(len(perm)))
        spec = (cls.id, cls.crc_extra, cls.unpacker, None if identity else perm, defaults,
                len(perm), bytes((cls.crc_extra,)))
    _SPECS[cls] = spec
    return spec


def pack_fields(cls: type, args: tuple, mav: Any) -> bytes:
    """The frame of ``cls(*args)`` from ``mav``'s system, component and current ``seq``
    (not advanced)."""
    spec = _spec(cls)
    if spec is None or mav.signing.sign_outgoing:
        return cls(*args).pack(mav)
    msgid, _, packer, perm, defaults, nfields, extra = spec
    if len(args) < nfields:
        args = args + defaults[len(args):]
    try:
        payload = packer.pack(*args) if perm is None else packer.pack(*[args[k] for k in perm])
    except (struct.error, TypeError):
        return cls(*args).pack(mav)
    payload = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2 trims trailing zeros
    header = _HEADER.pack(_STX, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                          msgid & 0xFFFF, msgid >> 16)
    body = header + payload
    return body + _CRC.pack(_mcrf4xx(body[1:] + extra, 0xFFFF))


# ---------------------------------------------------------------- receiving
_SP = mavlink2.MAVLink_set_position_target_local_ned_message
_SP_ID = _SP.id
_SP_EXTRA = bytes((_SP.crc_extra,))
_SP_LEN = _SP.unpacker.size
_SP_UNPACK = _SP.unpacker.unpack
_SP_UNPACK_FROM = _SP.unpacker.unpack_from
_SP_NAMES = tuple(_SP.ordered_fieldnames)
_FAST_SP = _mcrf4xx is not None and not any(_SP.array_lengths)


class Setpoint:
    """A SET_POSITION_TARGET_LOCAL_NED decoded by :func:`parse_datagram`: its fields (wire
    order) and the parts of pymavlink's message interface the simulator uses."""

    __slots__ = _SP_NAMES + ("_sys", "_comp", "_seq")

    def __init__(self, fields: tuple, sysid: int, compid: int, seq: int) -> None:
        for name, x in zip(_SP_NAMES, fields, strict=True):
            setattr(self, name, x)
        self._sys, self._comp, self._seq = sysid, compid, seq

    def get_msgId(self) -> int:  # noqa: N802 (pymavlink's names)
        return _SP_ID

    def get_type(self) -> str:
        return "SET_POSITION_TARGET_LOCAL_NED"

    def get_srcSystem(self) -> int:  # noqa: N802
        return self._sys

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._comp

    def get_seq(self) -> int:
        return self._seq


def parse_datagram(parser: Any, data: bytes) -> list:
    """The messages of one datagram, in order: clean unsigned SET_POSITION_TARGET_LOCAL_NED
    frames (the ground station's setpoints, most of what the simulator receives: pymavlink
    spends ~30 us on each) decoded here, with their CRC checked; every other frame, in
    order, by ``parser`` (a pymavlink ``MAVLink``), and anything that is not a whole
    MAVLink 2 frame (or bytes the parser still holds) to it from there on. The same
    messages as ``parser.parse_buffer(data)`` (tests/test_sim_wire.py)."""
    if not _FAST_SP:  # pragma: no cover
        return parser.parse_buffer(data) or []
    out: list = []
    o, n = 0, len(data)
    view = memoryview(data)
    crc16 = _mcrf4xx
    while o < n:
        if n - o < 12 or data[o] != _STX or parser.buf_len():
            break
        length = data[o + 1]
        size = 12 + length + (_SIGNATURE_LEN if data[o + 2] & _SIGNED else 0)
        if o + size > n:
            break
        if data[o + 7] == _SP_ID and not (data[o + 8] or data[o + 9] or data[o + 2]) \
                and length <= _SP_LEN:
            end = o + size
            if crc16(_SP_EXTRA, crc16(view[o + 1:end - 2], 0xFFFF)) == \
                    data[end - 2] | data[end - 1] << 8:
                if length == _SP_LEN:
                    fields = _SP_UNPACK_FROM(data, o + 10)
                else:  # MAVLink 2 trims trailing zeros
                    fields = _SP_UNPACK(bytes(view[o + 10:end - 2]) + bytes(_SP_LEN - length))
                out.append(Setpoint(fields, data[o + 5], data[o + 6], data[o + 4]))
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
