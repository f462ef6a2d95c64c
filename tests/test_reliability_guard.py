"""The planner guard: NaN, infinite or absurd weights or v*, or a raising planner,
never reach a vehicle; the fixed-weight law (else hold) is sent instead, logged and
counted."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control.guard import GuardStats, faulty_rows, plan_guarded
from gcs.control.loop import ControlConfig
from gcs.flight.mission import Bridge, MissionConfig
from planner.config import FlockConfig
from planner.runner import plan_tick
from planner.scenario import load_scenario
from planner.weights import FixedWeights

HOME = (-35.363261, 149.165230, 584.0)
SHORT = """name = "short"
t_max = 8.0
ts = 0.5
obstacles = [[400.0, 40.0, 5.0]]
[start]
kind = "fixed"
positions = [[0.0, 0.0], [0.0, 10.0], [-10.0, 5.0]]
velocities = [[10.0, 0.0]]
[[phases]]
mode = "track"
dcore = { kind = "constant", deg = 0.0 }
"""


class Broken:
    """A planner whose weights are NaN, infinite, huge, or that raises, by call count;
    ``rows`` limits the damage to those UAVs' rows."""

    name = "broken"

    def __init__(self, kinds=("nan", "inf", "huge", "raise", "ok"), rows=None):
        self.kinds = kinds
        self.rows = rows
        self.calls = 0

    def weights(self, snapshot, cfg, rng):
        kind = self.kinds[self.calls % len(self.kinds)]
        self.calls += 1
        w = FixedWeights().weights(snapshot, cfg, rng)
        bad = {"nan": np.nan, "inf": np.inf, "huge": 1e300}.get(kind)
        if kind == "raise":
            raise FloatingPointError("injected planner failure")
        if bad is not None:
            rows = slice(None) if self.rows is None else self.rows
            w[rows] = bad
        return w


@pytest.fixture()
def state(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    sc = load_scenario(str(path))
    pos = np.array([[0.0, 0.0], [0.0, 10.0], [-10.0, 5.0]])
    vel = np.tile([10.0, 0.0], (3, 1))
    return sc, pos, vel


@pytest.mark.parametrize("kind", ["nan", "inf", "huge", "raise"])
def test_faults_become_the_fixed_law(state, kind):
    sc, pos, vel = state
    fl, rng = FlockConfig(), np.random.default_rng(0)
    stats = GuardStats()
    g = plan_guarded(sc, 0.0, pos, vel, -1, Broken((kind,)), fl, rng, stats=stats)
    want = plan_tick(sc, 0.0, pos, vel, -1, FixedWeights(), fl, np.random.default_rng(0))
    assert list(g.source) == ["fixed"] * 3 and stats.fixed == 3 and stats.hold == 0
    np.testing.assert_allclose(g.v_target, want.v_target)
    assert not faulty_rows(g.v_target).any()
    assert (stats.raised == 1) == (kind == "raise")


def test_only_the_faulty_row_is_replaced(state):
    sc, pos, vel = state
    fl = FlockConfig()
    g = plan_guarded(sc, 0.0, pos, vel, -1, Broken(("nan",), rows=[1]), fl,
                     np.random.default_rng(0))
    assert list(g.source) == ["planner", "fixed", "planner"]


def test_hold_when_even_the_fixed_law_fails(state, monkeypatch):
    sc, pos, vel = state
    import gcs.control.guard as guard

    def boom(*a, **k):
        raise RuntimeError("no law")
    monkeypatch.setattr(guard, "plan_tick", boom)
    stats = GuardStats()
    g = plan_guarded(sc, 0.0, pos, vel, -1, Broken(), FlockConfig(),
                     np.random.default_rng(0), stats=stats)
    assert list(g.source) == ["hold"] * 3 and stats.hold == 3
    np.testing.assert_allclose(g.v_target, vel)
    vel_bad = vel.copy()
    vel_bad[0] = np.nan
    g = plan_guarded(sc, 0.0, pos, vel_bad, -1, Broken(), FlockConfig(),
                     np.random.default_rng(0))
    assert np.isfinite(g.v_target).all() and (g.v_target[0] == 0).all()


async def _fly(path: str) -> tuple:
    sc = load_scenario(path)
    planner = Broken()
    from dataclasses import replace

    from planner.runner import run
    # compile the kernels first: a JIT pause of 0.5 s wall is 5 vehicle s at speedup 10
    run(replace(sc, t_max=4.0), FixedWeights(), FlockConfig(ts=sc.ts),
        np.random.default_rng(0))
    bridge = Bridge(["udpin:127.0.0.1:0"], sc, planner,
                    MissionConfig(expect=3, airborne=True, on_exit="hold",
                                  expect_sysids=(1, 2, 3)),
                    ControlConfig(), speedup=10.0, origin=HOME[:2], flock=FlockConfig(),
                    lockstep=True)
    await bridge.open()
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim", "--gcs",
         f"udp:127.0.0.1:{bridge.links.links[0].local_port}", "--speedup", "10", "--lockstep",
         "--scenario", path, "--airborne", "--home=" + ",".join(map(repr, HOME)), "--stats"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        result = await asyncio.wait_for(bridge.fly(), 60)
    finally:
        bridge.close()
        sim.terminate()
    out, _ = sim.communicate(timeout=10)
    stats = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    return result, bridge, stats, planner


def test_a_broken_planner_never_reaches_a_vehicle(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    result, bridge, sim_stats, planner = asyncio.run(_fly(str(path)))
    log, gs = result.log, bridge.controller.guard_stats
    assert planner.calls >= 10
    sent = log.v_target[np.isfinite(log.v_target).all(axis=2)]
    assert len(sent) >= 3 * 14
    assert np.isfinite(log.v_target).all()
    assert (np.hypot(sent[:, 0], sent[:, 1]) <= 15.0).all()
    assert gs.fixed >= 3 * 10 and gs.raised >= 2
    texts = [e.text for e in result.events if e.kind == "planner-guard"]
    assert len(texts) == 3 and all("fixed-weight law" in t for t in texts)
    assert sim_stats["setpoints_nonfinite"] == 0 and sim_stats["setpoints"] > 100
    print("planner guard:", {"fixed": gs.fixed, "hold": gs.hold, "raised": gs.raised,
                             "ticks": int(log.executed().sum())})


# ---------------------------------------------------------------------- silent vehicles
def test_keep_clear_turns_a_setpoint_away_from_a_held_vehicle():
    from gcs.control.guard import keep_clear
    pos = np.array([[0.0, 0.0], [0.0, 10.0]])
    v = np.array([[10.0, 0.0], [10.0, 0.0]])
    held = np.array([[12.0, 0.5]])          # 12 m ahead of vehicle 0, nearly on its path
    out, changed = keep_clear(v, pos, held, radius=5.0)
    assert list(changed) == [True, False]
    np.testing.assert_allclose(np.hypot(*out[0]), 10.0)          # speed kept
    r = held[0] - pos[0]
    ang = np.arccos(out[0] @ r / (10.0 * np.hypot(*r)))
    assert ang >= np.arcsin(5.0 / np.hypot(*r)) - 1e-9            # passes >= 5 m away
    assert out[0, 1] < 0                     # away from the neighbour (East of it)
    np.testing.assert_allclose(out[1], v[1])
    same, none = keep_clear(v, pos, np.zeros((0, 2)))
    assert not none.any() and (same == v).all()
    inside, _ = keep_clear(v[:1], pos[:1], np.array([[1.0, 0.0]]))
    assert inside[0, 0] < 0                  # inside the radius: straight away


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 60), st.integers(0, 12),
       st.floats(2.0, 80.0))
def test_keep_clear_over_near_pairs_is_the_every_pair_loop(seed, n, k, spread):
    """The k-d tree's candidates give exactly the N x K loop's setpoints (its oracle),
    with points on the horizon, inside the radius and on top of a vehicle."""
    from gcs.control.guard import keep_clear, keep_clear_dense
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-spread, spread, (n, 2))
    v = rng.normal(0.0, 6.0, (n, 2))
    v[rng.random(n) < 0.1] = 0.0
    others = rng.uniform(-spread, spread, (k, 2))
    if k and n:
        others[0] = pos[0] + [20.0, 0.0]           # exactly on the horizon
        if k > 1:
            others[1] = pos[-1]                     # on top of a vehicle
    out, changed = keep_clear(v, pos, others)
    want, want_changed = keep_clear_dense(v, pos, others)
    np.testing.assert_array_equal(out, want)
    np.testing.assert_array_equal(changed, want_changed)


def test_predicted_hold_of_a_silent_vehicle():
    from gcs.control.guard import predicted_holds

    class V:
        has_position, slot, autopilot = True, 0, "ardupilot"

    class F:
        pos = np.array([[0.0, 0.0]])
        vel = np.array([[10.0, 0.0]])
        t_pos = np.array([100.0])
    np.testing.assert_allclose(predicted_holds(F, [V()], 101.0), [[10.0, 0.0]])
    # 3 s at 10 m/s, then braking at 5 m/s^2 for 2 s (10 m): holds 40 m on
    np.testing.assert_allclose(predicted_holds(F, [V()], 120.0), [[40.0, 0.0]])


def test_a_large_collision_push_is_not_a_fault(state):
    """Two UAVs 0.1 m apart: u_c makes v* huge but finite with sane weights; the row keeps
    its direction (scaled later by guard_setpoints), it is not replaced."""
    sc, pos, vel = state
    pos = pos.copy()
    pos[1] = pos[0] + [0.0, 0.1]
    g = plan_guarded(sc, 0.0, pos, vel, -1, FixedWeights(), FlockConfig(),
                     np.random.default_rng(0))
    assert list(g.source) == ["planner"] * 3
    assert np.hypot(*g.v_target[1]) > 100.0 and g.v_target[1, 1] > 0  # pushed East
