"""Hostile bytes on the bridge's receive path, in process: random bytes,
truncated and corrupted frames, and valid frames with absurd or non-finite values go
through :meth:`gcs.mavlink.link.Link.feed` into :class:`gcs.mavlink.fleet.Fleet` and on to the
guarded plan; no exception escapes and no fleet state becomes non-finite.

Bounded for CI (the ``ci``/``dev`` hypothesis profiles, about 10 s together with the
simulator's raw-bytes test in tests/test_sim_fuzz.py); ``FUZZ_EXAMPLES=N`` runs longer
(docs/reliability.md has the figures of a long run)."""

from __future__ import annotations

import math
import os

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.control.guard import plan_guarded
from gcs.mavlink.fleet import Fleet
from gcs.mavlink.link import Endpoint, Link
from planner.config import FlockConfig
from planner.scenario import load_scenario
from planner.weights import FixedWeights

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "0")) or None


class FakeClock:
    speedup = 1.0

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def observe(self, vehicle_time: float) -> None:  # gcs.mavlink.clock.Clock's hook
        assert math.isfinite(vehicle_time)


f32 = st.one_of(st.floats(width=32), st.sampled_from([math.nan, math.inf, -math.inf, 3e38]))
i32 = st.integers(-2**31, 2**31 - 1)
i16 = st.integers(-2**15, 2**15 - 1)
u16 = st.integers(0, 65535)
u8 = st.integers(0, 255)
u32 = st.integers(0, 2**32 - 1)
sysid = st.integers(0, 255)

heartbeat = st.builds(lambda t, a, b, c, s: M.MAVLink_heartbeat_message(t, a, b, c, s, 3),
                      st.sampled_from([2, 6, 13, 0, 255]), st.sampled_from([3, 12, 8, 0, 99]),
                      u8, u32, u8)
gpi = st.builds(lambda *a: M.MAVLink_global_position_int_message(*a), u32, i32, i32, i32, i32,
                i16, i16, i16, u16)
statustext = st.builds(lambda s, b: M.MAVLink_statustext_message(s, b), u8,
                       st.binary(min_size=0, max_size=50))
ess = st.builds(lambda a, b: M.MAVLink_extended_sys_state_message(a, b), u8, u8)
ack = st.builds(lambda c, r: M.MAVLink_command_ack_message(c, r, 0, 0, 255, 190), u16, u8)
attitude = st.builds(lambda *a: M.MAVLink_attitude_message(*a), u32, f32, f32, f32, f32, f32,
                     f32)
lpn = st.builds(lambda *a: M.MAVLink_local_position_ned_message(*a), u32, f32, f32, f32, f32,
                f32, f32)
message = st.one_of(heartbeat, gpi, statustext, ess, ack, attitude, lpn)


def frame(msg, src: int, seq: int) -> bytes | None:
    mav = M.MAVLink(None, srcSystem=src, srcComponent=1)
    mav.seq = seq
    try:
        return msg.pack(mav)
    except Exception:  # a value the wire cannot carry
        return None


@st.composite
def chunks(draw):
    """One datagram: random bytes, a (possibly corrupted or truncated) frame, or several."""
    kind = draw(st.sampled_from(["random", "frame", "truncated", "corrupt", "burst"]))
    if kind == "random":
        return draw(st.binary(min_size=0, max_size=300))
    frames = []
    for _ in range(draw(st.integers(1, 6 if kind == "burst" else 1))):
        f = frame(draw(message), draw(st.sampled_from([1, 2, 3, 0, 255])), draw(u8))
        if f is not None:
            frames.append(f)
    data = bytearray(b"".join(frames))
    if kind == "truncated" and data:
        data = data[: draw(st.integers(0, len(data) - 1))]
    if kind == "corrupt" and data:
        for _ in range(draw(st.integers(1, 4))):
            data[draw(st.integers(0, len(data) - 1))] = draw(u8)
    return bytes(data)


def _fleet():
    clock = FakeClock()
    fleet = Fleet(clock, origin=(-35.363261, 149.165230))
    link = Link(Endpoint(url="udpin:127.0.0.1:0", kind="udpin", host="127.0.0.1"), 255,
                lambda lk, addr, msg: fleet.handle(lk, addr, msg))
    return clock, fleet, link


def _assert_finite(fleet: Fleet) -> None:
    n = len(fleet)
    for name in ("vel", "alt", "yaw"):
        assert np.isfinite(getattr(fleet, name)[:n]).all(), name
    has = [v.slot for v in fleet.by_slot if v.has_position]
    assert np.isfinite(fleet.pos[has]).all()
    for v in fleet.by_slot:
        assert 0.0 <= v.link_quality and math.isfinite(v.link_quality)
        assert v.home_amsl is None or math.isfinite(v.home_amsl)


# a vehicle is discovered first so that every later frame reaches the handlers
SEED = frame(M.MAVLink_heartbeat_message(2, 3, 89, 4, 4, 3), 1, 0)


@settings(max_examples=EXAMPLES or 150, deadline=None)
@given(data=st.lists(chunks(), min_size=1, max_size=30), addr=st.sampled_from([1, 2]))
def test_hostile_bytes_never_escape_the_bridge_receive_path(data, addr):
    clock, fleet, link = _fleet()
    link.feed(SEED, ("127.0.0.1", 1))
    for k, chunk in enumerate(data):
        clock.t = 0.1 * k
        link.feed(chunk, ("127.0.0.1", addr))
    _assert_finite(fleet)
    fleet.check_lost()
    fresh, _ = fleet.fresh(fleet.by_slot, 10.0)
    pos, vel, yaw = fleet.snapshot(fresh, clock.now())
    assert np.isfinite(pos).all() and np.isfinite(vel).all() and np.isfinite(yaw).all()


_SC = None


@settings(max_examples=EXAMPLES or 40, deadline=None)
@given(lat=st.lists(i32, min_size=3, max_size=3), lon=st.lists(i32, min_size=3, max_size=3),
       v=st.lists(i16, min_size=6, max_size=6))
def test_absurd_positions_still_give_a_safe_setpoint(lat, lon, v):
    """Positions anywhere on (or off) the globe and any velocity the wire can carry: the
    snapshot is finite and the guarded plan is finite and no faster than V_max."""
    global _SC
    if _SC is None:
        _SC = load_scenario("paper-5")
    clock, fleet, link = _fleet()
    for s in (1, 2, 3):
        link.feed(frame(M.MAVLink_heartbeat_message(2, 3, 89, 4, 4, 3), s, 0), ("h", s))
        link.feed(frame(M.MAVLink_global_position_int_message(
            0, lat[s - 1], lon[s - 1], 0, 0, v[2 * s - 2], v[2 * s - 1], 0, 0), s, 1), ("h", s))
    _assert_finite(fleet)
    pos, vel, _ = fleet.snapshot(fleet.by_slot, 0.0)
    from gcs.control.guard import guard_setpoints
    g = plan_guarded(_SC, 0.0, pos, vel, -1, FixedWeights(), FlockConfig(),
                     np.random.default_rng(0))
    safe, _ = guard_setpoints(g.v_target, vel, 15.0)
    assert np.isfinite(safe).all() and (np.hypot(safe[:, 0], safe[:, 1]) <= 15.0).all()


def test_a_frame_split_across_datagrams_and_garbage_between_frames():
    clock, fleet, link = _fleet()
    hb = SEED
    pos = frame(M.MAVLink_global_position_int_message(0, -353632610, 1491652300, 0, 20000,
                                                      1000, 0, 0, 0), 1, 1)
    stream = b"\x00\x01\x02" + hb + b"garbage" + pos
    for i in range(0, len(stream), 5):
        link.feed(stream[i:i + 5], ("h", 1))
    assert len(fleet) == 1 and fleet.by_slot[0].has_position
    assert link.bad >= 1
