"""Fast MAVLink 2 framing of telemetry (bit-identical to pymavlink's ``msg.pack``).

pymavlink builds a message object, a header object and a bytearray per message; for the
few messages streamed at 10 Hz by every vehicle that is most of the simulator's CPU. Here
a message is a pymavlink message *class* plus its constructor arguments (in ``fieldnames``
order); :func:`pack_fields` permutes them to wire order, packs with the class's own
``struct``, trims trailing zeros (MAVLink 2), adds the header and the CRC (with the class's
CRC_EXTRA). Messages with array fields fall back to pymavlink. Unsigned frames only.
"""

from __future__ import annotations

import inspect
import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["pack_fields"]

_HEADER = struct.Struct("<BBBBBBBHB")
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
    header = _HEADER.pack(253, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                          msgid & 0xFFFF, msgid >> 16)
    body = header + payload
    return body + _CRC.pack(_mcrf4xx(body[1:] + extra, 0xFFFF))
