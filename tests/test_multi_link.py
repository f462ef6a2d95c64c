"""Fleets over several links: fleet-wide vehicle ids past 255 on the
bus, the simulators' stats merged, and a fleet over two simulators planned by two
``flock-planner node`` processes on loopback."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gcs.bus.node import NodeConfig, PlannerNode, parse_uavs, snapshot_arrays
from gcs.bus.schema import MAX_VEHICLE_ID, SchemaError, decode, encode
from gcs.errors import GcsError
from gcs.flight.sitl import merge_stats
from gcs.measure.bench import PlannerNodes
from planner.config import FlockConfig
from planner.planners import make_planner
from planner.runner import plan_tick
from planner.scenario import load_scenario


def _state(ids: list[int], pos: np.ndarray, vel: np.ndarray, tick: int | None = 0) -> dict:
    n = len(ids)
    return {"v": 1, "kind": "fleet_state", "t": 30.0, "seq": 1, "tick": tick, "sent": 0.0,
            "sysid": ids, "pos": pos.tolist(), "vel": vel.tolist(), "yaw": [0.0] * n,
            "mode": ["GUIDED"] * n, "armed": [True] * n, "link_age": [0.1] * n,
            "guidance": None, "scenario": None}


def test_the_bus_carries_fleet_wide_ids_past_255():
    """Link 2 of ``gcs --sitl 500`` names its sysid 1 vehicle 251; the id stops at
    MAX_VEHICLE_ID, and 0 or a bool is no id."""
    pos, vel = np.zeros((3, 2)), np.ones((3, 2))
    msg = decode(encode(_state([1, 251, MAX_VEHICLE_ID], pos, vel)), "fleet_state")
    assert msg["sysid"] == [1, 251, MAX_VEHICLE_ID]
    for bad in ([1, 251, MAX_VEHICLE_ID + 1], [0, 2, 3], [True, 2, 3]):
        with pytest.raises(SchemaError, match="sysid"):
            decode(encode(_state(bad, pos, vel)), "fleet_state")
    assert parse_uavs("251-253,1000") == (251, 252, 253, 1000)
    with pytest.raises(GcsError, match="within 1..65535"):
        parse_uavs(f"1-{MAX_VEHICLE_ID + 1}")
    with pytest.raises(GcsError, match="vehicle ids"):
        NodeConfig(uavs=(0,))


def test_a_node_plans_ids_past_255_as_the_bridge_would_in_process():
    """A node for the second link's vehicles (fleet-wide 251-300 of paper-300) gives
    their rows of the in-process (dense) plan of the whole snapshot."""
    scen = load_scenario("paper-300")
    rng = np.random.default_rng(3)
    pos, vel = scen.initial_state(rng)
    pos = pos + rng.normal(0.0, 1.0, pos.shape)
    vel = vel + np.array([10.0, 0.0]) + rng.normal(0.0, 1.0, vel.shape)
    node = PlannerNode(NodeConfig(uavs=tuple(range(251, 301)), scenario="paper-300",
                                  name="b"), None)  # planning only, no session
    msg = decode(encode(_state(list(range(1, 301)), pos, vel)), "fleet_state")
    out = node.plan(msg)
    assert out["sysid"] == list(range(251, 301))
    _, p, v, speed, yaw = snapshot_arrays(msg)
    want = plan_tick(scen, 30.0, p, v, -1, make_planner("nn"), FlockConfig(ts=scen.ts),
                     np.random.default_rng(0), speed, yaw)
    np.testing.assert_allclose(np.array(out["v_target"]), want.v_target[250:], atol=1e-9)
    node.close()


def test_simulators_stats_merge_counts_cpu_and_the_slowest_speedup():
    """Hand values: two simulators' --stats as one."""
    a = {"vehicles": 250, "cpu_percent": 20.0, "achieved_speedup": 0.99, "collisions": 0,
         "min_distance_m": 3.5, "min_distance_at_s": 12.0, "sim_time_s": 30.0}
    b = {"vehicles": 50, "cpu_percent": 5.5, "achieved_speedup": 1.0, "collisions": 1,
         "min_distance_m": 2.5, "min_distance_at_s": 20.0, "sim_time_s": 30.1}
    out = merge_stats([a, b])
    assert out["vehicles"] == 300 and out["collisions"] == 1
    assert out["cpu_percent"] == 25.5 and out["cpu_percent_max"] == 20.0
    assert out["achieved_speedup"] == 0.99 and out["sim_time_s"] == 30.1
    assert (out["min_distance_m"], out["min_distance_at_s"]) == (2.5, 20.0)
    assert out["simulators"] == 2 and out["min_distance_scope"] == "within each simulator"
    assert merge_stats([a]) == a


@pytest.mark.parametrize(("n", "count", "want"), [
    (2, 6, ["1-3", "4-6"]), (4, 1000, ["1-250", "251-500", "501-750", "751-1000"]),
    (3, 10, ["1-3", "4-7", "8-10"]), (3, 2, ["1-1", "2-2"])])
def test_planner_nodes_split_the_fleet_in_equal_ranges(n, count, want):
    assert PlannerNodes(n, count, "nn", "paper-49").ranges() == want


def test_a_fleet_over_two_simulators_is_planned_by_two_nodes(tmp_path):
    """``gcs --sitl 6 --sitl-per-link 3 --planner remote``: two simulators on two links,
    two planner nodes (1-3 and 4-6: one link's vehicles each), a Zenoh router on
    loopback that the nodes and the bridge are clients of, in lockstep. Every tick's
    weights but the first's (no node has planned yet, so none is waited for: docs/bus.md)
    came from the nodes, and the flight is the in-process planner's."""
    base = [sys.executable, "-m", "gcs", "--sitl", "6", "--sitl-per-link", "3", "--scenario",
            "paper-6", "--airborne", "--speedup", "10", "--duration", "8", "--json",
            "--quiet", "--no-record"]

    def fly(name: str, extra: list[str]) -> tuple[dict, dict]:
        run = tmp_path / f"{name}.npz"
        out = subprocess.run(base + ["--save-run", str(run), *extra], capture_output=True,
                             text=True, timeout=300)
        assert out.returncode == 0, out.stderr[-2000:]
        summary = json.loads([ln for ln in out.stdout.splitlines() if ln.startswith("{")][-1])
        with np.load(run) as z:
            return summary, {k: z[k] for k in ("positions", "velocities", "v_target")}

    with PlannerNodes(2, 6, "nn", "paper-6") as nodes:
        remote, a = fly("remote", ["--planner", "remote", *nodes.bridge_args()])
        cpu = nodes.cpu_percent()
        assert len(cpu) == 2 and all(c >= 0 for c in cpu), cpu  # one figure per node
    local, b = fly("local", ["--planner", "nn"])
    # both flights: the six vehicles of the two simulators flew the 8 s (16 ticks of
    # ts = 0.5 s) and landed, no link lost, no pair closer than D_II = 2 m
    for s in (remote, local):
        assert s["vehicles"] == 6 and s["flew"] == s["landed"] == [1, 2, 3, 4, 5, 6], s
        assert (s["ticks"], s["mission_s"], s["link_losses"]) == (16, 8.0, 0), s
        assert s["min_distance_m"] > 2.0 and s["collisions"] == 0, s
        assert (s["sim"]["simulators"], s["sim"]["vehicles"], s["sim"]["collisions"]) == \
            (2, 6, 0), s["sim"]
    # every tick but the first planned by the nodes, and the same flight as in process
    assert remote["remote_ticks_exact"] >= 15, remote["remote_ticks_exact"]
    assert remote["min_distance_m"] == pytest.approx(local["min_distance_m"], abs=1e-6)
    for key in a:
        np.testing.assert_allclose(a[key], b[key], atol=1e-6, equal_nan=True)
