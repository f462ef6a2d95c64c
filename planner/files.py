"""Files: writing them so that a reader never sees half of one (temp file, then rename),
and reading a MAVLink 2 signing key that only its owner may read (the bridge's and the
simulator's ``--signing-key``)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from .errors import KeyFileError

__all__ = ["atomic_write", "read_key", "parse_key", "KEY_BYTES"]

KEY_BYTES = 32
"""A MAVLink 2 signing key's length, bytes."""


def atomic_write(path: str | os.PathLike[str], write: Callable[[str], None],
                 suffix: str = ".tmp") -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path`` (created mode 600, name ending
    in ``suffix``), then rename it to ``path``; on any failure the temporary file is
    removed and ``path`` is left as it was. Missing parent directories are created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def parse_key(data: bytes, where: str = "(key)") -> bytes:
    """32 raw bytes, or 64 hex characters (whitespace around them allowed) -> the 32-byte
    key; raises :class:`planner.errors.KeyFileError` naming ``where``, never the data."""
    if len(data) == KEY_BYTES:
        return bytes(data)
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise KeyFileError(where, "32 raw bytes or 64 hexadecimal characters")


def read_key(path: str | os.PathLike[str]) -> bytes:
    """The signing key in the file ``path``: a regular file that group and others cannot
    access (mode 600, as ssh asks of a private key). Raises KeyFileError naming the file,
    never showing its content."""
    name = os.fspath(path)
    try:
        st = os.stat(name)
        if not os.path.isfile(name):
            raise KeyFileError(name, "a regular file")
        if st.st_mode & 0o077:
            raise KeyFileError(name, f"a file only its owner can access (mode is "
                               f"{st.st_mode & 0o777:03o}; chmod 600 {name})")
        with open(name, "rb") as fh:
            data = fh.read(4097)
    except OSError as exc:
        raise KeyFileError(name, f"a readable key file ({exc.strerror or exc})") from None
    return parse_key(data, name)

