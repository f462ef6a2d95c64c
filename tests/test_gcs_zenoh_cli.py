"""`gcs --zenoh` and `gcs --planner remote` as a user runs them: the bridge, the simulator,
planner nodes and the monitor as separate processes on 127.0.0.1."""

import json
import socket
import subprocess
import sys
import time

import pytest
from flight_files import wait_until

SCENARIO = """t_max = {t_max}
ts = 0.5
obstacles = [[100.0, 110.0, 5.0]]
[start]
kind = "fixed"
positions = [[22.0222, 107.9526], [25.5856, 114.5043], [24.6951, 116.9755],
             [10.5040, 113.8653], [8.4631, 120.6620]]
velocities = [[10.0, 0.0]]
[[phases]]
mode = "avoid"
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn(*args):
    return subprocess.Popen([sys.executable, "-m", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_flocking(fleet: str, ep: str, timeout: float = 120.0,
                  after: float = 0.0) -> float | None:
    """The mission time of the first fleet state at ``after`` s or later that the bridge
    listening on ``ep`` puts on the bus once it puts setpoints there (it does from the
    first tick of its flock phase), within ``timeout`` wall s; None if none came. A
    command about the flight sent before would be refused for the wrong reason."""
    from gcs.bus import BusConfig, open_session

    cfg = BusConfig(fleet=fleet, connect=(ep,))
    session = open_session(cfg)
    got: list[int] = []
    reached: list[float] = []

    def state(sample) -> None:
        if got:  # the flock phase's mission time (before it: the bridge's own clock)
            t = json.loads(sample.payload.to_string()).get("t")
            if isinstance(t, (int, float)) and t >= after:
                reached.append(float(t))

    try:
        session.declare_subscriber(f"{cfg.keys.root}/uav/*/setpoint", lambda _: got.append(1))
        session.declare_subscriber(cfg.keys.state, state)
        return reached[0] if wait_until(lambda: reached, timeout) else None
    finally:
        session.close()


def send_command(fleet: str, ep: str, *what: str) -> subprocess.CompletedProcess:
    """``gcs monitor --send WHAT`` to the fleet, as an operator types it."""
    return subprocess.run([sys.executable, "-m", "gcs", "monitor", "--fleet", fleet,
                           "--zenoh-connect", ep, "--send", *what, "--timeout", "10"],
                          capture_output=True, text=True, timeout=60)


@pytest.fixture
def procs():
    started = []
    yield started
    for p in started:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def test_remote_planner_nodes_fly_the_flock(tmp_path, procs):
    scen = tmp_path / "s.toml"
    scen.write_text(SCENARIO.format(t_max=10.0))
    ep = f"tcp/127.0.0.1:{free_port()}"
    for uavs in ("1-3", "4-5"):
        procs.append(spawn("gcs.planner_entry", "node", "--fleet", "rt", "--uavs", uavs,
                           "--scenario", str(scen), "--zenoh-connect", ep))
    for node in procs:  # planning from the first tick: each node's model loaded and warm
        line = node.stdout.readline()
        assert "ready" in line, line + node.stderr.read()
    # ticks of 0.25 s wall (speedup 2), each waiting up to 60 ms for the nodes' plans (the
    # default 20 ms: a loaded machine's round trip can exceed it for seconds)
    bridge = spawn("gcs", "--sitl", "5", "--speedup", "2", "--scenario", str(scen),
                   "--planner", "remote", "--fleet", "rt", "--zenoh-listen", ep,
                   "--remote-wait", "0.06", "--no-record", "--json", "--quiet")
    procs.append(bridge)
    out, err = bridge.communicate(timeout=180)
    assert bridge.returncode == 0, err[-2000:]
    s = json.loads(out.strip().splitlines()[-1])
    assert s["landed"] == [1, 2, 3, 4, 5]
    assert s["remote_ticks_exact"] >= s["ticks"] - 3  # the nodes planned (nearly) every tick
    assert s["min_distance_m"] > 2.0


def test_monitor_sees_the_fleet_and_land_all_lands_it(tmp_path, procs):
    scen = tmp_path / "s.toml"
    scen.write_text(SCENARIO.format(t_max=600.0))
    ep = f"tcp/127.0.0.1:{free_port()}"
    bridge = spawn("gcs", "--sitl", "5", "--speedup", "5", "--scenario", str(scen),
                   "--planner", "fixed", "--zenoh", "--fleet", "lm", "--zenoh-listen", ep,
                   "--no-record", "--json", "--quiet")
    procs.append(bridge)
    deadline = time.monotonic() + 90
    table = ""
    while time.monotonic() < deadline:
        mon = subprocess.run([sys.executable, "-m", "gcs", "monitor", "--fleet", "lm",
                              "--zenoh-connect", ep, "--once", "--timeout", "2"],
                             capture_output=True, text=True, timeout=60)
        table = mon.stdout
        if mon.returncode == 0 and all(f" {i} " in table for i in range(1, 6)):
            break
        time.sleep(1)
    assert all(f" {i} " in table for i in range(1, 6)), table
    for _ in range(60):  # refused ("not flocking") until the takeoff is over
        send = subprocess.run([sys.executable, "-m", "gcs", "monitor", "--fleet", "lm",
                               "--zenoh-connect", ep, "--send", "land_all", "--timeout", "10"],
                              capture_output=True, text=True, timeout=60)
        if send.returncode == 0 or "not flocking" not in send.stdout:
            break
        time.sleep(0.5)
    assert send.returncode == 0, send.stdout + send.stderr
    out, err = bridge.communicate(timeout=180)
    assert bridge.returncode == 0, err[-2000:]
    s = json.loads(out.strip().splitlines()[-1])
    assert s["landed"] == [1, 2, 3, 4, 5] and s["mission_s"] < 600


TRACK = """t_max = 40.0
ts = 0.5
[start]
kind = "fixed"
positions = [[22.0222, 107.9526], [25.5856, 114.5043], [24.6951, 116.9755],
             [10.5040, 113.8653], [8.4631, 120.6620]]
velocities = [[10.0, 0.0]]
[[phases]]
mode = "track"
dcore = { kind = "constant", deg = 0.0 }
"""


def test_heading_command_turns_the_flock(tmp_path, procs):
    import numpy as np

    scen = tmp_path / "track.toml"
    scen.write_text(TRACK.replace("t_max = 40.0", "t_max = 600.0"))  # land_all ends it
    run_file, rec = tmp_path / "run.npz", tmp_path / "flight.rrd"
    ep = f"tcp/127.0.0.1:{free_port()}"
    bridge = spawn("gcs", "--sitl", "5", "--speedup", "4", "--scenario", str(scen),
                   "--planner", "fixed", "--zenoh", "--fleet", "hd", "--zenoh-listen", ep,
                   "--record", str(rec), "--json", "--quiet", "--airborne", "--save-run",
                   str(run_file))
    procs.append(bridge)
    # the command after mission t = 3 s: the first 2 s are read as before it
    assert wait_flocking("hd", ep, after=3.0) is not None, bridge.poll()
    send = send_command("hd", ep, "set_velocity", "--heading", "90", "--speed", "10")
    assert send.returncode == 0, send.stdout + send.stderr
    # 20 mission s under the new heading (the operator's next command comes whenever a
    # busy machine lets it: the flight is ended by it, not by the mission's end)
    t_sent = wait_flocking("hd", ep)
    assert t_sent is not None and wait_flocking("hd", ep, 180.0, t_sent + 20.0) is not None
    land = send_command("hd", ep, "land_all")
    assert land.returncode == 0, land.stdout + land.stderr
    out, err = bridge.communicate(timeout=180)
    assert bridge.returncode == 0, err[-2000:]
    with np.load(run_file) as run:
        yaw, t = run["yaw"], run["t"]
    assert t[-1] >= t_sent + 20.0, (t[-1], t_sent)
    early = yaw[t < 2.0]
    late = yaw[t > t[-1] - 5.0]
    assert np.all(np.abs(early) < 0.3)  # flying north before the command
    assert np.all(np.abs(late - np.pi / 2) < 0.1)  # east after it
    assert any("operator set_velocity accepted" in t for t in event_texts(rec))


def event_texts(path) -> list[str]:
    """The TextLog texts of ``/events`` in a recording, read back with rerun's reader."""
    from rerun.chunk import RrdReader

    texts = []
    for chunk in RrdReader(str(path)).stream().to_chunks():
        batch = chunk.to_record_batch()
        if str(chunk.entity_path) == "/events" and "TextLog:text" in batch.schema.names:
            for col in batch.column("TextLog:text").to_pylist():
                texts += [str(t) for t in (col if isinstance(col, list) else [col])]
    return texts


def test_bad_speed_command_refused(tmp_path, procs):
    scen = tmp_path / "track.toml"
    scen.write_text(TRACK)
    ep = f"tcp/127.0.0.1:{free_port()}"
    bridge = spawn("gcs", "--sitl", "5", "--speedup", "4", "--scenario", str(scen),
                   "--planner", "fixed", "--zenoh", "--fleet", "bs", "--zenoh-listen", ep,
                   "--no-record", "--json", "--quiet", "--airborne")
    procs.append(bridge)
    assert wait_flocking("bs", ep) is not None, bridge.poll()
    send = send_command("bs", ep, "set_velocity", "--heading", "90", "--speed", "40")
    assert send.returncode != 0 and "40" in send.stdout + send.stderr
    out, err = bridge.communicate(timeout=180)
    assert bridge.returncode == 0, err[-2000:]
