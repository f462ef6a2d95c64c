"""Eqs 1-2: UAV dynamics, hand-worked values and invariants."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from planner.config import FlockConfig
from planner.dynamics import derivative, integrate, snap, speed_yaw_of, velocity_of, wrap_angle
from planner.kernels import integrate_candidates, integrate_fast

CFG = FlockConfig()


def test_derivative_on_target_is_straight_flight():
    dpos, dv, dphi = derivative(np.array(10.0), np.array(0.0), np.array([10.0, 0.0]), CFG)
    assert np.allclose(dpos, [10.0, 0.0]) and dv == 0.0 and dphi == 0.0


def test_derivative_lateral_target_turns_at_u_dot_n_over_v():
    # V = (10, 0), v* = (10, 5): u = (0, 5); dV/dt = u.t = 0; dphi/dt = u.n / V = 5 / 10
    _, dv, dphi = derivative(np.array(10.0), np.array(0.0), np.array([10.0, 5.0]), CFG)
    assert dv == 0.0 and math.isclose(dphi, 0.5)


def test_turn_rate_clamped_to_nmax_g_over_v():
    _, _, dphi = derivative(np.array(10.0), np.array(0.0), np.array([10.0, 2000.0]), CFG)
    assert math.isclose(dphi, 100.0 / 10.0)


def test_speed_saturates_at_vmax():
    _, dv, _ = derivative(np.array(15.0), np.array(0.0), np.array([30.0, 0.0]), CFG)
    assert dv == 0.0
    _, dv, _ = derivative(np.array(5.0), np.array(0.0), np.array([-30.0, 0.0]), CFG)
    assert dv == 0.0


def test_integrate_straight_line():
    p, v, a = integrate(np.zeros(2), np.array(10.0), np.array(0.0), np.array([10.0, 0.0]), CFG)
    assert np.allclose(p, [5.0, 0.0]) and v == 10.0 and a == 0.0


def test_integrate_matches_exact_first_order_response():
    # along-track: dV/dt = 12 - V, V(0) = 10  =>  V(t) = 12 - 2 e^-t
    p, v, a = integrate(np.zeros(2), np.array(10.0), np.array(0.0), np.array([12.0, 0.0]), CFG)
    assert math.isclose(float(v), 12 - 2 * math.exp(-0.5), rel_tol=1e-8)
    assert math.isclose(float(p[0]), 6 - 2 * (1 - math.exp(-0.5)), rel_tol=1e-8)
    assert a == 0.0


def test_snapping_rules():
    v, a = snap(np.array([10.2, 10.3, 9.8]), np.array([0.05, 3.1, 0.2]),
                np.array([0.0, -3.1, 0.0]), CFG)
    assert np.allclose(v, [10.0, 10.3, 10.0])
    assert np.allclose(a, [0.0, -3.1, 0.2])  # 3.1 and -3.1 are 0.083 rad apart


def test_velocity_round_trip():
    v = np.array([[10.0, 0.0], [0.0, -7.0], [-3.0, 4.0]])
    s, y = speed_yaw_of(v)
    assert np.allclose(s, [10, 7, 5]) and np.allclose(velocity_of(s, y), v)


def test_wrap_angle():
    assert np.allclose(wrap_angle(np.array([0.0, 2 * np.pi, 3 * np.pi, -3.5])),
                       [0.0, 0.0, -np.pi, -3.5 + 2 * np.pi])


finite = st.floats(-200, 200, allow_nan=False)


@given(st.floats(5, 15), st.floats(-4, 4), finite, finite)
def test_speed_stays_in_limits(speed, yaw, tx, ty):
    _, v, a = integrate(np.zeros(2), np.array(speed), np.array(yaw), np.array([tx, ty]), CFG)
    assert CFG.v_min <= v <= CFG.v_max and np.isfinite(a)


@given(st.lists(st.tuples(st.floats(5, 15), st.floats(-4, 4), finite, finite), min_size=1,
                max_size=8))
def test_compiled_kernel_equals_numpy_oracle(rows):
    arr = np.array(rows)
    p = np.zeros((len(arr), 2))
    ref = integrate(p, arr[:, 0], arr[:, 1], arr[:, 2:], CFG)
    fast = integrate_fast(p, arr[:, 0], arr[:, 1], arr[:, 2:], CFG)
    for r, f in zip(ref, fast, strict=True):
        assert np.allclose(r, f, rtol=1e-12, atol=1e-12)
    # every target from the first state, without broadcast copies
    first = integrate(p, np.full(len(arr), arr[0, 0]), np.full(len(arr), arr[0, 1]),
                      arr[:, 2:], CFG)
    cand = integrate_candidates(p[:1], arr[:1, 0], arr[:1, 1], arr[None, :, 2:], CFG)
    for r, c in zip(first, cand, strict=True):
        assert np.allclose(r, c[0], rtol=1e-12, atol=1e-12)
