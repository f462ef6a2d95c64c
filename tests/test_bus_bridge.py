"""The real bridge (gcs.flight.mission.Bridge, run here) on the bus through
:func:`gcs.bus.attach_bus`, the simulator, a shadow planner node, a monitor and an operator
as separate processes on 127.0.0.1 (speedup 10, a 5-UAV scenario written to tmp_path)."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from flight_files import HOME, short_scenario

from gcs.bus import BusConfig, FleetBus, attach_bus
from gcs.control.guard import guard_setpoints
from gcs.control.loop import ControlConfig
from gcs.flight.mission import Bridge, MissionConfig
from gcs.measure.bus_bench import free_port
from planner.config import FlockConfig
from planner.planners import make_planner
from planner.runner import run
from planner.scenario import load_scenario

PY = sys.executable
FLIGHT = 600.0
"""Mission s of the operator test's flight (its land_all ends it early): each operator
command is a process start, a second or more of wall time on a loaded machine and ten
times that of mission time at speedup 10, so the mission must not run out first."""


async def _fly(path: str, tmp: Path, autopilot: str = "ardupilot") -> dict:
    sc = load_scenario(path)
    planner = make_planner("nn")
    # compile every kernel of both phases first: a JIT pause of 0.5 s wall is 5 vehicle
    # seconds at speedup 10, and the bridge would (rightly) call every vehicle lost
    run(replace(sc, t_max=8.0), planner, FlockConfig(ts=sc.ts), np.random.default_rng(0))
    bridge = Bridge(["udpin:127.0.0.1:0"], sc, planner,
                    MissionConfig(expect=5, airborne=True, on_exit="hold", duration=FLIGHT,
                                  expect_sysids=(1, 2, 3, 4, 5),
                                  # a busy machine compiling the simulator's kernels
                                  # afresh (a new clone) once took more than 20 s
                                  expect_timeout=180.0),
                    ControlConfig(), speedup=10.0, origin=HOME[:2], flock=FlockConfig(),
                    lockstep=True)
    await bridge.open()
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    fleet = f"e{port}"
    bus = FleetBus(BusConfig(fleet=fleet, listen=(ep,)), clock=bridge.clock.now)
    plans: list[dict] = []
    bus.on_plan = plans.append
    events: list[str] = []
    watch = bus.session.declare_subscriber(bus.keys.events,
                                           lambda x: events.append(x.payload.to_string()))
    procs = []
    try:
        node = subprocess.Popen([PY, "-m", "gcs.planner_entry", "node", "--fleet", fleet,
                                 "--uavs", "1-5", "--scenario", path, "--name", "shadow",
                                 "--zenoh-connect", ep, "--quiet"])
        procs.append(node)
        deadline = time.monotonic() + 60
        while bus.nodes() != ["shadow"] and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        assert bus.nodes() == ["shadow"]
        procs.append(subprocess.Popen(
            [PY, "-m", "sim", "--gcs", f"udp:127.0.0.1:{bridge.links.links[0].local_port}",
             "--speedup", "10", "--lockstep", "--scenario", path, "--airborne",
             "--airborne-alt", "20", "--autopilot", autopilot,
             "--home=" + ",".join(map(repr, HOME))],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        served = attach_bus(bridge, bus)
        flight = asyncio.ensure_future(bridge.fly())
        base = [PY, "-m", "gcs.bus.monitor", "--fleet", fleet, "--zenoh-connect", ep]
        while (bridge.controller.log is None or bridge.controller.log.included.sum() < 5 * 20
               ) and not flight.done():
            await asyncio.sleep(0.05)

        async def monitor(*what: str) -> tuple[int, str]:
            p = await asyncio.create_subprocess_exec(*base, *what,
                                                     stdout=asyncio.subprocess.PIPE)
            o = (await p.communicate())[0].decode()
            return p.returncode, o

        async def send(*what: str) -> tuple[int, str]:
            return await monitor("--send", *what)

        _, mon_out = await monitor("--once")
        _, refuse_out = await send("set_velocity", "--heading", "90", "--speed", "10")
        ctl, fl = bridge.controller, bridge.fleet
        slots = [v.slot for v in fl.by_slot]
        hold = await send("hold")
        again = await send("hold")  # already holding: refused with the reason
        held_at = bridge.clock.now()
        while bridge.clock.now() < held_at + 8.0:  # 8 vehicle s of hold
            await asyncio.sleep(0.05)
        ticks_held = int(ctl.log.executed().sum())
        t0_held = bridge.t0
        while bridge.clock.now() < held_at + 12.0:
            await asyncio.sleep(0.05)
        speed_held = float(np.hypot(*fl.vel[slots].T).max())
        frozen = int(ctl.log.executed().sum()) == ticks_held
        turn = await send("set_velocity", "--heading", "45", "--speed", "10")
        resumed = await send("resume")
        while ctl.running and int(ctl.log.executed().sum()) < ticks_held + 30:
            await asyncio.sleep(0.05)
        ticks_after = int(ctl.log.executed().sum())
        speed_after = float(np.hypot(*fl.vel[slots].T).min())
        # the flock's heading now, deg from North (positions and velocities North, East)
        north, east = fl.vel[slots].mean(axis=0)
        heading_after = math.degrees(math.atan2(east, north))
        ex = np.flatnonzero(ctl.log.executed())
        vn, ve = np.nanmean(ctl.log.v_target[ex[-1]], axis=0)
        setpoint_heading_after = math.degrees(math.atan2(ve, vn))
        dcore_before = math.degrees(ctl.log.dcore[ex[ticks_held - 1]])  # the last held tick
        dcore_after = {round(math.degrees(d), 6) for d in ctl.log.dcore[ex[ticks_held:]]}
        guidance_after, v_e_after = ctl.guidance, tuple(ctl.flock.v_e)
        track_dcore = {p.dcore_deg for p in ctl.scenario.phases if p.mode == "track"}
        not_holding = await send("resume")
        land_code, land_out = await send("land_all")
        result = await asyncio.wait_for(flight, 120)
        served.cancel()
        return {"result": result, "plans": plans, "monitor": mon_out, "refuse": refuse_out,
                "land": land_out, "land_code": land_code, "bridge": bridge,
                "hold": hold, "hold_again": again, "speed_held": speed_held,
                "frozen": frozen, "turn": turn, "resumed": resumed,
                "ticks": (ticks_held, ticks_after), "speed_after": speed_after,
                "heading_after": heading_after,
                "setpoint_heading_after": setpoint_heading_after,
                "guidance_after": guidance_after, "v_e_after": v_e_after,
                "track_dcore": track_dcore, "dcore_before": dcore_before,
                "dcore_after": dcore_after,
                "not_holding": not_holding, "t0_moved": bridge.t0 - t0_held,
                "status": bus.status_payload(), "events": list(events)}
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        watch.undeclare()
        bus.close()
        bridge.close()


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_bridge_on_the_bus(tmp_path, autopilot):
    path = tmp_path / "short.toml"
    path.write_text(short_scenario(FLIGHT))
    out = asyncio.run(_fly(str(path), tmp_path, autopilot))
    result, log = out["result"], out["result"].log
    # the monitor saw the real fleet mid-flight
    guided = {"ardupilot": "GUIDED", "px4": "OFFBOARD"}[autopilot]
    assert "5 vehicles" in out["monitor"] and guided in out["monitor"], out["monitor"]
    # a live heading is applied by attach_bus from the next tick, and acknowledged
    assert "accepted" in out["refuse"] and "heading 90.0 deg" in out["refuse"]
    # hold pauses the flock phase: every vehicle stops, the mission clock stands still
    assert out["hold"][0] == 0 and "accepted" in out["hold"][1], out["hold"]
    assert out["hold_again"][0] == 1 and "already holding" in out["hold_again"][1]
    assert out["frozen"] and out["speed_held"] < 0.5, out["speed_held"]
    # a heading set while held applies on resume: the ticks before the hold planned the
    # first command's 90 deg, every tick after it plans 45 deg at V^e = 10 (cos, sin) 45 deg
    # = (7.071, 7.071) m/s, and 30 ticks (15 s) on, the setpoints and the flock's own
    # velocity point there (from 90 deg: a turn not made would be 45 deg off)
    assert out["turn"][0] == 0 and "accepted" in out["turn"][1], out["turn"]
    assert out["guidance_after"] == pytest.approx((math.pi / 4, 10.0))
    assert out["v_e_after"] == pytest.approx((7.0711, 7.0711), abs=1e-4)
    assert out["track_dcore"] == {45.0}
    assert out["dcore_before"] == pytest.approx(90.0) and out["dcore_after"] == {45.0}, out
    assert abs(out["setpoint_heading_after"] - 45.0) < 10.0, out["setpoint_heading_after"]
    assert abs(out["heading_after"] - 45.0) < 10.0, out["heading_after"]
    # resume continues from the held mission time: the clock origin moved by the hold
    assert out["resumed"][0] == 0 and "accepted" in out["resumed"][1], out["resumed"]
    assert out["ticks"][1] >= out["ticks"][0] + 30 and out["speed_after"] > 3.0
    assert out["t0_moved"] >= 12.0
    assert out["not_holding"][0] == 1 and "not holding" in out["not_holding"][1]
    assert any(h[1] >= 12.0 for h in log.holds), log.holds
    # land_all ends the flock phase early and lands every vehicle
    assert out["land_code"] == 0 and "accepted" in out["land"], out["land"]
    assert out["bridge"].mission.on_exit == "land"
    assert len(log.t) - 1 < FLIGHT / 0.5  # fewer ticks than the whole mission
    assert all(r.landed for r in result.reports.values()), result.reports
    # the shadow node planned the bridge's own ticks: same setpoints as sent
    checked = 0
    fl = FlockConfig()
    for plan in out["plans"]:
        k = plan["tick"]
        if k is None or k >= len(log.v_target) or not log.included[k].all():
            continue
        cols = [log.sysids.index(s) for s in plan["sysid"]]
        mine, _ = guard_setpoints(np.array(plan["v_target"]), None, fl.v_max)
        np.testing.assert_allclose(mine, log.v_target[k, cols], rtol=0, atol=1e-9)
        checked += 1
    assert checked >= 15, checked
    events = [json.loads(e) for e in out["events"]]
    kinds = {e["kind_of"] for e in events}
    assert {"flock", "command", "mode"} <= kinds, kinds
    assert any("command land_all" in e["text"] and "accepted" in e["text"] for e in events)
    assert "lost" not in kinds


async def _fly_remote(path: str) -> dict:
    sc = load_scenario(path)
    planner = make_planner("nn")
    run(replace(sc, t_max=8.0), planner, FlockConfig(ts=sc.ts), np.random.default_rng(0))
    bridge = Bridge(["udpin:127.0.0.1:0"], sc, planner,
                    MissionConfig(expect=5, airborne=True, on_exit="land", duration=25.0,
                                  expect_sysids=(1, 2, 3, 4, 5)),
                    ControlConfig(), speedup=10.0, origin=HOME[:2], flock=FlockConfig(),
                    lockstep=True)
    await bridge.open()
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    fleet = f"m{port}"
    bus = FleetBus(BusConfig(fleet=fleet, listen=(ep,)), clock=bridge.clock.now)
    sources: dict[int, list] = {}
    watch = bus.session.declare_subscriber(
        f"{bus.keys.root}/uav/*/setpoint",
        lambda x: sources.setdefault(int(str(x.key_expr).split("/")[3]), []).append(
            json.loads(x.payload.to_string())))
    events: list[dict] = []
    watch_ev = bus.session.declare_subscriber(
        bus.keys.events, lambda x: events.append(json.loads(x.payload.to_string())))
    plans: dict[tuple[int, int], list] = {}
    bus.on_plan = lambda m: [plans.__setitem__((m["tick"], s), v)
                             for s, v in zip(m["sysid"], m["v_target"], strict=True)]
    procs = {}
    try:
        for name, uavs in (("a", "1-3"), ("b", "4-5")):
            procs[name] = subprocess.Popen(
                [PY, "-m", "gcs.planner_entry", "node", "--fleet", fleet, "--uavs", uavs,
                 "--scenario", path, "--name", name, "--zenoh-connect", ep, "--quiet"])
        deadline = time.monotonic() + 60
        while bus.nodes() != ["a", "b"] and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        assert bus.nodes() == ["a", "b"]
        procs["sim"] = subprocess.Popen(
            [PY, "-m", "sim", "--gcs", f"udp:127.0.0.1:{bridge.links.links[0].local_port}",
             "--speedup", "10", "--lockstep", "--scenario", path, "--airborne",
             "--airborne-alt", "20", "--home=" + ",".join(map(repr, HOME))],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        served = attach_bus(bridge, bus, remote=True, max_age=1.0, wait=0.03)
        flight = asyncio.ensure_future(bridge.fly())
        while (bridge.controller.log is None or bridge.controller.log.included.sum() < 5 * 20
               ) and not flight.done():
            await asyncio.sleep(0.02)
        killed_t = bridge.clock.now() - bridge.t0
        procs["b"].kill()
        result = await asyncio.wait_for(flight, 60)
        served.cancel()
        return {"result": result, "bridge": bridge, "plans": plans, "sources": sources,
                "events": events, "killed_t": killed_t,
                "exact": list(bridge.controller.planner.exact_ticks)}
    finally:
        for p in procs.values():
            p.terminate()
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        watch.undeclare()
        watch_ev.undeclare()
        bus.close()
        bridge.close()


def test_bridge_plans_remotely_and_falls_back_when_a_node_dies(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(short_scenario(60.0))
    out = asyncio.run(_fly_remote(str(path)))
    log, killed = out["result"].log, out["killed_t"]
    assert log.meta["planner"] == "remote"
    assert len(log.t) - 1 == 50 and all(r.landed for r in out["result"].reports.values())
    # before the kill: setpoints from the nodes, identical to theirs on exact ticks
    assert len([k for k in out["exact"] if k * 0.5 < killed]) >= 12, out["exact"]
    fl = FlockConfig()
    for k in out["exact"]:
        for j, s in enumerate(log.sysids):
            mine, _ = guard_setpoints(np.array([out["plans"][(k, s)]]), None, fl.v_max)
            np.testing.assert_allclose(mine[0], log.v_target[k, j], rtol=0, atol=1e-9)
    # after: UAVs 4-5 handed to the local planner within the age (1 s) + one tick
    stale = [e for e in out["events"] if e["kind_of"] == "remote_stale"
             and e["t"] >= killed - 0.01]
    assert stale and "UAVs 4-5:" in stale[0]["text"], [e["text"] for e in out["events"]]
    print(f"node killed at mission t = {killed:.2f} s, UAVs 4-5 reported stale at "
          f"t = {stale[0]['t']:.2f} s")
    # the age, plus one tick to notice, plus one tick of slack for a loaded machine
    assert stale[0]["t"] - killed <= 1.0 + 0.5 + 0.5, (stale[0]["t"], killed)
    for s in (4, 5):
        late = [m["source"] for m in out["sources"][s] if m["t"] > stale[0]["t"] + 0.01]
        assert late and set(late) == {"fallback"}, late
    for s in (1, 2, 3):
        late = [m["source"] for m in out["sources"][s] if m["t"] > stale[0]["t"] + 0.01]
        assert late and set(late) <= {"remote", "late"}, late
    assert np.isfinite(log.v_target[-1]).all()
