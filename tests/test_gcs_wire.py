"""gcs.mavlink.wire (the bridge's fast path at scale): the bridge's velocity setpoint
frames, byte for byte the frames pymavlink packs (the oracle), and a bridge link sends them."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.mavlink.wire import velocity_frame, velocity_message


def _mav(sysid: int = 255, compid: int = 190):
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def test_frames_are_pymavlinks_byte_for_byte():
    rng = np.random.default_rng(0)
    for case in range(3000):
        mav = _mav(int(rng.integers(1, 256)), int(rng.integers(0, 256)))
        mav.seq = int(rng.integers(0, 256))
        vn, ve = (float(x) for x in rng.normal(0, 8, 2))
        if case % 7 == 0:
            vn = 0.0
        if case % 11 == 0:
            ve = -0.0
        if case % 13 == 0:
            vn = ve = 0.0
        t = int(rng.integers(0, 2**40))  # beyond 32 bits: wrapped as the message does
        ts, tc = int(rng.integers(0, 256)), int(rng.integers(0, 256))
        want = velocity_message(ts, tc, vn, ve, t).pack(mav)
        got = velocity_frame(mav, ts, tc, vn, ve, t)
        assert got == want, case


def test_the_frame_parses_back():
    mav = _mav()
    mav.seq = 41
    buf = velocity_frame(mav, 7, 1, 3.25, -1.5, 123456)
    msg = _mav(1, 1).parse_buffer(buf)[0]
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msg.get_seq() == 41
    assert (msg.target_system, msg.target_component, msg.type_mask) == (7, 1, 3527)
    assert (msg.vx, msg.vy, msg.vz, msg.time_boot_ms, msg.coordinate_frame) == \
        (3.25, -1.5, 0.0, 123456, mavlink2.MAV_FRAME_LOCAL_NED)


def test_a_signed_link_gets_pymavlinks_signed_frame():
    mav = _mav()
    mav.signing.secret_key = bytes(range(32))
    mav.signing.link_id = 3
    mav.signing.timestamp = 1000
    mav.signing.sign_outgoing = True
    buf = velocity_frame(mav, 7, 1, 3.25, -1.5, 123456)
    assert buf[2] & mavlink2.MAVLINK_IFLAG_SIGNED and len(buf) == 12 + 53 + 13
    rx = _mav(1, 1)
    rx.signing.secret_key = bytes(range(32))
    msg = rx.parse_buffer(buf)[0]
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msg.vx == 3.25


def test_a_link_sends_the_frame_and_advances_seq():
    from gcs.mavlink.link import Link, parse_url

    link = Link(parse_url("udpin:127.0.0.1:0"), 255, lambda *a: None)
    sent = []
    link.send_bytes = lambda buf, addr=None: sent.append((buf, addr))
    link.mav.seq = 255
    link.send_velocity(("127.0.0.1", 9), 3, 1, 1.0, 2.0, 5)
    link.send_velocity(("127.0.0.1", 9), 3, 1, 1.0, 2.0, 5)
    mav = _mav()
    mav.seq = 255
    assert sent[0] == (velocity_message(3, 1, 1.0, 2.0, 5).pack(mav), ("127.0.0.1", 9))
    assert link.mav.seq == 1 and sent[1][0][4] == 0


def _frames(rng, mav):
    """A random datagram's frames: positions (some with trailing zeros trimmed), other
    messages, and now and then garbage, a cut frame, a MAVLink 1 frame or a bad CRC."""
    from pymavlink.dialects.v20 import ardupilotmega as m
    out = []
    for _ in range(int(rng.integers(1, 9))):
        r = rng.random()
        mav.seq = int(rng.integers(0, 256))
        if r < 0.5:
            zero = rng.random() < 0.3
            msg = m.MAVLink_global_position_int_message(
                int(rng.integers(0, 2**32)), int(rng.integers(-2**31, 2**31)),
                int(rng.integers(-2**31, 2**31)), int(rng.integers(-2**31, 2**31)),
                int(rng.integers(-2**31, 2**31)), int(rng.integers(-2**15, 2**15)),
                0 if zero else int(rng.integers(-2**15, 2**15)), 0 if zero else -3,
                0 if zero else int(rng.integers(0, 2**16)))
            out.append(msg.pack(mav))
        elif r < 0.75:
            out.append(m.MAVLink_heartbeat_message(2, 3, 81, 4, 3, 3).pack(mav))
        elif r < 0.8:
            out.append(bytes(rng.integers(0, 256, int(rng.integers(1, 30)), dtype=np.uint8)))
        elif r < 0.85 and out:
            out[-1] = out[-1][: max(1, len(out[-1]) // 2)]
        elif r < 0.9:
            mav1 = m.MAVLink(None, 3, 1)
            mav1.WIRE_PROTOCOL_VERSION = "1.0"
            hb = m.MAVLink_heartbeat_message(2, 3, 81, 4, 3, 1)
            out.append(hb.pack(mav1, force_mavlink1=True))
        else:
            f = bytearray(m.MAVLink_global_position_int_message(
                1, 2, 3, 4, 5, 6, 7, 8, 9).pack(mav))
            f[int(rng.integers(10, len(f)))] ^= 0x40  # a bit flipped: bad CRC
            out.append(bytes(f))
    return b"".join(out)


def _fields(msg):
    if msg.get_type() == "GLOBAL_POSITION_INT":
        return ("GPI", msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq(),
                msg.time_boot_ms, msg.lat, msg.lon, msg.alt, msg.relative_alt, msg.vx, msg.vy,
                msg.vz, msg.hdg)
    return (msg.get_type(), msg.get_msgId(), msg.get_srcSystem(), msg.get_seq(),
            str(getattr(msg, "data", "")) if msg.get_type() == "BAD_DATA" else msg.to_dict())


def test_parse_datagram_gives_pymavlinks_messages():
    from gcs.mavlink.link import new_parser
    from gcs.mavlink.wire import parse_datagram

    rng = np.random.default_rng(7)
    fast, slow = new_parser(), new_parser()
    seen = {"GPI": 0}
    for case in range(1500):
        data = _frames(rng, _mav(int(rng.integers(1, 255)), 1))
        want = [_fields(x) for x in (slow.parse_buffer(data) or [])]
        got = [_fields(x) for x in parse_datagram(fast, data)]
        assert got == want, case
        seen["GPI"] += sum(1 for x in got if x[0] == "GPI")
    assert seen["GPI"] > 1000
