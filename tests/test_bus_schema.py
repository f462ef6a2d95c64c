"""Bus payloads, configuration and the node's pure parts (no network)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from gcs.bus import BusConfig, BusError, parse_endpoint, schema
from gcs.bus.fleetbus import _ranges
from gcs.bus.node import parse_uavs, snapshot_arrays
from gcs.bus.schema import SchemaError
from planner.scenario import apply_guidance


def fleet_state(n: int = 3, **over) -> dict:
    rng = np.random.default_rng(1)
    msg = {"v": 1, "kind": "fleet_state", "t": 1.5, "seq": 7, "tick": 3, "sent": 1.0e9,
           "sysid": list(range(1, n + 1)), "pos": rng.normal(size=(n, 2)).tolist(),
           "vel": rng.normal(size=(n, 2)).tolist(), "yaw": [0.1] * n, "mode": ["GUIDED"] * n,
           "armed": [True] * n, "link_age": [0.2] * n, "guidance": None, "scenario": "paper-49"}
    msg.update(over)
    return msg


def test_fleet_state_round_trip_is_exact():
    msg = fleet_state(49)
    back = schema.decode(schema.encode(msg), "fleet_state")
    assert back == msg
    assert np.array_equal(np.array(back["pos"]), np.array(msg["pos"]))


@pytest.mark.parametrize("kind,msg", [
    ("uav_state", {"t": 0.0, "sysid": 4, "pos": [1.0, 2.0], "vel": None, "yaw": None,
                   "mode": "LAND", "armed": False, "link_age": None}),
    ("setpoint", {"t": 0.0, "sysid": 4, "vel": [1.0, -2.0], "source": "remote"}),
    ("plan", {"t": 0.5, "tick": 1, "seq": 2, "sent": 3.0, "node": "a", "planner": "nn",
              "sysid": [1, 2], "v_target": [[1.0, 2.0], [3.0, 4.0]], "dcore": 0.0,
              "obstacle": -1, "compute": 0.001}),
    ("event", {"t": 1.0, "kind_of": "lost", "sysid": 3, "text": "x", "level": "warning"}),
    ("ack", {"id": "a1", "name": "hold", "accepted": False, "reason": "not flying"}),
    ("status", {"state": None, "events": [], "remote": None}),
])
def test_other_kinds_round_trip(kind, msg):
    msg = {"v": 1, "kind": kind, **msg}
    assert schema.decode(schema.encode(msg), kind) == msg


@pytest.mark.parametrize("data,words", [
    (b"\xff\xfe", "not UTF-8"),
    (b"{not json", "not JSON"),
    (b"[1, 2]", "JSON list"),
    (b'{"v": 2, "kind": "fleet_state"}', "schema version v = 2"),
    (b'{"kind": "fleet_state"}', "schema version v = None"),
    (b'{"v": true, "kind": "fleet_state"}', "schema version"),
    (b'{"v": 1, "kind": "plan"}', "kind = 'plan'"),
    (b'{"v": 1, "kind": "fleet_state", "t": NaN}', "not JSON"),
])
def test_refusals_name_the_reason(data, words):
    with pytest.raises(SchemaError) as err:
        schema.decode(data, "fleet_state")
    assert words in err.value.reason


@pytest.mark.parametrize("over,words", [
    ({"pos": [[0.0, 0.0]]}, "fleet_state.pos has 1 rows: expected 3"),
    ({"sysid": [1, 1, 2]}, "duplicates"),
    ({"sysid": [0, 1, 2]}, "fleet_state.sysid"),
    ({"vel": [[0.0, 0.0], [1.0], None]}, "fleet_state.vel[1]"),
    ({"armed": [1, 1, 1]}, "fleet_state.armed[0]"),
    ({"tick": "3"}, "fleet_state.tick"),
    ({"guidance": {"heading": 1.0}}, "fleet_state.guidance"),
])
def test_malformed_fields_are_named(over, words):
    with pytest.raises(SchemaError) as err:
        schema.decode(schema.encode(fleet_state(**over)), "fleet_state")
    assert words in err.value.reason


def test_missing_field_is_named():
    msg = fleet_state()
    del msg["link_age"]
    with pytest.raises(SchemaError, match="fleet_state.link_age missing"):
        schema.decode(json.dumps(msg), "fleet_state")


def test_commands_typed_and_validated():
    cmd = schema.SetVelocity("op-1", math.pi / 2, 12.0)
    back = schema.command_from_payload(schema.decode(
        schema.encode(schema.command_payload(cmd)), "command"), "set_velocity")
    assert back == cmd
    for cls in (schema.Hold, schema.Resume, schema.LandAll, schema.RTL):
        c = cls("x")
        assert schema.command_from_payload(schema.command_payload(c)) == c
    with pytest.raises(SchemaError) as err:
        schema.decode(json.dumps({"v": 1, "kind": "command", "id": "c9",
                                  "name": "set_velocity", "heading": 0.0}), "command")
    assert err.value.payload_id == "c9" and "speed" in err.value.reason
    with pytest.raises(SchemaError, match="sent on key"):
        schema.command_from_payload({"id": "a", "name": "hold"}, "rtl")
    with pytest.raises(SchemaError, match="command id"):
        schema.Hold("bad id with spaces")
    with pytest.raises(SchemaError, match="speed"):
        schema.SetVelocity("a", 0.0, -1.0)
    with pytest.raises(SchemaError) as err:
        schema.decode(b'{"v": 3, "kind": "command", "id": "old", "name": "hold"}', "command")
    assert err.value.payload_id == "old"


def test_endpoints_and_config():
    assert parse_endpoint("tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"
    for bad in ("127.0.0.1:7447", "tcp/127.0.0.1", "tcp/127.0.0.1:0", "tcp/:80", "x"):
        with pytest.raises(BusError):
            parse_endpoint(bad)
    with pytest.raises(BusError, match="fleet name"):
        BusConfig(fleet="a/b")
    with pytest.raises(BusError, match="mode"):
        BusConfig(mode="server")
    with pytest.raises(BusError, match="client mode"):
        BusConfig(mode="client")
    assert BusConfig(fleet="f").keys.uav_state(3) == "flock/f/uav/3/state"


def test_parse_uavs_and_ranges():
    assert parse_uavs("1-3,7") == (1, 2, 3, 7)
    assert _ranges([1, 2, 3, 7, 9, 10]) == "1-3,7,9-10"
    for bad in ("", "0-3", "5-2", "a", "1-65536"):  # fleet-wide ids go past 255
        with pytest.raises(BusError):
            parse_uavs(bad)


def test_snapshot_rows_and_yaw():
    msg = fleet_state(3, pos=[[0.0, 0.0], None, [1.0, 1.0]],
                      vel=[[10.0, 0.0], [1.0, 1.0], [0.1, 0.0]], yaw=[0.3, 0.3, 0.7])
    ids, pos, vel, speed, yaw = snapshot_arrays(msg)
    assert ids == [1, 3] and pos.shape == (2, 2)
    assert yaw[0] == 0.0 and yaw[1] == 0.7  # course above 0.5 m/s, else the heading


def test_apply_guidance():
    from planner.config import FlockConfig
    from planner.scenario import load_scenario

    sc = load_scenario("paper-49")
    sc2, cfg = apply_guidance(sc, FlockConfig(), math.pi / 2, 12.0)
    assert cfg.v_e_xy == pytest.approx(12.0) and cfg.v_e_yaw == pytest.approx(math.pi / 2)
    for p in sc2.phases:
        if p.mode == "track":
            assert p.dcore(1.0) == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("argv,words", [
    (["gcs.planner_entry", "node", "--uavs", "9-3"], "--uavs '9-3'"),
    (["gcs.planner_entry", "node", "--uavs", "1-5", "--zenoh-connect", "127.0.0.1"],
     "endpoint"),
    (["gcs.bus.monitor", "--zenoh-listen", "tcp/127.0.0.1:99999"], "port 1..65535"),
])
def test_cli_bad_input_one_line_exit_2(argv, words):
    r = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert words in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_fleet_telemetry_reads_the_bridge_fleet():
    from pymavlink.dialects.v20 import ardupilotmega as m

    from gcs.bus import check_command, fleet_telemetry
    from gcs.mavlink.clock import Clock
    from gcs.mavlink.fleet import Fleet

    class Link:
        name = "udp:test"

    fleet = Fleet(Clock(), origin=(47.0, 8.0))
    mav = m.MAVLink(None, srcSystem=7, srcComponent=1)
    parser = m.MAVLink(None)
    for msg in (m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR,
                                            m.MAV_AUTOPILOT_ARDUPILOTMEGA, 128, 4, 4, 3),
                m.MAVLink_global_position_int_message(1000, 470001000, 80000000, 0, 0,
                                                      500, 100, 0, 9000)):
        for got in parser.parse_buffer(msg.pack(mav)) or []:
            fleet.handle(Link(), ("127.0.0.1", 1), got)
    kw = fleet_telemetry(fleet, fleet.by_slot, fleet.clock.now())
    assert kw["sysids"] == [7] and kw["armed"] == [True]
    assert kw["positions"][0, 0] == pytest.approx(11.13, abs=0.01)
    assert kw["velocities"][0].tolist() == [5.0, 1.0]
    assert 0 <= kw["link_age"][0] < 1.0
    ok, why = check_command(schema.SetVelocity("a", 0.0, 16.0), 5.0, 15.0)
    assert not ok and "outside [5, 15]" in why
    assert check_command(schema.Hold("b"), 5.0, 15.0) == (True, "")


def test_compose_setpoints():
    from gcs.bus import compose_setpoints

    remote = {1: np.array([1.0, 2.0])}
    v, src = compose_setpoints([1, 2], remote, np.array([[9.0, 9.0], [3.0, 4.0]]))
    assert v.tolist() == [[1.0, 2.0], [3.0, 4.0]] and src == ["remote", "fallback"]
    v, src = compose_setpoints([1, 2], remote, None)
    assert v.tolist() == [[1.0, 2.0], [0.0, 0.0]] and src == ["remote", "hold"]


def test_plan_weight_rows_validated():
    plan = {"v": 1, "kind": "plan", "t": 0.5, "tick": 1, "seq": 2, "sent": 3.0, "node": "a",
            "planner": "nn", "sysid": [1], "v_target": [[1.0, 2.0]], "dcore": 0.0,
            "obstacle": -1, "compute": 0.001, "columns": [1, 2], "weights": [[1.0, 0.5]]}
    assert schema.decode(schema.encode(plan), "plan")["weights"] == [[1.0, 0.5]]
    for bad in ([[1.0]], [[1.0, "x"]], [[1.0, 0.5], [1.0, 0.5]], None):
        with pytest.raises(SchemaError, match="plan.weights"):
            schema.decode(schema.encode(dict(plan, weights=bad)), "plan")
    with pytest.raises(SchemaError, match="plan.columns"):
        schema.decode(schema.encode(dict(plan, columns=None)), "plan")
    # sparse rows (an nn planner's k entries per row) give the same dense rows
    sparse = dict(plan, weights=None, weights_nz=[[0, 0, 1.0], [0, 1, 0.5]])
    del sparse["weights"]
    assert schema.plan_weights(schema.decode(schema.encode(sparse), "plan")).tolist() == \
        [[1.0, 0.5]]
    assert schema.plan_weights(dict(sparse, weights_nz=[])).tolist() == [[0.0, 0.0]]
    for bad in ([[1, 0, 1.0]], [[0, 2, 1.0]], [[0, 0.5, 1.0]], [[0, 0]], [[0, 0, "x"]],
                [[-1, 0, 1.0]], "x", 3):
        with pytest.raises(SchemaError, match="plan.weights_nz"):
            schema.decode(schema.encode(dict(sparse, weights_nz=bad)), "plan")
    with pytest.raises(SchemaError, match="one of them"):
        schema.decode(schema.encode(dict(plan, weights_nz=[[0, 0, 1.0]])), "plan")
    with pytest.raises(SchemaError, match="want_weights"):
        schema.decode(schema.encode(fleet_state(want_weights=1)), "fleet_state")


def test_wait_remote_skips_dead_nodes():
    import asyncio

    from gcs.bus import FleetBus
    from gcs.bus.fleetbus import _Remote
    from gcs.measure.bus_bench import free_port

    now = [100.0]
    with FleetBus(BusConfig(fleet="w", listen=(f"tcp/127.0.0.1:{free_port()}",)),
                  clock=lambda: now[0]) as bus:
        bus._remote[1] = _Remote(np.zeros(2), 99.9, 7, 3.5, "a")   # alive, tick 7
        bus._remote[2] = _Remote(np.zeros(2), 90.0, 3, 1.5, "b")   # dead (10 s old)
        t0 = __import__("time").monotonic()
        assert asyncio.run(bus.wait_remote(7, [1, 2], timeout=30.0)) is False
        # did not wait for UAV 2 (the timeout; ~ms, a loaded machine's pause not counted)
        assert __import__("time").monotonic() - t0 < 10.0
        assert asyncio.run(bus.wait_remote(7, [1], timeout=2.0)) is True
        assert asyncio.run(bus.wait_remote(8, [1], timeout=0.05)) is False


def test_wait_weights_wakes_on_a_plan():
    """RemoteWeights' wait: back when every live row is of the tick (woken by the plan's
    arrival on a zenoh thread, here a thread calling the subscriber), not waiting for a
    dead node's UAV, and at the timeout without the tick."""
    import threading
    import time

    from gcs.bus import FleetBus
    from gcs.bus.fleetbus import _Remote
    from gcs.measure.bus_bench import free_port

    now = [100.0]
    plan = {"v": 1, "kind": "plan", "t": 3.5, "tick": 7, "seq": 7, "sent": 1.0, "node": "a",
            "planner": "nn", "sysid": [1], "v_target": [[1.0, 0.0]], "dcore": 0.0,
            "obstacle": -1, "compute": 0.001, "columns": [1, 2], "weights": [[1.0, 0.5]]}

    class Sample:
        key_expr = "flock/w2/plan/a"

        class payload:  # noqa: N801 (zenoh's attribute)
            @staticmethod
            def to_bytes() -> bytes:
                return schema.encode(plan)

    with FleetBus(BusConfig(fleet="w2", listen=(f"tcp/127.0.0.1:{free_port()}",)),
                  clock=lambda: now[0]) as bus:
        w = np.array([0.5, 1.0])
        bus._remote[1] = _Remote(np.zeros(2), 99.9, 6, 3.0, "a", w, (1, 2))  # tick 6
        bus._remote[2] = _Remote(np.zeros(2), 90.0, 3, 1.5, "b", w, (1, 2))  # dead
        t0 = time.monotonic()
        assert bus.wait_weights([1, 2], 7, timeout=0.05)[1][1] == 6  # the timeout
        assert time.monotonic() - t0 >= 0.05
        timer = threading.Timer(0.05, bus._on_plan, (Sample(),))
        timer.start()
        t0 = time.monotonic()
        rows = bus.wait_weights([1, 2], 7, timeout=30.0)
        timer.join()
        assert time.monotonic() - t0 < 10.0  # woken by the plan, not the timeout
        assert list(rows) == [1] and rows[1][1] == 7 and rows[1][0].tolist() == [1.0, 0.5]


def test_monitor_table_names_its_source():
    """The monitor's table says when it came from the ``flock/F/status`` snapshot (no live
    sample yet) and not when a live ``fleet_state`` filled it."""
    from rich.console import Console

    from gcs.bus.monitor import render

    state = {"t": 3.5, "sysid": [2, 1], "mode": ["GUIDED", "GUIDED"], "armed": [True, False],
             "pos": [[1.0, 2.0], None], "vel": [[3.0, 4.0], None], "yaw": [0.0, None],
             "link_age": [0.1, 0.2], "guidance": None}
    view = {"state": state, "state_age": 0.4, "setpoints": {}, "events": [], "acks": [],
            "remote": None, "refused": 0, "from_status": True, "fleet": "F"}
    console = Console(width=150, record=True)
    for from_status in (True, False):
        console.print(render({**view, "from_status": from_status}))
        out = console.export_text()
        assert "2 vehicles" in out and "GUIDED" in out and "5.0" in out  # |(3, 4)| m/s
        assert ("snapshot from flock/F/status" in out) is from_status
    console.print(render({**view, "state": None}))
    assert "waiting for the bridge" in console.export_text()
