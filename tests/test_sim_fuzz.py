"""Property tests: any sequence of (well-framed) messages with any field values leaves the
autopilot consistent: no exception, one COMMAND_ACK per command, a finite state."""

from __future__ import annotations

import math
import os

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from sim.link import new_parser
from sim.modes import ARDUPILOT, PX4
from sim.simulator import SimConfig, Simulator

floats = st.one_of(st.floats(width=32), st.sampled_from([0.0, 1.0, 4.0, 6.0, 10.0, 21196.0,
                                                         math.nan, math.inf, -1e30]))
u8 = st.integers(0, 255)
commands = st.one_of(st.sampled_from([
    M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_SET_MESSAGE_INTERVAL,
    M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_DO_REPOSITION,
    M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES]),
    st.integers(0, 65535))

command_long = st.builds(lambda c, p: M.MAVLink_command_long_message(1, 1, c, 0, *p), commands,
                         st.lists(floats, min_size=7, max_size=7))
command_int = st.builds(
    lambda c, f, p, x, y, z: M.MAVLink_command_int_message(1, 1, f, c, 0, 0, *p, x, y, z),
    commands, st.sampled_from([0, 1, 3, 5, 6, 11, 200]), st.lists(floats, min_size=4,
                                                                   max_size=4),
    st.integers(-2**31, 2**31 - 1), st.integers(-2**31, 2**31 - 1), floats)
set_mode = st.builds(lambda b, c: M.MAVLink_set_mode_message(1, b, c), u8,
                     st.one_of(st.integers(0, 30), st.integers(0, 2**32 - 1)))
param_set = st.builds(
    lambda n, v, t: M.MAVLink_param_set_message(1, 1, n, v, t),
    st.sampled_from([b"GUID_TIMEOUT", b"FS_GCS_ENABLE", b"WPNAV_SPEED", b"COM_OF_LOSS_T",
                     b"NAV_DLL_ACT", b"NOPE", b"", b"SYSID_THISMAV"]), floats, st.integers(1, 10))
streams = st.builds(lambda s, r, on: M.MAVLink_request_data_stream_message(1, 1, s, r, on),
                    u8, st.integers(0, 65535), st.integers(0, 1))
local = st.builds(
    lambda f, m, v: M.MAVLink_set_position_target_local_ned_message(0, 1, 1, f, m, *v, 0, 0),
    st.sampled_from([1, 7, 8, 9, 3]), st.integers(0, 65535),
    st.lists(floats, min_size=9, max_size=9))
glob = st.builds(
    lambda f, m, la, lo, v: M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, f, m, la, lo, *v, 0, 0),
    st.sampled_from([0, 5, 6, 11, 1]), st.integers(0, 65535), st.integers(-2**31, 2**31 - 1),
    st.integers(-2**31, 2**31 - 1), st.lists(floats, min_size=7, max_size=7))
heartbeat = st.just(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 4, 3))
messages = st.one_of(command_long, command_int, set_mode, param_set, streams, local, glob,
                     heartbeat)


class Sink:
    def __init__(self, streams):
        self.sent = []
        self.streams = streams

    def send(self, msg):
        self.sent.append(msg)


def _wire(msg) -> bytes | None:
    try:
        return msg.pack(M.MAVLink(None, srcSystem=255, srcComponent=190))
    except Exception:  # a value the wire cannot carry (e.g. out of a field's range)
        return None


@settings(max_examples=120, deadline=None)
@given(profile=st.sampled_from([ARDUPILOT, PX4]),
       seq=st.lists(st.tuples(messages, st.floats(0.0, 2.0)), min_size=1, max_size=12))
def test_any_message_sequence_keeps_the_autopilot_consistent(profile, seq):
    sim = Simulator(SimConfig(count=2, gcs=None, autopilot=profile.name, ekf_delay=0.5))
    v = sim.vehicles[0]
    from sim.streams import StreamTable
    sink = Sink(StreamTable(0.0, sim.telemetry.supported, sim._clock))
    parser = new_parser()
    for msg, wait in seq:
        data = _wire(msg)
        if data is None:
            continue
        (decoded,) = parser.parse_buffer(data)
        sink.sent.clear()
        sim.dispatch(decoded, {1: type("C", (), {"vehicle": v, "send": sink.send,
                                                 "streams": sink.streams})()})
        if decoded.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
            acks = [m for m in sink.sent if m.get_type() == "COMMAND_ACK"]
            assert len(acks) == 1 and acks[0].command == decoded.command
        for _ in range(int(wait * 50)):
            sim.step()
    assert sim.stats["parse_errors"] == 0  # no handler raised
    f = sim.fleet
    for arr in (f.pos, f.speed, f.yaw, f.alt, f.vz, f.v_cmd, f.pos_cmd, f.alt_cmd, f.vz_cmd):
        assert np.isfinite(arr).all()
    assert (f.speed <= f.airframe.flock.v_max + 1e-9).all() and (f.alt >= 0).all()
    assert f.nonfinite_steps == 0


# ---------------------------------------------------------------------- raw bytes
@st.composite
def _datagrams(draw):
    """Random bytes, or well-formed frames (any values) truncated, corrupted or in bursts."""
    kind = draw(st.sampled_from(["random", "frame", "truncated", "corrupt", "burst"]))
    if kind == "random":
        return draw(st.binary(max_size=300))
    frames = [f for f in (_wire(draw(messages))
                          for _ in range(draw(st.integers(1, 5 if kind == "burst" else 1))))
              if f is not None]
    data = bytearray(b"".join(frames))
    if kind == "truncated" and data:
        data = data[: draw(st.integers(0, len(data) - 1))]
    if kind == "corrupt" and data:
        for _ in range(draw(st.integers(1, 4))):
            data[draw(st.integers(0, len(data) - 1))] = draw(u8)
    return bytes(data)


@settings(max_examples=int(os.environ.get("FUZZ_EXAMPLES") or 80), deadline=None)
@given(signed=st.booleans(), data=st.lists(st.tuples(_datagrams(), st.integers(0, 3)),
                                           min_size=1, max_size=20))
def test_hostile_bytes_never_escape_the_simulator_receive_path(signed, data):
    sim = Simulator(SimConfig(count=2, gcs=None, ekf_delay=0.2, airborne=True,
                              signing_key=bytes(32) if signed else None))
    v = sim.vehicles[0]
    from sim.streams import StreamTable
    sink = Sink(StreamTable(0.0, sim.telemetry.supported, sim._clock))
    chan = type("C", (), {"vehicle": v, "send": sink.send, "streams": sink.streams})()
    for k, (chunk, steps) in enumerate(data):
        sim._parse("link", ("127.0.0.1", k % 3), chunk, {1: chan})
        for _ in range(steps * 5):
            sim.step()
    f = sim.fleet
    for arr in (f.pos, f.speed, f.yaw, f.alt, f.vz, f.v_cmd, f.pos_cmd, f.alt_cmd, f.vz_cmd):
        assert np.isfinite(arr).all()
    assert f.nonfinite_steps == 0
    if signed:  # nothing unsigned or wrongly signed reached a vehicle
        assert sim.stats["received"] == 0 and v.counters["commands"] == 0
