"""Nothing a link could not send is lost without a word (gcs.mavlink.link): frames sent while
a TCP link reconnects, before a UDP link opens or after it closes, and serial output the
descriptor did not take at once are either finished or counted as not sent, never in tx."""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import logging
import os
from collections.abc import Callable, Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

import gcs.mavlink.link as link_mod
from gcs.mavlink.link import Endpoint, Link, LinkManager

DEADLINE_S = 5.0
"""Longest wait for an awaited event, s (a hang guard: each event comes in milliseconds)."""


def _setpoint(sysid: int) -> M.MAVLink_message:
    return M.MAVLink_set_position_target_local_ned_message(
        0, sysid, 1, M.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, float(sysid), 0, 0, 0, 0, 0, 0, 0)


FRAME = len(_setpoint(1).pack(M.MAVLink(None)))
"""Bytes of one setpoint frame."""


async def _until(cond: Callable[[], bool], what: str, timeout: float = DEADLINE_S) -> None:
    """Wait until ``cond()`` holds, at most ``timeout`` s (then fail naming ``what``)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not cond():
        if loop.time() > end:
            pytest.fail(f"timed out waiting for {what}")
        await asyncio.sleep(0.005)


def _setpoints(data: bytes) -> list[float]:
    """The vx of every setpoint frame in ``data``, in order (the sysid they were made for)."""
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    return [m.vx for m in parser.parse_buffer(bytes(data)) or ()
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]


class _Server:
    """A 127.0.0.1 TCP server keeping every byte received and its connections."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.writers: list[asyncio.StreamWriter] = []
        self.server: asyncio.AbstractServer | None = None

    async def start(self, port: int = 0) -> int:
        self.data.clear()
        self.server = await asyncio.start_server(self._serve, "127.0.0.1", port)
        return self.server.sockets[0].getsockname()[1]

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.writers.append(writer)
        while chunk := await reader.read(65536):
            self.data += chunk

    async def cut(self) -> None:
        """Stop listening and close every connection."""
        assert self.server is not None
        self.server.close()
        for w in self.writers:
            w.close()
        self.writers.clear()
        await self.server.wait_closed()


def test_tcp_frames_sent_while_reconnecting_are_counted_not_sent_and_logged(caplog):
    caplog.set_level(logging.INFO, logger="gcs.mavlink.link")

    async def main() -> None:
        server = _Server()
        port = await server.start()
        url = f"tcp:127.0.0.1:{port}"
        links = LinkManager([url], 255, lambda *a: None)
        link = links.links[0]
        link.reconnect_s = 0.02
        await links.open()
        attempts = 0
        connect = link._connect_tcp

        async def counted_connect() -> None:
            nonlocal attempts
            attempts += 1
            await connect()
        link._connect_tcp = counted_connect
        try:
            with links.batch():
                for s in range(1, 11):
                    link.send(_setpoint(s), url)
            await _until(lambda: len(_setpoints(server.data)) == 10, "the first 10 frames")
            assert link.tx == 10 and link.unsent == 0

            link.begin_batch()  # cut mid-batch: 30 frames held, then the server goes
            for s in range(11, 41):
                link.send(_setpoint(s), url)
            await server.cut()
            await _until(lambda: link.transport is None, "the link to notice the loss")
            link.end_batch()
            link.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # unbatched, too
            assert link.tx == 10  # nothing sent while down is counted as sent
            assert link.unsent == 31 and link.unsent_reasons == {"reconnecting": 31}
            assert link.unsent_bytes == 30 * FRAME + len(
                M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(M.MAVLink(None)))
            stats = links.stats()[url]
            assert stats["unsent"] == 31 and stats["tx"] == 10 and stats["outages"] == 1
            assert stats["unsent_reasons"] == {"reconnecting": 31}

            await _until(lambda: attempts >= 3, "three failed reconnect attempts")
            await server.start(port)
            await _until(lambda: link.transport is not None, "the link to reconnect")
            await _until(lambda: any(r.levelno == logging.INFO for r in caplog.records),
                         "the back-online line")
            for s in range(41, 46):
                link.send(_setpoint(s), url)
            await _until(lambda: len(_setpoints(server.data)) == 5, "frames after the return")
            assert _setpoints(server.data) == [float(s) for s in range(41, 46)]
            assert link.tx == 15 and link.unsent == 31
        finally:
            links.close()
            if server.server is not None:
                await server.cut()

    asyncio.run(main())
    records = [r for r in caplog.records if r.name == "gcs.mavlink.link"]
    warnings = [r for r in records if r.levelno == logging.WARNING]
    infos = [r for r in records if r.levelno == logging.INFO]
    assert len(warnings) == 1, [r.getMessage() for r in records]  # not one per attempt
    assert "lost (closed by the peer)" in warnings[0].getMessage()
    assert len(infos) == 1 and "31 frames not sent" in infos[0].getMessage()
    assert " s down" in infos[0].getMessage()


def test_print_summary_names_a_link_with_unsent_frames(capsys):
    from gcs.flight.summary import print_summary

    s = {"scenario": "paper-5", "flew": [1], "vehicles": 1, "interrupted": False,
         "link_losses": 0, "lost_sysids": [], "refused": {}, "landed": [1],
         "links": {"tcp:127.0.0.1:5760": {"tx": 10, "unsent": 31,
                                          "unsent_reasons": {"reconnecting": 31}},
                   "udpin:0.0.0.0:14550": {"tx": 5, "unsent": 0, "unsent_reasons": {}}}}
    print_summary(s)
    out = capsys.readouterr().out
    assert "not sent             31 frames on tcp:127.0.0.1:5760 (reconnecting 31)" in out
    assert "udpin:0.0.0.0:14550" not in out


def test_udp_send_before_open_and_after_close_is_counted_not_sent():
    async def main() -> Link:
        link = Link(Endpoint(url="udpin:127.0.0.1:0", kind="udpin", host="127.0.0.1", port=0),
                    255, lambda *a: None)
        link.send(_setpoint(1), ("127.0.0.1", 9))
        assert link.unsent == 1 and link.unsent_reasons == {"not open": 1}
        await link.open()
        link.close()
        with link_batch(link):
            link.send(_setpoint(2), ("127.0.0.1", 9))
            link.send(_setpoint(3), ("127.0.0.1", 9))
        return link

    link = asyncio.run(main())
    assert link.tx == 0 and link.tx_bytes == 0
    assert link.unsent == 3 and link.unsent_bytes == 3 * FRAME
    assert link.unsent_reasons == {"not open": 1, "closed": 2}


@contextlib.contextmanager
def link_batch(link: Link) -> Iterator[None]:
    """``with link_batch(link):`` one link's batch (as :meth:`LinkManager.batch`)."""
    link.begin_batch()
    try:
        yield
    finally:
        link.end_batch()


def _serial_link(fd: int) -> Link:
    link = Link(Endpoint(url="serial:/dev/pipe", kind="serial", device="/dev/pipe"), 255,
                lambda *a: None)
    link.fd = fd
    link.remotes.append("/dev/pipe")
    return link


def test_serial_partial_writes_are_finished_in_order(monkeypatch):
    """A descriptor that takes a few bytes a write and fills up (a 4096-byte pipe): every
    frame arrives whole and in order once it drains, and only then counts in tx."""
    r, w = os.pipe()
    fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 4096)
    os.set_blocking(w, False)
    os.set_blocking(r, False)
    real_write = os.write
    monkeypatch.setattr(os, "write", lambda fd, data: real_write(fd, bytes(data[:500]))
                        if fd == w else real_write(fd, data))
    got = bytearray()

    async def main() -> Link:
        link = _serial_link(w)
        with link_batch(link):
            for s in range(1, 201):
                link.send(_setpoint(s), "/dev/pipe")
        assert link.tx < 200 and link._pending  # the pipe is full: a tail waits
        loop = asyncio.get_running_loop()
        loop.add_reader(r, lambda: got.extend(os.read(r, 1000)))
        try:
            await _until(lambda: link.tx == 200, "the pending serial output")
            await _until(lambda: len(got) == 200 * FRAME, "every byte at the reader")
        finally:
            loop.remove_reader(r)
            link.close()
        return link

    try:
        link = asyncio.run(main())
    finally:
        os.close(r)
    assert _setpoints(got) == [float(s) for s in range(1, 201)]
    assert link.tx_bytes == 200 * FRAME and link.unsent == 0


def test_serial_output_not_written_is_counted_exactly(monkeypatch):
    """Output cut short and never finished (the link closed first), and output past
    SERIAL_PENDING_BYTES, is counted frame by frame as not sent, never in tx."""
    r, w = os.pipe()
    os.set_blocking(w, False)
    calls = 0
    real_write = os.write

    def stuck_write(fd: int, data: bytes) -> int:
        nonlocal calls
        if fd != w:
            return real_write(fd, data)
        calls += 1
        if calls > 1:
            raise BlockingIOError(11, "Resource temporarily unavailable")
        return real_write(fd, bytes(data[:10]))  # the first write takes 10 bytes

    monkeypatch.setattr(os, "write", stuck_write)
    monkeypatch.setattr(link_mod, "SERIAL_PENDING_BYTES", 2 * FRAME)

    async def main() -> Link:
        link = _serial_link(w)
        for s in range(1, 5):  # one write each: a tail and one whole frame fit the bound
            link.send(_setpoint(s))
        assert link.tx == 0 and link._pending_bytes == 2 * FRAME - 10
        link.close()
        return link

    try:
        link = asyncio.run(main())
    finally:
        os.close(r)
    assert link.tx == 0 and link.tx_bytes == 10
    assert link.unsent == 4 and link.unsent_bytes == 4 * FRAME - 10
    assert link.unsent_reasons == {"serial output full": 2, "closed with output pending": 2}
