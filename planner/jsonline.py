"""Strict JSON for the command lines' machine-readable output (``--json``, ``--stats``).

Python's :func:`json.dumps` writes an infinite or NaN float as ``Infinity`` / ``NaN``,
which no strict JSON reader accepts; a settling time that never came is ``inf`` and a
measure of an empty set ``nan``. :func:`json_safe` turns every non-finite float into
``None`` (JSON ``null``: "no value"), numpy scalars and arrays into plain python, and
:func:`dumps` writes the result with ``allow_nan=False``, so what it prints is JSON.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["json_safe", "dumps"]


def json_safe(value: Any) -> Any:
    """``value`` with non-finite floats as None, numpy values as python ones, tuples as
    lists, sets as sorted lists and mapping keys as strings (recursively)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (set, frozenset)):
        try:
            value = sorted(value)
        except TypeError:  # unorderable members: as they come
            value = list(value)
        return [json_safe(v) for v in value]
    return value


def dumps(value: Any, **kwargs: Any) -> str:
    """:func:`json.dumps` of :func:`json_safe` ``(value)``, refusing NaN and infinities
    (a value it cannot write raises ``TypeError`` or ``ValueError``, never prints
    non-JSON)."""
    return json.dumps(json_safe(value), allow_nan=False, **kwargs)
