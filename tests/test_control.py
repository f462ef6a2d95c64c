"""Eqs 3-7: the control law, hand-worked values and equivariance."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.config import FlockConfig
from planner.control import (
    collision_term,
    interaction_terms,
    repulsion_term,
    separation_term,
    velocity_target,
    velocity_target_candidates,
)
from planner.reference import velocity_target_one

CFG = FlockConfig()


def test_geometry_alignment_and_flocking_velocity_terms():
    pos = np.array([[0.0, 0.0], [20.0, 0.0]])  # d = D_c: still a neighbour
    vel = np.array([[10.0, 0.0], [10.0, 2.0]])
    efv = np.array([[10.0, 0.0], [10.0, 0.0]])
    w = np.array([[1.0, 0.5], [0.0, 1.1]])
    v = velocity_target(pos, vel, efv, w, CFG)
    # UAV 0: u_f = 0.1 * 0.5 * (20, 0) ln 2; u_av = 0.1 * 0.5 * (0, 2); u_vf = 1.0 * (10, 0)
    assert np.allclose(v[0], [0.1 * 0.5 * 20 * math.log(2) + 10.0, 0.1 * 0.5 * 2])
    # UAV 1: zero weight on UAV 0, self weight 1.1
    assert np.allclose(v[1], [11.0, 0.0])


def test_beyond_communication_radius_no_influence():
    pos = np.array([[0.0, 0.0], [20.01, 0.0]])
    a = interaction_terms(pos, np.array([[10.0, 0.0], [5.0, 5.0]]), CFG)
    assert np.all(a == 0)


def test_collision_term_pushes_apart():
    pos = np.array([[0.0, 0.0], [1.0, 0.0]])
    uc = collision_term(pos, CFG)
    # 1e5 (1/1 - 1/2)^2 (P_i - P_j) / d = 25000 away from the other UAV
    assert np.allclose(uc, [[-25000.0, 0.0], [25000.0, 0.0]])
    assert np.all(collision_term(np.array([[0.0, 0.0], [2.5, 0.0]]), CFG) == 0)


def test_separation_term_hand_worked():
    # d = 4 m < d_s = 6 m: 1 (6 - 4) (P_i - P_j) / 4 = 2 m/s apart; nothing at d >= d_s
    pos = np.array([[0.0, 0.0], [0.0, 4.0], [0.0, 10.0]])
    us = separation_term(pos, CFG)
    assert np.allclose(us, [[0.0, -2.0], [0.0, 2.0], [0.0, 0.0]])
    # with d_s = 6 the third UAV (6 m from the second) is just outside
    assert np.allclose(separation_term(pos, CFG.replace(c_s=0.5)), us / 2)
    assert np.all(separation_term(pos, CFG.replace(c_s=0.0)) == 0)  # MODEL.md's literal law
    # the weight-independent part of v* is eq 6 plus separation
    close = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert np.allclose(repulsion_term(close, CFG), collision_term(close, CFG)
                       + np.array([[-5.0, 0.0], [5.0, 0.0]]))
    # v* carries it: two UAVs 4 m apart, zero weights on each other, no flocking velocity
    v = velocity_target(pos[:2], np.zeros((2, 2)), np.zeros((2, 2)), np.eye(2), CFG)
    assert np.allclose(v, [[0.0, -2.0], [0.0, 2.0]])


def test_coincident_uavs_stay_finite():
    pos = np.zeros((3, 2))
    v = velocity_target(pos, np.ones((3, 2)), np.ones((3, 2)), np.ones((3, 3)), CFG)
    assert np.isfinite(v).all()


flock = st.integers(2, 7).flatmap(lambda n: st.tuples(
    arrays(float, (n, 2), elements=st.floats(0, 40)),
    arrays(float, (n, 2), elements=st.floats(-12, 12)),
    arrays(float, (n, n), elements=st.floats(0, 1.1)),
    st.permutations(list(range(n)))))


@given(flock)
def test_equivariant_under_reordering(data):
    pos, vel, w, perm = data
    perm = np.array(perm)
    efv = np.tile([10.0, 0.0], (len(pos), 1))
    v = velocity_target(pos, vel, efv, w, CFG)
    vp = velocity_target(pos[perm], vel[perm], efv[perm], w[np.ix_(perm, perm)], CFG)
    assert np.allclose(vp, v[perm], rtol=1e-9, atol=1e-6)


@given(flock)
def test_batched_equals_term_by_term_oracle(data):
    pos, vel, w, _ = data
    efv = np.tile([8.0, 6.0], (len(pos), 1))
    v = velocity_target(pos, vel, efv, w, CFG)
    for i in range(len(pos)):
        assert np.allclose(v[i], velocity_target_one(i, w[i], pos, vel, efv, CFG),
                           rtol=1e-9, atol=1e-6)
    cand = velocity_target_candidates(interaction_terms(pos, vel, CFG),
                                      repulsion_term(pos, CFG), efv, w[:, None, :], CFG)
    assert np.allclose(cand[:, 0], v)
