"""Pareto dominance and the batched non-dominated filter against the definition."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.pareto import compact, dominates, nondominated, nondominated_pairwise


def test_dominates_by_hand():
    assert dominates(np.array([1, 2]), np.array([1, 3]))
    assert not dominates(np.array([1, 2]), np.array([1, 2]))
    assert not dominates(np.array([0, 3]), np.array([1, 2]))


def test_front_by_hand():
    objs = np.array([[[1, 5], [2, 2], [3, 1], [3, 3], [2, 2], [1, 6]]], float)
    keep = nondominated(objs, np.ones((1, 6), bool))
    assert keep.tolist() == [[True, True, True, False, True, False]]


@given(st.integers(1, 4).flatmap(lambda b: st.integers(1, 25).flatmap(lambda m: st.tuples(
    arrays(float, (b, m, 2), elements=st.integers(0, 6).map(float)),
    arrays(bool, (b, m))))))
def test_sweep_equals_definition(data):
    objs, valid = data
    assert (nondominated(objs, valid) == nondominated_pairwise(objs, valid)).all()


@given(arrays(float, (2, 12, 2), elements=st.floats(-5, 5)))
def test_compacted_front_has_no_dominated_member(objs):
    mask, front = compact(nondominated(objs, np.ones((2, 12), bool)), objs)
    for b in range(2):
        members = front[b][mask[b]]
        assert len(members) >= 1
        for x in members:
            assert not any(dominates(y, x) for y in members)
