"""Lockstep: the simulator steps only as far as the bridge grants.

Unit tests of both sides (the wire, the grant's rounding, the bridge's lockstep clock and
its horizon), the simulator in-process against a fake ground station on loopback, and
two real ``gcs --sitl`` flights that must come out identical, one beside CPU hogs.
"""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.mavlink import lockstep as gls
from gcs.mavlink.clock import Clock
from sim import lockstep as sls
from sim.simulator import SimConfig, Simulator

# ---------------------------------------------------------------------- the wire


def test_both_sides_speak_the_same_twelve_bytes():
    data = sls.pack(sls.REPORT, 1.25)
    assert data == b"FLKS" + bytes([1]) + (1_250_000).to_bytes(8, "little")
    assert sls.unpack(data) == (sls.REPORT, 1.25)
    assert gls.MAGIC == sls.MAGIC and gls._SIZE == len(data)
    assert sls.unpack(b"FLKS" + bytes(9)) is None  # kind 0 is nothing
    assert sls.unpack(b"\xfd" + bytes(11)) is None  # a MAVLink frame is not lockstep


def test_a_grant_reaches_the_step_that_covers_it():
    ls = sls.Lockstep(dt=0.02)
    ls.on_datagram(sls.pack(sls.GRANT, 0.105))  # 5.25 steps: the 6th step reaches it
    assert ls.granted == 6
    ls.on_datagram(sls.pack(sls.GRANT, 0.1))  # an older grant (a repeat) never goes back
    assert ls.granted == 6
    ls.on_datagram(sls.pack(sls.GRANT, 0.2 + 1e-6))  # just past a step: that step + 1
    assert ls.granted == 11
    assert ls.grants == 3
    assert not ls.on_datagram(b"\xfe\x09" + bytes(10))


def test_a_report_is_repeated_only_after_the_repeat_interval():
    ls = sls.Lockstep(dt=0.02)
    assert ls.report_due(5) and not ls.report_due(5)
    ls._report_wall -= sls.REPEAT  # as if REPEAT wall s passed
    assert ls.report_due(5)
    assert ls.report_due(6)
    assert ls.reports == 3 and ls.waits == 2


def test_the_simulator_gives_a_silent_ground_station_up(capsys):
    ls = sls.Lockstep(dt=0.02, timeout=0.5, first_timeout=2.0)
    ls._last_grant -= 1.0
    ls.check_alive()
    assert ls.active  # no grant yet: the first timeout (2 s) applies
    ls.on_datagram(sls.pack(sls.GRANT, 1.0))
    ls._last_grant -= 1.0
    ls.check_alive()
    assert not ls.active
    assert "stopped granting for 0.5 wall s" in ls.gave_up
    assert "running free" in capsys.readouterr().err


# ---------------------------------------------------------------------- the bridge's clock


def test_the_lockstep_clock_moves_only_with_reports():
    async def main():
        clock = Clock(speedup=10.0, lockstep=True)
        woke: list[tuple[str, float]] = []

        async def sleeper(name, t):
            await clock.until(t)
            woke.append((name, clock.now()))
        tasks = [asyncio.ensure_future(sleeper("b", 0.3)), asyncio.ensure_future(sleeper("a", 0.1))]
        await asyncio.sleep(0.05)  # wall time passes: nothing moves
        assert clock.now() == 0.0 and woke == []
        clock.advance(100.0)  # the simulator's time at the bridge's 0
        assert clock.origin == 100.0 and clock.next_deadline() == pytest.approx(0.1)
        clock.advance(100.12)
        await asyncio.wait_for(tasks[1], 5.0)  # "a" wakes (and ends); "b" still sleeps
        assert woke == [("a", pytest.approx(0.12))] and not tasks[0].done()
        assert clock.next_deadline() == pytest.approx(0.3)
        clock.advance(100.5)
        await asyncio.gather(*tasks)
        assert woke[1] == ("b", pytest.approx(0.5))
        assert clock.next_deadline() is None
    asyncio.run(main())


def test_a_lockstep_timeout_counts_simulated_time_not_wall_time():
    async def main():
        clock = Clock(speedup=2.0, lockstep=True)
        clock.advance(0.0)
        never = asyncio.get_running_loop().create_future()
        task = asyncio.ensure_future(clock.wait_for(never, 1.0))  # 1 "wall" s = 2 clock s
        await asyncio.sleep(0.05)
        assert not task.done()  # the simulator has not moved: no timeout
        clock.advance(1.9)
        await asyncio.sleep(0)
        assert not task.done()
        clock.advance(2.0)
        with pytest.raises(TimeoutError):
            await task
        assert never.cancelled()
    asyncio.run(main())


def test_leaving_lockstep_continues_on_the_wall_clock():
    async def main():
        clock = Clock(speedup=1.0, lockstep=True)
        clock.advance(5.0)
        clock.advance(7.0)
        waiter = asyncio.ensure_future(clock.until(2.05))
        poll = asyncio.ensure_future(clock.poll())
        await asyncio.sleep(0)
        clock.leave_lockstep()
        await poll  # the pollers are woken
        assert 2.0 <= clock.now() < 2.05
        await asyncio.wait_for(waiter, 1.0)  # then wall time carries the clock on
        assert clock.now() >= 2.05
    asyncio.run(main())


class FakeLink:
    def __init__(self) -> None:
        self.sent: list[tuple[bytes, object]] = []

    def send_bytes(self, buf, addr=None):
        self.sent.append((buf, addr))


def test_the_bridge_grants_up_to_its_next_deadline_once_idle():
    async def main():
        clock = Clock(lockstep=True)
        ls = gls.Lockstep(clock, quantum=0.05)
        link, addr = FakeLink(), ("127.0.0.1", 9)
        sent_at: list[float] = []

        async def tick():  # woken by the report, it "sends" before the grant goes out
            await clock.until(0.1)
            sent_at.append(len(link.sent))
            await clock.until(0.13)
        async def granted(n: int) -> None:  # the bridge idle (we wait on a timer): it grants
            while len(link.sent) < n:
                await asyncio.sleep(0.001)
        task = asyncio.ensure_future(tick())
        await asyncio.sleep(0)  # the tick registers its wait
        assert ls.on_datagram(link, sls.pack(sls.REPORT, 10.0), addr)  # origin 10 s
        await asyncio.wait_for(granted(1), 5.0)
        assert gls._FORMAT.unpack_from(link.sent[-1][0], 4) == (2, 10_050_000)  # quantum
        ls.on_datagram(link, sls.pack(sls.REPORT, 10.1), addr)
        await asyncio.wait_for(granted(2), 5.0)
        assert sent_at == [1]  # the tick ran before the second grant was sent
        assert gls._FORMAT.unpack_from(link.sent[-1][0], 4) == (2, 10_130_000)  # deadline
        assert link.sent[-1][1] == addr and ls.grants == 2 and ls.reports == 2
        assert not ls.on_datagram(link, b"\xfd" + bytes(11), addr)
        task.cancel()
    asyncio.run(main())


def test_with_several_simulators_the_clock_waits_for_the_slowest():
    """``peers=2`` (two simulators, one per link): the clock stands still until both have
    reported, then follows the earlier of their times; every grant goes to both."""
    async def main():
        clock = Clock(lockstep=True)
        ls = gls.Lockstep(clock, quantum=0.05, peers=2)
        a, b = FakeLink(), FakeLink()
        pa, pb = ("127.0.0.1", 9), ("127.0.0.1", 10)

        async def granted(n: int) -> None:  # the bridge idle: its n-th grant goes out
            while ls.grants < n:
                await asyncio.sleep(0.001)
        assert ls.on_datagram(a, sls.pack(sls.REPORT, 0.0), pa)
        assert a.sent == [] and clock.origin is None  # b has not reported yet
        assert not ls._pending  # and no grant is coming
        ls.on_datagram(b, sls.pack(sls.REPORT, 0.0), pb)
        await asyncio.wait_for(granted(1), 5.0)
        assert clock.origin == 0.0 and ls.grants == 1
        assert [gls._FORMAT.unpack_from(x[0][0], 4) for x in (a.sent, b.sent)] == [
            (2, 50_000)] * 2 and a.sent[0][1] == pa and b.sent[0][1] == pb
        ls.on_datagram(a, sls.pack(sls.REPORT, 0.05), pa)  # a is there, b still stepping
        assert not ls._pending
        assert clock.now() == 0.0
        ls.on_datagram(b, sls.pack(sls.REPORT, 0.04), pb)
        await asyncio.wait_for(granted(2), 5.0)
        assert clock.now() == pytest.approx(0.04)  # the earlier of the two
        assert gls._FORMAT.unpack_from(b.sent[-1][0], 4) == (2, 90_000)  # 0.04 + quantum
        ls.on_datagram(b, sls.pack(sls.REPORT, 0.06), pb)
        await asyncio.wait_for(granted(3), 5.0)
        assert clock.now() == pytest.approx(0.05)
        # the watchdog names the simulator that went silent
        ls._reached[(id(a), pa)] = (a, pa, 0.05, 0.0)
        ls._last_report = 0.0
        ls.timeout = 0.01
        ls.start()

        async def gave_up() -> None:
            while clock.lockstep:
                await asyncio.sleep(0.01)
        await asyncio.wait_for(gave_up(), 10.0)
        assert ls.gave_up is not None and "('127.0.0.1', 9) stopped reporting" in ls.gave_up
        assert not clock.lockstep
        ls.close()
    asyncio.run(main())
    with pytest.raises(ValueError, match="peers"):
        gls.Lockstep(Clock(lockstep=True), peers=0)


# ---------------------------------------------------------------------- the simulator


def _setpoint(vn: float) -> bytes:
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    return M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, vn, 0, 0, 0, 0, 0, 0, 0).pack(mav)


def test_the_simulator_waits_for_grants_and_a_setpoint_acts_from_the_next_step():
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(5.0)
    cfg = SimConfig(count=1, gcs=("127.0.0.1", gcs.getsockname()[1]), airborne=True,
                    velocities=((0.0, 0.0),), lockstep=True, speedup=20.0,
                    airframe_name="ideal")
    sim = Simulator(cfg)

    def report(after: float = -1.0) -> tuple[float, tuple]:
        """The first report past ``after`` (a waiting simulator repeats its report)."""
        while True:
            data, addr = gcs.recvfrom(65536)
            got = sls.unpack(data)
            if got is not None and got[0] == sls.REPORT and got[1] > after:
                return got[1], addr

    async def main():
        await sim.open()
        run = asyncio.ensure_future(sim.run())
        loop = asyncio.get_running_loop()
        t0, addr = await loop.run_in_executor(None, report)
        assert t0 == 0.0 and sim.steps == 0
        await asyncio.sleep(0.3)  # 6 simulated s of wall time at 20x: it did not move
        assert sim.steps == 0
        gcs.sendto(sls.pack(sls.GRANT, 0.1), addr)
        t1, _ = await loop.run_in_executor(None, report, 0.0)
        assert t1 == pytest.approx(0.1) and sim.steps == 5
        gcs.sendto(_setpoint(3.0), addr)  # sent after the report of step 5 ...
        gcs.sendto(sls.pack(sls.GRANT, 0.12), addr)
        t2, _ = await loop.run_in_executor(None, report, 0.1)
        assert t2 == pytest.approx(0.12)
        v = sim.vehicles[0]
        assert v.counters["setpoints"] == 2  # the airborne start's, then ours ...
        assert v.last_setpoint == pytest.approx(0.1)  # ... taken at 0.1 s, before step 6
        assert sim.fleet.v_cmd[0, 0] == 3.0 and 0.0 < sim.fleet.speed[0] < 0.5  # one step on
        run.cancel()
        await asyncio.gather(run, return_exceptions=True)
        sim.close()
    try:
        asyncio.run(main())
    finally:
        gcs.close()
    assert sim.summary()["lockstep_grants"] == 2


# ---------------------------------------------------------------------- whole flights


def _fly(tmp_path, name: str, hogs: int = 0, extra: tuple[str, ...] = (), count: int = 3,
         duration: float = 15) -> tuple[dict, dict]:
    run = tmp_path / f"{name}.npz"
    procs = [subprocess.Popen([sys.executable, "-c", "import time\nend = time.time() + 120\n"
                               "while time.time() < end: pass"]) for _ in range(hogs)]
    try:
        out = subprocess.run(
            [sys.executable, "-m", "gcs", "--sitl", str(count), "--speedup", "10",
             "--duration", str(duration), "--alt", "5", "--json", "--quiet", "--no-record",
             "--save-run", str(run), *extra], capture_output=True, text=True, timeout=300)
    finally:
        for p in procs:
            p.kill()
            p.wait()
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads([ln for ln in out.stdout.splitlines() if ln.startswith("{")][-1])
    with np.load(run) as z:
        return summary, {k: z[k] for k in ("positions", "velocities", "v_target")}


def _same_flight(quiet: dict, a: dict, busy: dict, b: dict) -> None:
    assert quiet["lockstep"]["gave_up"] is None and busy["lockstep"]["gave_up"] is None
    assert quiet["lockstep"]["grants"] > 100
    for key in a:  # bit for bit: the same samples, the same setpoints
        np.testing.assert_array_equal(a[key], b[key])
    assert quiet["sim"]["min_distance_m"] == busy["sim"]["min_distance_m"]
    assert quiet["missed_ticks"] == busy["missed_ticks"] == 0


def test_a_flight_in_lockstep_is_the_same_on_a_busy_machine(tmp_path):
    """From the ground: arming, takeoff and the flock phase."""
    quiet, a = _fly(tmp_path, "quiet")
    busy, b = _fly(tmp_path, "busy", hogs=2)
    _same_flight(quiet, a, busy, b)


def test_a_lossy_flight_in_lockstep_is_the_same_on_a_busy_machine(tmp_path):
    """On a 20 % lossy link (each way) the packets lost are the same too (sim/faults.py).
    Airborne: the flock phase runs on the lockstep clock, while a ground start's commands
    wait for their ACKs on the wall clock (gcs/mavlink/commands.py), so there a lost ACK's
    retry can fall in another step."""
    lossy = ("--airborne", "--sim-arg=--loss=0.2")
    quiet, a = _fly(tmp_path, "quiet", extra=lossy)
    busy, b = _fly(tmp_path, "busy", hogs=2, extra=lossy)
    _same_flight(quiet, a, busy, b)
    assert quiet["sim"]["setpoints"] == busy["sim"]["setpoints"] < quiet["setpoints_sent"]


def test_a_fleet_over_two_simulators_flies_in_lockstep_and_the_same_when_busy(tmp_path):
    """``--sitl 6 --sitl-per-link 3``: two simulators on two links (each hosts 3 of
    paper-6's vehicles as its sysids 1-3; the bridge names link 2's 4-6), one lockstep
    clock waiting for both; the flight is the same beside two CPU hogs."""
    two = ("--scenario", "paper-6", "--sitl-per-link", "3")
    quiet, a = _fly(tmp_path, "quiet", extra=two, count=6, duration=10)
    assert quiet["flew"] == quiet["landed"] == [1, 2, 3, 4, 5, 6]
    assert quiet["sim"]["simulators"] == 2 and quiet["sim"]["vehicles"] == 6
    assert quiet["sim"]["min_distance_scope"] == "within each simulator"
    assert quiet["sim"]["collisions"] == 0 and quiet["min_distance_m"] > 2.0
    assert len(quiet["links"]) == 2  # udpin:127.0.0.1:0 and udpin:127.0.0.1:0#1
    busy, b = _fly(tmp_path, "busy", hogs=2, extra=two, count=6, duration=10)
    _same_flight(quiet, a, busy, b)


def test_a_bridge_that_dies_releases_the_simulator(tmp_path):
    """The simulator leaves lockstep within --lockstep-timeout and runs free."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sim = subprocess.Popen([sys.executable, "-m", "sim", "--gcs", f"udp:127.0.0.1:{port}",
                            "--lockstep", "--lockstep-timeout", "1", "--speedup", "5",
                            "--stats"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    try:
        sock.settimeout(30)
        while True:  # the first report, then one grant, then silence
            data, addr = sock.recvfrom(65536)
            if sls.unpack(data):
                break
        ask = M.MAVLink(None, srcSystem=255, srcComponent=190)  # streams (SRx_ 0 by default)
        sock.sendto(ask.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
                    .pack(ask), addr)
        sock.sendto(sls.pack(sls.GRANT, 1.0), addr)
        deadline = time.monotonic() + 60
        free = False
        parser = M.MAVLink(None)
        parser.robust_parsing = True
        while time.monotonic() < deadline and not free:
            data, _ = sock.recvfrom(65536)
            msg = parser.parse_buffer(data) or []
            free = any(getattr(m, "time_boot_ms", 0) > 3000 for m in msg)  # past 1 s
        assert free, "the simulator never ran past the grant"
    finally:
        sim.terminate()
        out, err = sim.communicate(timeout=20)
        sock.close()
    assert "lockstep: the ground station stopped granting for 1 wall s; running free" in err
    stats = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    assert stats["lockstep_gave_up"].startswith("lockstep:")
