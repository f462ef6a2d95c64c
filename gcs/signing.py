"""MAVLink 2 signing of everything the bridge sends (issue 7): ``--signing-key FILE``.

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

Telemetry received is not verified here (the parsers decode signed and unsigned frames
alike); the vehicles are what must refuse unsigned commands.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any

from .errors import GcsError

__all__ = ["KEY_BYTES", "SIGNING_EPOCH", "SigningKeyError", "SigningConfig", "load_key",
           "parse_key", "signing_time", "enable_signing"]

KEY_BYTES = 32
"""Length of a MAVLink 2 signing key, bytes."""
SIGNING_EPOCH = 1420070400.0
"""2015-01-01T00:00:00Z, Unix s: the origin of MAVLink signing timestamps."""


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
    """32 raw bytes, or 64 hex characters -> the key; raises :class:`SigningKeyError`."""
    if len(data) == KEY_BYTES:
        return bytes(data)
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningKeyError(where, "expected 32 raw bytes or 64 hexadecimal characters")


def load_key(path: str | os.PathLike) -> SigningConfig:
    """Read and check a key file (see the module docstring)."""
    name = os.fspath(path)
    try:
        st = os.stat(name)
        if not os.path.isfile(name):
            raise SigningKeyError(name, "not a regular file")
        if st.st_mode & 0o077:
            raise SigningKeyError(name, f"group or others may access it (mode "
                                  f"{st.st_mode & 0o777:03o}); chmod 600 {name}")
        with open(name, "rb") as fh:
            data = fh.read(4097)
    except OSError as exc:
        raise SigningKeyError(name, f"cannot read it ({exc.strerror or exc})") from None
    return SigningConfig(parse_key(data, name), name)


def enable_signing(links: Any, cfg: SigningConfig) -> None:
    """Sign every frame sent on every link of ``links`` (a :class:`gcs.link.LinkManager`).

    Each link's encoder gets the key, ``sign_outgoing``, link id = its index, and an
    ``encode`` that first brings the timestamp up to the wall clock (never back)."""
    for k, link in enumerate(links.links):
        sig = link.mav.signing
        sig.secret_key = cfg.key
        sig.sign_outgoing = True
        sig.link_id = k & 0xFF
        sig.timestamp = signing_time()
        link.encode = _timestamped(link)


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
