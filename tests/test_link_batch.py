"""A tick's setpoints to one address leave a few to a datagram (gcs.mavlink.link batching)."""

from __future__ import annotations

import asyncio
import socket

from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.mavlink.link import BATCH_BYTES, Endpoint, Link


def _setpoint(sysid: int) -> M.MAVLink_message:
    return M.MAVLink_set_position_target_local_ned_message(
        0, sysid, 1, M.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, float(sysid), 0, 0, 0, 0, 0, 0, 0)


def test_batched_frames_arrive_in_order_in_few_datagrams():
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(2.0)
    addr = peer.getsockname()

    async def main() -> int:
        link = Link(Endpoint(url="udpin:127.0.0.1:0", kind="udpin", host="127.0.0.1", port=0),
                    255, lambda *a: None)
        await link.open()
        link.begin_batch()
        for s in range(1, 50):
            link.send(_setpoint(s), addr)
        link.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # no address: at once
        held = sum(len(v) for v in link._batch.values())
        link.end_batch()
        link.close()
        return held
    try:
        held = asyncio.run(main())
        parser = M.MAVLink(None)
        parser.robust_parsing = True
        got, sizes = [], []
        while len(got) < 49:
            data, _ = peer.recvfrom(65536)
            sizes.append(len(data))
            got += parser.parse_buffer(data) or []
    finally:
        peer.close()
    assert held == 49
    setpoints = [m for m in got if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert [m.target_system for m in setpoints] == list(range(1, 50))  # in order, all
    assert [m.vx for m in setpoints] == [float(s) for s in range(1, 50)]
    frame = len(_setpoint(1).pack(M.MAVLink(None)))
    per = BATCH_BYTES // frame
    assert max(sizes) <= BATCH_BYTES
    assert len(sizes) <= -(-49 // per)  # 49 frames of ~50 bytes: 3 datagrams, not 49
