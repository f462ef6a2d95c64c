"""Sockets: the shared ground-station link and the per-vehicle ports.

Every transport is an asyncio protocol on the simulator's one event loop; pymavlink only
encodes (one ``MAVLink`` encoder per :class:`Channel`, its ``seq`` advanced here) and
parses (one robust parser per remote address, fed whole datagrams or TCP chunks).

* :class:`SharedUdpLink` - one UDP socket; every vehicle sends to the ground-station
  address; received messages reach the vehicle named by ``target_system`` (0: all);
* :class:`VehicleUdpLink` - vehicle i listens on its own UDP port and answers the last
  peer heard (``--udp-base``), or sends to a fixed port (``--udp-out-base``, PX4 style);
* :class:`VehicleTcpServer` - vehicle i listens on its own TCP port (``--tcp-base``,
  5760 + 10 i as ArduPilot SITL); each connection is a channel with its own rates.
"""

from __future__ import annotations

import asyncio
import errno
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .errors import PortInUseError
from .faults import Faults
from .streams import StreamTable
from .telemetry import Snapshot, Telemetry
from .wire import pack_fields

__all__ = ["Channel", "SharedUdpLink", "VehicleUdpLink", "VehicleTcpServer", "new_parser",
           "TCP_BUFFER_LIMIT"]

BATCH_BYTES = 1200
"""Largest datagram a shared link batches a step's frames into, bytes (under a 1500-byte
MTU with IP, UDP and VPN headers)."""
TCP_BUFFER_LIMIT = 256 * 1024
"""Bytes queued to a TCP client beyond which telemetry is dropped (a client not reading)."""


def new_parser() -> Any:
    """A robust MAVLink 2 parser (bad bytes come back as BAD_DATA, never raise)."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return parser


class Channel:
    """One vehicle on one link endpoint: its encoder (sequence numbers) and stream rates.

    ``write(bytes)`` puts a frame on the wire; ``faults`` may drop or delay it.
    """

    def __init__(self, vehicle: Any, name: str, write: Callable[[bytes], None],
                 faults: Faults, streams: StreamTable) -> None:
        self.vehicle = vehicle
        self.name = name
        self._write = write
        self.faults = faults
        self.streams = streams
        self.mav = mavlink2.MAVLink(None, srcSystem=vehicle.sysid, srcComponent=1)
        self.sent = 0
        self.closed = False
        self._held: bytes | None = None
        """A datagram held back behind the next one (``--reorder``)."""

    def send(self, msg: Any) -> None:
        """Encode and send one message (nothing if the vehicle is silent or closed)."""
        if self.closed or self.vehicle.silent:
            return
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        self._out(buf)

    def send_fields(self, cls: type, args: tuple) -> None:
        """Send ``cls(*args)`` through the fast framing path (:mod:`sim.wire`)."""
        if self.closed or self.vehicle.silent:
            return
        mav = self.mav
        buf = pack_fields(cls, args, mav)
        mav.seq = (mav.seq + 1) & 0xFF
        self._out(buf)

    def _out(self, buf: bytes) -> None:
        self.sent += 1
        faults = self.faults
        if faults.cfg.loss and faults.drop(buf):
            return
        self._route(buf)

    def _route(self, buf: bytes) -> None:
        """One datagram through the faults that delay or reorder (loss is drawn before)."""
        if self.faults.cfg.reorder:
            self._swap(buf)
        else:
            self._deliver(buf)

    def _swap(self, buf: bytes) -> None:
        """``--reorder``: send ``buf`` then the datagram held back before it, if any; else
        hold ``buf`` back behind the next one (:meth:`Faults.hold`), or send it."""
        held, self._held = self._held, None
        if held is None and self.faults.hold(buf):
            self._held = buf
            return
        self._deliver(buf)
        if held is not None:
            self._deliver(held)

    def _deliver(self, buf: bytes) -> None:
        if self.faults.cfg.latency_ms > 0:
            self.faults.later(self._write_safe, buf)
        else:
            self._write_safe(buf)

    def _write_safe(self, buf: bytes) -> None:
        if not self.closed:
            self._write(buf)

    def pump(self, now: float, telemetry: Telemetry, snap: Snapshot | None = None) -> None:
        """Send the messages of this channel due at ``now`` (from ``snap``, the fleet's
        snapshot of this step, computed if not given)."""
        streams = self.streams
        if now < streams.earliest or self.closed:
            return
        vehicle = self.vehicle
        if vehicle.silent:
            if self._held is not None:  # sent before the vehicle fell silent: let it go
                held, self._held = self._held, None
                self._deliver(held)
            return
        if snap is None:
            snap = telemetry.snapshot()
        mav = self.mav
        faults = self.faults
        frames = []
        for msgid in streams.due(now):
            out = telemetry.fields(msgid, vehicle, snap)
            if out is None:
                continue
            buf = pack_fields(out[0], out[1], mav)
            mav.seq = (mav.seq + 1) & 0xFF
            self.sent += 1
            if faults.cfg.loss and faults.drop(buf):
                continue
            frames.append(buf)
        if not frames:
            return
        # The messages due together leave in one datagram (one TCP write), as an
        # autopilot's serial buffer flush does; MAVLink parsers take several frames a read.
        self._route(frames[0] if len(frames) == 1 else b"".join(frames))


Receive = Callable[[Any, Any, bytes, dict[int, Channel]], None]
"""``receive(link, remote_address, data, channels_by_sysid)``: the simulator's input."""


def _bind_error(protocol: str, host: str, port: int, exc: OSError) -> PortInUseError:
    if exc.errno == errno.EADDRINUSE:
        reason = "address already in use"
    else:
        reason = exc.strerror or str(exc)
    return PortInUseError(protocol, host, port, reason)


class _Datagram(asyncio.DatagramProtocol):
    def __init__(self, on_data: Callable[[bytes, Any], None]) -> None:
        self.on_data = on_data
        self.errors = 0

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_data(data, addr)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        self.errors += 1


class SharedUdpLink:
    """All vehicles on one UDP socket, sending to ``dest`` (host, port)."""

    def __init__(self, dest: tuple[str, int], bind: tuple[str, int], receive: Receive) -> None:
        self.dest = dest
        self.bind = bind
        self.receive = receive
        self.channels: dict[int, Channel] = {}
        self.transport: asyncio.DatagramTransport | None = None
        self._held: list[bytes] | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self.transport, _ = await loop.create_datagram_endpoint(
                lambda: _Datagram(self._on_data), local_addr=self.bind)
        except OSError as exc:
            raise _bind_error("UDP", self.bind[0], self.bind[1], exc) from None

    @property
    def local_port(self) -> int:
        assert self.transport is not None
        return self.transport.get_extra_info("sockname")[1]

    def write(self, buf: bytes) -> None:
        if self._held is not None:
            self._held.append(buf)
        elif self.transport is not None:
            self.transport.sendto(buf, self.dest)

    def hold(self) -> None:
        """Collect what is written until :meth:`release` (one physics step's telemetry of
        every vehicle on this link leaves a few vehicles to a datagram, as a MAVLink router
        or a radio multiplexes several systems on one stream)."""
        if self._held is None:
            self._held = []

    def release(self) -> None:
        """Send what :meth:`hold` collected, in order, at most ``BATCH_BYTES`` a datagram."""
        held, self._held = self._held, None
        if not held or self.transport is None:
            return
        chunk: list[bytes] = []
        size = 0
        for buf in held:
            if chunk and size + len(buf) > BATCH_BYTES:
                self.transport.sendto(b"".join(chunk), self.dest)
                chunk, size = [], 0
            chunk.append(buf)
            size += len(buf)
        self.transport.sendto(b"".join(chunk), self.dest)

    def _on_data(self, data: bytes, addr: Any) -> None:
        self.receive(self, addr, data, self.channels)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


class VehicleUdpLink:
    """One vehicle's own UDP port: listens on ``bind`` and answers the last peer, or
    (``dest`` given) sends to that fixed address from an ephemeral port."""

    def __init__(self, sysid: int, bind: tuple[str, int], receive: Receive,
                 dest: tuple[str, int] | None = None) -> None:
        self.sysid = sysid
        self.bind = bind
        self.dest = dest
        self.receive = receive
        self.channel: Channel | None = None
        self.transport: asyncio.DatagramTransport | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self.transport, _ = await loop.create_datagram_endpoint(
                lambda: _Datagram(self._on_data), local_addr=self.bind)
        except OSError as exc:
            raise _bind_error("UDP", self.bind[0], self.bind[1], exc) from None

    def write(self, buf: bytes) -> None:
        if self.transport is not None and self.dest is not None:
            self.transport.sendto(buf, self.dest)

    def _on_data(self, data: bytes, addr: Any) -> None:
        self.dest = addr
        if self.channel is not None:
            self.receive(self, addr, data, {self.sysid: self.channel})

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


class _TcpConnection(asyncio.Protocol):
    def __init__(self, server: VehicleTcpServer) -> None:
        self.server = server
        self.transport: asyncio.Transport | None = None
        self.channel: Channel | None = None
        self.peer: Any = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        self.peer = transport.get_extra_info("peername")
        self.channel = self.server.on_connect(self)

    def write(self, buf: bytes) -> None:
        t = self.transport
        if t is not None and not t.is_closing() and t.get_write_buffer_size() < TCP_BUFFER_LIMIT:
            t.write(buf)

    def data_received(self, data: bytes) -> None:
        if self.channel is not None:
            self.server.receive(self, self.peer, data, {self.server.sysid: self.channel})

    def connection_lost(self, exc: Exception | None) -> None:
        if self.channel is not None:
            self.server.on_disconnect(self.channel)
            self.channel = None


class VehicleTcpServer:
    """One vehicle's TCP port; ``on_connect(conn) -> Channel`` registers each client."""

    def __init__(self, sysid: int, bind: tuple[str, int], receive: Receive,
                 on_connect: Callable[[_TcpConnection], Channel],
                 on_disconnect: Callable[[Channel], None]) -> None:
        self.sysid = sysid
        self.bind = bind
        self.receive = receive
        self.on_connect = on_connect
        self.on_disconnect = on_disconnect
        self.server: asyncio.base_events.Server | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self.server = await loop.create_server(lambda: _TcpConnection(self), *self.bind)
        except OSError as exc:
            raise _bind_error("TCP", self.bind[0], self.bind[1], exc) from None

    def close(self) -> None:
        if self.server is not None:
            self.server.close()
