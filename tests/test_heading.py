"""Eqs 8-10: desired flocking yaw and the obstacle model, hand-worked."""

import math

import numpy as np

from planner.config import FlockConfig
from planner.heading import (
    avoidance_heading,
    desired_velocity,
    desired_yaw,
    flock_core,
    formation_radius,
    in_view,
)

CFG = FlockConfig()
PAIR = np.array([[0.0, -5.0], [0.0, 5.0]])  # core (0, 0), half-width 5 m


def test_core_is_mean():
    assert np.allclose(flock_core(np.array([[0, 0], [10, 0], [5, 9.0]])), [5, 3])


def test_infinite_c_delta_gives_dcore_to_all():
    assert np.allclose(desired_yaw(PAIR, 0.7, math.inf), [0.7, 0.7])


def test_finite_c_delta_converges_on_a_point_ahead():
    d = desired_yaw(PAIR, 0.0, 80.0)  # aim at (80, 0)
    assert np.allclose(d, [math.atan2(5, 80), math.atan2(-5, 80)])


def test_desired_velocity():
    assert np.allclose(desired_velocity(np.array([0.0, math.pi / 2]), CFG), [[10, 0], [0, 10]])


def test_formation_radius_is_half_width_across_ve():
    assert formation_radius(PAIR, CFG) == 5.0
    assert formation_radius(np.array([[0.0, 0.0], [30.0, 0.0]]), CFG) == 0.0


def test_obstacle_in_view_rules():
    obs = np.array([[50.0, 10.0, 5.0],     # ahead, lateral 10 < 5 + 10 + 5: in view
                    [50.0, 21.0, 5.0],     # lateral 21 > 20: clear
                    [110.0, 0.0, 5.0],     # beyond 105 m
                    [-5.0, 0.0, 5.0]])     # behind
    assert in_view(PAIR, obs, CFG).tolist() == [True, False, False, False]


def test_avoidance_point_and_heading():
    obs = np.array([[50.0, 10.0, 5.0]])
    dcore, current = avoidance_heading(PAIR, obs, -1, CFG)
    # A = Q +- 20 m east: (50, 30) or (50, -10); (50, -10) is closer to the core
    assert current == 0 and math.isclose(dcore, math.atan2(-10, 50))


def test_no_obstacle_flies_ve():
    assert avoidance_heading(PAIR, np.zeros((0, 3)), -1, CFG) == (0.0, -1)


def test_current_obstacle_kept_until_passed():
    obs = np.array([[50.0, 10.0, 5.0], [60.0, -40.0, 5.0]])
    _, cur = avoidance_heading(PAIR, obs, -1, CFG)
    assert cur == 0
    moved = PAIR + [40.0, -30.0]  # obstacle 0 now far to the side, still ahead of the core
    assert not in_view(moved, obs, CFG)[0]
    assert avoidance_heading(moved, obs, 0, CFG)[1] == 0
    passed = PAIR + [51.0, -30.0]  # core north of obstacle 0's centre: released
    assert avoidance_heading(passed, obs, 0, CFG)[1] != 0
