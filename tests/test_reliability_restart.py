"""Bridge loss and restart: the bridge is killed mid-flight (SIGKILL); the
vehicles hold at their setpoint timeout, then follow the GCS failsafe (RTL here); a
bridge started again with the same arguments finds them armed and airborne and resumes
the flight without arming or taking off again; the killed bridge's recording is still
readable. Processes on 127.0.0.1, speedup 5, a short scenario in tmp_path.

These flights run on the wall clock (a killed bridge cannot keep a lockstep), so their
outcome depends on the machine: at speedup 10 beside two CPU-bound processes and the
suite, the resumed flight once brought a pair to 0.78 m and once left a vehicle out of
ticks (18 December 2026); at 5 a starved process's stalls cost half as much mission
time."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from flight_files import HOME, short_scenario, wait_until
from pymavlink.dialects.v20 import ardupilotmega as M

SPEEDUP = 5.0
"""Simulated s per wall s of these flights."""
MISSION = 80.0
"""Mission s of the scenario. Mission time runs on while the bridge is dead: the vehicles'
hold (6 s) and the new bridge's start (1.5-2 wall s, SPEEDUP times that in mission time,
more on a loaded machine) must leave it a flight to resume."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listen(port: int, seconds: float, until=None, timeout: float = 60.0) -> list:
    """Stand in for the dead bridge: receive (not answer) the fleet's telemetry for
    ``seconds`` wall s, then on until ``until(messages)`` holds (at most ``timeout`` s:
    a simulator slowed by a loaded machine needs more wall time for the same vehicle
    seconds)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.1)
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    out = []
    start = time.monotonic()
    check = seconds
    while True:
        now = time.monotonic() - start
        if now >= check:  # ``until`` looked at every 0.1 s, not after every datagram
            if until is None or until(out) or now >= timeout:
                break
            check = now + 0.1
        try:
            data = sock.recv(65536)
        except TimeoutError:
            continue
        out += [m for m in parser.parse_buffer(data) or () if m.get_type() != "BAD_DATA"]
    sock.close()
    return out


def _texts(heard: list) -> list:
    return [(m.get_srcSystem(), m.text) for m in heard if m.get_type() == "STATUSTEXT"]


def _speeds(heard: list) -> dict:
    """sysid -> the last ground speed heard, m/s."""
    return {m.get_srcSystem(): (m.vx ** 2 + m.vy ** 2) ** 0.5 / 100 for m in heard
            if m.get_type() == "GLOBAL_POSITION_INT"}


def _last_beats(heard: list) -> dict:
    """sysid -> (custom mode, armed) of the last HEARTBEAT heard."""
    return {m.get_srcSystem(): (m.custom_mode, bool(m.base_mode & 128)) for m in heard
            if m.get_type() == "HEARTBEAT"}


def _start(tmp_path: Path, sim_flags: list[str], gcs_flags: list[str]):
    scen = tmp_path / "short.toml"
    scen.write_text(short_scenario(MISSION, 900.0, sine=False))
    port = free_port()
    env = dict(os.environ, FLOCKBRIDGE_STATE_DIR=str(tmp_path))
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim", "--home=" + ",".join(map(str, HOME)), "--scenario",
         str(scen), "--gcs", f"udp:127.0.0.1:{port}", "--speedup", f"{SPEEDUP:g}",
         "--ekf-delay", "0.5",
         "--stats", *sim_flags], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    args = [sys.executable, "-m", "gcs", "--connect", f"udpin:127.0.0.1:{port}", "--expect",
            "5", f"--origin={HOME[0]},{HOME[1]}", "--scenario", str(scen),
            "--speedup", f"{SPEEDUP:g}",
            "--alt", "5", "--planner", "fixed", "--json", "--quiet", *gcs_flags]
    first = subprocess.Popen(args + ["--record", str(tmp_path / "first.rrd")], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 40
    while not list(tmp_path.glob("flockbridge-*.json")) and time.monotonic() < deadline:
        assert first.poll() is None, first.communicate()[1]
        time.sleep(0.05)
    assert list(tmp_path.glob("flockbridge-*.json")), "the first bridge never flocked"
    return sim, first, args, env, port


def _flocked(tmp_path: Path, first: subprocess.Popen, seconds: float) -> float:
    """Wait until the first bridge's recording holds ``seconds`` mission s of flocking (so
    it has flown at least that; a loaded machine only takes longer): the mission s it
    holds then."""
    from test_reliability_data import recorded_mission_time

    rrd = tmp_path / "first.rrd"

    def flown() -> float | bool:
        assert first.poll() is None, first.communicate()[1][-2000:]
        if not rrd.exists():
            return False
        try:
            t = recorded_mission_time(str(rrd))[0]
        except Exception:  # noqa: BLE001 - a message half written as it is read: not yet
            return False
        return t >= seconds and t

    got = wait_until(flown, 120.0, step=0.1)
    assert got, f"the first bridge's recording never reached {seconds:g} mission s"
    return got


def _stop(*procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()


@pytest.mark.parametrize("signed,px4", [(False, False), (True, False), (False, True)],
                         ids=["unsigned", "signed", "px4"])
def test_bridge_killed_mid_flight_vehicles_hold_and_a_new_bridge_resumes(tmp_path, signed,
                                                                         px4):
    flags = []
    if signed:  # the new bridge's signing stream must be newer than the dead one's
        key = tmp_path / "key"
        key.write_bytes(bytes(range(32)))
        key.chmod(0o600)
        flags = ["--signing-key", str(key)]
    sim, first, args, env, port = _start(
        tmp_path, flags + (["--autopilot", "px4"] if px4 else []), flags)
    stop = "Failsafe: offboard lost, holding" if px4 else "Guided: setpoint timeout, holding"

    def held(heard: list) -> bool:  # (a text sent before the listener bound is not heard:
        speeds = _speeds(heard)      # PX4's 1 s timeout is 0.2 wall s at speedup 5)
        return len(speeds) == 5 and max(speeds.values()) < 1.0

    try:
        _flocked(tmp_path, first, 10.0)       # 10 s of flocking (or a little more)
        first.send_signal(signal.SIGKILL)     # the bridge dies: no landing, no goodbye
        first.wait(5)
        heard = listen(port, 6 / SPEEDUP, held)  # 6 vehicle s without a bridge (or more)
        second = subprocess.run(args + ["--record", str(tmp_path / "second.rrd")], env=env,
                                capture_output=True, text=True, timeout=90)
    finally:
        _stop(first, sim)
    sim_out, _ = sim.communicate(timeout=10)
    texts = _texts(heard)
    stats = json.loads([ln for ln in sim_out.splitlines() if ln.startswith("{")][-1])
    # every vehicle stopped at its setpoint timeout (GUID_TIMEOUT 3 s, PX4 COM_OF_LOSS_T 1 s),
    # and said so in the words of its autopilot (each text heard is that one)
    assert stats["setpoint_timeouts"] >= 5, stats
    assert all(t == stop for _, t in texts if "timeout" in t or "lost" in t), texts
    speeds = _speeds(heard)
    assert len(speeds) == 5 and max(speeds.values()) < 1.0, speeds  # braked to a hold
    # the new bridge resumed: nobody armed again or took off again, the flight completed
    lines = [ln for ln in second.stdout.splitlines() if ln.startswith("{")]
    assert second.returncode == 0 and lines, second.stderr
    s = json.loads(lines[-1])
    assert "resuming at t =" in second.stderr, second.stderr
    assert s["flew"] == [1, 2, 3, 4, 5] and s["landed"] == [1, 2, 3, 4, 5]
    assert set(s["arm_attempts"].values()) == {0}
    # the resumed flight starts at the tick then due (the first bridge flew those before),
    # not with mission t = 0's phase
    assert s["mission_s"] == MISSION and s["first_tick_s"] > 10 and s["missed_ticks"] <= 2
    assert s["min_distance_m"] > 2.0 and s["collisions"] == 0
    assert stats["collisions"] == 0
    if signed:
        # every frame either way was signed and accepted: the simulator took every tick's
        # setpoints (5 vehicles, several copies each), the new bridge the telemetry it flew
        # by (at least a frame a tick; how many more depends on the streams and the machine)
        assert stats["signing_accepted"] > 5 * s["ticks"] and stats["signing_replayed"] == 0
        g = s["signing"]
        assert g["accepted"] >= s["ticks"] > 0, g
        assert g["unsigned"] == g["bad_signature"] == g["replayed"] == 0, g
        for name in ("first.rrd", "second.rrd"):  # the key is in no recording
            data = (tmp_path / name).read_bytes()
            assert bytes(range(32)) not in data and bytes(range(32)).hex().encode() not in data
        assert bytes(range(32)).hex() not in second.stdout + second.stderr
    # the killed bridge's recording is readable
    from rerun.chunk import RrdReader
    chunks = list(RrdReader(str(tmp_path / "first.rrd")).stream().to_chunks())
    paths = {str(c.entity_path) for c in chunks}
    assert any("flock/uavs" in p for p in paths), sorted(paths)[:20]
    print("restart:", {"first_tick_s": s["first_tick_s"], "missed_ticks": s["missed_ticks"],
                       "min_distance_m": round(s["min_distance_m"], 2),
                       "first_rrd_chunks": len(chunks)})


def test_bridge_killed_the_gcs_failsafe_takes_the_vehicles_home(tmp_path):
    sim, first, args, env, port = _start(
        tmp_path, ["--param", "FS_GCS_ENABLE=1", "--param", "FS_GCS_TIMEOUT=2"], [])

    def returning(heard: list) -> bool:
        return _last_beats(heard) == {s: (6, True) for s in range(1, 6)} and \
            any("ailsafe" in t for _, t in _texts(heard))

    try:
        _flocked(tmp_path, first, 5.0)
        first.send_signal(signal.SIGKILL)
        first.wait(5)
        heard = listen(port, 8 / SPEEDUP, returning)  # 8 vehicle seconds (or more)
    finally:
        _stop(first, sim)
    texts = _texts(heard)
    modes = {s: mode for s, (mode, _) in _last_beats(heard).items()}
    armed = {s: on for s, (_, on) in _last_beats(heard).items()}
    assert modes == {s: 6 for s in range(1, 6)} and all(armed.values()), (modes, texts)
    assert any("ailsafe" in t for _, t in texts), texts


def land_one(port: int, sysid: int, timeout: float = 60.0) -> list:
    """Stand in for a pilot while no bridge runs: command vehicle ``sysid`` to land (from
    the dead bridge's port, GCS sysid 255) until it is on the ground and disarmed; returns
    what was heard."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.1)
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    out, sim_addr, sent = [], None, -1.0
    start = time.monotonic()
    try:
        while time.monotonic() - start < timeout:
            try:
                data, sim_addr = sock.recvfrom(65536)
            except TimeoutError:
                continue
            out += [m for m in mav.parse_buffer(data) or () if m.get_type() != "BAD_DATA"]
            beat = _last_beats(out).get(sysid)
            if beat is not None and not beat[1] and any(
                    t.startswith("Landed") for s, t in _texts(out) if s == sysid):
                break
            if time.monotonic() - sent > 0.2:  # resent until it lands, as a GCS retries
                sent = time.monotonic()
                sock.sendto(mav.command_long_encode(sysid, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0,
                                                    0, 0, 0, 0).pack(mav), sim_addr)
    finally:
        sock.close()
    return out


def test_a_restart_with_one_vehicle_landed_resumes_the_airborne_ones(tmp_path):
    """A fleet partly on the ground (vehicle 3 landed while no bridge ran): the new bridge
    resumes the four airborne ones without arming or takeoff and leaves 3 out, reported."""
    sim, first, args, env, port = _start(tmp_path, [], [])
    try:
        _flocked(tmp_path, first, 10.0)
        first.send_signal(signal.SIGKILL)
        first.wait(5)
        # every vehicle brakes at its setpoint timeout; then a pilot lands vehicle 3 (before
        # the hold, it would brake in the path of the flock still flying its setpoints)
        listen(port, 4 / SPEEDUP, lambda heard: len(_speeds(heard)) == 5 and
               max(_speeds(heard).values()) < 1.0)
        heard = land_one(port, 3)
        second = subprocess.run(args + ["--no-record"], env=env, capture_output=True,
                                text=True, timeout=90)
    finally:
        _stop(first, sim)
    sim_out, _ = sim.communicate(timeout=10)
    assert _last_beats(heard)[3][1] is False, _texts(heard)     # 3 is down and disarmed
    lines = [ln for ln in second.stdout.splitlines() if ln.startswith("{")]
    assert second.returncode == 0 and lines, second.stderr
    s = json.loads(lines[-1])
    assert "4 vehicles already armed and airborne: resuming" in second.stderr, second.stderr
    assert "vehicle 3 is on the ground: left out" in second.stderr, second.stderr
    assert s["flew"] == [1, 2, 4, 5] and s["landed"] == [1, 2, 4, 5]
    assert set(s["arm_attempts"].values()) == {0}               # nobody armed, 3 included
    assert "on the ground" in s["refused"]["3"]
    assert s["mission_s"] == MISSION and s["first_tick_s"] > 10 and s["collisions"] == 0
    stats = json.loads([ln for ln in sim_out.splitlines() if ln.startswith("{")][-1])
    assert stats["collisions"] == 0
    print("partial restart:", {"first_tick_s": s["first_tick_s"],
                               "missed_ticks": s["missed_ticks"],
                               "min_distance_m": round(s["min_distance_m"], 2),
                               "sim_min_distance_m": stats["min_distance_m"]})
