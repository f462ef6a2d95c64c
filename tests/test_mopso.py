"""MOPSO: batched vs the per-UAV oracle, bounds, Pareto repositories, determinism."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from planner.config import FlockConfig, MopsoConfig
from planner.dynamics import speed_yaw_of
from planner.heading import desired_velocity, desired_yaw
from planner.mopso import optimise, weight_bounds
from planner.objectives import Snapshot, candidate_objectives, tracking_flags
from planner.pareto import dominates
from planner.reference import optimise_reference
from planner.weights import MopsoWeights

CFG = FlockConfig()


def random_snapshot(n, seed, dcore=0.4, avoiding=False):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 25, (n, 2))
    vel = np.array([10.0, 0.0]) + rng.normal(0, 1.5, (n, 2))
    s, y = speed_yaw_of(vel)
    d = desired_yaw(pos, dcore, 80.0)
    efv = desired_velocity(d, CFG)
    return Snapshot(pos, vel, s, y, d, efv, tracking_flags(efv, avoiding, CFG))


def test_batched_equals_per_uav_oracle():
    snap = random_snapshot(4, 1)
    mcfg = MopsoConfig(particles=6, generations=10)
    got = optimise(4, candidate_objectives(snap, CFG), mcfg, np.random.default_rng(11)).weights
    want = optimise_reference(snap, CFG, mcfg, np.random.default_rng(11))
    assert np.array_equal(got, want)


def test_same_seed_same_result_other_seed_differs():
    snap = random_snapshot(5, 2)
    p = MopsoWeights(MopsoConfig(particles=8, generations=12))
    a = p.weights(snap, CFG, np.random.default_rng(3))
    b = p.weights(snap, CFG, np.random.default_rng(3))
    c = p.weights(snap, CFG, np.random.default_rng(4))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@given(st.integers(1, 6), st.integers(0, 10_000), st.booleans())
def test_positions_in_bounds_and_repositories_are_fronts(n, seed, avoiding):
    snap = random_snapshot(n, seed, avoiding=avoiding)
    mcfg = MopsoConfig(particles=7, generations=9)
    res = optimise(n, candidate_objectives(snap, CFG), mcfg, np.random.default_rng(seed))
    lo, hi = weight_bounds(n, mcfg)
    assert np.all(res.weights >= lo) and np.all(res.weights <= hi)
    for i in range(n):
        members = res.repository[i][res.repository_mask[i]]
        objs = res.repository_objectives[i][res.repository_mask[i]]
        assert len(members) >= 1
        assert np.all(members >= lo[i]) and np.all(members <= hi[i])
        for o in objs:
            assert not any(dominates(p, o) for p in objs)
        # the answer is the member with the smallest obj2
        assert np.isclose(res.objectives[i, 1], objs[:, 1].min())


def test_mopso_improves_on_random_weights():
    snap = random_snapshot(5, 7)
    evaluate = candidate_objectives(snap, CFG)
    res = optimise(5, evaluate, MopsoConfig(), np.random.default_rng(0))
    lo, hi = weight_bounds(5, MopsoConfig())
    rnd = lo[:, None] + (hi - lo)[:, None] * np.random.default_rng(1).random((5, 200, 5))
    # the chosen member's obj2 beats 90% of random weight vectors, for every UAV
    assert np.all(res.objectives[:, 1] <= np.quantile(evaluate(rnd)[..., 1], 0.1, axis=1))


@given(st.integers(1, 9), st.integers(0, 10_000), st.booleans())
def test_compiled_generation_equals_numpy_batched(n, seed, avoiding):
    from planner.mopso import optimise_flock

    snap = random_snapshot(n, seed, avoiding=avoiding)
    mcfg = MopsoConfig(particles=5, generations=7)
    a = optimise(n, candidate_objectives(snap, CFG), mcfg, np.random.default_rng(seed))
    b = optimise_flock(snap, CFG, mcfg, np.random.default_rng(seed))
    assert np.array_equal(a.weights, b.weights)
    assert np.array_equal(a.repository_mask.sum(1), b.repository_mask.sum(1))
