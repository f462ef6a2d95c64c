"""The braking guard (planner/braking.py): hand-worked values, the oracle, invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.braking import (
    BrakingConfig,
    brake_guard,
    brake_guard_reference,
    closing_limit,
    closing_limits_fast,
    distance_lost,
)
from planner.errors import ConfigError

CFG = BrakingConfig()  # a_up = 10, a = 2.5 m/s^2, t_r = 0.3 s, T = 0.5 s, d_safe = 3 m


def test_the_distance_a_pair_closes_by_hand():
    # c0 = 0 commanded 1 m/s: slewed up in 0.1 s (0.05 m), 0.4 s flat (0.4 m), braked (0.2 m)
    assert float(distance_lost(0.0, 1.0, CFG)) == pytest.approx(0.65, abs=1e-12)
    # steady 2 m/s: 2 (0.3 + 0.5) + 4 / 5
    assert float(distance_lost(2.0, 2.0, CFG)) == pytest.approx(2.4, abs=1e-12)
    # 3 -> -1: 0.9 in the lag, 1.5 - 0.3125 slewing (to 1.75), then 1.75^2 / 5 braking
    assert float(distance_lost(3.0, -1.0, CFG)) == pytest.approx(2.7, abs=1e-12)
    # 1 -> -5: the pair stops closing 0.4 s into the slew: 0.3 + 1 / 5
    assert float(distance_lost(1.0, -5.0, CFG)) == pytest.approx(0.5, abs=1e-12)
    # already opening: nothing closed
    assert float(distance_lost(-2.0, -2.0, CFG)) == 0.0


def test_the_closing_limit_by_hand():
    # from rest, 5 m of room: the slew from 0 allows c^2 / 20 + c (0.5 - c / 10) + c^2 / 5
    # = 5, c = 4.34; flown steadily c (0.3 + 0.5) + c^2 / 5 = 5 allows less, 3.39 m/s
    steady = 2.5 * (-0.8 + math.sqrt(0.64 + 4.0))
    assert float(closing_limit(8.0, 0.0, CFG)) == pytest.approx(steady, abs=1e-9)
    assert float(distance_lost(0.0, (-0.5 + math.sqrt(3.25)) / 0.3, CFG)) == \
        pytest.approx(5.0, abs=1e-9)
    # 3 m/s closing 0.5 m from d_safe: the lag alone closes 0.9 m, so: open at full
    assert float(closing_limit(3.5, 3.0, CFG)) == -30.0
    c = float(closing_limit(5.0, 2.0, CFG))  # 2 m of room at 2 m/s: the lag takes 0.6
    assert float(distance_lost(2.0, c, CFG)) == pytest.approx(2.0, abs=1e-9)
    assert float(distance_lost(c, c, CFG)) < 2.0
    assert 0.0 < c < 2.0
    c = float(closing_limit(5.0, -3.0, CFG))  # opening now: the steady profile binds
    assert c == pytest.approx(2.5 * (-0.8 + math.sqrt(0.64 + 1.6)), abs=1e-9)
    # 1 m inside d_safe at rest: open by 0.1 m over the profile, |c| T - c^2 / (2 a) = 0.1
    c = float(closing_limit(2.0, 0.0, CFG))
    assert c == pytest.approx(-(1.25 - math.sqrt(1.25 ** 2 - 0.5)), abs=1e-9)


def test_a_head_on_pair_shares_the_excess():
    # 5 m apart, closing at 2 m/s, commanded to 10: each gives up half of 10 - c_max
    pos = np.array([[0.0, 0.0], [5.0, 0.0]])
    vel = np.array([[1.0, 0.0], [-1.0, 0.0]])
    v = np.array([[5.0, 1.0], [-5.0, -1.0]])
    out, changed = brake_guard(pos, vel, v, CFG)
    c = float(closing_limit(5.0, 2.0, CFG))
    np.testing.assert_allclose(out, [[c / 2, 1.0], [-c / 2, -1.0]], atol=1e-12)
    assert changed.tolist() == [True, True]


def test_a_pair_that_cannot_stop_in_time_is_sent_apart_at_full_speed():
    pos = np.array([[0.0, 0.0], [3.5, 0.0]])
    vel = np.array([[1.5, 0.0], [-1.5, 0.0]])
    out, _ = brake_guard(pos, vel, np.zeros((2, 2)), CFG)
    np.testing.assert_allclose(out, [[-15.0, 0.0], [15.0, 0.0]])


def test_pairs_within_their_limit_and_far_pairs_are_untouched():
    pos = np.array([[0.0, 0.0], [10.0, 0.0], [100.0, 0.0], [130.0, 0.0]])
    vel = np.array([[2.0, 0.0], [1.0, 0.0], [15.0, 0.0], [-15.0, 0.0]])
    v = np.array([[3.0, 1.0], [1.0, 0.0], [15.0, 0.0], [-15.0, 0.0]])  # 30 m apart: not seen
    out, changed = brake_guard(pos, vel, v, CFG)
    assert np.array_equal(out, v) and not changed.any()


def test_the_speed_cap_holds():
    pos = np.array([[0.0, 0.0], [2.5, 0.0], [1.2, 2.0]])
    v = np.array([[15.0, 0.0], [-15.0, 0.0], [0.0, -15.0]])
    out, _ = brake_guard(pos, v, v, CFG)
    assert np.hypot(out[:, 0], out[:, 1]).max() <= CFG.v_max + 1e-9


@pytest.mark.parametrize("field,value", [("decel", 0.0), ("accel", -1.0), ("reaction", -1.0),
                                         ("d_safe", math.nan), ("iterations", 0),
                                         ("tick", -0.5),
                                         ("separate", math.inf)])
def test_bad_settings_are_refused(field, value):
    with pytest.raises(ConfigError, match=field):
        BrakingConfig(**{field: value})


_coords = st.floats(-60.0, 60.0, allow_nan=False)
_speeds = st.floats(-15.0, 15.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(arrays(float, (7, 2), elements=_coords), arrays(float, (7, 2), elements=_speeds),
       arrays(float, (7, 2), elements=_speeds))
def test_the_batched_guard_is_the_pairwise_oracle(pos, vel, v):
    out, changed = brake_guard(pos, vel, v, CFG)
    ref, ref_changed = brake_guard_reference(pos, vel, v, CFG)
    np.testing.assert_allclose(out, ref, atol=1e-9)
    assert np.array_equal(changed, ref_changed)


@settings(max_examples=60, deadline=None)
@given(arrays(float, (6, 2), elements=_coords), arrays(float, (6, 2), elements=_speeds),
       st.floats(0.0, 2 * math.pi), arrays(float, (2,), elements=_coords))
def test_the_guard_does_not_depend_on_the_frame(pos, v, angle, shift):
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    vel = 0.5 * v[::-1]
    out, _ = brake_guard(pos, vel, v, CFG)
    moved, _ = brake_guard(pos @ rot.T + shift, vel @ rot.T, v @ rot.T, CFG)
    np.testing.assert_allclose(moved, out @ rot.T, atol=1e-7)


@settings(max_examples=80, deadline=None)
@given(arrays(float, (2, 2), elements=_coords), arrays(float, (2, 2), elements=_speeds),
       arrays(float, (2, 2), elements=_speeds))
def test_a_lone_pair_ends_within_its_limit(pos, vel, v):
    cfg = BrakingConfig(v_max=1e3)  # no cap: one pass settles a lone pair exactly
    out, _ = brake_guard(pos, vel, v, cfg)
    off = pos[1] - pos[0]
    d = float(np.hypot(*off))
    assert np.isfinite(out).all()
    capped = np.hypot(out[:, 0], out[:, 1]).max() >= cfg.v_max - 1e-6
    if not capped:  # shared equally
        np.testing.assert_allclose(out.sum(axis=0), v.sum(axis=0), atol=1e-6)
    if 1e-6 < d < cfg.reach:
        u = off / d
        limit = float(closing_limit(d, float((vel[0] - vel[1]) @ u), cfg))
        closing = float((out[0] - out[1]) @ u)
        # within its limit; a pair that cannot stop in time opens at the speed cap
        assert closing <= limit + 1e-9 if not capped else closing < 0.0


@settings(max_examples=60, deadline=None)
@given(arrays(float, (40,), elements=st.floats(0.0, 25.0, allow_nan=False)),
       arrays(float, (40,), elements=st.floats(-30.0, 30.0, allow_nan=False)))
def test_the_compiled_limits_are_the_numpy_oracle(d, c0):
    fast = closing_limits_fast(d, c0, CFG)
    ref = closing_limit(d, c0, CFG)
    assert np.array_equal(np.isinf(fast), np.isinf(ref))
    finite = np.isfinite(ref)
    np.testing.assert_allclose(fast[finite], ref[finite], atol=1e-9)
