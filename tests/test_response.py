"""Response models identified online (gcs/response.py, issue 14 item 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.predict import propagate
from gcs.response import CANDIDATES, EQ1, PRIORS, Response, ResponseModels, propagate_lag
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


def _fly(airframe: str, seconds: float = 40.0, seed: int = 0):
    """One simulated vehicle (sim.physics) on ``airframe`` at 20 m, a new velocity setpoint
    every 0.5 s (speeds 6-14 m/s, turns up to 60 degrees), sampled at each tick as the
    bridge samples: (times (K,), positions (K, 2), velocities (K, 2), setpoints (K, 2))."""
    rng = np.random.default_rng(seed)
    fleet = Fleet(np.zeros((1, 2)))
    fleet.set_airframe(AIRFRAMES[airframe])
    fleet.vel_lim[:] = 15.0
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


def _identify(airframe: str, autopilot: str):
    t, p, v, u = _fly(airframe)
    rm = ResponseModels()
    errs = {"model": [], "eq1": []}
    for k in range(len(t) - 1):
        sl = np.array([0])
        times, targets = t[k:k + 1], u[k:k + 1, None, :]
        if k >= 20:  # out of sample: predict with the model chosen so far, then learn
            s, y = speed_yaw_of(v[k:k + 1])
            q, _, _ = rm.propagate(sl, [autopilot], p[k:k + 1], s, y, t[k:k + 1], times,
                                   targets, t[k + 1], CFG)
            e, _, _ = propagate(p[k:k + 1], s, y, t[k:k + 1], times, targets, t[k + 1], CFG)
            errs["model"].append(float(np.hypot(*(q - p[k + 1])[0])))
            errs["eq1"].append(float(np.hypot(*(e - p[k + 1])[0])))
        rm.observe(sl, [autopilot], p[k:k + 1], v[k:k + 1], t[k:k + 1], v[k + 1:k + 2],
                   t[k + 1:k + 2], times, targets, 15.0)
    return rm.model(0), errs


def test_identifies_the_arducopter_airframe_and_predicts_it_better():
    model, errs = _identify("arducopter", "ardupilot")
    assert not model.is_eq1 and model.accel_max <= 4.0
    assert np.percentile(errs["model"], 99) < 0.5 * np.percentile(errs["eq1"], 99)


def test_the_ideal_airframe_keeps_eq1():
    """A vehicle flying eq 1 is predicted with eq 1 itself, whatever its autopilot's
    prior: the ideal airframe's predictor is unchanged."""
    model, errs = _identify("ideal", "ardupilot")
    assert model == EQ1
    assert np.allclose(errs["model"], errs["eq1"])


def test_priors_are_candidates():
    assert all(p in CANDIDATES for p in PRIORS.values()) and CANDIDATES[0] == EQ1
