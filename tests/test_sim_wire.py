"""sim.wire.parse_datagram (the simulator's fast path at scale): the simulator's own decoding
of setpoints gives pymavlink's messages (the oracle), whatever else the datagram holds."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as m

from sim.link import new_parser
from sim.wire import parse_datagram


def _datagram(rng) -> bytes:
    mav = m.MAVLink(None, 255, 190)
    out = []
    for _ in range(int(rng.integers(1, 9))):
        r = rng.random()
        mav.seq = int(rng.integers(0, 256))
        if r < 0.55:
            f = rng.normal(0, 10, 11)
            if rng.random() < 0.3:
                f[:] = 0.0  # trailing zeros trimmed... up to the mask and ids
            msg = m.MAVLink_set_position_target_local_ned_message(
                int(rng.integers(0, 2**32)), int(rng.integers(0, 256)),
                int(rng.integers(0, 256)), int(rng.integers(0, 22)), int(rng.integers(0, 2**16)),
                *(float(x) for x in f))
            if rng.random() < 0.2:  # all-zero tail: frame 0, component 0
                msg = m.MAVLink_set_position_target_local_ned_message(
                    0, 3, 0, 0, 0, *(0.0,) * 11)
            out.append(msg.pack(mav))
        elif r < 0.75:
            out.append(m.MAVLink_command_long_message(3, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                       .pack(mav))
        elif r < 0.8:
            out.append(bytes(rng.integers(0, 256, int(rng.integers(1, 30)), dtype=np.uint8)))
        elif r < 0.85 and out:
            out[-1] = out[-1][: max(1, len(out[-1]) // 2)]
        else:
            f = bytearray(m.MAVLink_set_position_target_local_ned_message(
                1, 2, 1, 1, 3527, *(1.0,) * 11).pack(mav))
            f[int(rng.integers(10, len(f)))] ^= 0x10
            out.append(bytes(f))
    return b"".join(out)


def _fields(msg):
    if msg.get_type() == "BAD_DATA":
        return ("BAD_DATA", str(msg.data))
    names = msg.ordered_fieldnames if hasattr(msg, "ordered_fieldnames") else \
        m.MAVLink_set_position_target_local_ned_message.ordered_fieldnames
    return (msg.get_type(), msg.get_msgId(), msg.get_srcSystem(), msg.get_srcComponent(),
            msg.get_seq(), tuple(getattr(msg, k) for k in names))


def test_parse_datagram_gives_pymavlinks_messages():
    rng = np.random.default_rng(11)
    fast, slow = new_parser(), new_parser()
    n_fast = 0
    for case in range(1500):
        data = _datagram(rng)
        want = [_fields(x) for x in (slow.parse_buffer(data) or [])]
        got_msgs = parse_datagram(fast, data)
        got = [_fields(x) for x in got_msgs]
        assert got == want, case
        n_fast += sum(1 for x in got_msgs if type(x).__name__ == "Setpoint")
    assert n_fast > 1000
