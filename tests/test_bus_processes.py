"""The bus across processes on 127.0.0.1 with explicit endpoints, multicast scouting off.

This test process stands in for the bridge (a :class:`gcs.bus.FleetBus` listening on a
free port, publishing the 49-UAV fleet and answering commands the way the bridge does);
planner nodes, monitors, operators and a hostile publisher are separate processes that
connect to it. The node-kill test runs last: it kills one of the module's nodes.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from flight_files import wait_until

from gcs.bus import BusConfig, FleetBus, check_command, schema
from gcs.measure.bus_bench import free_port
from planner.config import FlockConfig
from planner.dynamics import speed_yaw_of
from planner.planners import make_planner
from planner.runner import plan_tick, run
from planner.scenario import apply_guidance, load_scenario

IDS = list(range(1, 50))
PY = sys.executable
TESTS = Path(__file__).parent


class StandIn(threading.Thread):
    """The bridge's side at 10 Hz: state (every sample a tick), commands acked the way the
    bridge does (set_velocity checked against [V_min, V_max]; land_all -> mode LAND)."""

    def __init__(self, bus: FleetBus, pos: np.ndarray, vel: np.ndarray) -> None:
        super().__init__(daemon=True)
        self.bus, self.pos, self.vel = bus, pos, vel
        self.mode = ["GUIDED"] * len(IDS)
        self.guidance: tuple[float, float] | None = None
        self.k = 0
        self.tick0 = 10_000
        self.halt = threading.Event()
        self.handled: list = []

    def run(self) -> None:
        cfg = FlockConfig()
        while not self.halt.is_set():
            for cmd in self.bus.commands():
                self.handled.append(cmd)
                ok, why = check_command(cmd, cfg.v_min, cfg.v_max)
                if not ok:
                    self.bus.ack(cmd, False, why)
                    continue
                if isinstance(cmd, schema.SetVelocity):
                    self.guidance = (cmd.heading_rad, cmd.speed_mps)
                elif isinstance(cmd, schema.LandAll):
                    self.mode = ["LAND"] * len(IDS)
                self.bus.ack(cmd, True)
            yaw = np.arctan2(self.vel[:, 1], self.vel[:, 0])
            self.bus.publish_state(1.0 + 0.1 * (self.k % 300), IDS, self.pos, self.vel, yaw,
                                   self.mode, [True] * 49, np.full(49, 0.1),
                                   tick=self.tick0 + self.k, guidance=self.guidance,
                                   scenario="paper-49")
            self.k += 1
            self.halt.wait(0.1)

    def stop(self) -> None:
        self.halt.set()
        self.join(5)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    fleet = f"t{port}"
    bus = FleetBus(BusConfig(fleet=fleet, listen=(ep,)))
    logs = tmp_path_factory.mktemp("bus")
    nodes = {}
    for name, uavs in (("a", "1-25"), ("b", "26-49")):
        err = open(logs / f"{name}.log", "w")  # noqa: SIM115
        nodes[name] = (subprocess.Popen(
            [PY, "-m", "gcs.planner_entry", "node", "--fleet", fleet, "--uavs", uavs,
             "--name", name, "--zenoh-connect", ep], stdout=subprocess.DEVNULL, stderr=err),
            logs / f"{name}.log")
    sc = load_scenario("paper-49")
    pos, vel = sc.initial_state(np.random.default_rng(0))
    c = {"bus": bus, "ep": ep, "fleet": fleet, "nodes": nodes, "pump": StandIn(bus, pos, vel),
         "sc": sc}
    c["pump"].start()
    try:
        ok = wait_until(lambda: all(v is not None for v in bus.remote_tick(IDS).values()), 60)
        assert ok, "the planner nodes did not answer within 60 s"
        yield c
    finally:
        c["pump"].stop()  # the one running now (a test may have replaced it)
        for proc, _ in nodes.values():
            proc.terminate()
        for proc, _ in nodes.values():
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        bus.close()


def run_py(code: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run ``code`` in a child Python that can import :func:`flight_files.wait_until`."""
    path = os.pathsep.join(filter(None, [str(TESTS), os.environ.get("PYTHONPATH")]))
    return subprocess.run([PY, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ, PYTHONPATH=path))


def monitor(cluster, *args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "gcs.bus.monitor", "--fleet", cluster["fleet"],
                           "--zenoh-connect", cluster["ep"], *args], capture_output=True,
                          text=True, timeout=timeout)


def test_two_nodes_match_in_process_plan(cluster):
    bus, pump, sc = cluster["bus"], cluster["pump"], cluster["sc"]
    pump.stop()  # this test publishes its own snapshots, one at a time
    try:
        cfg = FlockConfig(ts=sc.ts)
        res = run(sc, make_planner("fixed"), cfg, np.random.default_rng(0),
                  initial=sc.initial_state(np.random.default_rng(0)))
        planner = make_planner("nn")
        obstacle = -1
        checked = 0
        for j, k in enumerate((0, 3, 10, 40, 130, 200)):  # t = 0 .. 100 s: track and avoid
            t = float(res.t[k])
            pos, vel = res.positions[k], res.velocities[k]
            hdg = res.yaw[k] + 0.01  # a heading unlike the course: the rule must match
            tick = 50_000 + j
            bus.publish_state(t, IDS, pos, vel, hdg, ["GUIDED"] * 49, [True] * 49,
                              np.zeros(49), tick=tick, scenario=sc.name)
            assert wait_until(lambda tick=tick: all(
                v == tick for v in bus.remote_tick(IDS).values()), 60, 0.02), f"tick {tick}"
            fresh, stale = bus.remote_setpoints(max_age=5.0, sysids=IDS)
            assert not stale
            got = np.array([fresh[s] for s in IDS])
            # in process, exactly as gcs.control.loop.FlockController calls it
            speed, course = speed_yaw_of(vel)
            yaw = np.where(speed > 0.5, course, hdg)
            want = plan_tick(sc, t, pos, vel, obstacle, planner, cfg,
                             np.random.default_rng(0), speed, yaw)
            obstacle = want.obstacle
            np.testing.assert_allclose(got, want.v_target, rtol=0, atol=1e-9)
            checked += 1
        assert checked == 6
    finally:
        cluster["pump"] = pump = StandIn(bus, pump.pos, pump.vel)
        pump.start()


def test_state_arrives_and_late_monitor_gets_snapshot(cluster):
    out = run_py(f"""
        import json, zenoh
        from flight_files import wait_until
        from gcs.bus import BusConfig, open_session, schema
        cfg = BusConfig(fleet="{cluster['fleet']}", connect=("{cluster['ep']}",))
        s = open_session(cfg)
        n = {{"fleet": 0, "uav": 0, "rows": 0}}
        def fleet(sample):
            m = schema.decode(sample.payload.to_bytes(), "fleet_state")
            n["fleet"] += 1; n["rows"] = len(m["sysid"])
        def uav(sample):
            schema.decode(sample.payload.to_bytes(), "uav_state"); n["uav"] += 1
        a = s.declare_subscriber(cfg.keys.state, fleet)
        b = s.declare_subscriber("flock/{cluster['fleet']}/uav/*/state", uav)
        wait_until(lambda: n["fleet"] >= 8 and n["uav"] >= 8 * 49, 60)
        print(json.dumps(n))
        s.close()
    """)
    assert out.returncode == 0, out.stderr
    n = json.loads(out.stdout.strip().splitlines()[-1])
    assert n["rows"] == 49 and n["fleet"] >= 8 and n["uav"] >= 8 * 49
    # a late joiner's snapshot: a fresh session asks flock/F/status and gets the table
    snap = run_py(f"""
        import json
        from gcs.bus import BusConfig, open_session, schema
        cfg = BusConfig(fleet="{cluster['fleet']}", connect=("{cluster['ep']}",))
        s = open_session(cfg)
        got = None
        for _ in range(10):
            for reply in s.get(cfg.keys.status, timeout=5.0):
                if reply.ok is not None:
                    got = schema.decode(reply.ok.payload.to_bytes(), "status")
            if got is not None and got["state"] is not None:
                break
        assert got is not None and got["state"] is not None, "no status answer in 10 asks"
        print(json.dumps({{"rows": len(got["state"]["sysid"]), "modes": got["state"]["mode"]}}))
        s.close()
    """)
    assert snap.returncode == 0, snap.stderr
    got = json.loads(snap.stdout.strip().splitlines()[-1])
    assert got["rows"] == 49 and set(got["modes"]) == {"GUIDED"}
    # the monitor's --once table; whether the status answer or a live sample that arrived
    # while the query was out filled it is a race (both are the same fleet), so not asserted
    mon = monitor(cluster, "--once")
    assert mon.returncode == 0, mon.stderr
    assert "49 vehicles" in mon.stdout and "GUIDED" in mon.stdout


def test_commands_are_acknowledged_and_change_the_flight(cluster):
    bus = cluster["bus"]
    r = monitor(cluster, "--send", "set_velocity", "--heading", "90", "--speed", "30")
    assert r.returncode == 1 and "refused" in r.stdout and "outside [5, 15]" in r.stdout
    r = monitor(cluster, "--send", "set_velocity", "--heading", "90", "--speed", "12")
    assert r.returncode == 0 and "accepted" in r.stdout, r.stdout + r.stderr
    plans: list[dict] = []
    bus.on_plan = plans.append
    try:  # the nodes now plan for dcore = 90 deg (East) at V^e = 12 m/s
        assert wait_until(lambda: any(abs(p["dcore"] - math.pi / 2) < 1e-12 for p in plans),
                          60)
    finally:
        bus.on_plan = None
    after = None

    def turned_east() -> bool:  # the mean of the setpoints younger than 0.3 s
        nonlocal after
        fresh = bus.remote_setpoints(max_age=0.3)[0]
        after = np.mean(list(fresh.values()), axis=0) if fresh else None
        return after is not None and after[1] > 10.0 and abs(after[0]) < 2.0

    # the flock's setpoints turn East: a symmetric grid at one velocity gives mean v* = efv
    assert wait_until(turned_east, 60), after
    sc, cfg = apply_guidance(cluster["sc"], FlockConfig(), math.pi / 2, 12.0)
    assert cfg.v_e_xy == pytest.approx(12.0)
    r = monitor(cluster, "--send", "land_all")
    assert r.returncode == 0 and "accepted" in r.stdout
    assert wait_until(lambda: bus.status_payload()["state"]["mode"][0] == "LAND", 60)
    mon = monitor(cluster, "--once")
    assert "LAND" in mon.stdout and "command land_all" in mon.stdout
    for name in ("hold", "resume", "rtl"):
        r = monitor(cluster, "--send", name)
        assert r.returncode == 0, r.stdout + r.stderr
    names = [c.name for c in cluster["pump"].handled]
    assert {"set_velocity", "land_all", "hold", "resume", "rtl"} <= set(names)
    ids = [c.id for c in cluster["pump"].handled]
    assert len(ids) == len(set(ids))  # each command applied once


def test_a_resent_command_is_applied_once_and_answered_again(cluster):
    fleet = cluster["fleet"]
    out = run_py(f"""
        import json, time
        from flight_files import wait_until
        from gcs.bus import BusConfig, open_session
        cfg = BusConfig(fleet="{fleet}", connect=("{cluster['ep']}",))
        s = open_session(cfg)
        acks = []
        sub = s.declare_subscriber(cfg.keys.ack, lambda x: acks.append(x.payload.to_string()))
        mine = lambda: [a for a in acks if json.loads(a)["id"] == "twice"]
        time.sleep(0.5)
        cmd = json.dumps({{"v": 1, "kind": "command", "id": "twice", "name": "rtl"}})
        for _ in range(3):
            s.put(cfg.keys.cmd("rtl"), cmd)
        # until this session's ack subscription has reached the bus, an ack can be lost:
        # resend (the point of the test) until one is heard
        deadline = time.monotonic() + 60
        while not wait_until(mine, 1.0) and time.monotonic() < deadline:
            s.put(cfg.keys.cmd("rtl"), cmd)
        heard = len(mine())
        s.put(cfg.keys.cmd("rtl"), cmd)
        wait_until(lambda: len(mine()) > heard, 60)
        print(json.dumps(acks))
        s.close()
    """)
    assert out.returncode == 0, out.stderr
    acks = [json.loads(a) for a in json.loads(out.stdout.strip().splitlines()[-1])]
    mine = [a for a in acks if a["id"] == "twice"]
    assert len(mine) >= 2 and all(a == mine[0] for a in mine) and mine[0]["accepted"]
    assert [c.id for c in cluster["pump"].handled].count("twice") == 1


def test_malformed_and_wrong_version_refused_nothing_crashes(cluster):
    bus, fleet = cluster["bus"], cluster["fleet"]
    good = json.loads(schema.encode(bus.status_payload()["state"]))
    node_log = Path(cluster["nodes"]["a"][1])
    out = run_py(f"""
        import json, threading, time
        from pathlib import Path
        from flight_files import wait_until
        from gcs.bus import BusConfig, open_session
        cfg = BusConfig(fleet="{fleet}", connect=("{cluster['ep']}",))
        s = open_session(cfg)
        acks = []
        sub = s.declare_subscriber(cfg.keys.ack, lambda x: acks.append(x.payload.to_string()))
        answered = lambda cid: any(json.loads(a)["id"] == cid for a in acks)
        time.sleep(0.5)
        good = json.loads({json.dumps(json.dumps(good))})
        bad_state = [b"garbage", b"\\xff\\x00", json.dumps(dict(good, v=2)),
                     json.dumps(dict(good, pos=good["pos"][:3])), json.dumps([1, 2]),
                     json.dumps(dict(good, tick="x")), b"{{" * 100000]
        # a put before this session knows a subscriber is lost: put each kind until its
        # receiver shows it got one (node a's log, an ack), on a generous deadline
        node_log = Path({str(node_log)!r})
        logged = lambda: all(t in node_log.read_text() for t in (
            "schema version v = 2", "fleet_state.pos has 3 rows: expected 49"))
        deadline = time.monotonic() + 60
        while True:
            for p in bad_state:
                s.put(cfg.keys.state, p)
            if wait_until(logged, 2.0) or time.monotonic() > deadline:
                break
        old1 = json.dumps({{"v": 2, "kind": "command", "id": "old1", "name": "hold"}})
        while True:
            s.put(cfg.keys.cmd("hold"), old1)
            if wait_until(lambda: answered("old1"), 2.0) or time.monotonic() > deadline:
                break
        s.put(cfg.keys.cmd("hold"), b"\\x00\\x01")
        s.put(cfg.keys.cmd("rtl"), json.dumps({{"v": 1, "kind": "command", "id": "mix1",
                                               "name": "hold"}}))
        s.put(cfg.keys.plan("evil"), json.dumps({{"v": 1, "kind": "plan", "sysid": [1]}}))
        s.put(cfg.keys.plan("evil"), b"null")
        s.put(cfg.keys.events, b"garbage")
        s.put("flock/{fleet}/uav/3/setpoint", b"{{}}")
        wait_until(lambda: answered("mix1"), 60)
        print(json.dumps(acks))
        s.close()
    """)
    assert out.returncode == 0, out.stderr
    acks = [json.loads(a) for a in json.loads(out.stdout.strip().splitlines()[-1])]
    refused = {a["id"]: a for a in acks if not a["accepted"]}
    assert "schema version v = 2" in refused["old1"]["reason"]
    assert "sent on key" in refused["mix1"]["reason"]
    # put after mix1 on the same session: the bus may still be reading them
    wait_until(lambda: bus.refused.get(f"flock/{fleet}/plan/evil", 0) >= 2, 60)
    counts = bus.refused
    assert counts.get(f"flock/{fleet}/cmd/hold", 0) >= 2
    assert counts.get(f"flock/{fleet}/plan/evil", 0) == 2
    # nobody crashed: both nodes alive and still planning, the monitor still reads the bus
    for proc, _log in cluster["nodes"].values():
        assert proc.poll() is None
    text = node_log.read_text()
    assert "refused a payload on flock/" + fleet + "/state: schema version v = 2" in text
    assert "fleet_state.pos has 3 rows: expected 49" in text
    tick_now = max(v for v in bus.remote_tick(IDS).values())
    assert wait_until(lambda: min(bus.remote_tick(IDS).values()) > tick_now, 60)
    mon = monitor(cluster, "--once")
    assert mon.returncode == 0 and "49 vehicles" in mon.stdout


def test_node_killed_its_uavs_go_stale_within_the_age(cluster):
    bus = cluster["bus"]
    max_age = 0.5
    killed_uavs = list(range(26, 50))
    assert wait_until(lambda: not bus.remote_setpoints(max_age=max_age)[1], 60)
    assert bus.nodes() == ["a", "b"]
    proc = cluster["nodes"]["b"][0]
    # when each of node b's plans arrived (bus clock, time.monotonic): taken in the bus's
    # plan callback, after the bus stamped the plan's own arrival, so never earlier
    from_b: list[float] = []
    bus.on_plan = lambda msg: from_b.append(time.monotonic()) if msg["node"] == "b" else None
    try:
        assert wait_until(lambda: from_b, 60), "node b planned nothing while watched"
        proc.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        proc.wait(5)
        # Each look asks the bus at an instant t taken just before (remote_setpoints(now=t)):
        # if this thread is not scheduled for a while, the looks get sparse, never late.
        last_fresh = gone_at = killed  # the last look with a UAV of b fresh, the first without

        def gone() -> bool:
            nonlocal last_fresh, gone_at
            t = time.monotonic()
            stale = bus.remote_setpoints(now=t, max_age=max_age)[1]
            if not set(killed_uavs) <= set(stale):
                last_fresh = t
                return False
            gone_at = t
            return True

        assert wait_until(gone, 60, step=0.01)
    finally:
        bus.on_plan = None
    last_plan = from_b[-1]
    print(f"UAVs of the killed node stale {gone_at - killed:.3f} s after SIGKILL, "
          f"{gone_at - last_plan:.3f} s after its last plan arrived (age {max_age} s; last "
          f"seen fresh {last_fresh - last_plan:.3f} s after it)")
    # fresh no longer than the age after the node's last plan, however late the looks ran
    # (a UAV kept fresh by anything else, e.g. its node's liveliness, would be seen later)
    assert last_fresh - last_plan <= max_age, (last_fresh - last_plan, max_age)
    assert gone_at - last_plan > max_age, (gone_at - last_plan, max_age)
    assert wait_until(lambda: bus.nodes() == ["a"], 60), bus.nodes()  # liveliness token gone
    fresh, stale = {}, []

    def only_the_killed() -> bool:  # node a's UAVs fresh, node b's stale
        nonlocal fresh, stale
        fresh, stale = bus.remote_setpoints(max_age=max_age)
        return sorted(fresh) == list(range(1, 26)) and stale == killed_uavs

    assert wait_until(only_the_killed, 60), (sorted(fresh), stale)
    status = bus.status_payload()
    assert status["remote"]["stale"] == list(range(26, 50))
    assert any(e["kind_of"] == "remote_stale" and "26-49" in e["text"]
               for e in status["events"])
    mon = monitor(cluster, "--once")
    assert "remote planner stale" in mon.stdout


def test_through_a_router_with_clients():
    """Several machines: a Python zenoh router, the bridge, a node, a monitor and an
    operator all in client mode."""
    rport = free_port()
    rep = f"tcp/127.0.0.1:{rport}"
    router = subprocess.Popen([PY, "-m", "gcs.bus", "--router", "--zenoh-listen", rep],
                              stdout=subprocess.PIPE, text=True)
    procs = [router]
    bus = None
    try:
        assert "router listening" in router.stdout.readline()
        fleet = f"r{rport}"
        bus = FleetBus(BusConfig(fleet=fleet, mode="client", connect=(rep,)))
        procs.append(subprocess.Popen(
            [PY, "-m", "gcs.planner_entry", "node", "--fleet", fleet, "--uavs", "1-49",
             "--planner", "fixed", "--zenoh-mode", "client", "--zenoh-connect", rep,
             "--quiet"]))
        sc = load_scenario("paper-49")
        pos, vel = sc.initial_state(np.random.default_rng(0))
        pump = StandIn(bus, pos, vel)
        pump.start()
        try:
            assert wait_until(lambda: not bus.remote_setpoints(max_age=0.5)[1], 60)
            base = ["--fleet", fleet, "--zenoh-mode", "client", "--zenoh-connect", rep]
            mon = subprocess.run([PY, "-m", "gcs.bus.monitor", *base, "--once"],
                                 capture_output=True, text=True, timeout=30)
            assert mon.returncode == 0 and "49 vehicles" in mon.stdout, mon.stderr
            r = subprocess.run([PY, "-m", "gcs.bus.monitor", *base, "--send", "hold"],
                               capture_output=True, text=True, timeout=30)
            assert r.returncode == 0 and "accepted" in r.stdout
        finally:
            pump.stop()
    finally:
        if bus is not None:
            bus.close()
        for p in procs[::-1]:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def test_zenoh_config_file(cluster, tmp_path):
    conf = tmp_path / "zenoh.json5"
    conf.write_text('{ mode: "peer", connect: { endpoints: ["' + cluster["ep"] + '"] },\n'
                    '  scouting: { multicast: { enabled: false } } }\n')
    mon = subprocess.run([PY, "-m", "gcs.bus.monitor", "--fleet", cluster["fleet"],
                          "--zenoh-config", str(conf), "--once"], capture_output=True,
                         text=True, timeout=30)
    assert mon.returncode == 0 and "49 vehicles" in mon.stdout, mon.stderr


def test_client_without_router_fails_at_once():
    """A client with no router to reach gives up with one line and status 2 instead of
    waiting for one (a wait would run into the generous deadline: TimeoutExpired)."""
    r = subprocess.run([PY, "-m", "gcs.bus.monitor", "--zenoh-mode", "client", "--zenoh-connect",
                        f"tcp/127.0.0.1:{free_port()}", "--once"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2 and "cannot open a client session" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
