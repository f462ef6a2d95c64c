"""Whole scenarios flown offline: the safety the paper claims, and the runner's record."""

import numpy as np
import pytest

from planner.config import FlockConfig, MopsoConfig
from planner.metrics import load_run, min_obstacle_clearance, min_pair_distance, save_run, summarise
from planner.runner import run
from planner.scenario import load_scenario
from planner.weights import FixedWeights, MopsoWeights

CFG = FlockConfig()


@pytest.fixture(scope="module")
def paper5_mopso():
    return run(load_scenario("paper-5"), MopsoWeights(), CFG, np.random.default_rng(0))


def test_paper5_mopso_is_safe(paper5_mopso):
    r = paper5_mopso
    assert min_pair_distance(r.positions) > CFG.d_ii
    assert min_obstacle_clearance(r.positions, r.obstacles) > 0
    assert np.all((r.speed >= CFG.v_min) & (r.speed <= CFG.v_max))
    assert np.isfinite(r.v_target).all() and np.isfinite(r.weights).all()


def test_paper5_mopso_converges_and_avoids(paper5_mopso):
    m = summarise(paper5_mopso, CFG)
    assert m.ctoha < 100 and m.ctoya < 100  # converges before the end
    assert (paper5_mopso.obstacle[:100] >= 0).any()  # obstacles were avoided in 0-50 s
    assert np.all(paper5_mopso.obstacle[101:] == -1)  # and none after 50 s (tracking)


def test_same_seed_same_flight():
    scen = load_scenario("paper-5")
    short = MopsoWeights(MopsoConfig(particles=6, generations=6))
    from dataclasses import replace

    scen = replace(scen, t_max=5.0)
    a = run(scen, short, CFG, np.random.default_rng(1))
    b = run(scen, short, CFG, np.random.default_rng(1))
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.weights, b.weights)


def test_run_record_shapes_and_round_trip(tmp_path):
    scen = load_scenario("paper-5")
    r = run(scen, FixedWeights(), CFG, np.random.default_rng(0))
    k, n = scen.steps, scen.n
    assert r.positions.shape == (k + 1, n, 2) and r.v_target.shape == (k, n, 2)
    assert r.weights.shape == (k, n, n) and r.obj1.shape == (k, n) and r.delta.shape == (k + 1, n)
    assert np.allclose(r.t[-1], scen.t_max)
    save_run(tmp_path / "r.npz", r, summarise(r, CFG))
    back = load_run(tmp_path / "r.npz")
    assert np.array_equal(back["positions"], r.positions)
    assert back["meta"]["planner"] == "fixed" and "metrics" in back["meta"]
    assert summarise(back, CFG).ctoha == summarise(r, CFG).ctoha


@pytest.mark.parametrize("model", ["flock-k5.pt", "paper-k5.pt", "perm-k5.pt"])
@pytest.mark.parametrize("scenario", ["paper-5", "paper-49"])
def test_network_flights_are_safe(scenario, model):
    """The shipped networks' promise: every pair stays farther than D_II and no
    obstacle is entered, in both scenarios (the separation term on, docs/model.md)."""
    from planner.planners import default_model_path, load_weights_planner

    sc = load_scenario(scenario)
    net = load_weights_planner(str(default_model_path(model)))
    r = run(sc, net, CFG.replace(ts=sc.ts), np.random.default_rng(0))
    assert min_pair_distance(r.positions) > CFG.d_ii + 0.5
    assert min_obstacle_clearance(r.positions, r.obstacles) > 0
    assert (r.obstacle >= 0).any()  # the flight did go through the obstacle field


def test_literal_law_collides_on_paper49():
    """Why the separation term exists: MODEL.md's law as printed (c_s = 0) brings pairs of
    the paper's network's paper-49 flight closer than D_II in the eq-23 crossing."""
    from planner.nn import LITERAL_MODEL
    from planner.planners import load_weights_planner

    sc = load_scenario("paper-49")
    r = run(sc, load_weights_planner(str(LITERAL_MODEL)), CFG.replace(ts=sc.ts, c_s=0.0),
            np.random.default_rng(0))
    assert min_pair_distance(r.positions) < CFG.d_ii
