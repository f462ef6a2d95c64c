"""gcs.wire (issue 15/17): the bridge's velocity setpoint frames, byte for byte the
frames pymavlink packs (the oracle), and a bridge link sends them."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.wire import velocity_frame, velocity_message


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
    from gcs.link import Link, parse_url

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
