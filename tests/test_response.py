"""Response models identified online (gcs/control/response.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control.predict import propagate
from gcs.control.response import CANDIDATES, EQ1, PRIORS, SHAPED_PRIOR, Response, ResponseModels
from gcs.control.response_flight import propagate_lag, propagate_shaped, propagate_shaped_numpy
from planner.config import FlockConfig
from planner.dynamics import speed_yaw_of
from sim.airframe import AIRFRAMES
from sim.physics import VEL, Fleet

CFG = FlockConfig()


def test_unlimited_unit_lag_is_eq1():
    """tau 1 s without a limit is eq 1 inside its speed band (MODEL.md eq 3)."""
    p = np.zeros((2, 2))
    v = np.array([[10.0, 0.0], [8.0, 6.0]])
    s, y = speed_yaw_of(v)
    times = np.array([0.1, 0.6])
    targets = np.array([[[12, 2], [5, 5]], [[9, -3], [10, 0]]], float)
    q, _, _ = propagate(p, s, y, np.zeros(2), times, targets, 1.0, CFG)
    r, _ = propagate_lag(p, v, np.zeros(2), times, targets, np.ones(2), np.ones(2),
                         np.full(2, np.inf), 15.0)
    np.testing.assert_allclose(r, q, atol=2e-3)


def test_acceleration_limited_from_rest_hand_values():
    """From rest toward (10, 0) with tau 0.5 s, 2.5 m/s^2: the error stays above
    2.5 * 0.5 = 1.25 m/s for the first second, so v = 2.5 t, p = 1.25 t^2."""
    p, v = propagate_lag(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1), np.array([0.0]),
                         np.array([[[10.0, 0.0]]]), np.ones(1), np.array([0.5]),
                         np.array([2.5]), 15.0)
    np.testing.assert_allclose(v, [[2.5, 0.0]], atol=1e-9)
    np.testing.assert_allclose(p, [[1.25, 0.0]], atol=1e-9)
    # before the first setpoint the vehicle keeps its velocity; a NaN setpoint too
    p, v = propagate_lag(np.zeros((1, 2)), np.array([[3.0, 4.0]]), np.zeros(1),
                         np.array([0.5]), np.array([[[np.nan, 0.0]]]), np.ones(1),
                         np.array([0.5]), np.array([2.5]), 15.0)
    np.testing.assert_allclose(v, [[3.0, 4.0]])
    np.testing.assert_allclose(p, [[3.0, 4.0]])


def test_bad_models_refused():
    with pytest.raises(ValueError):
        Response(0.0, 2.5)
    with pytest.raises(ValueError):
        Response(0.5, float("nan"))
    with pytest.raises(ValueError):
        ResponseModels(forget=1.0)


vec = st.tuples(st.floats(-20, 20), st.floats(-20, 20))


@settings(max_examples=60, deadline=None)
@given(v0=vec, tgt=st.lists(vec, min_size=1, max_size=4), tau=st.floats(0.1, 3.0),
       acc=st.floats(0.5, 20.0), dur=st.floats(0.0, 3.0))
def test_lag_model_invariants(v0, tgt, tau, acc, dur):
    """Finite; never faster than v_max once there; the speed changes at most accel_max
    per second."""
    v = np.array([v0]) * min(1.0, 15.0 / max(math.hypot(*v0), 1e-9))
    times = np.linspace(0.0, dur, len(tgt))
    targets = np.array(tgt, float).reshape(len(tgt), 1, 2)
    p1, v1 = propagate_lag(np.zeros((1, 2)), v, np.zeros(1), times, targets,
                           np.array([dur]), np.array([tau]), np.array([acc]), 15.0)
    assert np.isfinite(p1).all() and np.isfinite(v1).all()
    assert np.hypot(*v1[0]) <= 15.0 + 1e-9
    assert np.hypot(*(v1 - v)[0]) <= acc * min(dur, 2.0) + 1e-9


def _fly(airframe: str, seconds: float = 40.0, seed: int = 0, acc: float | None = None,
         jerk: float | None = None):
    """One simulated vehicle (sim.physics) on ``airframe`` at 20 m, a new velocity setpoint
    every 0.5 s (speeds 6-14 m/s, turns up to 60 degrees), sampled at each tick as the
    bridge samples: (times (K,), positions (K, 2), velocities (K, 2), setpoints (K, 2))."""
    rng = np.random.default_rng(seed)
    fleet = Fleet(np.zeros((1, 2)))
    fleet.set_airframe(AIRFRAMES[airframe])
    fleet.vel_lim[:] = 15.0
    if acc is not None:
        fleet.acc_lim[:], fleet.jerk_lim[:] = acc, jerk
    fleet.place(0, np.zeros(2), 20.0, np.array([10.0, 0.0]))
    fleet.alt_cmd[:] = 20.0
    fleet.motion[:] = VEL
    heading, out = 0.0, []
    for k in range(int(seconds / 0.5)):
        heading += rng.uniform(-1.0, 1.0)
        sp = rng.uniform(6.0, 14.0) * np.array([math.cos(heading), math.sin(heading)])
        out.append((k * 0.5, fleet.pos[0].copy(), fleet.velocity[0].copy(), sp))
        fleet.v_cmd[0] = sp
        for _ in range(25):
            fleet.step()
    t, p, v, u = (np.array(x) for x in zip(*out, strict=True))
    return t, p, v, u


def _identify(airframe: str, autopilot: str, acc: float | None = None,
              jerk: float | None = None):
    """The control loop's calls on one vehicle: at each tick the plan's prediction from the
    new sample, the residual's from the one before to it (scored from tick 20 on, out of
    sample: the model chosen so far, and eq 1 beside it), then :meth:`observe`."""
    t, p, v, u = _fly(airframe, acc=acc, jerk=jerk)
    rm = ResponseModels()
    errs = {"model": [], "eq1": []}
    sl = np.array([0])
    for k in range(len(t)):
        s, y = speed_yaw_of(v[k:k + 1])
        rm.propagate(sl, [autopilot], p[k:k + 1], s, y, t[k:k + 1], t[:k],
                     u[:k, None, :], t[k] + 0.1, CFG)
        if k == 0:
            continue
        times, targets = t[k - 1:k], u[k - 1:k, None, :]
        s0, y0 = speed_yaw_of(v[k - 1:k])
        q, _, _ = rm.propagate(sl, [autopilot], p[k - 1:k], s0, y0, t[k - 1:k], times,
                               targets, t[k], CFG)
        if k >= 20:
            e, _, _ = propagate(p[k - 1:k], s0, y0, t[k - 1:k], times, targets, t[k], CFG)
            errs["model"].append(float(np.hypot(*(q - p[k])[0])))
            errs["eq1"].append(float(np.hypot(*(e - p[k])[0])))
        rm.observe(sl, [autopilot], p[k - 1:k], v[k - 1:k], t[k - 1:k], v[k:k + 1],
                   t[k:k + 1], times, targets, 15.0)
    return rm.model(0), errs


def test_identifies_the_arducopter_airframe_and_predicts_it_better():
    """ArduCopter's defaults (2.5 m/s^2, 5 m/s^3, the profile's 0.2 s lag) identified from
    the raised-limit prior; with the shaping's hidden state kept, the 0.5 s prediction's
    p99 is a few mm (measured 0.004 m; eq 1: 1.42 m; the lag model without the hidden
    state: 0.40 m)."""
    model, errs = _identify("arducopter", "ardupilot")
    assert model == Response(0.2, 2.5, 5.0)
    assert np.percentile(errs["model"], 99) < 0.05
    assert np.percentile(errs["eq1"], 99) > 1.0
    # the limits the bridge raises (the prior) and PX4's defaults (3, 4: not on the grid)
    model, errs = _identify("arducopter", "ardupilot", 5.0, 20.0)
    assert model == SHAPED_PRIOR and np.percentile(errs["model"], 99) < 0.05
    model, errs = _identify("arducopter", "ardupilot", 3.0, 4.0)
    assert model.shaped and np.percentile(errs["model"], 99) < 0.2


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 30), st.integers(0, 4), st.integers(0, 10_000))
def test_the_compiled_shaped_flight_is_its_numpy_oracle(k, m, seed):
    rng = np.random.default_rng(seed)
    p, v = rng.normal(size=(k, 2)) * 10, rng.normal(size=(k, 2)) * 8
    vd, ad = v + rng.normal(size=(k, 2)), rng.normal(size=(k, 2)) * 3
    start = rng.uniform(-3.0, 0.5, k)
    times = np.sort(rng.uniform(-1.0, 0.8, m))
    targets = rng.normal(size=(m, k, 2)) * 12
    targets[rng.random((m, k)) < 0.2] = np.nan
    end = rng.uniform(0.0, 1.0, k)
    lag, acc, jerk = rng.uniform(0.05, 1.0, k), rng.uniform(1.0, 8.0, k), rng.uniform(1, 40, k)
    corner = rng.random(k) < 0.5  # ArduCopter's corner rule on some rows
    a = propagate_shaped(p, v, vd, ad, start, times, targets, end, lag, acc, jerk, 15.0,
                         corner=corner)
    b = propagate_shaped_numpy(p, v, vd, ad, start, times, targets, end, lag, acc, jerk, 15.0,
                               corner=corner)
    for x, y in zip(a, b, strict=True):
        assert np.isfinite(x).all()
        np.testing.assert_allclose(x, y, atol=1e-9)
    # the shaped velocity never faster than v_max once there, its acceleration limited
    assert (np.hypot(*a[2].T) <= np.maximum(15.0, np.hypot(*vd.T)) + 1e-9).all()
    assert (np.hypot(*a[3].T) <= np.maximum(acc, np.hypot(*ad.T)) + 1e-9).all()


def test_the_hidden_state_is_exact_on_a_vehicle_that_flies_the_model():
    """Flown from one sample to the next and corrected, the kept state predicts the model's
    own vehicle exactly: shaped from rest toward (10, 0), sampled every 0.5 s."""
    rm = ResponseModels()
    sl, lim = np.array([0]), (np.full(1, 0.2), np.full(1, 5.0), np.full(1, 20.0))
    p, v, vd, ad = (np.zeros((1, 2)) for _ in range(4))
    times, targets = np.array([0.0]), np.array([[[10.0, 0.0]]])
    for k in range(6):
        t0 = np.full(1, 0.5 * k)
        s, y = speed_yaw_of(v)
        q, _, _ = rm.propagate(sl, ["ardupilot"], p, s, y, t0, times, targets, t0 + 0.5, CFG)
        p, v, vd, ad = propagate_shaped(p, v, vd, ad, t0, times, targets, t0 + 0.5, *lim,
                                        15.0)
        np.testing.assert_allclose(q, p, atol=1e-9)


def test_a_hold_forgets_the_hidden_state_and_keeps_the_model():
    """After :meth:`ResponseModels.forget_state` (an operator's hold) a sample starts afresh:
    its shaping's desired velocity is its own velocity and the desired acceleration 0."""
    rm = ResponseModels()
    sl = np.array([0])
    p, v = np.zeros((1, 2)), np.array([[3.0, 0.0]])
    times, targets = np.array([0.0]), np.array([[[10.0, 0.0]]])
    s, y = speed_yaw_of(v)
    rm.propagate(sl, ["ardupilot"], p, s, y, np.zeros(1), times, targets, np.full(1, 0.5), CFG)
    model = rm.model(0)
    vd, ad = rm.hidden(sl, p + 1.0, v + 1.0, np.full(1, 0.5), times, targets, 15.0)
    assert not np.allclose(ad, 0.0)  # flown from the kept state toward the setpoint
    rm.forget_state()
    vd, ad = rm.hidden(sl, p + 2.0, v, np.full(1, 1.0), times, targets, 15.0)
    assert np.array_equal(vd, v) and np.array_equal(ad, np.zeros((1, 2)))
    assert rm.model(0) == model


def test_the_ideal_airframe_keeps_eq1():
    """A vehicle flying eq 1 is predicted with eq 1 itself, whatever its autopilot's
    prior: the ideal airframe's predictor is unchanged."""
    model, errs = _identify("ideal", "ardupilot")
    assert model == EQ1
    assert np.allclose(errs["model"], errs["eq1"])


def test_priors_are_candidates():
    assert all(p in CANDIDATES for p in PRIORS.values()) and CANDIDATES[0] == EQ1


def test_the_predictor_shapes_as_the_simulator_s_arducopter_does():
    """The bridge's shaped flight with the corner rule and the simulator's arducopter
    shaping (sim.airframe.shape_velocity ``corner``) are the same law: the simulator's
    shaping alone (no lag) through a 114-degree turn from 5 m/s, and from 10 m/s held at a
    10 m/s limit by an 18 m/s setpoint then told 5 m/s (its acceleration unwinds first),
    is predicted by propagate_shaped to within float error."""
    from sim.airframe import shape_velocity
    dt = 0.02
    cases = [((5.0, 0.0), [(0, (-4.16, 9.09))], 10.0),
             ((10.0, 0.0), [(0, (18.0, 0.0)), (40, (5.0, 0.0))], 10.0)]
    for v0, cmds, v_max in cases:
        vel, acc = np.array([v0]), np.zeros((1, 2))
        lim = (np.array([v_max]), np.array([2.5]), np.array([5.0]))
        sp = None
        for k in range(95):  # 1.9 s: within the predictor's window
            sp = np.array([dict(cmds).get(k, sp[0] if sp is not None else None)])
            vel, acc = shape_velocity(sp, vel, acc, *lim, dt, np.array([True]))
        times = np.array([at * dt for at, _ in cmds])
        targets = np.array([[c] for _, c in cmds], dtype=float)
        _, _, vd, ad = propagate_shaped(np.zeros((1, 2)), np.array([v0]), np.array([v0]),
                                        np.zeros((1, 2)), np.zeros(1), times, targets,
                                        np.array([95 * dt]), np.array([1e-6]),
                                        np.array([2.5]), np.array([5.0]), v_max, dt,
                                        corner=np.array([True]))
        np.testing.assert_allclose(vd, vel, atol=1e-6)
        np.testing.assert_allclose(ad, acc, atol=1e-6)
        assert np.hypot(*(vd[0] - v0)) > 0.5  # it did turn or slow
