"""Operator commands from Python: :func:`send_command` puts one and waits for its ack."""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from .keys import FleetKeys
from .schema import Command, SchemaError, command_payload, decode, encode

__all__ = ["send_command"]

log = logging.getLogger("gcs.bus")


def send_command(session: zenoh.Session, keys: FleetKeys, cmd: Command,
                 timeout: float = 2.0) -> dict | None:
    """Put ``cmd`` on ``flock/F/cmd/<name>`` and wait up to ``timeout`` wall s for its ack;
    returns the ``ack`` payload, or None if none came. Resent every 0.5 s until then (the
    bridge applies an id once and answers a resend with the same ack)."""
    got: list[dict] = []
    ready = threading.Event()

    def on_ack(sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), "ack")
        except SchemaError as exc:
            log.warning("refused a payload on %s: %s", keys.ack, exc.reason)
            return
        if msg["id"] == cmd.id and not ready.is_set():
            got.append(msg)
            ready.set()

    sub = session.declare_subscriber(keys.ack, on_ack)
    try:
        data = encode(command_payload(cmd))
        deadline = time.monotonic() + timeout
        while not ready.is_set():
            session.put(keys.cmd(cmd.name), data)
            left = deadline - time.monotonic()
            if left <= 0 or ready.wait(min(0.5, left)):
                break
        return got[0] if got else None
    finally:
        sub.undeclare()
