"""A small blocking MAVLink ground-station client on raw sockets (tests, benchmark, demos).

``MavClient.udp_listen(port)`` is the ground station of the shared link (it learns the
simulator's address from the first datagram); ``MavClient.udp_connect(port)`` talks to a
vehicle's own UDP port; ``MavClient.tcp(port)`` to its TCP port. Only 127.0.0.1 by default.
Messages are parsed with pymavlink (MAVLink 2, ardupilotmega dialect), one parser per
socket, whole datagrams at a time. Like MAVProxy at connect, the client asks each vehicle
it hears for all its streams (REQUEST_DATA_STREAM, MAV_DATA_STREAM_ALL) at ``stream_rate``
Hz (every grouped message at that rate), again on its HEARTBEATs at most once a second
until a stream arrives: an ArduCopter port streams only its HEARTBEAT until asked (SRx_
defaults 0); None asks nothing.
"""

from __future__ import annotations

import math
import socket
import time
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .typemask import VELOCITY_MASK, X_IGNORE, Y_IGNORE, Z_IGNORE

__all__ = ["MavClient", "VELOCITY_MASK"]

M = mavlink2

_REPLIES = frozenset({"COMMAND_ACK", "STATUSTEXT", "TIMESYNC", "PARAM_VALUE", "MESSAGE_INTERVAL",
                      "AUTOPILOT_VERSION"})
"""Answers, not streams: they show a vehicle hears the client, not that it streams."""


class MavClient:
    """Blocking client: ``send``, ``recv``, ``wait`` and command helpers."""

    def __init__(self, sock: socket.socket, dest: Any = None, sysid: int = 255,
                 compid: int = 190, stream: bool = False,
                 stream_rate: float | None = 10.0,
                 rates: dict[int, float] | None = None) -> None:
        self.stream_rate = stream_rate
        """Hz each vehicle heard is asked to stream everything at (None: nothing asked)."""
        self.rates = rates
        """If given, each vehicle heard is asked for these messages (id -> Hz; 0 or less:
        off) by MAV_CMD_SET_MESSAGE_INTERVAL instead (not waiting for the ACKs)."""
        self._asked: dict[int, float] = {}
        """sysid -> monotonic s of the last ask, until its streams arrive."""
        self._streaming: set[int] = set()
        self.sock = sock
        self.dest = dest
        self.stream = stream
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.history: deque[Any] = deque(maxlen=5000)
        """The last messages received (whatever consumed them)."""
        self.count = 0
        self._pending: list[Any] = []

    # ------------------------------------------------------------------ constructors
    @classmethod
    def udp_listen(cls, port: int, host: str = "127.0.0.1", **kw: Any) -> MavClient:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        s.bind((host, port))
        return cls(s, None, **kw)

    @classmethod
    def udp_connect(cls, port: int, host: str = "127.0.0.1", **kw: Any) -> MavClient:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((host, 0))
        return cls(s, (host, port), **kw)

    @classmethod
    def tcp(cls, port: int, host: str = "127.0.0.1", timeout: float = 5.0,
            **kw: Any) -> MavClient:
        deadline = time.monotonic() + timeout
        while True:
            try:
                s = socket.create_connection((host, port), timeout=1.0)
                return cls(s, None, stream=True, **kw)
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> MavClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ I/O
    def send_bytes(self, data: bytes) -> None:
        if self.stream:
            self.sock.sendall(data)
        elif self.dest is not None:
            self.sock.sendto(data, self.dest)

    def send(self, msg: Any) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        self.send_bytes(buf)

    def recv(self, timeout: float = 0.1) -> list[Any]:
        """Messages from one read (or none after ``timeout`` s); BAD_DATA dropped."""
        if self._pending:
            out, self._pending = self._pending, []
            return out
        self.sock.settimeout(max(timeout, 1e-4))
        try:
            if self.stream:
                data = self.sock.recv(65536)
                if not data:
                    raise ConnectionError("connection closed")
            else:
                data, addr = self.sock.recvfrom(65536)
                if self.dest is None:
                    self.dest = addr
        except (TimeoutError, BlockingIOError):
            return []
        msgs = [m for m in (self.parser.parse_buffer(data) or ()) if m.get_type() != "BAD_DATA"]
        if self.stream_rate is not None or self.rates is not None:
            self._ask_streams(msgs)
        self.count += len(msgs)
        self.history.extend(msgs)
        return msgs

    def _ask_streams(self, msgs: list[Any]) -> None:
        """Ask each vehicle heard for its streams (REQUEST_DATA_STREAM ALL, as MAVProxy, or
        :attr:`rates`) on its HEARTBEATs, at most once a wall second, until a stream of it
        arrives (a message other than a HEARTBEAT, a reply or an id outside the dialect): on
        a lossy link the first ask can be lost."""
        for m in msgs:
            src = m.get_srcSystem()
            if src in self._streaming:  # asked and answered: nothing more per message
                continue
            kind = m.get_type()
            if kind != "HEARTBEAT":
                if m.get_msgId() >= 0 and kind not in _REPLIES:
                    self._streaming.add(src)
                continue
            now = time.monotonic()
            if now - self._asked.get(src, -math.inf) < 1.0:
                continue
            self._asked[src] = now
            comp = m.get_srcComponent()
            if self.rates is not None:
                for msgid, hz in self.rates.items():
                    self.send(self.mav.command_long_encode(
                        src, comp, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msgid,
                        1e6 / hz if hz > 0 else -1.0, 0, 0, 0, 0, 0))
            elif self.stream_rate is not None:
                self.send(self.mav.request_data_stream_encode(
                    src, comp, M.MAV_DATA_STREAM_ALL, max(1, round(self.stream_rate)), 1))

    def wait(self, predicate: Callable[[Any], bool] | str, timeout: float = 5.0,
             sysid: int | None = None) -> Any:
        """The first message satisfying ``predicate`` (or of that type name), or raise
        TimeoutError."""
        if isinstance(predicate, str):
            name = predicate

            def predicate(m: Any) -> bool:
                return m.get_type() == name
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no matching message within {timeout} s")
            batch = self.recv(min(left, 0.2))
            for k, m in enumerate(batch):
                if (sysid is None or m.get_srcSystem() == sysid) and predicate(m):
                    self._pending = batch[k + 1:] + self._pending
                    return m

    def drain(self) -> list[Any]:
        """Every message already waiting in the socket buffer (does not block)."""
        out: list[Any] = []
        while True:
            msgs = self.recv(1e-4)
            if not msgs:
                return out
            out.extend(msgs)

    def latest(self, name: str, sysid: int | None = None, timeout: float = 5.0) -> Any:
        """The newest message of type ``name`` (from ``sysid``): drains the buffer first,
        so the answer is fresh, not a stale queued one."""
        fresh = [m for m in self.drain() if m.get_type() == name
                 and (sysid is None or m.get_srcSystem() == sysid)]
        if fresh:
            return fresh[-1]
        return self.wait(name, timeout, sysid=sysid)

    def collect(self, seconds: float, types: Iterable[str] | None = None) -> list[Any]:
        """Every message received during ``seconds`` (optionally only these types)."""
        wanted = set(types) if types is not None else None
        out = []
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            for m in self.recv(min(left, 0.2)):
                if wanted is None or m.get_type() in wanted:
                    out.append(m)
        return out

    # ------------------------------------------------------------------ helpers
    def texts(self, sysid: int | None = None) -> list[str]:
        """STATUSTEXT texts in :attr:`history` (from ``sysid``)."""
        return [m.text for m in self.history if m.get_type() == "STATUSTEXT"
                and (sysid is None or m.get_srcSystem() == sysid)]

    def heartbeat(self) -> None:
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                              M.MAV_STATE_ACTIVE, 3))

    def command(self, target: int, command: int, *params: float, timeout: float = 5.0
                ) -> Any:
        """COMMAND_LONG to ``target``; returns its COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(target, 1, command, 0, *p))
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
                         timeout, sysid=target)

    def set_mode(self, target: int, custom_mode: int, sub_mode: int = 0) -> Any:
        return self.command(target, M.MAV_CMD_DO_SET_MODE,
                            M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, sub_mode)

    def arm(self, target: int, arm: bool = True, force: bool = False) -> Any:
        return self.command(target, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0,
                            21196.0 if force else 0.0)

    def velocity(self, target: int, vn: float, ve: float, vd: float = 0.0,
                 mask: int = VELOCITY_MASK) -> None:
        """SET_POSITION_TARGET_LOCAL_NED velocity setpoint (LOCAL_NED, m/s)."""
        nan = math.nan
        self.send(M.MAVLink_set_position_target_local_ned_message(
            0, target, 1, M.MAV_FRAME_LOCAL_NED, mask, nan if mask & X_IGNORE else 0.0,
            nan if mask & Y_IGNORE else 0.0, nan if mask & Z_IGNORE else 0.0, vn, ve, vd,
            0.0, 0.0, 0.0, 0.0, 0.0))
