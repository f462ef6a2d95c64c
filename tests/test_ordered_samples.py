"""Ordered samples: the bridge drops a GLOBAL_POSITION_INT older than the
newest it has (by ``time_boot_ms``), the simulator reorders on purpose (``--reorder``), and
answers TIMESYNC with the time of the receipt."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.mavlink.clock import Clock
from gcs.mavlink.fleet import REBOOT_BACK, Fleet
from sim.errors import SimConfigError
from sim.faults import FaultConfig, Faults
from sim.link import Channel
from sim.simulator import SimConfig, Simulator

LINK = SimpleNamespace(name="udpin:127.0.0.1:0", send=lambda msg, addr: None)
ADDR = ("127.0.0.1", 1)
LAT0, LON0 = -35.0, 149.0


def _feed(fleet: Fleet, msg, sysid: int = 1, seq: int = 0):
    enc = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
    enc.seq = seq
    parsed = M.MAVLink(None).parse_buffer(msg.pack(enc))[0]
    return fleet.handle(LINK, ADDR, parsed)


def _position(t_ms: int, north_m: float):
    """A GLOBAL_POSITION_INT at ``north_m`` m north of the origin, stamped ``t_ms``."""
    lat = LAT0 + north_m / 111319.49079327357  # m per deg of latitude (EARTH_RADIUS)
    return M.MAVLink_global_position_int_message(t_ms, round(lat * 1e7), round(LON0 * 1e7),
                                                 20_000, 20_000, 1000, 0, 0, 0)


def _fleet() -> tuple[Fleet, object]:
    fleet = Fleet(Clock(), origin=(LAT0, LON0))
    _feed(fleet, M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR,
                                             M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4,
                                             M.MAV_STATE_ACTIVE, 3))
    return fleet, fleet.by_slot[0]


# ---------------------------------------------------------------------- the bridge


def test_a_newer_sample_is_taken_an_older_or_equal_one_dropped_and_counted():
    fleet, v = _fleet()
    _feed(fleet, _position(5000, 10.0))
    _feed(fleet, _position(5100, 11.0))       # newer: taken
    assert v.time_boot == pytest.approx(5.1) and fleet.pos[0, 0] == pytest.approx(11.0, abs=0.01)
    _feed(fleet, _position(5000, 10.0))       # older (a reordered datagram): dropped
    assert v.time_boot == pytest.approx(5.1) and fleet.pos[0, 0] == pytest.approx(11.0, abs=0.01)
    _feed(fleet, _position(5100, 99.0))       # the same time_boot_ms: a duplicate, dropped
    assert fleet.pos[0, 0] == pytest.approx(11.0, abs=0.01)
    _feed(fleet, _position(4900, 9.0))        # older again
    assert (v.samples_out_of_order, v.samples_duplicate, v.reboots) == (2, 1, 0)
    _feed(fleet, _position(5200, 12.0))       # newer: taken again
    assert v.time_boot == pytest.approx(5.2) and fleet.pos[0, 0] == pytest.approx(12.0, abs=0.01)
    assert fleet.order_stats() == {"samples_out_of_order": 2, "samples_duplicate": 1,
                                   "vehicle_reboots": 0}
    events = [e for e in fleet.events if e.kind == "out_of_order"]
    assert len(events) == 1 and events[0].level == "warning"   # once per vehicle
    assert "vehicle 1: an older position (5.000 s after 5.100 s) dropped" in events[0].text


def test_the_drop_is_per_vehicle():
    fleet, v = _fleet()
    _feed(fleet, M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR,
                                             M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4,
                                             M.MAV_STATE_ACTIVE, 3), sysid=2)
    _feed(fleet, _position(5000, 10.0))
    _feed(fleet, _position(3000, 50.0), sysid=2)   # older than vehicle 1's, its own first
    assert fleet.pos[1, 0] == pytest.approx(50.0, abs=0.01)
    assert fleet.order_stats()["samples_out_of_order"] == 0


def test_a_reboot_is_taken_when_time_boot_goes_back_more_than_10_s():
    fleet, v = _fleet()
    _feed(fleet, _position(60_000, 10.0))
    v.timesync.add(60_010_000_000, 1_000_000_000, 1.05)   # a TIMESYNC reply of the old boot
    _feed(fleet, _position(60_000 - int(REBOOT_BACK * 1000), 20.0))   # exactly 10 s: late
    assert v.samples_out_of_order == 1 and v.reboots == 0
    assert fleet.pos[0, 0] == pytest.approx(10.0, abs=0.01)
    _feed(fleet, _position(3_000, 30.0))       # 57 s back: the vehicle rebooted
    assert v.reboots == 1 and v.time_boot == pytest.approx(3.0)
    assert fleet.pos[0, 0] == pytest.approx(30.0, abs=0.01)
    assert v.timesync.phi is None               # the old boot's clock offset is forgotten
    _feed(fleet, _position(3_100, 31.0))       # and the new boot's samples go on
    _feed(fleet, _position(3_000, 30.0))       # (ordered against the new boot)
    assert fleet.pos[0, 0] == pytest.approx(31.0, abs=0.01)
    assert (v.samples_out_of_order, v.reboots) == (2, 1)
    assert [e.kind for e in fleet.events].count("rebooted") == 1


def test_a_reordered_frame_is_not_counted_as_255_lost():
    fleet, v = _fleet()                        # the HEARTBEAT: seq 0
    for seq, t_ms in ((1, 100), (3, 300), (2, 200), (5, 500), (4, 400)):   # 2 swaps
        _feed(fleet, _position(t_ms, 1.0), seq=seq)
    assert (v.rx, v.expected, v.link_quality) == (6, 6, 1.0)
    assert v.samples_out_of_order == 2
    _feed(fleet, _position(700, 1.0), seq=7)    # 6 lost
    assert (v.rx, v.expected) == (7, 8)


# ---------------------------------------------------------------------- the simulator


def test_reorder_is_validated_with_the_flag_named():
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(SimConfigError, match="--reorder"):
            FaultConfig(reorder=bad)
    from sim.cli import build_parser, config_from_args
    with pytest.raises(SimConfigError) as exc:
        config_from_args(build_parser().parse_args(["--reorder", "1.5", "--gcs", "none"]))
    assert str(exc.value).startswith("--reorder") and "\n" not in str(exc.value)


def _channel(faults: Faults, wire: list) -> Channel:
    vehicle = SimpleNamespace(sysid=1, silent=False)
    return Channel(vehicle, "test", wire.append, faults, streams=None)


def _expected_holds(p: float, seed: int, n: int) -> list[int]:
    """Which of ``n`` datagrams are held, drawn as :meth:`Faults.hold` draws: one draw per
    datagram sent while none is held (the one after a held one is not drawn for)."""
    import numpy as np
    rng = np.random.default_rng(seed)
    held, out = False, []
    for i in range(n):
        if held:
            held = False
            continue
        if rng.random() < p:
            held = True
            out.append(i)
    return out


def test_reorder_swaps_a_held_datagram_with_its_channel_s_next_one():
    faults = Faults(FaultConfig(reorder=0.3, seed=3))
    wire: list[bytes] = []
    ch = _channel(faults, wire)
    for i in range(40):
        ch._out(bytes([i]))
    # seed 3 draws 0.086 (< 0.3: datagram 0 held), none for 1 (sent, then 0), 0.237 (2
    # held), none for 3, 0.801 and 0.582 (4, 5 sent), ...: 10 of the 40 held
    holds = _expected_holds(0.3, 3, 40)
    assert holds == [0, 2, 6, 10, 13, 21, 25, 27, 30, 37]
    assert [b[0] for b in wire[:8]] == [1, 0, 3, 2, 4, 5, 7, 6]
    want = list(range(40))
    for i in holds:
        want[i], want[i + 1] = want[i + 1], want[i]
    assert [b[0] for b in wire] == want
    assert faults.reordered == 10 and ch.sent == 40
    again: list[bytes] = []    # the same seed, the same swaps
    ch2 = _channel(Faults(FaultConfig(reorder=0.3, seed=3)), again)
    for i in range(40):
        ch2._out(bytes([i]))
    assert again == wire


def _reorder_in_lockstep(latency_ms: float) -> tuple[list[int], dict[int, int]]:
    """20 steps of two datagrams each through ``--reorder 0.3`` in lockstep: the order
    they left in and the step each left at."""
    faults = Faults(FaultConfig(reorder=0.3, latency_ms=latency_ms, seed=3))
    step = [0]
    faults.use_steps(lambda: step[0], 0.02)   # lockstep: the delay in steps
    wire: list[bytes] = []
    ch = _channel(faults, wire)
    sent_at: dict[int, int] = {}
    for s in range(20):
        step[0] = s
        for i in (2 * s, 2 * s + 1):
            ch._out(bytes([i]))
        faults.flush(s)
        for b in wire[len(sent_at):]:
            sent_at[b[0]] = s
    return [b[0] for b in wire], sent_at


def test_reorder_in_lockstep_with_latency_keeps_the_swap_and_the_step_delay():
    order, at = _reorder_in_lockstep(0.0)
    late, late_at = _reorder_in_lockstep(40.0)   # 2 steps
    # a swap moves a datagram one place at most, and there are swaps (30 %)
    assert sorted(order) == list(range(len(order))) and len(order) >= 39
    assert all(abs(pos - b) <= 1 for pos, b in enumerate(order))
    swaps = [b for pos, b in enumerate(order) if b == pos + 1]
    assert 4 <= len(swaps) <= 16
    # the latency keeps the same swaps (in lockstep each fate is the packet's own) and
    # delays every datagram by exactly its 2 steps
    assert late == order[:len(late)] and len(late) >= 35
    assert all(late_at[b] == at[b] + 2 for b in late)


def test_a_held_datagram_leaves_when_its_vehicle_falls_silent():
    faults = Faults(FaultConfig(reorder=0.3, seed=3))
    wire: list[bytes] = []
    ch = _channel(faults, wire)
    ch._out(b"\x00")                           # seed 3: held
    assert wire == []
    ch.vehicle.silent = True
    ch.streams = SimpleNamespace(earliest=0.0)
    ch.pump(1.0, telemetry=None)
    assert wire == [b"\x00"]


# ---------------------------------------------------------------------- TIMESYNC


def _timesync_reply(sim: Simulator, feed) -> int:
    wire: list[bytes] = []
    ch = sim._new_channel(sim.vehicles[0], "test", wire.append)
    enc = M.MAVLink(None, srcSystem=255, srcComponent=190)
    feed(M.MAVLink_timesync_message(0, 123_456).pack(enc), {1: ch})
    replies = [m for b in wire for m in M.MAVLink(None).parse_buffer(b) or ()
               if m.get_type() == "TIMESYNC"]
    assert len(replies) == 1 and replies[0].ts1 == 123_456
    return replies[0].tc1


def test_timesync_answers_with_the_receipt_time_not_the_step_s(monkeypatch):
    sim = Simulator(SimConfig(count=1, gcs=None))
    for _ in range(100):
        sim.step()                               # t = 2.00 s (step 100)
    # the run loop's wall clock map: step 100 at wall 1000.0 s, 50 steps a wall s
    sim._clock_map, sim._step0 = (1000.0, 50.0), 100
    monkeypatch.setattr(asyncio, "get_running_loop",
                        lambda: SimpleNamespace(time=lambda: 1000.013))

    def feed(data, channels):
        sim.receive(LINK, ADDR, data, channels)   # arrives 13 ms into step 100
        assert len(sim._inbox) == 1 and sim._inbox[0][0] == 100
        sim._handle_inbox(100)                    # handled before step 101
    tc1 = _timesync_reply(sim, feed)
    assert abs(tc1 - 2_013_000_000) < 1000      # 2.013 s, not the step's 2.000 s


def test_timesync_in_lockstep_answers_with_the_step_s_time():
    sim = Simulator(SimConfig(count=1, gcs=("127.0.0.1", 9), lockstep=True))
    for _ in range(100):
        sim.step()
    sim._clock_map, sim._step0 = (1000.0, 50.0), 100   # run() is on

    def feed(data, channels):
        sim.receive(LINK, ADDR, data, channels)   # in lockstep: stamped with step 100
        sim._handle_inbox(100)
    assert _timesync_reply(sim, feed) == 2_000_000_000


def test_timesync_outside_the_run_loop_answers_with_now():
    sim = Simulator(SimConfig(count=1, gcs=None))
    for _ in range(50):
        sim.step()
    assert _timesync_reply(sim, lambda data, chans: sim.receive(LINK, ADDR, data, chans)) \
        == 1_000_000_000


# ---------------------------------------------------------------------- a flight


def test_a_flight_over_a_reordering_link_drops_the_late_samples_and_lands(tmp_path):
    """``flock-sim --reorder 0.2`` and the bridge as processes, both in lockstep."""
    from flight_files import HOME, short_scenario
    path = tmp_path / "short.toml"
    path.write_text(short_scenario(8.0, 300.0))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim", "--home=" + ",".join(map(str, HOME)), "--count", "5",
         "--speedup", "10", "--gcs", f"udp:127.0.0.1:{port}", "--lockstep", "--reorder",
         "0.2", "--seed", "1", "--stats"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        res = subprocess.run(
            [sys.executable, "-m", "gcs", "--connect", f"udpin:127.0.0.1:{port}", "--lockstep",
             "--expect", "5", f"--origin={HOME[0]},{HOME[1]}", "--scenario", str(path),
             "--planner", "fixed", "--speedup", "10", "--alt", "5", "--no-record", "--json",
             "--quiet"], capture_output=True, text=True, timeout=240)
    finally:
        sim.terminate()
        try:
            out, _ = sim.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            sim.kill()
            out, _ = sim.communicate(timeout=5)
    assert res.returncode == 0, res.stderr[-2000:]
    s = json.loads([ln for ln in res.stdout.splitlines() if ln.startswith("{")][-1])
    stats = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    assert stats["reordered_by_faults"] > 0
    assert s["samples_out_of_order"] > 0 and s["vehicle_reboots"] == 0
    assert s["landed"] == [1, 2, 3, 4, 5] and s["collisions"] == 0
    assert stats["collisions"] == 0 and stats["min_distance_m"] > 2.0
    assert s["link_quality_min"] > 0.5     # a swapped frame is not 255 frames lost
    assert res.stderr.count("dropped (a reordering link") <= 5   # once per vehicle at most
