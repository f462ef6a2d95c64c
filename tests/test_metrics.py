"""Metrics: convergence times and safety distances, hand-worked."""

import math

import numpy as np

from planner.config import FlockConfig
from planner.metrics import (
    convergence_time,
    ctoha,
    ctoya,
    min_obstacle_clearance,
    min_pair_distance,
)

CFG = FlockConfig()
T = np.arange(6) * 0.5


def test_convergence_time_is_last_violation_plus_one_sample():
    ok = np.array([[1, 1], [0, 1], [1, 1], [1, 0], [1, 1], [1, 1]], bool)
    assert convergence_time(T, ok) == 2.0
    assert convergence_time(T, np.ones((6, 2), bool)) == 0.0
    assert math.isinf(convergence_time(T, np.vstack([np.ones((5, 2)), [[1, 0]]]).astype(bool)))


def test_ctoha_and_ctoya():
    speed = np.array([[9.0], [10.3], [10.2], [10.0], [10.0], [10.1]])
    assert ctoha(T, speed, CFG) == 1.0
    yaw = np.array([[0.5], [0.2], [0.05], [0.0], [0.0], [3.1]])
    delta = np.array([[0.0]] * 5 + [[-3.1]])
    assert ctoya(T, yaw, delta, CFG) == 1.0  # 3.1 vs -3.1 is 0.083 rad


def test_min_pair_distance_between_samples():
    # two UAVs cross: samples 4 m apart each time, but the segments pass at 0
    pos = np.array([[[0.0, -2.0], [0.0, 2.0]], [[0.0, 2.0], [0.0, -2.0]]])
    assert math.isclose(min_pair_distance(pos), 0.0, abs_tol=1e-12)
    assert math.isclose(min_pair_distance(pos[:1]), 4.0)


def test_min_obstacle_clearance_along_segments():
    pos = np.array([[[-10.0, 6.0]], [[10.0, 6.0]]])  # passes 6 m from the centre
    assert math.isclose(min_obstacle_clearance(pos, np.array([[0.0, 0.0, 5.0]])), 1.0)
    assert math.isinf(min_obstacle_clearance(pos, np.zeros((0, 3))))
