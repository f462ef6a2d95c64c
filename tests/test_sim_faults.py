"""Simulator-level tests (in process, no sockets) and the fault hooks over real sockets."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from sim.client import MavClient
from sim.config import SimConfig, grid_positions, parse_udp_address
from sim.errors import SimConfigError
from sim.faults import FaultConfig, parse_kill
from sim.physics import AirframeConfig
from sim.simulator import Simulator


def _run(sim: Simulator, seconds: float) -> None:
    for _ in range(int(round(seconds / sim.cfg.airframe.dt))):
        sim.step()


def test_obstacle_collision_is_detected_and_counted():
    cfg = SimConfig(gcs=None, positions=((0.0, 0.0), (0.0, 30.0)), velocities=((10.0, 0.0),
                    (10.0, 0.0)), obstacles=((25.0, 0.0, 5.0),), airborne=True)
    sim = Simulator(cfg)
    _run(sim, 5.0)
    assert sim.vehicles[0].counters["collisions"] == 1  # counted once per contact
    assert sim.vehicles[1].counters["collisions"] == 0
    assert sim.summary()["collisions"] == 1


def test_airborne_start_flies_the_scenario_velocity_then_times_out():
    cfg = SimConfig(gcs=None, positions=((0.0, 0.0),), velocities=((10.0, 0.0),),
                    airborne=True)
    sim = Simulator(cfg)
    _run(sim, 2.0)
    assert sim.fleet.pos[0] == pytest.approx([20.0, 0.0], abs=1e-6)
    _run(sim, 6.0)  # GUID_TIMEOUT: brake and hold
    assert sim.fleet.speed[0] < 0.1


def test_kill_silences_a_vehicle_at_its_time():
    cfg = SimConfig(count=3, gcs=None, faults=FaultConfig(kills=((2, 1.5),)))
    sim = Simulator(cfg)
    _run(sim, 1.0)
    assert not sim.vehicles[1].silent
    _run(sim, 1.0)
    assert sim.vehicles[1].silent and not sim.vehicles[0].silent


def test_velocity_tau_slows_the_response():
    def speed_after(tau: float) -> float:
        cfg = SimConfig(gcs=None, positions=((0.0, 0.0),), velocities=((6.0, 0.0),),
                        airborne=True, airframe=AirframeConfig(velocity_tau=tau),
                        airframe_name="ideal")
        sim = Simulator(cfg)
        sim.fleet.v_cmd[0] = [12.0, 0.0]
        _run(sim, 1.0)
        return float(sim.fleet.speed[0])

    fast, slow = speed_after(1.0), speed_after(2.0)
    assert fast == pytest.approx(12.0 - 6.0 * math.exp(-1.0), abs=0.01)
    assert slow == pytest.approx(12.0 - 6.0 * math.exp(-0.5), abs=0.01)


def test_config_validation():
    with pytest.raises(SimConfigError):
        SimConfig(count=0)
    with pytest.raises(SimConfigError):
        SimConfig(count=10, sysid_offset=245)
    with pytest.raises(SimConfigError):
        SimConfig(speedup=math.nan)
    with pytest.raises(SimConfigError):
        SimConfig(count=2, tcp_base=65530)
    with pytest.raises(SimConfigError):
        FaultConfig(loss=1.0)
    with pytest.raises(SimConfigError):
        parse_kill("3-20")
    assert parse_kill("3@20") == (3, 20.0)
    assert parse_udp_address("udp:127.0.0.1:14550") == ("127.0.0.1", 14550)
    assert parse_udp_address("none") is None
    assert grid_positions(5, 10.0).tolist() == [[0, 0], [0, 10], [0, 20], [-10, 0], [-10, 10]]


# ---------------------------------------------------------------------- over sockets
def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def sim_proc():
    procs = []

    def start(*args: str) -> MavClient:
        port = _free_udp_port()
        client = MavClient.udp_listen(port)
        procs.append((client, subprocess.Popen(
            [sys.executable, "-m", "sim", "--gcs", f"udp:127.0.0.1:{port}", *args],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})))
        return client

    yield start
    for client, p in procs:
        client.close()
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()


def test_kill_loss_and_gps_noise_over_the_wire(sim_proc):
    c = sim_proc("--count", "2", "--speedup", "4", "--ekf-delay", "0", "--kill", "2@4",
                 "--loss", "0.3", "--gps-noise", "2.0", "--seed", "5")
    c.wait("HEARTBEAT", 60)  # the simulator's start: seconds on a loaded machine
    msgs = c.collect(0.8)
    # (not the UNKNOWN_437 frames: AVAILABLE_MODES_MONITOR, not in the dialect)
    assert {m.get_srcSystem() for m in msgs if m.get_msgId() >= 0} == {1, 2}
    # lossy: sequence numbers of vehicle 1 have gaps
    seqs = [m.get_seq() for m in msgs if m.get_srcSystem() == 1]
    gaps = sum((b - a) % 256 - 1 for a, b in zip(seqs, seqs[1:], strict=False))
    assert gaps > 0.1 * len(seqs)
    # noisy: the reported local position of a vehicle on the ground scatters by metres
    xs = [m.x for m in msgs if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1]
    assert 0.5 < float(np.std(xs)) < 5.0
    # past 4 s simulated (vehicle 1's clock, whatever the wall clock did): vehicle 2 is silent
    c.wait(lambda m: getattr(m, "time_boot_ms", 0) > 5000, 60, sysid=1)
    c.drain()
    later = c.collect(0.8)
    assert {m.get_srcSystem() for m in later if m.get_msgId() >= 0} == {1}


def test_latency_delays_both_ways():
    """150 simulated ms each way, read on the simulated clock: in lockstep the simulator
    steps only as far as this test grants, so a command sent while it waits at T comes
    back acknowledged with the report of T + 0.3 s (to a step or two of rounding), on
    an idle machine or a busy one."""
    from pymavlink.dialects.v20 import ardupilotmega as M

    from sim import lockstep as sls

    dt = 0.01  # --rate 100: 150 ms is 15 steps exactly
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(1.0)
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim", "--gcs", f"udp:127.0.0.1:{sock.getsockname()[1]}",
         "--count", "1", "--ekf-delay", "0", "--latency", "150", "--rate", "100",
         "--speedup", "10", "--lockstep", "--lockstep-timeout", "60"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    sim_addr = None
    acks: list[tuple[float, object]] = []  # (the report it came before, the COMMAND_ACK)

    def grant(t: float) -> None:
        """Grant simulated time ``t`` and read until the simulator reports reaching it
        (deadline 60 wall s); a repeated report of an older time (the grant was lost on
        a busy machine) is answered with the grant again."""
        nonlocal sim_addr
        if sim_addr is not None:
            sock.sendto(sls.pack(sls.GRANT, t), sim_addr)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                data, sim_addr = sock.recvfrom(65536)
            except TimeoutError:
                continue
            got = sls.unpack(data)
            if got is None:
                acks.extend((t, m) for m in parser.parse_buffer(data) or []
                            if m.get_type() == "COMMAND_ACK")
            elif got[0] == sls.REPORT and got[1] >= t - 1e-9:
                return
            elif got[0] == sls.REPORT:
                sock.sendto(sls.pack(sls.GRANT, t), sim_addr)
        raise AssertionError(f"no lockstep report of {t} s within 60 wall s")

    try:
        grant(0.0)  # the first report
        t0 = 1.0
        grant(t0)
        assert acks == []
        cmd = mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                      M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        sock.sendto(cmd.pack(mav), sim_addr)
        k = 0
        while not acks and k < 100:  # one step at a time, up to 1 s on
            k += 1
            grant(t0 + k * dt)
    finally:
        sim.terminate()
        sim.wait(20)
        sock.close()
    assert acks, "no COMMAND_ACK within 1 simulated s"
    t_ack, ack = acks[0]
    assert ack.command == M.MAV_CMD_REQUEST_MESSAGE and ack.result == M.MAV_RESULT_ACCEPTED
    rtt = t_ack - t0
    # 0.15 s up and 0.15 s down; the command acts from the step after the report it
    # came behind, and the ACK leaves at the step its latency ends: 2 steps of slack
    assert 0.30 - 1e-9 <= rtt <= 0.30 + 2 * dt + 1e-9, rtt


def test_input_takes_effect_at_its_arrival_step_whatever_the_batching():
    import asyncio

    from pymavlink.dialects.v20 import ardupilotmega as M

    cfg = SimConfig(gcs=None, positions=((0.0, 0.0),), velocities=((10.0, 0.0),),
                    airborne=True, speedup=20.0)
    sim = Simulator(cfg)
    seen: list[tuple[int, float]] = []
    step = sim.fleet.step

    def recording_step() -> None:  # v_cmd in force during each physics step
        seen.append((sim.steps, float(sim.fleet.v_cmd[0, 1])))
        step()

    sim.fleet.step = recording_step
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    data = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 3527, 0, 0, 0, 0.0, 7.0, 0, 0, 0, 0, 0, 0).pack(mav)

    class Chan:
        vehicle = sim.vehicles[0]

        def send(self, msg):
            pass

    async def main() -> int:
        task = asyncio.ensure_future(sim.run(2.0))
        await asyncio.sleep(0.033)  # mid-batch, most likely
        loop = asyncio.get_running_loop()
        wall0, k_dt = sim._clock_map
        earliest = sim._step0 + int((loop.time() - wall0) * k_dt)
        sim._arrive("link", ("127.0.0.1", 1), data, {1: Chan()})
        # the step it was stamped with (a busy machine may pass steps between the two reads)
        stamped = sim._inbox[-1][0]
        assert stamped >= earliest
        await task
        return stamped

    expected = asyncio.run(main())
    first = next(s for s, ve in seen if ve == 7.0)
    assert first == expected  # in force from the first step starting after its arrival


def test_kill_with_a_return_time_revives_the_link():
    from sim.faults import parse_kill_revive
    assert parse_kill_revive("3@20:30") == ((3, 20.0), (3, 30.0))
    assert parse_kill_revive("3@20") == ((3, 20.0), None)
    with pytest.raises(SimConfigError):
        FaultConfig(kills=((2, 5.0),), revives=((2, 4.0),))
    with pytest.raises(SimConfigError):
        parse_kill_revive("3@20:soon")
    sim = Simulator(SimConfig(count=2, gcs=None, faults=FaultConfig(kills=((2, 1.0),),
                                                                     revives=((2, 2.0),))))
    _run(sim, 1.5)
    assert sim.vehicles[1].silent and not sim.vehicles[0].silent
    _run(sim, 1.0)
    assert not sim.vehicles[1].silent


def test_in_lockstep_a_packets_fate_is_its_own_whatever_passed_before():
    """Loss in lockstep is a keyed hash of the packet and its step (sim/faults.py), so the
    same frame in the same step meets the same fate whether or not other packets (a
    heartbeat sent on the wall clock, a retry) passed first, and whatever its sequence
    byte; identical frames in one step draw apart."""
    from pymavlink.dialects.v20 import common as mavlink2

    from sim.faults import FaultConfig, Faults, frame_key

    def frame(seq: int, vx: float) -> bytes:
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        mav.seq = seq % 256
        return mav.set_position_target_local_ned_encode(
            0, 3, 1, 1, 3527, 0, 0, 0, vx, 0, 0, 0, 0, 0, 0, 0).pack(mav)

    def fates(extra: int, seq: int) -> list[bool]:
        step = [0]
        f = Faults(FaultConfig(loss=0.5, seed=7))
        f.use_steps(lambda: step[0])
        out = []
        for k in range(200):
            step[0] = k
            for _ in range(extra):  # other packets first
                f.drop(b"\xfd heartbeat %d" % k, inbound=True)
            out.append(f.drop(frame(seq + k, float(k % 13)), inbound=True))
        return out

    a = fates(0, 0)
    assert a == fates(3, 0) == fates(0, 77)  # other packets and the sequence byte: no say
    assert 60 < sum(a) < 140  # about half lost
    assert frame_key(frame(1, 2.0)) == frame_key(frame(9, 2.0))
    assert frame_key(frame(1, 2.0)) != frame_key(frame(1, 3.0))
    f = Faults(FaultConfig(loss=0.5, seed=7))
    f.use_steps(lambda: 5)
    copies = [f.drop(frame(1, 2.0), inbound=True) for _ in range(64)]
    assert 10 < sum(copies) < 54  # repeats in one step are not one draw
    seeded = [Faults(FaultConfig(loss=0.5, seed=s)) for s in (7, 8)]
    for f in seeded:
        f.use_steps(lambda: 0)
    draws = [[f.drop(frame(0, float(k)), inbound=True) for k in range(64)] for f in seeded]
    assert draws[0] != draws[1]  # the seed picks the pattern
