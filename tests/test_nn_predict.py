"""Run-time weight prediction (planner.nn): bounds, neighbourhoods, translation, oracle."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.config import FlockConfig, MopsoConfig
from planner.model_file import save_model
from planner.network import MinMax, ModelError, WeightModel
from planner.nn import (
    INPUT_CLIP,
    NNWeights,
    encode_inputs,
    neighbourhood_indices,
    pad_virtual,
    predict_weights,
    prepare_inputs,
)

BOX_LO = np.array([0.0, 60.0])
BOX_HI = np.array([530.0, 200.0])


def _model(k: int = 5, seed: int = 0) -> WeightModel:
    """Random weights; target range wider than the bounds so clipping is exercised."""
    lo = np.tile([*BOX_LO, 5.0, -12.0, -10.0, -10.0], k)
    hi = np.tile([*BOX_HI, 15.0, 12.0, 10.0, 10.0], k)
    return WeightModel.initialise(MinMax(lo, hi), MinMax(np.full(k * k, -0.5),
                                                         np.full(k * k, 1.6)), seed)


MODEL5 = _model(5)
MODEL3 = _model(3, seed=1)


def _flock(n: int, rng: np.random.Generator, spread: float = 40.0,
           centre: tuple[float, float] = (200.0, 130.0)):
    p = np.asarray(centre) + rng.uniform(-spread, spread, (n, 2))
    v = rng.uniform(-10.0, 10.0, (n, 2))
    e = rng.uniform(-10.0, 10.0, (n, 2))
    return p, v, e


def _check_bounds(w: np.ndarray, n: int, k: int) -> None:
    assert w.shape == (n, n) and w.dtype == np.float64
    assert np.all(np.isfinite(w))
    d = np.diag(w)
    assert np.all((d >= 1.0) & (d <= 1.1))
    off = w[~np.eye(n, dtype=bool)]
    assert np.all((off >= 0.0) & (off <= 1.0))
    if n > k:
        assert np.all(np.count_nonzero(w, axis=1) <= k)


# --------------------------------------------------------------------------- oracle


def _oracle(model: WeightModel, p: np.ndarray, v: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Per-UAV loop, written independently of planner.nn, torch forward (N > k)."""
    k, n = model.k, p.shape[0]
    lo = model.x_norm.xmin.reshape(k, 6)[:, :2]
    hi = model.x_norm.xmax.reshape(k, 6)[:, :2]
    clip_a = model.x_norm.reverse(np.full(6 * k, -INPUT_CLIP))
    clip_b = model.x_norm.reverse(np.full(6 * k, INPUT_CLIP))
    w = np.zeros((n, n))
    for i in range(n):
        others = sorted((j for j in range(n) if j != i),
                        key=lambda j: (float(np.sum((p[j] - p[i]) ** 2)), j))
        slots = [i, *others[: k - 1]]
        pos = p[slots].copy()
        for axis in range(2):
            t_lo = max(lo[s, axis] - pos[s, axis] for s in range(k))
            t_hi = min(hi[s, axis] - pos[s, axis] for s in range(k))
            if not (t_lo <= 0.0 <= t_hi):
                pos[:, axis] += 0.5 * t_lo + 0.5 * t_hi
        x = np.concatenate([np.concatenate([pos[s], v[j], e[j]]) for s, j in enumerate(slots)])
        x = np.clip(x, np.minimum(clip_a, clip_b), np.maximum(clip_a, clip_b))
        out = model.forward_torch(x[None])[0].reshape(k, k)[0]
        w[i, slots] = np.clip(out, 0.0, 1.0)
        w[i, i] = np.clip(out[0], 1.0, 1.1)
    return w


@pytest.mark.parametrize("n", [6, 11, 49])
def test_batched_equals_per_uav_oracle(n: int) -> None:
    rng = np.random.default_rng(n)
    p, v, e = _flock(n, rng)
    p[: n // 3] += 900.0  # some neighbourhoods outside the box, some straddling
    assert np.allclose(predict_weights(MODEL5, p, v, e), _oracle(MODEL5, p, v, e),
                       rtol=0, atol=1e-12)


def test_fixed_order_for_n_equal_k() -> None:
    rng = np.random.default_rng(0)
    p, v, e = _flock(5, rng)
    w = predict_weights(MODEL5, p, v, e)
    out = MODEL5.forward_torch(encode_inputs(p, v, e)[None])[0].reshape(5, 5)
    expect = np.clip(out, 0.0, 1.0)
    np.fill_diagonal(expect, np.clip(np.diag(out), 1.0, 1.1))
    assert np.allclose(w, expect, atol=1e-12)
    # the paper's fixed order is order dependent; the neighbourhood mode is the N > k rule
    wn = predict_weights(MODEL5, p, v, e, mode="neighbourhood")
    _check_bounds(wn, 5, 5)
    with pytest.raises(ValueError):
        predict_weights(MODEL5, *_flock(6, rng), mode="fixed")


# --------------------------------------------------------------------------- neighbourhoods


def test_neighbourhoods_hand_checked() -> None:
    p = np.array([[0.0, 100.0], [1.0, 100.0], [3.0, 100.0], [7.0, 100.0]])
    assert neighbourhood_indices(p, 3).tolist() == [[0, 1, 2], [1, 0, 2], [2, 1, 0], [3, 2, 1]]
    assert neighbourhood_indices(p, 2).tolist() == [[0, 1], [1, 0], [2, 1], [3, 2]]
    assert neighbourhood_indices(p, 1).tolist() == [[0], [1], [2], [3]]
    # ties by index: UAV 0 has 1 and 2 at distance 1, UAV 3 has 1 and 2 at sqrt 5;
    # UAV 1 (2 at distance 2 beats 3 at sqrt 5), UAV 2 likewise
    q = np.array([[10.0, 100.0], [9.0, 100.0], [11.0, 100.0], [10.0, 102.0]])
    assert neighbourhood_indices(q, 3).tolist() == [[0, 1, 2], [1, 0, 2], [2, 0, 1], [3, 0, 1]]
    # identical positions: self still first, then by index
    z = np.zeros((4, 2))
    assert neighbourhood_indices(z, 3).tolist() == [[0, 1, 2], [1, 0, 2], [2, 0, 1], [3, 0, 1]]


def test_neighbourhood_weights_hand_checked() -> None:
    """k = 3, four UAVs on a line: inputs and scatter pattern by hand."""
    p = np.array([[0.0, 100.0], [1.0, 100.0], [3.0, 100.0], [7.0, 100.0]]) + [100.0, 0.0]
    v = np.array([[10.0, 0.0], [9.0, 1.0], [11.0, -1.0], [10.0, 0.5]])
    e = np.array([[10.0, 0.0], [10.0, 0.1], [10.0, 0.2], [10.0, 0.3]])
    x, index, n = prepare_inputs(MODEL3, p, v, e)
    assert n == 4 and index.tolist() == [[0, 1, 2], [1, 0, 2], [2, 1, 0], [3, 2, 1]]
    # UAV 2's input: slots (2, 1, 0), each (P, V, efv); positions in the box: not moved
    assert np.array_equal(x[2], np.concatenate([p[2], v[2], e[2], p[1], v[1], e[1],
                                                p[0], v[0], e[0]]))
    w = predict_weights(MODEL3, p, v, e)
    out = MODEL3.forward(x).reshape(4, 3, 3)[:, 0, :]
    assert w[3, 0] == 0.0 and w[0, 3] == 0.0 and w[1, 3] == 0.0 and w[2, 3] == 0.0
    assert w[3, 2] == np.clip(out[3, 1], 0, 1) and w[3, 1] == np.clip(out[3, 2], 0, 1)
    assert w[2, 1] == np.clip(out[2, 1], 0, 1) and w[2, 0] == np.clip(out[2, 2], 0, 1)
    assert np.array_equal(np.diag(w), np.clip(out[:, 0], 1.0, 1.1))


def test_permutation_equivariance_for_n_above_k() -> None:
    rng = np.random.default_rng(3)
    for n in (6, 13, 49):
        p, v, e = _flock(n, rng, spread=60.0)
        perm = rng.permutation(n)
        w = predict_weights(MODEL5, p, v, e)
        wp = predict_weights(MODEL5, p[perm], v[perm], e[perm])
        assert np.allclose(wp, w[np.ix_(perm, perm)], rtol=0, atol=1e-13)


def test_argpartition_path_matches_stable_sort() -> None:
    rng = np.random.default_rng(5)
    for n in (6, 50, 300):
        for grid in (False, True):
            p = rng.uniform(0, 100, (n, 2))
            if grid:
                p = np.round(p / 10.0) * 10.0  # many exact ties
            d2 = np.sum((p[:, None] - p[None]) ** 2, axis=-1)
            np.fill_diagonal(d2, -1.0)
            expect = np.argsort(d2, axis=1, kind="stable")[:, :5]
            assert np.array_equal(neighbourhood_indices(p, 5), expect)


# --------------------------------------------------------------------------- bounds, any N


@settings(max_examples=150, deadline=None)
@given(n=st.integers(1, 40), seed=st.integers(0, 2**31),
       scale=st.sampled_from([1.0, 1e3, 1e6, 1e12, 1e150, 1e300, 1.7e308]),
       vscale=st.sampled_from([0.0, 15.0, 1e3, 1e300, 1.7e308]),
       mode=st.sampled_from(["auto", "neighbourhood"]))
def test_weights_in_bounds_and_finite_for_any_flock(n: int, seed: int, scale: float,
                                                    vscale: float, mode: str) -> None:
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1.0, 1.0, (n, 2)) * scale
    v = rng.uniform(-1.0, 1.0, (n, 2)) * vscale
    e = rng.uniform(-1.0, 1.0, (n, 2)) * min(vscale, 1e3)
    if seed % 7 == 0:
        p[:] = p[0]  # everyone in one place
    if seed % 5 == 0:
        p[:, 0] = scale  # everyone at the float limit
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(v))
    w = predict_weights(MODEL5, p, v, e, mode=mode)
    _check_bounds(w, n, 5)


def test_no_floating_point_warnings_for_ordinary_flocks() -> None:
    rng = np.random.default_rng(8)
    with np.errstate(all="raise"):
        for n in (1, 3, 5, 6, 49):
            _check_bounds(predict_weights(MODEL5, *_flock(n, rng)), n, 5)


def test_custom_bounds() -> None:
    rng = np.random.default_rng(9)
    cfg = MopsoConfig(self_weight=(1.02, 1.05), other_weight=(0.2, 0.7))
    w = predict_weights(MODEL5, *_flock(5, rng), mopso=cfg)
    assert np.all((np.diag(w) >= 1.02) & (np.diag(w) <= 1.05))
    off = w[~np.eye(5, dtype=bool)]
    assert np.all((off >= 0.2) & (off <= 0.7))


def test_input_validation() -> None:
    with pytest.raises(ValueError):
        predict_weights(MODEL5, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    with pytest.raises(ValueError):
        predict_weights(MODEL5, np.zeros((3, 2)), np.zeros((3, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError):
        predict_weights(MODEL5, *_flock(7, np.random.default_rng(0)), mode="bogus")


# --------------------------------------------------------------------------- N < k


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_fewer_uavs_than_k(n: int) -> None:
    rng = np.random.default_rng(n)
    p, v, e = _flock(n, rng, spread=8.0)
    pp, vv, ee = pad_virtual(p, v, e, 5)
    assert pp.shape == (5, 2) and np.array_equal(pp[:n], p) and np.array_equal(vv[:n], v)
    d_c = FlockConfig().d_c
    real_virtual = np.hypot(*(pp[None, n:] - p[:, None]).transpose(2, 0, 1))
    assert np.all(real_virtual > d_c)  # no control-law influence
    if 5 - n > 1:
        vd = np.hypot(*(pp[n:, None] - pp[None, n:]).transpose(2, 0, 1))
        assert np.all(vd[~np.eye(5 - n, dtype=bool)] >= FlockConfig().d_d - 1e-9)
    assert np.allclose(vv[n:], v.mean(axis=0)) and np.allclose(ee[n:], e.mean(axis=0))
    w = predict_weights(MODEL5, p, v, e)
    _check_bounds(w, n, 5)
    full = predict_weights(MODEL5, pp, vv, ee)
    assert np.array_equal(w, full[:n, :n])
    wn = predict_weights(MODEL5, p, v, e, mode="neighbourhood")
    _check_bounds(wn, n, 5)


def test_single_uav_at_rest() -> None:
    w = predict_weights(MODEL5, np.array([[5.0, 5.0]]), np.zeros((1, 2)), np.zeros((1, 2)))
    assert w.shape == (1, 1) and 1.0 <= w[0, 0] <= 1.1


# --------------------------------------------------------------------------- translation


def test_translation_rule() -> None:
    rng = np.random.default_rng(11)
    p, v, e = _flock(5, rng, spread=15.0)
    x_in, _, _ = prepare_inputs(MODEL5, p, v, e)
    pos_in = x_in.reshape(5, 6)[:, :2]
    assert np.array_equal(pos_in, p)  # inside the box: untouched
    far = p + [3000.0, -800.0]
    x_far, _, _ = prepare_inputs(MODEL5, far, v, e)
    pos_far = x_far.reshape(5, 6)[:, :2]
    assert np.all(pos_far >= BOX_LO) and np.all(pos_far <= BOX_HI)
    assert np.allclose(pos_far - pos_far[0], p - p[0], atol=1e-9)  # rigid
    # the neighbourhood is centred in the feasible shift interval
    centre = 0.5 * (BOX_LO + BOX_HI)
    mid = 0.5 * (pos_far.min(axis=0) + pos_far.max(axis=0))
    assert np.allclose(mid, centre, atol=1e-9)
    # every far-away copy of the flock gets the same inputs (up to rounding), so the same W
    w1 = predict_weights(MODEL5, p + [3000.0, -800.0], v, e)
    w2 = predict_weights(MODEL5, p + [-1e5, 4e4], v, e)
    assert np.allclose(w1, w2, atol=1e-9)
    x_never, _, _ = prepare_inputs(MODEL5, far, v, e, translate="never")
    span = (INPUT_CLIP - 1.0) / 2.0 * (BOX_HI - BOX_LO)  # clip: 4.5 ranges beyond the box
    assert np.allclose(x_never.reshape(5, 6)[:, :2],
                       np.minimum(np.maximum(far, BOX_LO - span), BOX_HI + span))
    x_always, _, _ = prepare_inputs(MODEL5, p, v, e, translate="always")
    mid_a = 0.5 * (x_always.reshape(5, 6)[:, :2].min(0) + x_always.reshape(5, 6)[:, :2].max(0))
    assert np.allclose(mid_a, centre)


def test_partially_outside_axis_only_moves_that_axis() -> None:
    rng = np.random.default_rng(12)
    p, v, e = _flock(5, rng, spread=10.0, centre=(200.0, 195.0))  # y pokes above 200
    p[0, 1] = 205.0
    x, _, _ = prepare_inputs(MODEL5, p, v, e)
    pos = x.reshape(5, 6)[:, :2]
    assert np.array_equal(pos[:, 0], p[:, 0])
    assert np.all(pos[:, 1] <= BOX_HI[1]) and np.allclose(pos[:, 1] - pos[0, 1],
                                                          p[:, 1] - p[0, 1])


# --------------------------------------------------------------------------- adapter, speed


def test_planner_adapter() -> None:
    rng = np.random.default_rng(2)
    p, v, e = _flock(12, rng)
    snap = SimpleNamespace(positions=p, velocities=v, efv=e)
    planner = NNWeights(MODEL5)
    assert planner.name == "nn"
    w = planner.weights(snap, FlockConfig(), np.random.default_rng(0))  # type: ignore[arg-type]
    assert np.array_equal(w, predict_weights(MODEL5, p, v, e))


def test_planner_adapter_load(tmp_path) -> None:
    path = save_model(tmp_path / "m.pt", MODEL5)
    planner = NNWeights.load(path, translate="always")
    assert planner.translate == "always" and planner.model.k == 5
    with pytest.raises(ModelError, match="no such file"):
        NNWeights.load(tmp_path / "missing.pt")


def test_inference_is_fast_at_49() -> None:
    p, v, e = _flock(49, np.random.default_rng(0), spread=35.0)
    for _ in range(20):
        predict_weights(MODEL5, p, v, e)
    # CPU time this process spent, not wall time (other processes on a busy machine do
    # not count), the best of 5 rounds of 40 calls (a round hit by an interrupt or a
    # page fault does not count either)
    rounds = []
    for _ in range(5):
        start = time.process_time()
        for _ in range(40):
            predict_weights(MODEL5, p, v, e)
        rounds.append((time.process_time() - start) / 40)
    assert min(rounds) < 5e-3  # ~0.2 ms measured
