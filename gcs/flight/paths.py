"""Output paths checked before a flight (bad input gets one line, status 2).

A recording (``--record``) or run file (``--save-run``) that cannot be written would
only fail after the flight; :func:`check_output_path` refuses it before anything opens.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import GcsConfigError

__all__ = ["check_output_path"]


def check_output_path(flag: str, path: str | os.PathLike, suffix: str = "") -> Path:
    """``path`` as a :class:`Path` if a file can be created there: not a directory, the
    nearest existing parent a writable directory, and (with ``suffix``) ending in it;
    raises :class:`GcsConfigError` naming ``flag``."""
    p = Path(path)
    if str(path).strip() == "" or p.is_dir():
        raise GcsConfigError(flag, str(path), "a file path (not a directory)")
    if suffix and p.suffix != suffix:
        raise GcsConfigError(flag, str(path), f"a {suffix} file path")
    parent = p.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise GcsConfigError(flag, str(path), f"a path in a writable directory ({parent} "
                             "is not)")
    if p.exists() and not os.access(p, os.W_OK):
        raise GcsConfigError(flag, str(path), "a writable file")
    return p
