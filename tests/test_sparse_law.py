"""planner.sparse (issue 17): the tick's law over neighbour pairs against the dense
planner.runner.plan_tick (its oracle), and the k-d tree neighbourhoods against a full
sort."""

from __future__ import annotations

import numpy as np
import pytest

from planner.config import FlockConfig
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
def test_the_sparse_tick_is_the_dense_tick(n, kind, which):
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


def test_a_non_finite_snapshot_is_the_dense_tick():
    sc, pos, vel = _state(49, 0, "jitter")
    vel[3] = np.nan
    fl = FlockConfig().replace(ts=sc.ts)
    with np.errstate(invalid="ignore"):
        want = plan_tick(sc, 10.0, pos, vel, -1, FixedWeights(), fl, np.random.default_rng(0))
        got = plan_tick_sparse(sc, 10.0, pos, vel, -1, FixedWeights(), fl,
                               np.random.default_rng(0))
    np.testing.assert_array_equal(np.isnan(got.v_target), np.isnan(want.v_target))


def test_neighbour_pairs_are_every_pair_within_the_radius():
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 100, (300, 2))
    pairs = neighbour_pairs(p, 20.0)
    d = np.hypot(*(p[:, None] - p[None]).transpose(2, 0, 1))
    i, j = np.nonzero(np.triu(d <= 20.0, 1))
    have = {tuple(x) for x in pairs.tolist()}
    assert {(a, b) for a, b in zip(i.tolist(), j.tolist(), strict=True)} <= have
    assert all(a < b for a, b in have)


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
