"""The protocol as the autopilots speak it: chunked STATUSTEXTs,
message ids newer than the dialect, PX4's default streams, and the bridge's answers to
them (reassembly, unknown ids counted apart, unused streams turned off)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M
from test_reliability_fuzz import FakeClock

from gcs.mavlink.fleet import Fleet
from gcs.mavlink.link import Endpoint, Link
from gcs.mavlink.statustext import Reassembler
from gcs.mavlink.streams import silence_unused, unused_streams
from sim.simulator import SimConfig, Simulator
from sim.streams import (
    ARDUCOPTER_PORT_RATES,
    ARDUCOPTER_SR_DEFAULTS,
    PX4_RATES,
    default_rates,
)
from sim.telemetry import (
    EVENT_ID,
    MODES_MONITOR_ID,
    EventMessage,
    ModesMonitorMessage,
    statustext_messages,
)

LONG = "Arming denied: Resolve system health failures first"  # 51 bytes, PX4's text


def _frame(msg, src=1, seq=0):
    mav = M.MAVLink(None, srcSystem=src, srcComponent=1)
    mav.seq = seq
    return msg.pack(mav)


def _text(m) -> str:
    return m.text.decode() if isinstance(m.text, bytes) else m.text


def _fleet():
    clock = FakeClock()
    fleet = Fleet(clock, origin=(-35.363261, 149.165230))
    link = Link(Endpoint(url="udpin:127.0.0.1:0", kind="udpin", host="127.0.0.1"), 255,
                lambda lk, addr, msg: fleet.handle(lk, addr, msg))
    link.feed(_frame(M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 89, 0, 4, 3)),
              ("h", 1))
    return clock, fleet, link


# ---------------------------------------------------------------------- STATUSTEXT chunks
def test_px4_sends_a_long_text_in_chunks_and_ardupilot_cuts_it():
    last, msgs = statustext_messages(LONG, M.MAV_SEVERITY_CRITICAL, True, 0)
    assert last == 1 and [(_text(m), m.id, m.chunk_seq) for m in msgs] == [
        (LONG[:50], 1, 0), ("t", 1, 1)]
    last, msgs = statustext_messages(LONG, 2, True, 65535)
    assert last == 1  # wraps past 65535, never 0
    _, msgs = statustext_messages(LONG, 2, False, 0)
    assert len(msgs) == 1 and _text(msgs[0]) == LONG[:50] and msgs[0].id == 0


def test_simulated_px4_arming_refusal_reaches_the_bridge_whole():
    """PX4 before its position estimate: the refusal's 51-byte text in two chunks; the
    bridge's fleet hands it on whole (not as "...failures firs" and "t", two texts)."""
    sim = Simulator(SimConfig(count=1, gcs=None, autopilot="px4", ekf_delay=30.0))
    clock, fleet, link = _fleet()
    sent = []
    sim.vehicles[0]._emit = sent.append
    msg = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                         1, 0, 0, 0, 0, 0, 0)
    msg.pack(M.MAVLink(None, srcSystem=255, srcComponent=190))

    class Channel:
        streams = None

        def send(self, m):
            sent.append(m)

    sim.vehicles[0].handle(msg, Channel())
    texts = [m for m in sent if m.get_type() == "STATUSTEXT"]
    assert [m.chunk_seq for m in texts if m.id] == [0, 1]
    for k, m in enumerate(texts):
        link.feed(_frame(m, 1, k + 1), ("h", 1))
    got = [t for _, _, t in fleet.by_slot[0].texts]
    assert LONG in got and "t" not in got and LONG[:50] not in got
    assert "Preflight Fail: no position estimate" in got


def test_reassembler_hand_cases():
    r = Reassembler(timeout=1.0)
    assert r.add(0.0, 6, "one message", 0, 0, False) == [(6, "one message")]
    a, b, c = "x" * 50, "y" * 50, "end"
    assert r.add(0.0, 4, b, 7, 1, True) == []  # out of order
    assert r.add(0.1, 2, c, 7, 2, False) == []
    assert r.add(0.2, 4, a, 7, 0, True) == [(2, a + b + c)]  # most severe wins
    # a lost middle chunk: handed on at the timeout, the gap marked
    assert r.add(1.0, 6, a, 9, 0, True) == []
    assert r.add(1.1, 6, "z", 9, 2, False) == []
    assert r.expire(1.9) == [] and r.expire(2.0) == [(6, a + "..." + "z")]
    # exactly 100 bytes: no short chunk ever ends it, the timeout does
    assert r.add(3.0, 6, a, 11, 0, True) == [] and r.add(3.1, 6, b, 11, 1, True) == []
    assert r.expire(4.0) == [(6, a + b)]
    with pytest.raises(ValueError):
        Reassembler(timeout=float("nan"))


@settings(max_examples=60, deadline=None)
@given(text=st.text(st.characters(min_codepoint=32, max_codepoint=126), min_size=51,
                    max_size=400), seed=st.randoms(use_true_random=False),
       other=st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=50))
def test_chunks_in_any_order_give_the_text_back(text, seed, other):
    """Invariant: PX4's chunks of any text longer than 50 bytes, shuffled and interleaved
    with a one-message text, come out as exactly that text once (the last chunk shorter
    than 50 bytes; a text of a multiple of 50 ends by the timeout)."""
    _, msgs = statustext_messages(text, 4, True, 41)
    order = list(range(len(msgs)))
    seed.shuffle(order)
    r = Reassembler(timeout=5.0)
    out = r.add(0.0, 6, other, 0, 0, False)
    for k in order:
        m = msgs[k]
        chunk = _text(m)
        out += r.add(0.01 * k, 4, chunk, m.id, m.chunk_seq, len(chunk) >= 50)
    out += r.expire(10.0)
    assert sorted(out) == sorted([(6, other), (4, text)])


# ---------------------------------------------------------------------- unknown ids
def test_unknown_message_ids_counted_apart_from_corrupt_frames():
    _, fleet, link = _fleet()
    event = _frame(EventMessage(0, 0, 7, 1000, 1, 0x66, bytes(40)), 1, 1)
    good = _frame(M.MAVLink_heartbeat_message(2, 12, 89, 0, 4, 3), 1, 2)
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF  # bad CRC
    link.feed(event + good + bytes(corrupt), ("h", 1))
    assert link.unknown == 1 and link.unknown_ids == {EVENT_ID: 1}
    assert link.bad == 1 and link.rx == 2  # the first HEARTBEAT and this one


# ---------------------------------------------------------------------- streams
# PX4's own defaults on the link a ground station gets from PX4 SITL (udp 18570 local,
# 14550 remote), Hz. The 50 Hz ones: PX4-Autopilot ROMFS/px4fmu_common/init.d-posix/
# px4-rc.mavlink ("# GCS link": `mavlink stream -r 50 -s POSITION_TARGET_LOCAL_NED`,
# LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE, ATTITUDE_QUATERNION, ATTITUDE_TARGET,
# SERVO_OUTPUT_RAW_0); HEARTBEAT: src/modules/mavlink/mavlink_main.cpp
# (`configure_stream("HEARTBEAT", 1.0f)`, every mode); the rest: the same file's
# streams_mode_normal (that link's mode).
PX4_SITL_GCS_LINK = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "GPS_RAW_INT": 5.0, "GLOBAL_POSITION_INT": 50.0,
    "LOCAL_POSITION_NED": 50.0, "ATTITUDE": 50.0, "VFR_HUD": 4.0, "HOME_POSITION": 0.5,
    "EXTENDED_SYS_STATE": 1.0, "POSITION_TARGET_LOCAL_NED": 50.0, "ATTITUDE_TARGET": 50.0,
    "SERVO_OUTPUT_RAW": 50.0,
}
# where flock-sim's PX4 profile streams slower than PX4 does: (PX4's Hz, the profile's Hz)
PX4_PROFILE_DEVIATIONS = {
    "GPS_RAW_INT": (5.0, 1.0), "GLOBAL_POSITION_INT": (50.0, 5.0), "ATTITUDE": (50.0, 10.0),
}


def test_px4_default_streams():
    """The profile streams every message PX4 SITL's ground-station link does that the
    simulator has, at PX4's rate (its four 50 Hz streams no request of the bridge names
    among them) but for the deviations listed, and EVENTs now and then."""
    ids = {getattr(M, "MAVLINK_MSG_ID_" + name): name for name in PX4_SITL_GCS_LINK}
    assert set(PX4_RATES) == set(ids) | {EVENT_ID}
    differ = {ids[i]: (PX4_SITL_GCS_LINK[ids[i]], PX4_RATES[i]) for i in ids
              if PX4_RATES[i] != PX4_SITL_GCS_LINK[ids[i]]}
    assert differ == PX4_PROFILE_DEVIATIONS
    for name in ("LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "ATTITUDE_TARGET",
                 "SERVO_OUTPUT_RAW"):
        assert PX4_RATES[getattr(M, "MAVLINK_MSG_ID_" + name)] == 50.0
    assert 0 < PX4_RATES[EVENT_ID] <= 5


def test_unused_streams_hand_case():
    before = {0: 1, 33: 10, 83: 50}
    after = {0: 2, 33: 20, 83: 100, 36: 50, 253: 3, 77: 1, 31: 4, -2: 9}
    # ATTITUDE_TARGET 83 and SERVO_OUTPUT_RAW 36 and ATTITUDE_QUATERNION 31 go; HEARTBEAT,
    # GLOBAL_POSITION_INT (used), STATUSTEXT and COMMAND_ACK (replies) stay
    assert unused_streams(before, after) == [31, 36, 83]
    assert unused_streams(before, after, {83}) == [31, 36]


def test_bridge_turns_off_px4_streams_and_reassembles_its_refusal():
    """Two PX4 vehicles whose position estimate never comes: the bridge turns off the 50 Hz
    streams it does not use, then receives a few messages/s per vehicle (measured, by
    rate); the refusal reaches the summary whole; EVENTs are counted apart, not as bad."""
    res = subprocess.run(
        [sys.executable, "-m", "gcs", "--sitl", "2", "--autopilot", "px4", "--planner",
         "fixed", "--speedup", "5", "--arm-timeout", "15", "--no-record", "--json", "--quiet",
         "--sim-arg=--ekf-delay=1000"], capture_output=True, text=True, timeout=180)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    assert lines, res.stderr[-2000:]
    out = json.loads(lines[-1])
    assert {M.MAVLINK_MSG_ID_ATTITUDE_TARGET, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW} <= \
        set(out["streams_turned_off"])
    assert out["telemetry_msgs_per_s_median"] < 30.0  # from about 225
    assert all("Resolve system health failures first" in why
               for why in out["refused"].values()) and len(out["refused"]) == 2
    [stats] = out["links"].values()
    assert stats["unknown"] > 0 and stats["bad"] == 0


# ---------------------------------------------------------------------- ArduPilot
def test_arducopter_streams_nothing_by_its_sr_defaults():
    """GCS_MAVLink_Parameters.cpp: every SRx_ default is 0 for a Copter build, so a port
    streams its HEARTBEAT and nothing else until asked, and so does the ardupilot profile
    (with AVAILABLE_MODES_MONITOR once a second)."""
    assert set(ARDUCOPTER_SR_DEFAULTS) == {"RAW_SENS", "EXT_STAT", "RC_CHAN", "RAW_CTRL",
                                           "POSITION", "EXTRA1", "EXTRA2", "EXTRA3",
                                           "PARAMS", "ADSB"}
    assert not any(ARDUCOPTER_SR_DEFAULTS.values())
    assert ARDUCOPTER_PORT_RATES == {M.MAVLINK_MSG_ID_HEARTBEAT: 1.0, MODES_MONITOR_ID: 1.0}
    assert default_rates("ardupilot") is ARDUCOPTER_PORT_RATES
    assert MODES_MONITOR_ID not in M.mavlink_map  # newer than the bridge's dialect


def test_modes_monitor_is_an_unknown_id_not_a_corrupt_frame():
    _, fleet, link = _fleet()
    link.feed(_frame(ModesMonitorMessage(1), 1, 1) + _frame(ModesMonitorMessage(1), 1, 2),
              ("h", 1))
    assert link.unknown == 2 and link.unknown_ids == {MODES_MONITOR_ID: 2} and link.bad == 0


def test_silence_unused_turns_off_an_unknown_id_seen_on_the_link():
    """An id the bridge cannot decode has no sender it can read: every vehicle of the link
    it arrives on is asked to turn it off (SET_MESSAGE_INTERVAL -1), known streams too."""
    import asyncio
    from types import SimpleNamespace

    link = SimpleNamespace(unknown_ids={})
    v = SimpleNamespace(msg_ids={0: 1, 33: 10}, link=link, has_position=True, rx=0,
                        quiet_rate=None, silenced=None)
    sent, clock = [], [0.0]

    async def sleep(dt):
        clock[0] += dt
        v.msg_ids[33] += 10
        v.msg_ids[M.MAVLINK_MSG_ID_ATTITUDE] = v.msg_ids.get(M.MAVLINK_MSG_ID_ATTITUDE, 0) + 10
        link.unknown_ids[MODES_MONITOR_ID] = link.unknown_ids.get(MODES_MONITOR_ID, 0) + 1

    async def command(vehicle, cmd, *params):
        sent.append((cmd, params))

    done = asyncio.run(silence_unused(v, command, sleep, lambda: clock[0]))
    assert done == [M.MAVLINK_MSG_ID_ATTITUDE, MODES_MONITOR_ID] == v.silenced
    assert sent == [(M.MAV_CMD_SET_MESSAGE_INTERVAL, (m, -1.0)) for m in done]


def test_bridge_turns_off_ardupilot_s_unknown_stream():
    """Five ArduPilot vehicles in lockstep: AVAILABLE_MODES_MONITOR (437) is counted as an
    unknown id (not corrupt) and turned off."""
    res = subprocess.run(
        [sys.executable, "-m", "gcs", "--sitl", "5", "--planner", "fixed", "--speedup", "10",
         "--duration", "10", "--no-record", "--json", "--quiet"],
        capture_output=True, text=True, timeout=300)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    assert lines, res.stderr[-2000:]
    out = json.loads(lines[-1])
    assert out["flew"] == [1, 2, 3, 4, 5] and out["landed"] == [1, 2, 3, 4, 5]
    # (the known streams it does not use its stream set-up already sets off by id)
    assert out["streams_turned_off"] == [MODES_MONITOR_ID]
    [stats] = out["links"].values()
    assert stats["unknown"] > 0 and stats["bad"] == 0
    # once off it stays off: at most two rounds' worth (1 Hz, 1 s windows) per vehicle
    assert stats["unknown"] <= 5 * 4


def test_the_bridge_asks_a_vehicle_without_positions_for_them_once_a_second():
    """An ArduCopter port streams only its HEARTBEAT until asked (SRx_ 0): the discover
    step asks each vehicle without positions for its position stream at the fleet's
    position_rate (REQUEST_DATA_STREAM, which has no ACK to confuse with the streams step's
    SET_MESSAGE_INTERVAL ones), at most once a second, and stops once positions come (as
    MAVProxy asks for streams at connect). A HEARTBEAT itself sends nothing (a send from a
    message handler would land at an irreproducible step in lockstep)."""
    from types import SimpleNamespace

    clock = FakeClock()
    fleet = Fleet(clock, origin=(-35.363261, 149.165230))
    fleet.position_rate = 5.0
    sent = []
    link = SimpleNamespace(name="l", send=lambda msg, addr=None: sent.append(msg))
    beat = M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3, 3)
    beat._header = M.MAVLink_header(0, srcSystem=1, srcComponent=1)
    fleet.handle(link, ("h", 1), beat)
    assert sent == []
    v = fleet.by_slot[0]
    asked = []
    for t in (0.0, 0.5, 1.0, 1.2, 2.1):
        clock.t = t
        asked.append(fleet.ask_positions([v], t))
    assert asked == [1, 0, 1, 0, 1]  # at 0, 1.0 and 2.1 s
    assert {(m.get_type(), m.req_stream_id, m.req_message_rate, m.start_stop,
             m.target_system) for m in sent} == {
        ("REQUEST_DATA_STREAM", M.MAV_DATA_STREAM_POSITION, 5, 1, 1)}
    gpi = M.MAVLink_global_position_int_message(3000, -353632610, 1491652300, 600000, 20000,
                                                0, 0, 0, 0)
    gpi._header = M.MAVLink_header(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, srcSystem=1,
                                   srcComponent=1)
    fleet.handle(link, ("h", 1), gpi)
    assert fleet.ask_positions([v], 5.0) == 0 and len(sent) == 3  # it streams positions now
    # a second vehicle that answers a command (the streams step reached it) is not asked
    # again, though its estimate may take seconds to give a position
    beat._header = M.MAVLink_header(0, srcSystem=2, srcComponent=1)
    fleet.handle(link, ("h", 2), beat)
    w = fleet.by_slot[1]
    assert fleet.ask_positions([w], 6.0) == 1
    ack = M.MAVLink_command_ack_message(M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0, 255, 190)
    ack._header = M.MAVLink_header(M.MAVLINK_MSG_ID_COMMAND_ACK, srcSystem=2, srcComponent=1)
    fleet.handle(link, ("h", 2), ack)
    assert fleet.ask_positions([w], 8.0) == 0 and len(sent) == 4
    # PX4 streams its positions unasked: never asked
    px4 = M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
    px4._header = M.MAVLink_header(0, srcSystem=3, srcComponent=1)
    fleet.handle(link, ("h", 3), px4)
    assert fleet.by_slot[2].autopilot == "px4"
    assert fleet.ask_positions([fleet.by_slot[2]], 9.0) == 0 and len(sent) == 4


def test_two_links_with_the_same_sysids_are_two_vehicles_each():
    """Above 250 vehicles a fleet needs several links (a MAVLink sysid is 8 bits): sysid 1
    on a link at ``id_offset`` 250 is vehicle 251 fleet-wide, while everything sent to it
    still targets sysid 1; two links of one URL get distinct names."""
    from types import SimpleNamespace

    from gcs.mavlink.commands import command
    from gcs.mavlink.link import LinkManager

    mgr = LinkManager(["udpin:127.0.0.1:0", "udpin:127.0.0.1:0"], 255, lambda *a: None)
    assert [ln.name for ln in mgr.links] == ["udpin:127.0.0.1:0", "udpin:127.0.0.1:0#1"]
    clock = FakeClock()
    fleet = Fleet(clock, origin=(-35.363261, 149.165230))
    sent: dict[str, list] = {"a": [], "b": []}
    a = SimpleNamespace(name="a", id_offset=0, send=lambda m, addr=None: sent["a"].append(m))
    b = SimpleNamespace(name="b", id_offset=250, send=lambda m, addr=None: sent["b"].append(m))
    beat = M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3, 3)
    beat._header = M.MAVLink_header(0, srcSystem=1, srcComponent=1)
    va = fleet.handle(a, ("h", 1), beat)
    vb = fleet.handle(b, ("h", 2), beat)
    assert va is not vb and (va.sysid, vb.sysid) == (1, 251) and va.target == vb.target == 1
    assert fleet.sysids() == [1, 251]

    import asyncio

    from gcs.mavlink.clock import Clock

    async def ask():  # unanswered: the wall clock times it out
        return await command(vb, Clock(), M.MAV_CMD_DO_SET_MODE, (1, 4), timeout=0.01,
                             retries=0)
    out = asyncio.run(ask())
    assert out.result is None and sent["a"] == []  # no ACK: nothing on the other link
    [msg] = sent["b"]
    assert msg.target_system == 1 and msg.command == M.MAV_CMD_DO_SET_MODE
