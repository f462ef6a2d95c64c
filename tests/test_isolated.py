"""planner.isolated: MOPSO's one-dimensional problem for a UAV with no neighbour within D_c,
hand-worked values, the rule against brute force, and the network planner using it."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.config import FlockConfig
from planner.dynamics import speed_yaw_of
from planner.isolated import GRID, isolated_rows, isolated_self_weights
from planner.model_file import load_model
from planner.nn import DEFAULT_MODEL, LITERAL_MODEL, NNWeights, predict_weights
from planner.objectives import Snapshot, tracking_flags

CFG = FlockConfig()
BOUNDS = (1.0, 1.1)


def _snapshot(positions, velocities, efv, avoiding=False) -> Snapshot:
    p, v, e = (np.asarray(a, dtype=float) for a in (positions, velocities, efv))
    speed, yaw = speed_yaw_of(v)
    delta = np.arctan2(e[:, 1], e[:, 0])
    return Snapshot(p, v, speed, yaw, delta, e, tracking_flags(e, avoiding, CFG))


def test_isolated_rows_follow_the_law_rule_d_le_dc():
    # 0 and 1 exactly D_c apart are neighbours (d_ij <= D_c); 2 is alone; 3 and 4 just apart
    p = [[0.0, 0.0], [20.0, 0.0], [100.0, 0.0], [0.0, 300.0], [20.000001, 300.0]]
    assert isolated_rows(p, CFG).tolist() == [2, 3, 4]
    assert isolated_rows([[5.0, 5.0]], CFG).tolist() == [0]  # a lone UAV
    assert isolated_rows([[1.0, 1.0], [1.0, 1.0]], CFG).tolist() == []  # coincident
    assert isolated_rows([[np.nan, 0.0], [50.0, 0.0]], CFG).tolist() == [1]


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 30), seed=st.integers(0, 10_000), spread=st.floats(5.0, 400.0))
def test_isolated_rows_equal_brute_force(n, seed, spread):
    p = np.random.default_rng(seed).uniform(-spread, spread, (n, 2))
    d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert isolated_rows(p, CFG).tolist() == np.flatnonzero(~(d <= CFG.d_c).any(1)).tolist()


def test_straight_tracking_at_efv_gives_exactly_one():
    # efv = V^e, no obstacle: obj1 = |efv - V'|, zero at V' = efv, i.e. v* = efv, W_ii = 1
    s = _snapshot([[0.0, 0.0], [200.0, 0.0]], [[10.0, 0.0], [10.0, 0.0]],
                  [[10.0, 0.0], [10.0, 0.0]])
    assert not s.tracking.any()
    assert isolated_self_weights(s, np.array([0, 1]), CFG, BOUNDS).tolist() == [1.0, 1.0]


def test_straight_tracking_slow_uav_hand_worked():
    # along the track the unit-gain loop gives V' = V + (10 w - V)(1 - e^-ts); V = 9.8:
    # V' = 10 at w = (10 - 9.8 e^-0.5) / (10 (1 - e^-0.5)) = 1.030830, nearest grid point 1.031
    s = _snapshot([[0.0, 0.0]], [[9.8, 0.0]], [[10.0, 0.0]])
    exact = (10 - 9.8 * math.exp(-0.5)) / (10 * (1 - math.exp(-0.5)))
    assert abs(exact - 1.030830) < 1e-6
    [w] = isolated_self_weights(s, np.array([0]), CFG, BOUNDS)
    assert w == np.linspace(1.0, 1.1, GRID)[62] and abs(w - exact) < 0.5 * 0.1 / (GRID - 1)
    # a fast UAV wants w < 1: the lower bound
    fast = _snapshot([[0.0, 0.0]], [[10.5, 0.0]], [[10.0, 0.0]])
    assert isolated_self_weights(fast, np.array([0]), CFG, BOUNDS).tolist() == [1.0]


def test_turning_or_avoiding_rewards_speed_the_upper_bound():
    efv = 10 * np.array([[math.cos(0.3), math.sin(0.3)]])
    turning = _snapshot([[0.0, 0.0]], [[10.0, 0.0]], efv)
    assert turning.tracking.all()
    assert isolated_self_weights(turning, np.array([0]), CFG, BOUNDS).tolist() == [1.1]
    avoiding = _snapshot([[0.0, 0.0]], [[10.0, 0.0]], [[10.0, 0.0]], avoiding=True)
    assert isolated_self_weights(avoiding, np.array([0]), CFG, BOUNDS).tolist() == [1.1]


def test_a_uav_that_would_come_within_dc_is_scored_by_obj2():
    # UAV 0 turning (obj1 wants speed) 20.5 m behind UAV 1, which flies 5 m/s: every w
    # brings 0 within D_c of P'_1 and obj2 = |D_d - d'| + velocity gap grows with w, so
    # MOPSO's smallest-obj2 rule picks the slowest candidate instead of the upper bound
    efv = 10 * np.array([[math.cos(0.05), math.sin(0.05)], [1.0, 0.0]])
    s = _snapshot([[0.0, 0.0], [20.5, 0.0]], [[10.0, 0.0], [5.0, 0.0]], efv)
    [w] = isolated_self_weights(s, np.array([0]), CFG, BOUNDS)
    assert w == 1.0


def test_the_default_network_solves_an_isolated_uav_and_counts_it():
    # four UAVs together, one 60 m ahead (a straggler of a large flock), straight tracking
    p = np.array([[0.0, 0.0], [8.0, 0.0], [0.0, 8.0], [8.0, 8.0], [68.0, 4.0]])
    v = np.tile([10.0, 0.0], (5, 1))
    s = _snapshot(p, v, v)
    planner = NNWeights(load_model(DEFAULT_MODEL))
    w = planner.weights(s, CFG, np.random.default_rng(0))
    net = predict_weights(planner.model, p, v, v)
    assert w[4, 4] == 1.0 and planner.clips.exact == 1
    assert np.array_equal(np.delete(w, 4, 0), np.delete(net, 4, 0))  # the others: network
    network_only = NNWeights(load_model(DEFAULT_MODEL), isolated="network")
    assert np.array_equal(network_only.weights(s, CFG, None), net)
    # the paper's network (flock layout) stays as printed
    paper = NNWeights(load_model(LITERAL_MODEL))
    assert np.array_equal(paper.weights(s, CFG, None), predict_weights(paper.model, p, v, v))
    assert paper.clips.exact == 0


@settings(max_examples=40, deadline=None)
@given(n=st.integers(90, 140), seed=st.integers(0, 10_000), spread=st.floats(50.0, 600.0))
def test_isolated_rows_all_pairs_and_tree_agree_across_the_switch(n, seed, spread):
    p = np.random.default_rng(seed).uniform(-spread, spread, (n, 2))
    d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert isolated_rows(p, CFG).tolist() == np.flatnonzero(~(d <= CFG.d_c).any(1)).tolist()
