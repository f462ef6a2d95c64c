"""MAVLink 2 signing of everything the bridge sends: ``--signing-key FILE``.

With a key, every link's encoder signs every frame (SHA-256 signature, MAVLink 2): the
link id of link k (in ``--connect`` order, the ``--sitl`` link first) is k, so two
links of the same bridge are distinct signing streams; the timestamp (10 us units since
2015-01-01) is taken from the wall clock before each frame and never goes backwards
(pymavlink adds 1 per frame), so a bridge restarted with the same key is a newer stream
than the one it replaces and an autopilot does not take its frames for replays.

Key file (:func:`load_key`): exactly 32 raw bytes, or 64 hexadecimal characters
(surrounding whitespace allowed: ``openssl rand -hex 32 > key; chmod 600 key``); a file
readable or writable by group or others is refused. The key is never logged, printed or
recorded: errors name the file, not its content.

Received frames are verified too (:class:`SignatureCheck`, one per bridge, across links
and addresses): only frames signed with the key and newer than the last one of their
stream (link id, sysid, compid; a new stream at most 60 s behind the wall clock) reach
the fleet, so nobody can feed the planner forged positions or redirect a vehicle's
setpoints to another address by speaking in its name. Rejected frames are counted by kind
(``unsigned``, ``bad_signature``, ``replayed``). ``verify=False`` turns this off.

``allow_unsigned`` (``gcs --allow-unsigned``, as MAVProxy's ``signing`` module allows
unsigned packets): for vehicles that do not sign their telemetry yet. Unsigned frames are
let through and counted (``unsigned_accepted``), except from a system (sysid, compid)
already heard signed, so a vehicle that signs cannot be spoken for unsigned; signed frames
are still checked. The bridge still signs everything it sends. Anyone on the link can then
feed the planner forged positions of a vehicle that does not sign: a migration aid, not a
mode to fly in.
"""

from __future__ import annotations

import hashlib
import logging
import os
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from planner import files
from planner.errors import KeyFileError
from planner.files import KEY_BYTES

from ..errors import GcsError

__all__ = ["KEY_BYTES", "SIGNING_EPOCH", "STALE_LIMIT", "SigningKeyError", "SigningConfig",
           "SignatureCheck", "load_key", "parse_key", "signing_time", "enable_signing"]

log = logging.getLogger("gcs")

SIGNING_EPOCH = 1420070400.0
"""2015-01-01T00:00:00Z, Unix s: the origin of MAVLink signing timestamps."""
STALE_LIMIT = 60.0
"""A new stream more than this far (s) behind the wall clock is a replay."""
_TS = struct.Struct("<IH")


class SigningKeyError(GcsError, ValueError):
    """The signing key file cannot be used. Attributes: ``path``, ``reason``."""

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"--signing-key {path}: {reason}")


@dataclass(frozen=True)
class SigningConfig:
    """A loaded signing key (validated; never shown in a repr)."""

    key: bytes = field(repr=False)
    """The 32-byte secret key."""
    source: str = ""
    """The file it came from (for messages)."""

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes) or len(self.key) != KEY_BYTES:
            raise SigningKeyError(self.source or "(key)", f"expected {KEY_BYTES} bytes")


def signing_time(now: float | None = None) -> int:
    """Signing timestamp of Unix time ``now`` (default: the wall clock), 10 us units."""
    t = time.time() if now is None else now
    return max(0, int((t - SIGNING_EPOCH) * 100_000))


def parse_key(data: bytes, where: str = "(key)") -> bytes:
    """32 raw bytes, or 64 hex characters -> the key (:func:`planner.files.parse_key`);
    raises :class:`SigningKeyError`."""
    try:
        return files.parse_key(data, where)
    except KeyFileError as exc:
        raise SigningKeyError(exc.path, f"expected {exc.expected}") from None


def load_key(path: str | os.PathLike) -> SigningConfig:
    """Read and check a key file (see the module docstring; :func:`planner.files.read_key`)."""
    try:
        return SigningConfig(files.read_key(path), os.fspath(path))
    except KeyFileError as exc:
        raise SigningKeyError(exc.path, f"expected {exc.expected}") from None


class SignatureCheck:
    """Accepts only correctly signed, fresh frames (see the module docstring).

    ``counters``: ``accepted``, ``unsigned``, ``bad_signature``, ``replayed``."""

    def __init__(self, key: bytes, allow_unsigned: bool = False) -> None:
        self._key = bytes(key)
        self.allow_unsigned = bool(allow_unsigned)
        """Let unsigned frames through (see the module docstring)."""
        self.streams: dict[tuple[int, int, int], int] = {}
        """(link id, sysid, compid) -> last accepted timestamp (10 us units)."""
        self.signed: set[tuple[int, int]] = set()
        """(sysid, compid) of every system heard signed."""
        self.counters = {"accepted": 0, "unsigned": 0, "bad_signature": 0, "replayed": 0}
        if self.allow_unsigned:
            self.counters["unsigned_accepted"] = 0

    def __repr__(self) -> str:  # never show the key
        return f"SignatureCheck({self.counters})"

    def check(self, msg: Any) -> bool:
        """True if ``msg`` (a decoded pymavlink message) is signed with the key and fresh;
        the signature is checked before the stream's timestamp is recorded."""
        buf = bytes(msg.get_msgbuf())
        hdr = msg.get_header()
        if not (hdr.incompat_flags & 0x01) or len(buf) < 25 or buf[0] != 0xFD:
            if self.allow_unsigned and (hdr.srcSystem, hdr.srcComponent) not in self.signed:
                self.counters["unsigned_accepted"] += 1
                if self.counters["unsigned_accepted"] == 1:
                    log.warning("signing: accepting unsigned frames (--allow-unsigned) from "
                                "systems that do not sign; counting them")
                return True
            return self._reject("unsigned")
        if hashlib.sha256(self._key + buf[:-6]).digest()[:6] != buf[-6:]:
            return self._reject("bad_signature")
        lo, hi = _TS.unpack(buf[-12:-6])
        stamp = lo | (hi << 32)
        key = (buf[-13], hdr.srcSystem, hdr.srcComponent)
        last = self.streams.get(key)
        if (stamp <= last) if last is not None else \
                stamp + int(STALE_LIMIT * 100_000) < signing_time():
            return self._reject("replayed")
        self.streams[key] = stamp
        self.signed.add((hdr.srcSystem, hdr.srcComponent))
        self.counters["accepted"] += 1
        return True

    def _reject(self, kind: str) -> bool:
        self.counters[kind] += 1
        if self.counters[kind] == 1:
            log.warning("signing: dropped a received frame (%s); counting further ones",
                        kind.replace("_", " "))
        return False


def enable_signing(links: Any, cfg: SigningConfig, verify: bool = True,
                   allow_unsigned: bool = False) -> SignatureCheck | None:
    """Sign every frame sent on every link of ``links`` (a :class:`gcs.mavlink.link.LinkManager`)
    and, with ``verify``, drop every received frame that is not signed with the key and
    fresh (``allow_unsigned``: unsigned ones pass, see the module docstring); returns the
    :class:`SignatureCheck` (None without ``verify``).

    Each link's encoder gets the key, ``sign_outgoing``, link id = its index, and an
    ``encode`` that first brings the timestamp up to the wall clock (never back)."""
    gate = SignatureCheck(cfg.key, allow_unsigned) if verify else None
    for k, link in enumerate(links.links):
        if gate is not None:
            link.on_message = _verified(link.on_message, gate)
        sig = link.mav.signing
        sig.secret_key = cfg.key
        sig.sign_outgoing = True
        sig.link_id = k & 0xFF
        sig.timestamp = signing_time()
        link.encode = _timestamped(link)
    links.signature_check = gate
    return gate


def _verified(on_message: Any, gate: SignatureCheck) -> Any:
    def on_signed_message(link: Any, addr: Any, msg: Any) -> None:
        if gate.check(msg):
            on_message(link, addr, msg)
    return on_signed_message


def _timestamped(link: Any) -> Any:
    encode = link.encode
    sig = link.mav.signing

    def encode_signed(msg: Any) -> bytes:
        now = signing_time()
        if now > sig.timestamp:
            sig.timestamp = now
        return encode(msg)
    encode_signed.__doc__ = encode.__doc__
    return encode_signed
