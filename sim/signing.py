"""MAVLink 2 signing on the simulator's receive path: ``--signing-key FILE``.

With a key, every frame a vehicle receives must carry a valid signature (SHA-256 of the
key and the frame, first 6 bytes) with a timestamp newer than the last one accepted from
the same stream (link id, sysid, compid); anything else is dropped before the autopilot
sees it and counted by kind:

* ``unsigned`` - no signature block;
* ``bad_signature`` - a signature that does not match the key (a wrong key, a forged or
  corrupted frame);
* ``replayed`` - a correct signature with a timestamp not newer than the stream's last
  (a captured frame sent again), or a new stream starting more than ``STALE_LIMIT`` s
  behind the simulator's signing clock (an old capture).

The signature is checked *before* the timestamp is recorded (pymavlink's own
``check_signature`` records the stream timestamp first, so one forged frame with a huge
timestamp would lock the real ground station out; here it cannot). One
:class:`SigningGate` serves every link and every remote address of the simulator, so a
frame replayed from another address or port is still a replay.

Key file (:func:`load_key`): exactly 32 raw bytes, or 64 hexadecimal characters
(surrounding whitespace allowed); the file must not be readable or writable by group or
others (``chmod 600``). The key is never printed: errors name the file, not its content.
"""

from __future__ import annotations

import hashlib
import os
import struct
import time
from collections.abc import Callable
from typing import Any

from planner import files
from planner.errors import KeyFileError
from planner.files import KEY_BYTES

from .errors import SimConfigError

__all__ = ["KEY_BYTES", "STALE_LIMIT", "SIGNING_EPOCH", "load_key", "parse_key",
           "signing_time", "SigningGate"]

STALE_LIMIT = 60.0
"""A new stream whose first timestamp is more than this many s behind the signing clock
is refused (the MAVLink 2 rule), s."""
SIGNING_EPOCH = 1420070400.0
"""2015-01-01T00:00:00Z as a Unix time, s: MAVLink signing timestamps count 10 us units
from here."""
_IFLAG_SIGNED = 0x01
_TS = struct.Struct("<IH")


def signing_time(now: float | None = None) -> int:
    """A signing timestamp (10 us units since 2015-01-01) of Unix time ``now`` (default:
    the wall clock)."""
    t = time.time() if now is None else now
    return max(0, int((t - SIGNING_EPOCH) * 100_000))


def parse_key(data: bytes, where: str = "key") -> bytes:
    """32 raw bytes, or 64 hex characters -> the 32-byte key
    (:func:`planner.files.parse_key`); raises SimConfigError."""
    try:
        return files.parse_key(data, where)
    except KeyFileError as exc:
        raise SimConfigError("--signing-key", exc.path, exc.expected) from None


def load_key(path: str | os.PathLike) -> bytes:
    """Read and check a key file (see the module docstring; :func:`planner.files.read_key`);
    raises SimConfigError naming the file, never showing its content."""
    try:
        return files.read_key(path)
    except KeyFileError as exc:
        raise SimConfigError("--signing-key", exc.path, exc.expected) from None


class SigningGate:
    """Checks the signature of every received message (see the module docstring).

    ``counters``: ``accepted``, ``unsigned``, ``bad_signature``, ``replayed``.
    """

    def __init__(self, key: bytes, clock: Callable[[], int] = signing_time) -> None:
        if len(key) != KEY_BYTES:
            raise SimConfigError("signing_key", f"{len(key)} bytes", "32 bytes")
        self._key = bytes(key)
        self._clock = clock
        self.streams: dict[tuple[int, int, int], int] = {}
        """(link id, sysid, compid) -> last accepted timestamp (10 us units)."""
        self.counters = {"accepted": 0, "unsigned": 0, "bad_signature": 0, "replayed": 0}

    def __repr__(self) -> str:  # never show the key
        return f"SigningGate({self.counters})"

    def check(self, msg: Any) -> bool:
        """True if ``msg`` (a decoded pymavlink message) is correctly signed and fresh."""
        buf = bytes(msg.get_msgbuf())
        hdr = msg.get_header()
        if not (hdr.incompat_flags & _IFLAG_SIGNED) or len(buf) < 13 + 12 or buf[0] != 0xFD:
            self.counters["unsigned"] += 1
            return False
        digest = hashlib.sha256(self._key + buf[:-6]).digest()[:6]
        if digest != buf[-6:]:
            self.counters["bad_signature"] += 1
            return False
        lo, hi = _TS.unpack(buf[-12:-6])
        stamp = lo | (hi << 32)
        key = (buf[-13], hdr.srcSystem, hdr.srcComponent)
        last = self.streams.get(key)
        if last is not None:
            if stamp <= last:
                self.counters["replayed"] += 1
                return False
        elif stamp + int(STALE_LIMIT * 100_000) < self._clock():
            self.counters["replayed"] += 1
            return False
        self.streams[key] = stamp
        self.counters["accepted"] += 1
        return True
