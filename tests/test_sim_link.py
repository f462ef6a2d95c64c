"""Integration tests: ``flock-sim`` as a real subprocess on 127.0.0.1, pymavlink clients."""

from __future__ import annotations

import math
import os
import random
import socket
import subprocess
import sys
import threading
import time

import pytest
from flight_files import wait_until
from pymavlink.dialects.v20 import ardupilotmega as M

from sim.client import VELOCITY_MASK, MavClient

HOST = "127.0.0.1"
START = 60.0
"""Wall s a simulator subprocess may take to start answering on a loaded machine (a
deadline: the tests go on as soon as it answers)."""


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def _free_base(n: int, step: int, kind: int) -> int:
    """A base port with base + step * i free for i < n (TCP or UDP ``kind``)."""
    for _ in range(200):
        base = random.randint(20000, 60000 - step * n)
        socks = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                s.bind((HOST, base + step * i))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port range")


class SimProcess:
    def __init__(self, *args: str) -> None:
        self.gcs_port = _free_udp_port()
        cmd = [sys.executable, "-m", "sim", "--gcs", f"udp:{HOST}:{self.gcs_port}", *args]
        self.client = MavClient.udp_listen(self.gcs_port)
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def stop(self) -> tuple[str, str]:
        self.client.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                return self.proc.communicate(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        return self.proc.communicate(timeout=5)


@pytest.fixture
def start():
    procs: list[SimProcess] = []

    def _start(*args: str) -> SimProcess:
        p = SimProcess(*args)
        procs.append(p)
        return p

    yield _start
    for p in procs:
        p.stop()


def _sysids_heard(client: MavClient, n: int, timeout: float = START) -> set[int]:
    seen: set[int] = set()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and len(seen) < n:
        for m in client.recv(0.2):
            if m.get_type() == "HEARTBEAT":
                seen.add(m.get_srcSystem())
    return seen


def _fly_guided(c: MavClient, sysid: int, alt: float = 10.0) -> None:
    assert c.set_mode(sysid, 4).result == M.MAV_RESULT_ACCEPTED
    assert c.arm(sysid).result == M.MAV_RESULT_ACCEPTED
    ack = c.command(sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    deadline = time.monotonic() + 60
    while True:  # takeoff complete: EXTENDED_SYS_STATE says in the air (not taking off)
        m = c.latest("EXTENDED_SYS_STATE", sysid)
        if m.landed_state == M.MAV_LANDED_STATE_IN_AIR:
            return
        assert time.monotonic() < deadline, "takeoff did not complete"
        time.sleep(0.05)


# ---------------------------------------------------------------------- discovery
def test_shared_link_discovers_every_vehicle_with_sysid_offset(start):
    sim = start("--count", "6", "--sysid-offset", "10", "--speedup", "2")
    assert _sysids_heard(sim.client, 6) == set(range(11, 17))


def test_per_vehicle_tcp_and_udp_ports(start):
    tcp = _free_base(3, 10, socket.SOCK_STREAM)
    udp = _free_base(3, 1, socket.SOCK_DGRAM)
    start("--count", "3", "--tcp-base", str(tcp), "--udp-base", str(udp), "--gcs", "none",
          "--ekf-delay", "0")
    for i in range(3):
        with MavClient.tcp(tcp + 10 * i, timeout=START) as c:
            hb = c.wait("HEARTBEAT", 5)
            assert hb.get_srcSystem() == i + 1
            ack = c.command(i + 1, M.MAV_CMD_REQUEST_MESSAGE,
                            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            assert c.wait("AUTOPILOT_VERSION", 3).uid == i + 1
    for i in range(3):
        with MavClient.udp_connect(udp + i) as c:
            c.heartbeat()  # a listening UDP port answers whoever spoke last
            hb = c.wait("HEARTBEAT", 5)
            assert hb.get_srcSystem() == i + 1
            # (not the UNKNOWN_437 frames: AVAILABLE_MODES_MONITOR, not in the dialect)
            assert {m.get_srcSystem() for m in c.collect(0.5) if m.get_msgId() >= 0} == {i + 1}


# ---------------------------------------------------------------------- flight
def test_arm_takeoff_velocity_setpoints_and_timeout(start):
    # EKF ready 3 simulated s after boot (0.6 wall s): time for the arm attempt before it
    sim = start("--count", "2", "--speedup", "5", "--ekf-delay", "3")
    c = sim.client
    c.wait("HEARTBEAT", START)
    # arming before the position estimate is ready is refused with a PreArm text
    ack = c.arm(1)
    assert ack.result == M.MAV_RESULT_FAILED
    deadline = time.monotonic() + 60
    while True:  # wait for the EKF
        hb = c.latest("HEARTBEAT", 1)
        if hb.system_status == M.MAV_STATE_STANDBY:
            break
        assert time.monotonic() < deadline
    _fly_guided(c, 1)
    # fly 10 m/s North, 5 m/s East: a setpoint after each position report of vehicle 1
    # until it flies the velocity the arducopter airframe gives it, along its direction
    # at WPNAV_SPEED (10 m/s), with a generous deadline (a busy machine is slow)
    want = (4 * 5 ** 0.5, 2 * 5 ** 0.5)
    deadline = time.monotonic() + 30
    while True:
        c.velocity(1, 10.0, 5.0)
        c.heartbeat()
        m = c.wait("LOCAL_POSITION_NED", 5, sysid=1)
        if (m.vx, m.vy) == pytest.approx(want, abs=0.2) or time.monotonic() > deadline:
            break
    assert (m.vx, m.vy) == pytest.approx(want, abs=0.2)
    assert m.z == pytest.approx(-10.0, abs=0.3)  # vz = 0: altitude held
    tgt = c.latest("POSITION_TARGET_LOCAL_NED", 1)
    assert (tgt.vx, tgt.vy) == pytest.approx((10.0, 5.0)) and tgt.type_mask & 0b111 == 0b111
    other = c.latest("LOCAL_POSITION_NED", 2)
    assert (other.vx, other.vy) == (0.0, 0.0)  # the command reached only sysid 1
    # stop sending: GUID_TIMEOUT (3 s simulated) then the vehicle brakes and holds, within
    # 10 s simulated of the last setpoint (read on the vehicle's clock, not the wall's)
    held = c.wait(lambda x: x.get_type() == "LOCAL_POSITION_NED" and
                  x.time_boot_ms > m.time_boot_ms + 10_000, 60, sysid=1)
    assert math.hypot(held.vx, held.vy) < 0.2


def test_message_interval_changes_the_rate(start):
    sim = start("--count", "2", "--speedup", "4", "--ekf-delay", "0")
    c = sim.client
    c.wait("HEARTBEAT", START)

    def rate(sysid: int) -> float:
        c.drain()
        msgs = [m for m in c.collect(1.0, ["GLOBAL_POSITION_INT"]) if m.get_srcSystem() == sysid]
        span = (msgs[-1].time_boot_ms - msgs[0].time_boot_ms) / 1000.0
        return (len(msgs) - 1) / span  # per simulated second

    assert rate(1) == pytest.approx(10.0, rel=0.15)
    ack = c.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                    500_000)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert rate(1) == pytest.approx(2.0, rel=0.15)
    assert rate(2) == pytest.approx(10.0, rel=0.15)  # per vehicle (and per link)
    ack = c.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                    40_000)
    assert rate(1) == pytest.approx(25.0, rel=0.15)
    ack = c.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 100_000)
    assert ack.result == M.MAV_RESULT_FAILED


def test_refusals_are_acked_with_the_right_result(start):
    sim = start("--count", "1", "--speedup", "4", "--ekf-delay", "0")
    c = sim.client
    c.wait("HEARTBEAT", START)
    assert c.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == \
        M.MAV_RESULT_FAILED  # disarmed
    assert c.set_mode(1, 3).result == M.MAV_RESULT_FAILED  # AUTO without a mission
    assert c.set_mode(1, 6).result == M.MAV_RESULT_ACCEPTED  # RTL
    assert c.arm(1).result == M.MAV_RESULT_FAILED  # RTL is not armable
    texts = [m for m in c.history if m.get_type() == "STATUSTEXT" and "armable" in m.text]
    assert texts and texts[0].severity == M.MAV_SEVERITY_CRITICAL
    assert c.command(1, 31000).result == M.MAV_RESULT_UNSUPPORTED


class _SetpointStream(threading.Thread):
    """A velocity setpoint to ``sysid`` every 20 ms from a thread of its own (own packer,
    the client's socket), so the test's command round trips never pause the stream: PX4
    leaves OFFBOARD after COM_OF_LOSS_T (1 s simulated, 0.25 wall s at speedup 4)."""

    def __init__(self, c: MavClient, sysid: int, vn: float, ve: float, vd: float) -> None:
        super().__init__(daemon=True)
        self.sock, self.dest = c.sock, c.dest
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        nan = math.nan
        self.msg = M.MAVLink_set_position_target_local_ned_message(
            0, sysid, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_MASK, nan, nan, nan, vn, ve, vd,
            0.0, 0.0, 0.0, 0.0, 0.0)
        self.sent = 0
        self.halt = threading.Event()

    def run(self) -> None:
        while not self.halt.is_set():
            self.sock.sendto(self.msg.pack(self.mav), self.dest)
            self.mav.seq = (self.mav.seq + 1) & 0xFF
            self.sent += 1
            self.halt.wait(0.02)

    def __enter__(self) -> _SetpointStream:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.halt.set()
        self.join(5)


def test_px4_offboard_sequence(start):
    sim = start("--count", "1", "--speedup", "4", "--ekf-delay", "0", "--autopilot", "px4")
    c = sim.client
    hb = c.wait("HEARTBEAT", START)
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    # disarmed: PX4 accepts any mode, OFFBOARD without a stream too (UserModeIntention.cpp)
    assert c.set_mode(1, 6).result == M.MAV_RESULT_ACCEPTED
    with _SetpointStream(c, 1, 0.0, 0.0, -2.0) as stream:  # climb, until the end
        assert wait_until(lambda: stream.sent >= 10, 60, step=0.01)
        assert c.set_mode(1, 6).result == M.MAV_RESULT_ACCEPTED
        assert c.arm(1).result == M.MAV_RESULT_ACCEPTED
        armed_ms = c.latest("LOCAL_POSITION_NED", 1).time_boot_ms
        # climbing: 3 m within 8 simulated s (2 wall s at speedup 4) of arming
        m = c.wait(lambda x: x.get_type() == "LOCAL_POSITION_NED" and
                   (x.z < -3.0 or x.time_boot_ms > armed_ms + 8000), 60, sysid=1)
        assert m.z < -3.0
        hb = c.latest("HEARTBEAT", 1)
        assert hb.custom_mode == 6 << 16 and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_collision_between_two_vehicles_is_reported(start):
    sim = start("--count", "2", "--spacing", "30", "--speedup", "5", "--ekf-delay", "0")
    c = sim.client
    c.wait("HEARTBEAT", START)
    for s in (1, 2):
        _fly_guided(c, s, alt=10.0)
    # vehicle 1 is at East 0, vehicle 2 at East 30: steer them into each other
    seen = None
    deadline = time.monotonic() + 60
    while seen is None and time.monotonic() < deadline:
        c.velocity(1, 0.0, 6.0)
        c.velocity(2, 0.0, -6.0)
        for m in c.recv(0.02):
            if m.get_type() == "STATUSTEXT" and "Collision" in m.text:
                seen = m
    assert seen is not None and seen.severity == M.MAV_SEVERITY_CRITICAL


def test_garbage_does_not_crash_it(start):
    sim = start("--count", "2", "--speedup", "4", "--ekf-delay", "0")
    c = sim.client
    c.wait("HEARTBEAT", START)
    rng = random.Random(1)
    good = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                          M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                          0, 0, 0, 0, 0, 0).pack(M.MAVLink(None, 255, 190))
    for _ in range(200):
        kind = rng.randrange(4)
        if kind == 0:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        elif kind == 1:
            data = good[: rng.randrange(1, len(good))]  # truncated
        elif kind == 2:
            data = bytearray(good)
            data[-1] ^= 0xFF  # bad CRC
            data = bytes(data)
        else:
            data = b"\xfd" + bytes([rng.randrange(256) for _ in range(rng.randrange(9, 40))])
        c.send_bytes(data)
    nan = math.nan
    for mask in (3527, 0, 0xFFFF):  # NaN setpoints, a NaN-everywhere target
        c.send(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, mask, nan, nan, nan, nan, math.inf, nan, nan, nan, nan, nan, nan))
    c.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                          nan, nan, nan, nan, nan, nan, nan))
    ack = c.command(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    m = c.latest("GLOBAL_POSITION_INT", 1)
    assert m.lat != 0
    assert sim.proc.poll() is None


def test_port_in_use_is_a_one_line_error():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "sim", "--gcs", "none", "--tcp-base",
                            str(port), "--duration", "1"], capture_output=True, text=True,
                           timeout=20)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(port) in lines[0] and "in use" in lines[0]
    assert "Traceback" not in r.stderr


def test_bad_flag_is_a_one_line_error():
    r = subprocess.run([sys.executable, "-m", "sim", "--speedup", "nan", "--duration", "1"],
                       capture_output=True, text=True, timeout=20)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_airborne_scenario_start(start):
    sim = start("--scenario", "paper-5", "--airborne", "--speedup", "2")
    c = sim.client
    seen: dict[int, object] = {}
    deadline = time.monotonic() + START
    while len(seen) < 5 and time.monotonic() < deadline:
        for m in c.recv(0.2):
            if m.get_type() == "LOCAL_POSITION_NED":
                seen[m.get_srcSystem()] = m
    assert set(seen) == {1, 2, 3, 4, 5}
    for m in seen.values():
        assert (m.vx, m.vy) == pytest.approx((10.0, 0.0), abs=0.01)
        assert m.z == pytest.approx(-20.0, abs=0.1)
    hb = c.latest("HEARTBEAT", 3)
    assert hb.custom_mode == 4 and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_mavutil_connection_over_tcp(start):
    """pymavlink's standard mavutil API (as MAVProxy and scripts use it) flies a vehicle."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    tcp = _free_base(2, 10, socket.SOCK_STREAM)
    start("--count", "2", "--tcp-base", str(tcp), "--gcs", "none", "--ekf-delay", "0",
          "--speedup", "4")
    deadline = time.monotonic() + START
    while True:
        try:
            conn = mavutil.mavlink_connection(f"tcp:{HOST}:{tcp + 10}", source_system=255,
                                              autoreconnect=False)
            break
        except OSError:
            assert time.monotonic() < deadline
            time.sleep(0.1)
    try:
        hb = conn.wait_heartbeat(timeout=5)
        assert hb is not None and conn.target_system == 2
        assert conn.flightmode == "STABILIZE"
        # an ArduCopter port streams only its HEARTBEAT until asked (SRx_ 0): ask, as
        # MAVProxy does at connect
        conn.mav.request_data_stream_send(conn.target_system, conn.target_component,
                                          M.MAV_DATA_STREAM_ALL, 10, 1)
        conn.set_mode("GUIDED")
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        conn.arducopter_arm()
        assert conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5).result == 0
        conn.mav.command_long_send(2, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 5)
        assert conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5).result == 0
        m = None
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end:
            m = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=1)
            if m is not None and m.relative_alt > 4800:
                break
        assert m is not None and m.relative_alt > 4800
        conn.wait_heartbeat(timeout=3)
        assert conn.motors_armed()
    finally:
        conn.close()


def test_message_interval_is_per_link(start):
    tcp = _free_base(1, 10, socket.SOCK_STREAM)
    sim = start("--count", "1", "--tcp-base", str(tcp), "--speedup", "4", "--ekf-delay", "0")
    shared = sim.client
    shared.wait("HEARTBEAT", START)
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT

    def rate(c: MavClient) -> float:
        c.drain()
        msgs = c.collect(1.0, ["GLOBAL_POSITION_INT"])
        return (len(msgs) - 1) / ((msgs[-1].time_boot_ms - msgs[0].time_boot_ms) / 1000.0)

    with MavClient.tcp(tcp, stream_rate=None) as c:  # this link asks for positions only
        assert c.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 250_000).result == 0
        ack = c.command(1, M.MAV_CMD_GET_MESSAGE_INTERVAL, gpi)
        assert ack.result == 0 and c.wait("MESSAGE_INTERVAL", 3).interval_us == 250_000
        assert rate(c) == pytest.approx(4.0, rel=0.15)
        assert rate(shared) == pytest.approx(10.0, rel=0.15)
        # REQUEST_DATA_STREAM (ArduPilot groups) on the shared link only
        shared.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION,
                                                          2, 1))
        assert rate(shared) == pytest.approx(2.0, rel=0.2)
        assert rate(c) == pytest.approx(4.0, rel=0.15)


def test_two_ground_stations_each_get_their_own_shared_link(start):
    other_port = _free_udp_port()
    other = MavClient.udp_listen(other_port)
    try:
        sim = start("--count", "2", "--gcs", f"udp:{HOST}:{other_port}", "--ekf-delay", "0",
                    "--speedup", "2")
        # start() put its own --gcs first: both ground stations hear both vehicles
        assert _sysids_heard(sim.client, 2) == {1, 2}
        assert _sysids_heard(other, 2) == {1, 2}
        assert other.arm(2).result == M.MAV_RESULT_ACCEPTED  # ACKed on the asking link
    finally:
        other.close()


def test_the_client_asks_again_until_a_stream_arrives(monkeypatch):
    """MavClient asks a vehicle for its streams on its HEARTBEATs, at most once a second,
    until a stream of it arrives (the first ask can be lost on a lossy link); replies and
    ids outside the dialect do not count as streams."""
    import types

    import sim.client as client_mod

    clock = [100.0]
    monkeypatch.setattr(client_mod, "time", types.SimpleNamespace(monotonic=lambda: clock[0]))
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind((HOST, 0))
    vehicle.settimeout(0.5)
    port = _free_udp_port()
    c = MavClient.udp_listen(port)
    mav = M.MAVLink(None, srcSystem=7, srcComponent=1)

    def hear(msg) -> list:
        """The vehicle sends ``msg``; what the client then asked for (REQUEST_DATA_STREAM)."""
        vehicle.sendto(msg.pack(mav), (HOST, port))
        assert c.recv(2.0)
        vehicle.setblocking(False)
        asks = []
        try:
            while True:
                parsed = M.MAVLink(None).parse_buffer(vehicle.recv(65536)) or []
                asks += [m for m in parsed if m.get_type() == "REQUEST_DATA_STREAM"]
        except BlockingIOError:
            pass
        vehicle.settimeout(0.5)
        return asks

    beat = M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3, 3)
    try:
        first = hear(beat)
        assert [(m.target_system, m.req_stream_id, m.req_message_rate, m.start_stop)
                for m in first] == [(7, M.MAV_DATA_STREAM_ALL, 10, 1)]
        clock[0] += 0.5
        assert hear(beat) == []  # within the second
        ack = M.MAVLink_command_ack_message(M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0, 255, 190)
        assert hear(ack) == []  # a reply: not a stream
        clock[0] += 0.6
        assert len(hear(beat)) == 1  # the first ask was lost: asked again
        gpi = M.MAVLink_global_position_int_message(1000, 0, 0, 0, 0, 0, 0, 0, 0)
        hear(gpi)
        clock[0] += 5.0
        assert hear(beat) == []  # it streams now
    finally:
        c.close()
        vehicle.close()
