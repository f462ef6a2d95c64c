"""Eqs 12-13: objectives, hand-worked, and the batched form against the oracle."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.config import FlockConfig
from planner.dynamics import speed_yaw_of
from planner.objectives import Snapshot, candidate_objectives, objectives, tracking_flags
from planner.reference import objectives_one

CFG = FlockConfig()


def snapshot(pos, vel, efv, tracking):
    s, y = speed_yaw_of(vel)
    d = np.arctan2(efv[:, 1], efv[:, 0])
    return Snapshot(np.asarray(pos, float), np.asarray(vel, float), s, y, d,
                    np.asarray(efv, float), np.asarray(tracking))


def test_hold_and_track_forms_of_obj1_and_obj2():
    pos = np.array([[0.0, 0.0], [10.0, 0.0]])
    vel = np.array([[10.0, 0.0], [10.0, 2.0]])
    efv = np.array([[10.0, 0.0], [10.0, 0.0]])
    w = np.array([[[1.0, 0.0]], [[0.0, 1.0]]])  # UAV 0 ignores UAV 1: v*_0 = (10, 0)
    for tracking, obj1_0 in ((False, 0.0), (True, -5.0)):
        s = snapshot(pos, vel, efv, [tracking, tracking])
        o = candidate_objectives(s, CFG)(w)
        # V'_0 = (10, 0): hold: |10-10| + |0-0| = 0; track: -(100) / (2 * 10) = -5
        assert math.isclose(o[0, 0, 0], obj1_0, abs_tol=1e-12)
        # P'_0 = (5, 0), P'_1 = (15, 1): | 10 - sqrt(101) | + |10 - 10| + |0 - 2|
        assert math.isclose(o[0, 0, 1], abs(10 - math.sqrt(101)) + 2.0, rel_tol=1e-12)


def test_far_neighbours_do_not_count():
    s = snapshot([[0.0, 0.0], [30.0, 0.0]], [[10.0, 0.0], [10.0, 0.0]],
                 np.tile([10.0, 0.0], (2, 1)), [False, False])
    o = candidate_objectives(s, CFG)(np.array([[[1.0, 0.0]], [[0.0, 1.0]]]))
    assert np.all(o[..., 1] == 0)


def test_tracking_flags():
    efv = np.array([[10.0, 0.0], [9.0, 1.0]])
    assert tracking_flags(efv, False, CFG).tolist() == [False, True]
    assert tracking_flags(efv, True, CFG).tolist() == [True, True]


@given(st.integers(2, 5).flatmap(lambda n: st.tuples(
    arrays(float, (n, 2), elements=st.floats(0, 30)),
    arrays(float, (n, 2), elements=st.floats(-12, 12)),
    arrays(float, (n, 3, n), elements=st.floats(0, 1.1)),
    st.booleans())))
def test_batched_objectives_equal_oracle(data):
    pos, vel, cand, tracking = data
    vel = np.where(np.hypot(vel[:, :1], vel[:, 1:]) < 5, [[6.0, 0.0]], vel)
    efv = np.tile([8.0, 6.0], (len(pos), 1))
    s = snapshot(pos, vel, efv, [tracking] * len(pos))
    got = candidate_objectives(s, CFG)(cand)
    for i in range(len(pos)):
        for c in range(cand.shape[1]):
            want = objectives_one(i, cand[i, c], s, CFG)
            assert np.allclose(got[i, c], want, rtol=1e-9, atol=1e-6)
    assert np.isfinite(got).all()


def test_objectives_function_shapes():
    s = snapshot([[0.0, 0.0], [5.0, 5.0], [9.0, 0.0]], np.tile([10.0, 0.0], (3, 1)),
                 np.tile([10.0, 0.0], (3, 1)), [False] * 3)
    o1, o2 = objectives(s, np.tile([10.0, 0.0], (3, 4, 1)), CFG)
    assert o1.shape == o2.shape == (3, 4)
