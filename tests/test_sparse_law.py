"""planner.sparse: the tick's law over neighbour pairs against the dense
planner.runner.plan_tick (its oracle), and the k-d tree neighbourhoods against a full
sort."""

from __future__ import annotations

import numpy as np
import pytest

from planner import sparse
from planner.config import FlockConfig
from planner.kernels import HAVE_NUMBA
from planner.nn import NNWeights
from planner.runner import plan_tick
from planner.scenario import load_scenario
from planner.sparse import nearest_k, neighbour_pairs, plan_tick_sparse
from planner.weights import FixedWeights


def _state(n: int, seed: int, kind: str):
    sc = load_scenario(f"paper-{n}")
    rng = np.random.default_rng(seed)
    pos, vel = sc.initial_state(rng)
    if kind == "jitter":
        pos = pos + rng.normal(0, 3.0, pos.shape)
        vel = vel + np.array([10.0, 0.0]) + rng.normal(0, 2.0, vel.shape)
    elif kind == "tight":  # pairs inside d_s and D_II, and two on one point
        pos = pos * 0.25 + rng.normal(0, 0.3, pos.shape)
        pos[1] = pos[0]
        vel = vel + rng.normal(0, 20.0, vel.shape)  # some beyond V_max
    return sc, pos, vel


@pytest.mark.parametrize("n", [2, 5, 49, 250])
@pytest.mark.parametrize("kind", ["grid", "jitter", "tight"])
@pytest.mark.parametrize("which", ["fixed", "nn"])
def test_the_sparse_tick_is_the_dense_tick(n, kind, which, monkeypatch):
    # without numba plan_tick_sparse is plan_tick, and this compared it with itself
    assert HAVE_NUMBA, "numba is missing (a declared dependency): the oracle test is void"
    monkeypatch.setattr(sparse, "plan_tick", _no_dense_fallback)
    planner = FixedWeights(1.05, 0.7) if which == "fixed" else NNWeights.load()
    for seed, t in ((0, 10.0), (1, 60.0)):  # tracking, then the obstacle phase
        sc, pos, vel = _state(n, seed, kind)
        fl = FlockConfig().replace(ts=sc.ts)
        want = plan_tick(sc, t, pos, vel, -1, planner, fl, np.random.default_rng(0))
        got = plan_tick_sparse(sc, t, pos, vel, -1, planner, fl, np.random.default_rng(0))
        scale = max(1.0, float(np.abs(want.v_target).max()))
        np.testing.assert_allclose(got.v_target, want.v_target, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(got.obj1, want.obj1, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(got.obj2, want.obj2, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(got.weights, want.weights)
        assert got.obstacle == want.obstacle and got.dcore == want.dcore
    assert len(sparse._law_pairs.signatures) > 0  # the compiled kernel summed the pairs


def _no_dense_fallback(*args, **kwargs):
    raise AssertionError("plan_tick_sparse took the dense fallback")


def test_a_non_finite_snapshot_is_the_dense_tick(monkeypatch):
    """Documented: a snapshot with a non-finite value is planned by the dense tick
    (planner.runner.plan_tick) itself, whose NaN reaches only the UAV and its neighbours
    within D_c; every other UAV's target is what it would be had the bad UAV been fine."""
    sc, pos, vel = _state(49, 0, "jitter")
    fl = FlockConfig().replace(ts=sc.ts)
    rng = np.random.default_rng
    fine = plan_tick(sc, 10.0, pos, vel, -1, FixedWeights(), fl, rng(0))  # before the fault
    vel[3] = np.nan
    calls = []

    def dense(*args, **kwargs):
        calls.append(args)
        return plan_tick(*args, **kwargs)

    monkeypatch.setattr(sparse, "plan_tick", dense)
    with np.errstate(invalid="ignore"):
        got = plan_tick_sparse(sc, 10.0, pos, vel, -1, FixedWeights(), fl, rng(0))
    assert len(calls) == 1  # handed to the dense tick, once, with the snapshot as it was
    np.testing.assert_array_equal(calls[0][3], vel)  # (NaN where NaN)
    near = np.hypot(*(pos - pos[3]).T) <= fl.d_c  # UAV 3 and its neighbours, by hand
    assert near[3] and 1 < near.sum() < len(pos)
    assert np.isnan(got.v_target[near]).any(axis=1).all()
    np.testing.assert_array_equal(got.v_target[~near], fine.v_target[~near])


def test_neighbour_pairs_hand_worked():
    # distances: 0-1 20 (on the radius: in), 0-2 20.5 (out), 0-3 sqrt(200) = 14.1,
    # 1-2 sqrt(400 + 420.25) = 28.6 (out), 1-3 sqrt(200), 2-3 sqrt(100 + 110.25) = 14.5
    p = np.array([[0.0, 0.0], [20.0, 0.0], [0.0, 20.5], [10.0, 10.0]])
    assert neighbour_pairs(p, 20.0).tolist() == [[0, 1], [0, 3], [1, 3], [2, 3]]
    assert neighbour_pairs(p, 14.0).tolist() == []
    assert neighbour_pairs(p[:1], 20.0).shape == (0, 2)


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_neighbour_pairs_are_every_pair_within_the_radius(seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 100, (300, 2))
    p[:4] = p[0]  # UAVs on one point: pairs at distance 0
    radius = 20.0
    pairs = neighbour_pairs(p, radius)
    # brute force over all N^2 pairs
    d = np.hypot(*(p[:, None] - p[None]).transpose(2, 0, 1))
    i, j = np.nonzero(np.triu(d <= radius, 1))
    want = list(zip(i.tolist(), j.tolist(), strict=True))  # row-major: sorted by (i, j)
    assert pairs.tolist() == [list(x) for x in want]  # the whole set, in order, once each
    # and the promise kept: no pair beyond the cutoff (radius and a hair for rounding)
    got_d = d[pairs[:, 0], pairs[:, 1]]
    assert np.all(got_d <= radius * (1 + 1e-9) + 1e-9)
    assert np.all(pairs[:, 0] < pairs[:, 1])


def _full_sort(p: np.ndarray, k: int) -> np.ndarray:
    """The rule written out: self first, then by squared distance, ties by index."""
    dx = p[:, 0, None] - p[None, :, 0]
    dy = p[:, 1, None] - p[None, :, 1]
    d2 = dx * dx + dy * dy
    d2[np.arange(len(p)), np.arange(len(p))] = -1.0
    return np.argsort(d2, axis=1, kind="stable")[:, :k]


@pytest.mark.parametrize("n", [5, 6, 49, 129, 400])
def test_nearest_k_is_the_full_sort(n):
    rng = np.random.default_rng(n)
    for trial in range(12):
        p = rng.normal(0, 30, (n, 2))
        if trial % 3 == 0:  # a grid: exact ties everywhere
            p = np.round(p / 10) * 10
        if trial % 4 == 0:  # several UAVs on one point
            p[: min(n, 8)] = p[0]
        for k in sorted({1, min(n, 5), n}):
            np.testing.assert_array_equal(nearest_k(p, k), _full_sort(p, k))
