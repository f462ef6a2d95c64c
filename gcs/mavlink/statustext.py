"""Reassembly of chunked STATUSTEXTs (MAVLink 2 ``id`` / ``chunk_seq``).

PX4 (and recent ArduPilot) split a text longer than 50 bytes into 50-byte chunks that share
a non-zero ``id`` and count ``chunk_seq`` from 0; a chunk shorter than 50 bytes (the rest of
its field null) is the last. ``id`` 0 is a text of one message. :class:`Reassembler` hands
on whole texts: at once for ``id`` 0, when the last chunk of an ``id`` is in, or - a chunk
lost, or a text of exactly a multiple of 50 bytes - ``timeout`` s after its first chunk
(missing chunks shown as ``...``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["Reassembler", "CHUNK"]

CHUNK = 50
"""Bytes of text in one STATUSTEXT."""


@dataclass
class _Partial:
    first: float
    """Clock time of its first chunk, s."""
    severity: int
    chunks: dict[int, str] = field(default_factory=dict)
    last_seq: int | None = None
    """chunk_seq of the chunk that ended it, once seen."""


class Reassembler:
    """Whole texts of one vehicle from its STATUSTEXT chunks."""

    def __init__(self, timeout: float = 1.0, max_open: int = 8) -> None:
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"timeout must be a number > 0 s, not {timeout!r}")
        self.timeout = float(timeout)
        """s after its first chunk that an incomplete text is handed on as it is."""
        self.max_open = int(max_open)
        """Incomplete texts kept at once (the oldest is handed on beyond it)."""
        self._open: dict[int, _Partial] = {}

    def add(self, now: float, severity: int, text: str, text_id: int, chunk_seq: int,
            full: bool) -> list[tuple[int, str]]:
        """One STATUSTEXT at clock time ``now`` s: ``text`` with the nulls stripped, ``full``
        True if it filled all 50 bytes (so more may follow). Returns the (severity, text)
        pairs complete now, oldest first (expired ones included)."""
        out = self.expire(now)
        if text_id == 0:
            out.append((severity, text))
            return out
        part = self._open.get(text_id)
        if part is None:
            if len(self._open) >= self.max_open:
                oldest = min(self._open, key=lambda k: self._open[k].first)
                out.append(self._join(self._open.pop(oldest)))
            part = self._open[text_id] = _Partial(now, severity)
        part.chunks[int(chunk_seq)] = text
        part.severity = min(part.severity, severity)
        if not full:
            part.last_seq = int(chunk_seq)
        if part.last_seq is not None and len(part.chunks) == part.last_seq + 1:
            out.append(self._join(self._open.pop(text_id)))
        return out

    def expire(self, now: float) -> list[tuple[int, str]]:
        """Hand on the incomplete texts older than ``timeout`` s at ``now``."""
        old = [k for k, p in self._open.items() if now - p.first >= self.timeout]
        return [self._join(self._open.pop(k)) for k in sorted(old, key=lambda k:
                                                                   self._open[k].first)] \
            if old else []

    @staticmethod
    def _join(part: _Partial) -> tuple[int, str]:
        last = max(part.chunks) if part.last_seq is None else part.last_seq
        text = "".join(part.chunks.get(i, "...") for i in range(last + 1))
        return part.severity, text
