"""Degraded links and vehicle loss: one degraded level flown quickly (30 % loss
each way and 200 ms latency), and a vehicle that falls silent and comes back."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys

import numpy as np
from flight_files import HOME, short_scenario

from gcs.control.loop import ControlConfig
from gcs.flight.mission import Bridge, MissionConfig
from gcs.measure.reliability import Level, fly_level, table
from gcs.record.recording import Recorder
from planner.config import FlockConfig
from planner.scenario import load_scenario


def test_a_degraded_level_completes_without_a_pair_below_2_m(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(short_scenario(10.0))
    s = fly_level(Level(0.3, 200.0), str(path), 5, 10.0, ["--planner", "fixed"], timeout=120)
    assert s["completed"], s
    assert s["sim"]["collisions"] == 0            # no bodies closer than 2 m, no obstacle
    if s.get("min_distance_m") is not None:
        assert s["min_distance_m"] > 2.0
    assert s["link_quality_min"] < 0.9             # the loss was real
    assert "30 % loss, 200 ms" in table([(Level(0.3, 200.0), s)])


async def _fly_with_a_kill(path: str, rrd: str) -> tuple:
    sc = load_scenario(path)
    from dataclasses import replace

    from planner.runner import run
    from planner.weights import FixedWeights
    # compile the kernels first: a JIT pause of 0.5 s wall is 5 vehicle s at speedup 10
    run(replace(sc, t_max=8.0), FixedWeights(), FlockConfig(ts=sc.ts),
        np.random.default_rng(0))
    recorder = Recorder(rrd)
    bridge = Bridge(["udpin:127.0.0.1:0"], sc, FixedWeights(),
                    MissionConfig(expect=5, airborne=True, on_exit="hold",
                                  expect_sysids=(1, 2, 3, 4, 5)),
                    ControlConfig(), speedup=10.0, origin=HOME[:2], flock=FlockConfig(),
                    recorder=recorder, lockstep=True)
    await bridge.open()
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim", "--gcs",
         f"udp:127.0.0.1:{bridge.links.links[0].local_port}", "--speedup", "10", "--lockstep",
         "--scenario", path, "--airborne", "--home=" + ",".join(map(repr, HOME)),
         "--kill", "3@4:9", "--stats"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        result = await asyncio.wait_for(bridge.fly(), 60)
    finally:
        bridge.close()
        sim.terminate()
    recorder.close(result.log)
    out, _ = sim.communicate(timeout=10)
    stats = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    return result, bridge, stats


def test_a_silent_vehicle_is_dropped_within_3_s_and_taken_back_when_it_returns(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(short_scenario(16.0))
    rrd = tmp_path / "kill.rrd"
    result, bridge, stats = asyncio.run(_fly_with_a_kill(str(path), str(rrd)))
    log = result.log
    col = log.sysids.index(3)
    out = [t for t, s, _ in log.stale_reports if s == 3]
    assert out, log.stale_reports
    assert 4.0 < out[0] <= 4.0 + 3.0                     # dropped within 3 s of the kill
    assert all(4.0 < t < 9.0 + 3.0 for t in out)         # and only while it was silent
    back = [k for k in range(len(log.t)) if log.t[k] > 9.0 and log.included[k, col]]
    assert back and log.t[back[0]] <= 9.0 + 3.0          # taken back within 3 s of return
    assert log.included[-1, col]
    kinds = [(e.kind, e.sysid) for e in result.events]
    assert ("lost", 3) in kinds and ("regained", 3) in kinds and ("fresh", 3) in kinds
    # the others never came closer than 2 m, and nobody hit anything
    pos = log.positions[log.executed()]
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    d[:, np.arange(5), np.arange(5)] = np.inf
    assert np.nanmin(d) > 2.0 and stats["collisions"] == 0
    # the events are in the recording
    from rerun.chunk import RrdReader
    paths = {str(c.entity_path) for c in RrdReader(str(rrd)).stream().to_chunks()}
    assert any("events" in p for p in paths), sorted(paths)
    print("kill 3@4:9:", {"left_out_at": out[0], "back_at": float(log.t[back[0]]),
                          "min_distance_m": round(float(np.nanmin(d)), 2)})


async def _fly_paper5_kill(kill: str) -> tuple:
    from planner.planners import make_planner
    sc = load_scenario("paper-5")
    planner = make_planner("nn")
    from dataclasses import replace

    from planner.runner import run
    run(replace(sc, t_max=8.0), planner, FlockConfig(ts=sc.ts), np.random.default_rng(0))
    bridge = Bridge(["udpin:127.0.0.1:0"], sc, planner,
                    MissionConfig(expect=5, airborne=True, on_exit="hold", duration=40.0,
                                  expect_sysids=(1, 2, 3, 4, 5)),
                    ControlConfig(), speedup=10.0, origin=HOME[:2], flock=FlockConfig(),
                    lockstep=True)
    await bridge.open()
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim", "--gcs",
         f"udp:127.0.0.1:{bridge.links.links[0].local_port}", "--speedup", "10", "--lockstep",
         "--scenario", "paper-5", "--airborne", "--home=" + ",".join(map(repr, HOME)),
         "--kill", kill, "--stats"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
        text=True)
    try:
        result = await asyncio.wait_for(bridge.fly(), 60)
    finally:
        bridge.close()
        sim.terminate()
    out, _ = sim.communicate(timeout=10)
    return result, bridge, json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])


def test_the_flock_steers_clear_of_a_silent_vehicle(monkeypatch):
    """paper-5, vehicle 3 silent from t = 30 s: it holds where its setpoint expired and
    vehicle 5, behind it, used to fly into it (2 contacts per run); the bridge now turns
    setpoints away from its predicted hold point (gcs.control.guard.keep_clear)."""
    result, bridge, stats = asyncio.run(_fly_paper5_kill("3@30"))
    assert stats["collisions"] == 0, stats["collisions"]
    assert bridge.controller.guard_stats.cleared > 0
    assert not [e for e in result.events if "Collision" in e.text]
    print("silent vehicle 3@30:", {"cleared": bridge.controller.guard_stats.cleared,
                                   "sim_collisions": stats["collisions"]})
