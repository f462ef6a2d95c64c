"""The bridge and the simulator as separate processes on 127.0.0.1 (speedup 10, short
scenarios written to tmp_path)."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from flight_files import HOME, short_scenario, wait_until


def scenario(tmp_path: Path, t_max: float = 8.0) -> str:
    path = tmp_path / f"short{t_max:g}.toml"
    path.write_text(short_scenario(t_max, 300.0))
    return str(path)


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def gcs(*args: str, timeout: float = 60.0) -> tuple[int, dict | None, str]:
    """Run ``python -m gcs ARGS --json``; (exit status, summary or None, stderr)."""
    res = subprocess.run([sys.executable, "-m", "gcs", *args, "--json", "--quiet"],
                         capture_output=True, text=True, timeout=timeout)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    return res.returncode, json.loads(lines[-1]) if lines else None, res.stderr


def sim(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "sim", "--home=" + ",".join(map(str, HOME)),
                             *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def listening(port: int) -> bool:
    """Whether a TCP server accepts on 127.0.0.1:``port`` (the simulator: a client may
    connect and leave)."""
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
    except OSError:
        return False
    return True


def east_of_home(metres: float) -> str:
    lon = HOME[1] + metres / (math.radians(1.0) * 6_378_137.0 * math.cos(math.radians(HOME[0])))
    return f"--home={HOME[0]},{lon},{HOME[2]}"


# ---------------------------------------------------------------------- discovery
def test_discovery_and_stream_setup() -> None:
    """Vehicles found by HEARTBEAT and keyed by (link, sysid, compid); every stream request
    acknowledged; the position stream arrives at the requested rate, disabled ones stop."""
    from pymavlink.dialects.v20 import ardupilotmega as M

    from gcs.control.loop import ControlConfig
    from gcs.flight.mission import STREAMS, Bridge, MissionConfig
    from planner.planners import make_planner
    from planner.scenario import load_scenario

    async def main() -> dict:
        bridge = Bridge(["udpin:127.0.0.1:0"], load_scenario("paper-5"), make_planner("fixed"),
                        MissionConfig(expect=3, expect_timeout=20), ControlConfig(),
                        speedup=10.0, origin=HOME[:2])
        counts: dict[tuple[int, str], int] = {}
        boot_ms: dict[int, list[int]] = {}  # sysid -> time_boot_ms of its positions
        inner = bridge._on_message

        def counting(link, addr, msg):
            key = (msg.get_srcSystem(), msg.get_type())
            counts[key] = counts.get(key, 0) + 1
            if key[1] == "GLOBAL_POSITION_INT":
                boot_ms.setdefault(key[0], []).append(msg.time_boot_ms)
            inner(link, addr, msg)
        for link in bridge.links.links:
            link.on_message = counting
        await bridge.open()
        proc = sim("--count", "3", "--speedup", "10", "--gcs",
                   f"udp:127.0.0.1:{bridge.links.links[0].local_port}")
        try:
            vehicles = await bridge.discover()

            def set_up() -> bool:  # every stream request answered
                return all(sum(o.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
                               for o in bridge.reports[v.sysid].outcomes) >= len(STREAMS)
                           for v in vehicles)
            deadline = time.monotonic() + 60
            while not set_up() and time.monotonic() < deadline:  # stream setup
                await asyncio.sleep(0.05)
            counts.clear()
            boot_ms.clear()
            await asyncio.sleep(0.5)  # 5 vehicle seconds
            # the rate on the vehicles' clock: a simulator slowed by a loaded machine
            # stretches the wall time, not the rate it was asked for
            span = {s: (ms[-1] - ms[0]) / 1000.0 for s, ms in boot_ms.items() if len(ms) > 1}
            return {"keys": sorted(v.key[1:] for v in vehicles),
                    "links": {v.key[0] for v in vehicles},
                    "outcomes": {s: [(o.command, o.result) for o in r.outcomes]
                                 for s, r in bridge.reports.items()},
                    "counts": dict(counts), "span": span, "origin": bridge.fleet.origin,
                    "pos": {v.sysid: bridge.fleet.pos[v.slot].copy() for v in vehicles}}
        finally:
            bridge.close()
            stop(proc)

    r = asyncio.run(main())
    assert r["keys"] == [(1, 1), (2, 1), (3, 1)] and r["links"] == {"udpin:127.0.0.1:0"}
    for sysid in (1, 2, 3):
        outs = r["outcomes"][sysid]
        intervals = [res for cmd, res in outs if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL]
        # the stream set-up, then (once seen) AVAILABLE_MODES_MONITOR 437 turned off
        assert intervals[:len(STREAMS)] == [M.MAV_RESULT_ACCEPTED] * len(STREAMS)
        assert set(intervals) == {M.MAV_RESULT_ACCEPTED} and len(intervals) <= len(STREAMS) + 1
        rate = (r["counts"].get((sysid, "GLOBAL_POSITION_INT"), 0) - 1) / \
            r["span"].get(sysid, math.inf)
        assert 7.0 < rate < 13.0, rate
        assert r["counts"].get((sysid, "LOCAL_POSITION_NED"), 0) == 0
    # the simulator's grid (10 m spacing, rows along East) in the common frame
    pos = np.array([r["pos"][s] for s in (1, 2, 3)])
    assert np.allclose(pos, [[0, 0], [0, 10], [-10, 0]], atol=0.05), pos


# ---------------------------------------------------------------------- whole flight
@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, dict, str, Path]:
    tmp = tmp_path_factory.mktemp("flight")
    rec = tmp / "flight.rrd"
    code, s, err = gcs("--sitl", "5", "--scenario", scenario(tmp), "--planner", "fixed",
                       "--speedup", "10", "--alt", "5", "--record", str(rec),
                       "--log-level", "info")
    return code, s, err, rec


def test_whole_flight_sequence(flight) -> None:
    code, s, err, _ = flight
    assert code == 0, err[-2000:]
    assert s["flew"] == [1, 2, 3, 4, 5] and s["landed"] == [1, 2, 3, 4, 5]
    assert s["refused"] == {} and s["link_losses"] == 0 and s["interrupted"] is False
    assert s["ticks"] == 16 and s["missed_ticks"] == 0
    # 5 vehicles x 8 s x 10 Hz resends + 16 ticks x 5 x 3 copies (ControlConfig.burst)
    assert 560 <= s["setpoints_sent"] <= 690
    assert s["sim"]["setpoints_nonfinite"] == 0 and s["sim"]["setpoints_ignored"] == 0
    for sysid in "12345":
        for step in (f"vehicle {sysid} mode GUIDED", f"vehicle {sysid} armed",
                     f"vehicle {sysid} mode LAND", f"vehicle {sysid} disarmed"):
            assert step in err, step
    assert err.index("vehicle 1 mode GUIDED") < err.index("vehicle 1 armed") \
        < err.index("flocking 5 vehicles") < err.index("vehicle 1 mode LAND")


def test_recording_contents(flight) -> None:
    from rerun.chunk import RrdReader
    code, s, _, rec = flight
    assert code == 0 and rec.is_file()
    reader = RrdReader(str(rec))
    assert reader.blueprints(), "no blueprint"
    rows: dict[str, int] = {}
    columns: dict[str, set] = {}
    texts: list[str] = []
    stamps: dict[str, float] = {}
    widths: dict[str, int] = {}
    for chunk in reader.stream().to_chunks():
        batch = chunk.to_record_batch()
        path = str(chunk.entity_path)
        names = set(batch.schema.names)
        columns.setdefault(path, set()).update(names)
        if "mission_time" in names:
            rows[path] = rows.get(path, 0) + batch.num_rows
        if path == "/events" and "TextLog:text" in names:
            assert "mission_time" in names  # every event is on the mission timeline
            import pyarrow as pa
            times = batch.column("mission_time").cast(pa.int64()).to_pylist()
            for t_ns, col in zip(times, batch.column("TextLog:text").to_pylist(), strict=True):
                for t in (col if isinstance(col, list) else [col]):
                    texts.append(str(t))
                    stamps[str(t)] = t_ns * 1e-9
        if path == "/airspeed/uav" and "Scalars:scalars" in names:
            widths[path] = len(batch.column("Scalars:scalars").to_pylist()[0])
    for entity in ("/flock/uavs", "/airspeed/uav", "/yaw/uav", "/yaw/desired",
                   "/min_distance"):
        assert rows.get(entity) == 17, (entity, rows.get(entity))  # 16 ticks + final
    for entity in ("/flock/setpoints", "/objectives/obj1", "/objectives/obj2",
                   "/setpoints/speed"):
        assert rows.get(entity) == 16, entity
    assert "Points2D:positions" in columns["/flock/obstacles"]
    assert rows.get("/flock/trajectories") == 1
    assert widths["/airspeed/uav"] == 5  # one series per UAV, one batch per tick
    joined = "\n".join(texts)
    assert "vehicle 3 armed" in joined and "flocking 5 vehicles" in joined
    assert "vehicle 5 mode LAND" in joined
    assert stamps["vehicle 3 armed"] < 0 < stamps["vehicle 5 mode LAND"]  # set-up before t = 0


# ---------------------------------------------------------------------- faults
def test_refusing_vehicle_reported_rest_fly(tmp_path: Path) -> None:
    port = free_port()
    a = sim("--count", "4", "--speedup", "10", "--gcs", f"udp:127.0.0.1:{port}")
    b = sim("--count", "1", "--sysid-offset", "4", "--speedup", "10", "--ekf-delay", "3600",
            "--gcs", f"udp:127.0.0.1:{port}", east_of_home(30.0))
    try:
        code, s, err = gcs("--connect", f"udpin:127.0.0.1:{port}", "--expect", "5",
                           f"--origin={HOME[0]},{HOME[1]}", "--scenario",
                           scenario(tmp_path), "--planner", "fixed", "--speedup", "10",
                           "--alt", "5", "--arm-timeout", "5", "--no-record")
    finally:
        stop(a, b)
    assert code == 0, err[-2000:]
    assert s["flew"] == [1, 2, 3, 4] and s["landed"] == [1, 2, 3, 4]
    why = s["refused"]["5"]
    assert "refused for 5 s" in why and "need position estima" in why.lower(), why
    assert s["arm_attempts"]["1"] >= 1
    assert "vehicle 5 will not fly" in err


def test_silent_vehicle_dropped_and_reported(tmp_path: Path) -> None:
    code, s, err = gcs("--sitl", "5", "--scenario", scenario(tmp_path, 14.0), "--planner",
                       "fixed", "--speedup", "10", "--alt", "5", "--no-record",
                       "--sim-arg=--kill=3@14")
    assert code == 0, err[-2000:]
    assert s["lost_sysids"] == [3] and s["link_losses"] == 1
    assert s["survivors"] == [1, 2, 4, 5] and s["stale_reports"] > 0
    assert s["landed"] == [1, 2, 4, 5]
    assert "vehicle 3 left out of the plan" in err and "vehicle 3 lost" in err


def test_tcp_and_shared_udp_in_one_flight(tmp_path: Path) -> None:
    port, tcp = free_port(), free_port(socket.SOCK_STREAM)
    a = sim("--count", "4", "--speedup", "10", "--gcs", f"udp:127.0.0.1:{port}")
    b = sim("--count", "1", "--sysid-offset", "4", "--speedup", "10", "--gcs", "none",
            "--tcp-base", str(tcp), east_of_home(30.0))
    try:
        assert wait_until(lambda: listening(tcp), 60)  # before the bridge connects
        code, s, err = gcs("--connect", f"udpin:127.0.0.1:{port}", "--connect",
                           f"tcp:127.0.0.1:{tcp}", "--expect", "5",
                           f"--origin={HOME[0]},{HOME[1]}", "--scenario", scenario(tmp_path),
                           "--planner", "fixed", "--speedup", "10", "--alt", "5",
                           "--no-record", "--log-level", "info")
    finally:
        stop(a, b)
    assert code == 0, err[-2000:]
    assert s["flew"] == [1, 2, 3, 4, 5] and s["landed"] == [1, 2, 3, 4, 5]
    assert f"vehicle 5 (ardupilot) on tcp:127.0.0.1:{tcp}" in err
    assert f"vehicle 1 (ardupilot) on udpin:127.0.0.1:{port}" in err


# ---------------------------------------------------------------------- bad input
def test_bad_url() -> None:
    code, s, err = gcs("--connect", "udpin:nowhere", "--no-record")
    assert code == 2 and s is None
    assert err.strip().splitlines() == [err.strip()] and "'udpin:nowhere'" in err


def test_port_in_use() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        code, _, err = gcs("--connect", f"udpin:127.0.0.1:{port}", "--no-record",
                           "--planner", "fixed")
    assert code == 2 and f"udpin:127.0.0.1:{port}" in err and "in use" in err
    assert len(err.strip().splitlines()) == 1


def test_vehicle_never_appears() -> None:
    code, _, err = gcs("--connect", f"udpin:127.0.0.1:{free_port()}", "--expect", "2",
                       "--expect-timeout", "0.5", "--no-record", "--planner", "fixed")
    assert code == 2 and "missing sysids: 1, 2" in err
    assert len(err.strip().splitlines()) == 1


def test_broken_scenario_and_model(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("t_max = -1\n")
    code, _, err = gcs("--sitl", "5", "--scenario", str(bad), "--no-record", "--planner",
                       "fixed")
    assert code == 2 and "bad.toml" in err and len(err.strip().splitlines()) == 1
    model = tmp_path / "broken.pt"
    model.write_bytes(b"not a model")
    code, _, err = gcs("--sitl", "5", "--no-record", "--planner", "nn", "--model", str(model))
    assert code == 2, err[-2000:]
    assert len(err.strip().splitlines()) == 1 and str(model) in err, err[-2000:]


def test_px4_flight_sequence(tmp_path: Path) -> None:
    """PX4 conventions: arm, NAV_TAKEOFF (AMSL), setpoint stream, then OFFBOARD, AUTO.LAND."""
    code, s, err = gcs("--sitl", "5", "--autopilot", "px4", "--scenario", scenario(tmp_path),
                       "--planner", "fixed", "--speedup", "10", "--alt", "5", "--no-record",
                       "--log-level", "info")
    assert code == 0, err[-2000:]
    assert s["flew"] == [1, 2, 3, 4, 5] and s["landed"] == [1, 2, 3, 4, 5]
    for step in ("vehicle 2 mode AUTO.TAKEOFF", "vehicle 2 mode OFFBOARD",
                 "vehicle 2 mode AUTO.LAND", "vehicle 2 disarmed"):
        assert step in err, step
    assert err.index("vehicle 2 mode AUTO.TAKEOFF") < err.index("vehicle 2 mode OFFBOARD") \
        < err.index("vehicle 2 mode AUTO.LAND")


def test_ctrl_c_lands_the_fleet(tmp_path: Path) -> None:
    import signal
    proc = subprocess.Popen([sys.executable, "-m", "gcs", "--sitl", "5", "--scenario",
                             scenario(tmp_path, 600.0), "--planner", "fixed", "--speedup",
                             "10", "--alt", "5", "--no-record", "--json", "--quiet",
                             "--log-level", "info"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        seen = ""
        while "flocking 5 vehicles" not in seen and time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line:  # the bridge ended
                break
            seen += line
        assert "flocking 5 vehicles" in seen, seen[-2000:]
        time.sleep(0.5)  # mid-flight: 5 vehicle seconds
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    s = json.loads(out.strip().splitlines()[-1])
    assert proc.returncode == 1 and s["interrupted"] is True
    assert s["landed"] == [1, 2, 3, 4, 5] and 0 < s["ticks"] < 1200
    assert "mode LAND" in err


def test_review_needs_a_recording(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "gcs", "review", str(tmp_path / "none.rrd")],
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and "none.rrd" in res.stderr
