"""The bridge's background tasks watched: a task that ends with an exception (not a
cancellation) is said once, as a ``task-failed`` fleet event (an ERROR line in the log,
in the flight's events and recording, on the bus), and restarted a bounded number of
times by :class:`gcs.flight.mission.Bridge`."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

__all__ = ["TASK_RESTARTS", "cause", "failure", "watch"]

TASK_RESTARTS = 5
"""Restarts of one failed background task of the bridge (heartbeat, watch, timesync)
before it is left stopped: a task that fails at once each time is no busy loop."""


def cause(exc: BaseException) -> str:
    """``exc`` in one line: its type, and its message when it has one."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def failure(task: asyncio.Future) -> BaseException | None:
    """The exception a finished ``task`` ended with; None when it returned or was
    cancelled (the exception is retrieved: asyncio says nothing more of it)."""
    if task.cancelled():
        return None
    return task.exception()


def watch(task: asyncio.Future, name: str,
          on_failure: Callable[[str, BaseException], None]) -> asyncio.Future:
    """Call ``on_failure(name, exc)`` when ``task`` ends with an exception other than a
    cancellation; returns ``task``."""
    def done(t: asyncio.Future) -> None:
        exc = failure(t)
        if exc is not None:
            on_failure(name, exc)
    task.add_done_callback(done)
    return task
