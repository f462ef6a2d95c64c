"""Links: pymavlink-style URLs, sockets on one asyncio loop, one parser per remote.

URLs (:func:`parse_url`):

* ``udpin:HOST:PORT`` (also ``udp:``) - listen; the shared link of many sysids; replies
  go to the address each vehicle was heard from;
* ``udpout:HOST:PORT`` - send to a fixed address from an ephemeral port (PX4 SITL style);
* ``tcp:HOST:PORT`` - connect (ArduPilot SITL serves 5760 + 10 i); reconnects when lost;
* ``serial:DEVICE[:BAUD]`` or ``DEVICE,BAUD`` (mavutil style) - a serial port (termios,
  raw 8N1), read with the loop's ``add_reader``.

Every link is a transport on the one asyncio loop (no thread per vehicle). Received bytes
are parsed by one robust MAVLink 2 parser per (link, remote address), whole datagrams or
TCP chunks at a time (``parse_buffer``); each link has its own encoder (srcSystem = the
bridge's sysid, srcComponent = 190, MAV_COMP_ID_MISSIONPLANNER) whose ``seq`` is advanced
here, since ``msg.pack`` does not.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import re
import socket
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from planner.hosts import host_problem

from ..errors import LinkOpenError, LinkUrlError
from .wire import parse_datagram, velocity_frame, velocity_message

__all__ = ["Endpoint", "parse_url", "Link", "LinkManager", "new_parser", "GCS_COMPID",
           "BATCH_BYTES"]

GCS_COMPID = 190
"""MAV_COMP_ID_MISSIONPLANNER: the bridge's component id."""

BATCH_BYTES = 1200
"""Largest datagram of batched frames (:meth:`Link.begin_batch`), bytes: under a
1500-byte Ethernet MTU with IP, UDP and VPN headers, so a batch is never fragmented."""

SERIAL_PENDING_BYTES = 65536
"""Most bytes a serial link holds while its descriptor is not writable, bytes (about 5.7 s
of output at 115200 baud); frames past it are counted as not sent, never cut."""

log = logging.getLogger("gcs.mavlink.link")

OnMessage = Callable[["Link", Any, Any], None]
"""``on_message(link, remote_address, msg)``."""

_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1500000)


@dataclass(frozen=True)
class Endpoint:
    """A parsed link URL."""

    url: str
    """The URL as given (the link's name in reports)."""
    kind: str
    """"udpin", "udpout", "tcp" or "serial"."""
    host: str = ""
    """Host (UDP and TCP)."""
    port: int = 0
    """Port 0..65535 (UDP and TCP; udpin port 0 binds any free port)."""
    device: str = ""
    """Serial device path."""
    baud: int = 57600
    """Serial baud rate."""


def parse_url(url: str) -> Endpoint:
    """Parse a pymavlink-style link URL; raises :class:`LinkUrlError` naming it."""
    text = url.strip()
    expected = ("udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEVICE[:BAUD] "
                "(e.g. udpin:0.0.0.0:14550)")
    m = re.fullmatch(r"(udpin|udp|udpout|tcp):(.+):(\d+)", text)
    if m:
        kind, host, port = m.group(1), m.group(2).strip("[]"), int(m.group(3))
        kind = "udpin" if kind == "udp" else kind
        if not 0 <= port <= 65535 or (port == 0 and kind != "udpin"):
            raise LinkUrlError(url, "a port 1..65535")
        if not host:
            raise LinkUrlError(url, expected)
        problem = host_problem(host, listen=kind == "udpin")
        if problem is not None:
            where = "a local address" if kind == "udpin" else "a unicast address"
            raise LinkUrlError(url, f"{kind}:HOST:PORT with HOST {where} or a host name "
                                    f"({problem})")
        return Endpoint(url=text, kind=kind, host=host, port=port)
    m = re.fullmatch(r"serial:([^:,]+)(?::(\d+))?", text) or \
        re.fullmatch(r"(/dev/[^,]+|COM\d+),(\d+)", text)
    if m:
        baud = int(m.group(2)) if m.group(2) else 57600
        if baud not in _BAUDS:
            raise LinkUrlError(url, f"a baud rate in {', '.join(map(str, _BAUDS))}")
        return Endpoint(url=text, kind="serial", device=m.group(1), baud=baud)
    raise LinkUrlError(url, expected)


def new_parser() -> Any:
    """A robust MAVLink 2 parser: bad bytes come back as BAD_DATA, never raise."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return parser


def _unknown_id(msg: Any) -> int:
    """The message id of an UNKNOWN_<id> message (pymavlink's type name), -1 if none."""
    try:
        return int(msg.get_type().rsplit("_", 1)[1])
    except (IndexError, ValueError):
        return -1


class _Datagram(asyncio.DatagramProtocol):
    def __init__(self, link: Link) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.link.feed(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP unreachable and the like
        self.link.errors += 1


class _Stream(asyncio.Protocol):
    def __init__(self, link: Link) -> None:
        self.link = link

    def data_received(self, data: bytes) -> None:
        self.link.feed(data, self.link.endpoint.url)

    def connection_lost(self, exc: Exception | None) -> None:
        self.link.on_stream_lost(exc)


class Link:
    """One link: its transport, encoder, parsers and counters."""

    def __init__(self, endpoint: Endpoint, sysid: int, on_message: OnMessage) -> None:
        self.endpoint = endpoint
        self.name = endpoint.url
        self.on_message = on_message
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=GCS_COMPID)
        self.parsers: dict[Any, Any] = {}
        self.remotes: list[Any] = []
        """Remote addresses heard from (UDP), or the one peer (TCP/serial)."""
        self.transport: Any = None
        self.fd: int | None = None
        self.rx = 0
        """Messages received."""
        self.tx = 0
        """Messages sent."""
        self.rx_bytes = 0
        """Bytes received (datagrams or stream chunks, lockstep's included)."""
        self.tx_bytes = 0
        """Bytes sent (to each address)."""
        self.bad = 0
        """BAD_DATA frames received (corrupt: bad CRC, truncated, garbage)."""
        self.unknown = 0
        """Well-formed frames with a message id our dialect does not know (newer messages,
        e.g. PX4's EVENT 410): counted apart from corrupt ones."""
        self.unknown_ids: dict[int, int] = {}
        """Those frames by message id."""
        self.errors = 0
        """Socket errors (ICMP unreachable, send failures)."""
        self.unsent = 0
        """Frames the bridge could not send (link not open, reconnecting, closed, a send
        error, serial output full); never counted in :attr:`tx`."""
        self.unsent_bytes = 0
        """Bytes of those frames."""
        self.unsent_reasons: dict[str, int] = {}
        """Those frames by reason."""
        self.outages = 0
        """Times a TCP link was lost and started reconnecting."""
        self.reconnect_s = 1.0
        """Wait before each reconnect attempt of a lost TCP link, s."""
        self._down_since: float | None = None
        """Loop time the TCP link was lost, s; None while up."""
        self._unsent_at_down = 0
        self._pending: deque[list[Any]] = deque()
        """Serial output not yet written: ``[bytes, frames]`` chunks, the first maybe a
        partly written chunk's tail (its frames count in :attr:`tx` once all is written)."""
        self._pending_bytes = 0
        self.closed = False
        self._reconnect: asyncio.Task | None = None
        self._batch: dict[Any, list[bytes]] | None = None
        self.id_offset = 0
        """Added to the sysids heard on this link to name its vehicles fleet-wide
        (:attr:`gcs.mavlink.fleet.Vehicle.sysid`): a MAVLink sysid is 8 bits, so a fleet above 250
        needs several links, link k at 250 k with ``gcs --sitl``."""
        self.on_raw: Callable[[Link, bytes, Any], bool] | None = None
        """Sees every datagram before the parser; True: it was not MAVLink and is handled
        (the lockstep reports, :mod:`gcs.mavlink.lockstep`)."""

    # ------------------------------------------------------------------ open / close
    async def open(self) -> None:
        """Bind, connect or open the device; raises :class:`LinkOpenError`."""
        ep, loop = self.endpoint, asyncio.get_running_loop()
        try:
            if ep.kind == "udpin":
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
                try:
                    sock.bind((ep.host, ep.port))
                except OSError:
                    sock.close()
                    raise
                self.transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), sock=sock)
            elif ep.kind == "udpout":
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.bind(("0.0.0.0", 0))
                self.transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), sock=sock)
                self.remotes.append((socket.gethostbyname(ep.host), ep.port))
            elif ep.kind == "tcp":
                await self._connect_tcp()
            else:
                self._open_serial()
        except OSError as exc:
            raise LinkOpenError(ep.url, _reason(exc)) from None

    async def _connect_tcp(self) -> None:
        ep, loop = self.endpoint, asyncio.get_running_loop()
        self.transport, _ = await asyncio.wait_for(
            loop.create_connection(lambda: _Stream(self), ep.host, ep.port), 5.0)
        with contextlib.suppress(OSError):
            self.transport.get_extra_info("socket").setsockopt(
                socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.parsers.pop(ep.url, None)
        if ep.url not in self.remotes:
            self.remotes.append(ep.url)

    def on_stream_lost(self, exc: Exception | None = None) -> None:
        """The TCP connection ended: log one WARNING with the reason and reconnect every
        :attr:`reconnect_s` seconds."""
        self.transport = None
        if self.closed:
            return
        if self._down_since is None:
            self._down_since = asyncio.get_running_loop().time()
            self._unsent_at_down = self.unsent
            self.outages += 1
            why = "closed by the peer" if exc is None else \
                _reason(exc) if isinstance(exc, OSError) else str(exc) or type(exc).__name__
            log.warning("link %s lost (%s); reconnecting every %.1f s, frames sent meanwhile "
                        "are counted as not sent", self.name, why, self.reconnect_s)
        if self._reconnect is None:
            self._reconnect = asyncio.ensure_future(self._reconnect_loop())

    async def _reconnect_loop(self) -> None:
        """Reconnect until up or closed; failed attempts are not logged (one line per
        change of state: the WARNING when lost, one INFO when back)."""
        try:
            while not self.closed and self.transport is None:
                await asyncio.sleep(self.reconnect_s)
                with contextlib.suppress(OSError, asyncio.TimeoutError):
                    await self._connect_tcp()
            if self.transport is not None and self._down_since is not None:
                down = asyncio.get_running_loop().time() - self._down_since
                log.info("link %s back after %.1f s down; %d frames not sent meanwhile",
                         self.name, down, self.unsent - self._unsent_at_down)
                self._down_since = None
        finally:
            self._reconnect = None

    def _open_serial(self) -> None:
        import termios
        import tty
        ep = self.endpoint
        fd = os.open(ep.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{ep.baud}")
            attrs[4] = attrs[5] = speed
            attrs[2] |= termios.CLOCAL | termios.CREAD
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (termios.error, AttributeError) as exc:
            os.close(fd)
            raise OSError(errno.EINVAL, f"cannot configure serial port ({exc})") from None
        self.fd = fd
        self.remotes.append(ep.device)
        asyncio.get_running_loop().add_reader(fd, self._read_serial)

    def _read_serial(self) -> None:
        try:
            data = os.read(self.fd, 65536) if self.fd is not None else b""
        except BlockingIOError:
            return
        except OSError:
            self.errors += 1
            return
        if data:
            self.feed(data, self.endpoint.device)

    def close(self) -> None:
        """Close the transport (idempotent); serial output still pending is counted as
        not sent."""
        self.closed = True
        if self._reconnect is not None:
            self._reconnect.cancel()
        if self.transport is not None:
            self.transport.close()
            self.transport = None
        if self.fd is not None:
            self._drop_pending("closed with output pending")
            with contextlib.suppress(Exception):
                loop = asyncio.get_running_loop()
                loop.remove_reader(self.fd)
                loop.remove_writer(self.fd)
            os.close(self.fd)
            self.fd = None

    @property
    def local_port(self) -> int:
        """The bound local port (UDP links)."""
        return int(self.transport.get_extra_info("sockname")[1])

    # ------------------------------------------------------------------ I/O
    def feed(self, data: bytes, addr: Any) -> None:
        """Parse bytes received from ``addr`` and hand each message to ``on_message``."""
        self.rx_bytes += len(data)
        if self.on_raw is not None and self.on_raw(self, data, addr):
            return
        parser = self.parsers.get(addr)
        if parser is None:
            if len(self.parsers) > 1024:
                self.parsers.clear()
            parser = self.parsers[addr] = new_parser()
            if addr not in self.remotes:
                self.remotes.append(addr)
        try:
            msgs = parse_datagram(parser, data) if self.mav.signing.secret_key is None \
                else parser.parse_buffer(data) or ()
        except Exception:  # robust parsing should not raise; never let a peer crash us
            self.bad += 1
            self.parsers.pop(addr, None)
            return
        for msg in msgs:
            mid = msg.get_msgId()
            if mid < 0:
                if mid == mavlink2.MAVLINK_MSG_ID_UNKNOWN:
                    self.unknown += 1
                    real = _unknown_id(msg)
                    self.unknown_ids[real] = self.unknown_ids.get(real, 0) + 1
                else:  # BAD_DATA
                    self.bad += 1
                continue
            self.rx += 1
            self.on_message(self, addr, msg)

    def encode(self, msg: Any) -> bytes:
        """Pack ``msg`` with this link's encoder and advance its sequence number."""
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        return buf

    def begin_batch(self) -> None:
        """Hold frames sent to one address (:meth:`send_bytes` with ``addr``) until
        :meth:`end_batch`, which sends them several to a datagram (or one write): a
        tick's setpoints to the vehicles behind one address cost a few system calls, not
        one each. MAVLink parsers (ArduPilot's, PX4's, pymavlink's) take several frames
        per read."""
        if self._batch is None:
            self._batch = {}

    def end_batch(self) -> None:
        """Send what :meth:`begin_batch` held, in order, at most ``BATCH_BYTES`` a datagram."""
        batch, self._batch = self._batch, None
        for addr, frames in (batch or {}).items():
            chunk: list[bytes] = []
            size = 0
            for f in frames:
                if chunk and size + len(f) > BATCH_BYTES:
                    self._send_now(b"".join(chunk), addr, len(chunk))
                    chunk, size = [], 0
                chunk.append(f)
                size += len(f)
            if chunk:
                self._send_now(b"".join(chunk), addr, len(chunk))

    def send_bytes(self, buf: bytes, addr: Any = None) -> None:
        """Send packed bytes to ``addr`` (UDP; default: every remote) or the peer."""
        if self._batch is not None and addr is not None:
            self._batch.setdefault(addr, []).append(buf)
            return
        self._send_now(buf, addr)

    def _send_now(self, buf: bytes, addr: Any = None, frames: int = 1) -> None:
        """Send ``buf`` (``frames`` whole frames) now: counted in :attr:`tx` when handed to
        the transport, else in :attr:`unsent` with the reason."""
        if self.endpoint.kind == "serial":
            self._write_serial(buf, frames)
            return
        transport = self.transport
        if transport is None or transport.is_closing():
            self._drop(frames, len(buf), self._down_reason())
            return
        try:
            if self.endpoint.kind in ("udpin", "udpout"):
                for a in ([addr] if addr is not None else self.remotes):
                    transport.sendto(buf, a)
                    self.tx_bytes += len(buf)
            else:
                transport.write(buf)
                self.tx_bytes += len(buf)
        except OSError:
            self.errors += 1
            self._drop(frames, len(buf), "send error")
            return
        self.tx += frames

    def _down_reason(self) -> str:
        """Why this link cannot send now."""
        if self.closed:
            return "closed"
        if self._down_since is not None or self._reconnect is not None:
            return "reconnecting"
        return "not open"

    def _drop(self, frames: int, nbytes: int, reason: str) -> None:
        """Count ``frames`` frames (``nbytes`` bytes) as not sent, for ``reason``."""
        self.unsent += frames
        self.unsent_bytes += nbytes
        self.unsent_reasons[reason] = self.unsent_reasons.get(reason, 0) + frames

    def _write_serial(self, buf: bytes, frames: int) -> None:
        """Write to the non-blocking serial descriptor; an unwritten tail is kept, in
        order, and written when the descriptor is writable (the loop's ``add_writer``)."""
        if self.fd is None:
            self._drop(frames, len(buf), self._down_reason())
            return
        if self._pending:  # behind output already waiting: keep the order
            if self._pending_bytes + len(buf) > SERIAL_PENDING_BYTES:
                self._drop(frames, len(buf), "serial output full")
            else:
                self._pending.append([buf, frames])
                self._pending_bytes += len(buf)
            return
        try:
            n = os.write(self.fd, buf)
        except BlockingIOError:
            n = 0
        except OSError:
            self.errors += 1
            self._drop(frames, len(buf), "send error")
            return
        self.tx_bytes += n
        if n >= len(buf):
            self.tx += frames
            return
        self._pending.append([memoryview(buf)[n:], frames])
        self._pending_bytes += len(buf) - n
        asyncio.get_running_loop().add_writer(self.fd, self._flush_serial)

    def _flush_serial(self) -> None:
        """Write pending serial output while the descriptor takes it."""
        while self._pending and self.fd is not None:
            chunk = self._pending[0]
            try:
                n = os.write(self.fd, chunk[0])
            except BlockingIOError:
                return
            except OSError:
                self.errors += 1
                self._drop_pending("send error")
                break
            self.tx_bytes += n
            self._pending_bytes -= n
            if n < len(chunk[0]):
                chunk[0] = chunk[0][n:]
                return
            self._pending.popleft()
            self.tx += chunk[1]
        if self.fd is not None:
            asyncio.get_running_loop().remove_writer(self.fd)

    def _drop_pending(self, reason: str) -> None:
        """Count every frame of the pending serial output as not sent (a partly written
        frame included: its tail never left)."""
        while self._pending:
            data, frames = self._pending.popleft()
            self._drop(frames, len(data), reason)
        self._pending_bytes = 0

    def send(self, msg: Any, addr: Any = None) -> None:
        """Encode and send one message (see :meth:`send_bytes`)."""
        self.send_bytes(self.encode(msg), addr)

    def send_velocity(self, addr: Any, target_system: int, target_component: int, vn: float,
                      ve: float, time_boot_ms: int) -> None:
        """:meth:`send` of :func:`gcs.mavlink.wire.velocity_message` (a velocity setpoint), framed
        by :func:`gcs.mavlink.wire.velocity_frame` (the same bytes, without pymavlink's objects)."""
        mav = self.mav
        if mav.signing.sign_outgoing:  # this link's encode (signing keeps its timestamp)
            self.send(velocity_message(target_system, target_component, vn, ve,
                                       time_boot_ms), addr)
            return
        buf = velocity_frame(mav, target_system, target_component, vn, ve, time_boot_ms)
        mav.seq = (mav.seq + 1) & 0xFF
        self.send_bytes(buf, addr)


def _reason(exc: OSError) -> str:
    if exc.errno == errno.EADDRINUSE:
        return "address already in use"
    if exc.errno == errno.ECONNREFUSED:
        return "connection refused"
    if isinstance(exc, (TimeoutError, asyncio.TimeoutError)):
        return "timed out"
    return exc.strerror or str(exc) or type(exc).__name__


class LinkManager:
    """Every link of the bridge, on the running loop, with one message callback."""

    def __init__(self, urls: list[str], sysid: int, on_message: OnMessage) -> None:
        self.endpoints = [parse_url(u) for u in urls]
        self.links = [Link(ep, sysid, on_message) for ep in self.endpoints]
        seen: dict[str, int] = {}
        for link in self.links:  # two links of one URL (several simulators) get #1, #2, ...
            k = seen.get(link.name, 0)
            seen[link.name] = k + 1
            if k:
                link.name = f"{link.name}#{k}"
        self.signature_check: Any = None
        """The incoming frames' signature check (:func:`gcs.mavlink.signing.enable_signing`), or
        None when the links do not verify signatures."""

    async def open(self) -> None:
        """Open every link (closing the opened ones if one fails)."""
        try:
            for link in self.links:
                await link.open()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for link in self.links:
            link.close()

    @contextlib.contextmanager
    def batch(self) -> Iterator[None]:
        """Batch every link's sends to an address inside the block (:meth:`Link.begin_batch`)."""
        for link in self.links:
            link.begin_batch()
        try:
            yield
        finally:
            for link in self.links:
                link.end_batch()

    def broadcast(self, msg: Any) -> None:
        """Send ``msg`` on every link to every remote (e.g. the GCS HEARTBEAT)."""
        for link in self.links:
            link.send(msg)

    def stats(self) -> dict[str, dict[str, Any]]:
        """Counters per link name: messages received and sent, corrupt and unknown frames,
        socket errors, frames not sent (``unsent``, by reason in ``unsent_reasons``) and
        TCP outages."""
        return {lk.name: {"rx": lk.rx, "tx": lk.tx, "bad": lk.bad, "unknown": lk.unknown,
                          "errors": lk.errors, "unsent": lk.unsent,
                          "unsent_reasons": dict(lk.unsent_reasons), "outages": lk.outages}
                for lk in self.links}
