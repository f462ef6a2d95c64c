"""Airframe profiles (sim/airframe.py): the reference replay, shaping invariants, limits
as parameters, bad input."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from planner.dynamics import integrate
from sim.airframe import AIRFRAMES, _limit_corner, shape_velocity, sqrt_controller
from sim.errors import SimConfigError
from sim.physics import VEL, Fleet
from sim.simulator import SimConfig, Simulator
from sim.steps import load_reference, replay, step_figures


# ---------------------------------------------------------------------- the reference
@pytest.fixture(scope="module")
def reference():
    return load_reference()


@pytest.fixture(scope="module")
def arducopter(reference):
    return replay("arducopter", reference)


def _segment_rms(ref, vel):
    err = np.hypot(*(vel - ref.vel).T)
    return [float(np.sqrt(np.mean(err[(ref.t >= a) & (ref.t < b)] ** 2)))
            for a, b in ref.segments()]


def test_arducopter_replays_the_reference_sequence(reference, arducopter):
    """The reference's command sequence on the arducopter profile against ArduCopter SITL.

    Measured 0.32 m/s RMS overall (max 0.83), per segment 0.01 / 0.23 / 0.21 / 0.40 / 0.38
    / 0.37 (hover, 0 -> 10, the 90-degree turn, 15 m/s, 15 -> 5, the 114-degree turn; before
    ArduCopter's setpoint-relative corner rule and the held limit: 0.60, with 0.82 and 1.15
    in the last two). Bounds, with a margin of about 0.05 m/s over what is measured (a
    change of the shaping moves these by more; the lag's 0.15-0.25 s all give 0.32):
    every segment under 0.45, the whole sequence under 0.36, no sample off by 1 m/s or
    more (the ideal airframe: 4.5 RMS)."""
    per = _segment_rms(reference, arducopter)
    assert len(per) == 6
    assert max(per) < 0.45, per
    fig = step_figures(reference, arducopter)
    assert fig["rms_err"] < 0.36 and fig["max_err"] < 1.0, fig
    assert abs(fig["plateau_15"] - 10.25) < 0.3, fig  # WPNAV_SPEED 1000 cm/s
    # the 0 -> 10 step: jerk-limited start, WPNAV_ACCEL ramp, as the reference's
    assert fig["speed_0.5s"] < 0.6 and 3.5 < fig["speed_2s"] < 4.5 and fig["speed_6s"] > 9.5
    # the 90-degree change slews in a straight line: about 6 s, speed dipping near 7.1
    assert 5.0 < fig["turn_s"] < 7.5 and 6.8 < fig["turn_min_speed"] < 7.5
    # 15 -> 5 m/s: held at the limit about 0.5 s (the acceleration pushing toward 15
    # unwinds first), as the reference's 10.25 m/s is until 0.6 s after the change
    t0 = reference.segments()[4][0]
    speed = np.hypot(*arducopter.T)
    held = (reference.t > t0) & (reference.t < t0 + 0.5)
    assert speed[held].min() > 9.9, speed[held]


def test_ideal_airframe_is_the_paper_model(reference):
    """ideal keeps today's response: far from ArduCopter (the issue measured 4.6 m/s RMS
    over the network) and at 15 m/s on the 15 m/s command."""
    fig = step_figures(reference, replay("ideal", reference))
    assert fig["rms_err"] > 4.0 and fig["plateau_15"] == pytest.approx(15.0, abs=0.01)


def test_px4_profile_holds_mpc_xy_vel_max(reference):
    fig = step_figures(reference, replay("px4", reference))
    assert fig["plateau_15"] == pytest.approx(12.0, abs=0.05)  # MPC_XY_VEL_MAX default


# ---------------------------------------------------------------------- hand-worked values
def test_sqrt_controller_hand_values():
    p, lim, dt = np.array([2.0]), np.array([5.0]), 0.02
    # linear region: |e| = 1 <= 5 / 4 -> p |e| = 2
    np.testing.assert_allclose(sqrt_controller(np.array([[0.6, 0.8]]), p, lim, dt),
                               [[1.2, 1.6]])
    # sqrt region: |e| = 10 -> sqrt(2 * 5 * (10 - 0.625)) = 9.6825, along the error
    np.testing.assert_allclose(sqrt_controller(np.array([[0.0, -10.0]]), p, lim, dt),
                               [[0.0, -math.sqrt(93.75)]])
    # never more than |e| / dt
    np.testing.assert_allclose(sqrt_controller(np.array([[0.01, 0.0]]), np.array([100.0]),
                                               np.array([1e6]), dt), [[0.5, 0.0]])
    assert np.all(sqrt_controller(np.zeros((1, 2)), p, lim, dt) == 0.0)


def test_shape_velocity_first_steps_from_rest():
    """From rest toward (10, 0) with J = 5 m/s^3: a = J t, v = J t^2 / 2 (Euler steps)."""
    v, a = np.zeros((1, 2)), np.zeros((1, 2))
    lims = (np.array([10.0]), np.array([2.5]), np.array([5.0]))
    for _ in range(3):
        v, a = shape_velocity(np.array([[10.0, 0.0]]), v, a, *lims, 0.02)
    np.testing.assert_allclose(a, [[0.3, 0.0]])
    np.testing.assert_allclose(v, [[0.02 * (0.1 + 0.2 + 0.3), 0.0]])
    for _ in range(200):  # 4 s later: the acceleration is capped at 2.5 m/s^2
        v, a = shape_velocity(np.array([[10.0, 0.0]]), v, a, *lims, 0.02)
        assert np.hypot(*a[0]) <= 2.5 + 1e-12
    # a 15 m/s setpoint is flown at the 10 m/s limit
    for _ in range(500):
        v, a = shape_velocity(np.array([[15.0, 0.0]]), v, a, *lims, 0.02)
    np.testing.assert_allclose(v, [[10.0, 0.0]], atol=1e-6)


def test_corner_rule_hand_values():
    """ArduCopter's acceleration limit relative to the setpoint (A = 2.5): a 90-degree turn
    (across = along) is a plain length limit, a straight-line slew; in the reference's
    114-degree turn from (5, 0) toward (-4.16, 9.09) the across component is capped at
    A / sqrt(2) = 1.768 and the along one gets the rest: (-2.343, 0.872), 159.6 degrees
    (the reference: about (-2.4, 0.9) over its first 0.8 s); a zero setpoint: a length limit."""
    a_max = np.array([2.5])
    r = 2.5 / math.sqrt(2.0)
    np.testing.assert_allclose(_limit_corner(np.array([[0.0, 10.0]]), np.array([[-10.0, 10.0]]),
                                             a_max), [[-r, r]])
    sp = np.array([[10 * math.cos(2.0), 10 * math.sin(2.0)]])
    got = _limit_corner(sp, (sp - [[5.0, 0.0]]) * 10.0, a_max)
    np.testing.assert_allclose(got, [[-2.343077, 0.871775]], atol=1e-6)
    assert np.hypot(*got[0]) == pytest.approx(2.5)
    np.testing.assert_allclose(_limit_corner(np.zeros((1, 2)), np.array([[3.0, 4.0]]), a_max),
                               [[1.5, 2.0]])


def test_corner_shaping_holds_at_the_limit_while_pushing():
    """On a corner row a 15 m/s setpoint is flown at WPNAV_SPEED with the acceleration still
    at WPNAV_ACCEL toward it; on a 5 m/s setpoint the speed stays at 10 while that
    acceleration unwinds (A / J = 0.5 s), then falls; without corner the setpoint is capped
    and the acceleration is zero at the limit."""
    lims = (np.array([10.0]), np.array([2.5]), np.array([5.0]))
    for corner, acc_at_limit in ((np.array([True]), 2.5), (None, 0.0)):
        v, a = np.zeros((1, 2)), np.zeros((1, 2))
        for _ in range(1000):
            v, a = shape_velocity(np.array([[15.0, 0.0]]), v, a, *lims, 0.02, corner)
        np.testing.assert_allclose(v, [[10.0, 0.0]], atol=1e-6)
        assert a[0, 0] == pytest.approx(acc_at_limit, abs=1e-6)
    v, a = np.array([[10.0, 0.0]]), np.array([[2.5, 0.0]])
    speeds = []
    for _ in range(50):
        v, a = shape_velocity(np.array([[5.0, 0.0]]), v, a, *lims, 0.02, np.array([True]))
        speeds.append(v[0, 0])
    assert min(speeds[:24]) == pytest.approx(10.0) and speeds[-1] < 9.6


finite = st.floats(-40.0, 40.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(target=st.tuples(finite, finite), vel=st.tuples(finite, finite),
       acc=st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
       vmax=st.floats(0.0, 20.0), amax=st.floats(0.5, 15.0), jmax=st.floats(1.0, 80.0),
       steps=st.integers(1, 40), corner=st.booleans())
def test_shape_velocity_invariants(target, vel, acc, vmax, amax, jmax, steps, corner):
    """Finite; |a| <= accel_max once inside it; |da| <= jerk dt per step; |v| never grows
    beyond max(vel_max, |v| before); with and without ArduCopter's corner rule."""
    t = np.array([target])
    v = np.array([vel])
    a = np.array([acc])
    a *= min(1.0, amax / max(np.hypot(*a[0]), 1e-12))
    lims = (np.array([vmax]), np.array([amax]), np.array([jmax]))
    for _ in range(steps):
        before = float(np.hypot(*v[0]))
        v2, a2 = shape_velocity(t, v, a, *lims, 0.02, np.array([corner]))
        assert np.isfinite(v2).all() and np.isfinite(a2).all()
        assert np.hypot(*a2[0]) <= amax * (1 + 1e-9)
        assert np.hypot(*(a2 - a)[0]) <= jmax * 0.02 * (1 + 1e-9)
        assert np.hypot(*v2[0]) <= max(vmax, before) * (1 + 1e-9) + 1e-12
        v, a = v2, a2


def test_ideal_rows_unchanged_in_a_mixed_fleet():
    """The ideal airframe's rows fly exactly planner.dynamics.integrate, whatever the other
    rows fly."""
    homes = np.array([[0.0, 0.0], [0.0, 30.0]])
    fleet = Fleet(homes)
    fleet.set_airframe(AIRFRAMES["arducopter"], np.array([False, True]))
    for i in range(2):
        fleet.place(i, homes[i], 20.0, np.array([10.0, 0.0]))
        fleet.alt_cmd[i] = 20.0
    fleet.motion[:] = VEL
    fleet.v_cmd[:] = [[8.0, 6.0], [8.0, 6.0]]
    p, s, y = fleet.pos.copy(), fleet.speed.copy(), fleet.yaw.copy()
    cfg = fleet._cfg
    for _ in range(25):
        p, s, y = integrate(p, s, y, fleet.v_cmd, cfg, duration=fleet.airframe.dt)
        fleet.step()
    assert np.array_equal(fleet.pos[0], p[0]) and fleet.speed[0] == s[0]
    assert fleet.speed[1] < 10.0 + 1e-9  # the shaped row: held at WPNAV_SPEED's default


# ---------------------------------------------------------------------- as parameters
def _sim(autopilot="ardupilot", airframe=None):
    return Simulator(SimConfig(count=1, gcs=None, autopilot=autopilot, airframe_name=airframe,
                               airborne=True, velocities=((0.0, 0.0),)))


class _Channel:
    def __init__(self):
        self.sent = []
        self.streams = None

    def send(self, msg):
        self.sent.append(msg)


def _param_set(sim, name, value):
    msg = M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    msg.pack(M.MAVLink(None, srcSystem=255, srcComponent=190))
    out = []
    sim.vehicles[0]._emit = out.append
    sim.vehicles[0].handle(msg, _Channel())
    return [m for m in out if m.get_type() == "PARAM_VALUE"]


def test_defaults_follow_the_autopilot():
    assert _sim().airframe.name == "arducopter"
    assert _sim("px4").airframe.name == "px4"
    assert _sim(airframe="ideal").airframe.name == "ideal"
    f = _sim().fleet
    assert (f.vel_lim[0], f.acc_lim[0], f.jerk_lim[0]) == (10.0, 2.5, 5.0)
    f = _sim("px4").fleet
    assert (f.vel_lim[0], f.acc_lim[0], f.jerk_lim[0]) == (12.0, 3.0, 4.0)


@pytest.mark.parametrize("autopilot,name,value,si,attr", [
    ("ardupilot", "WPNAV_SPEED", 1500.0, 15.0, "vel_lim"),
    ("ardupilot", "WPNAV_ACCEL", 400.0, 4.0, "acc_lim"),
    ("ardupilot", "PSC_JERK_XY", 8.0, 8.0, "jerk_lim"),
    ("px4", "MPC_XY_VEL_MAX", 15.0, 15.0, "vel_lim"),
    ("px4", "MPC_ACC_HOR", 5.0, 5.0, "acc_lim"),
    ("px4", "MPC_JERK_AUTO", 10.0, 10.0, "jerk_lim"),
])
def test_limit_parameters_set_over_mavlink(autopilot, name, value, si, attr):
    sim = _sim(autopilot)
    [pv] = _param_set(sim, name, value)
    assert pv.param_value == value
    assert getattr(sim.fleet, attr)[0] == si


@pytest.mark.parametrize("autopilot,name,bad", [
    ("ardupilot", "WPNAV_ACCEL", 1000.0), ("ardupilot", "PSC_JERK_XY", 0.0),
    ("ardupilot", "WPNAV_SPEED", float("nan")), ("px4", "MPC_XY_VEL_MAX", 25.0),
    ("px4", "MPC_ACC_HOR", float("inf")), ("px4", "MPC_JERK_AUTO", -1.0),
])
def test_limit_parameters_out_of_range_refused(autopilot, name, bad):
    sim = _sim(autopilot)
    before = (sim.fleet.vel_lim[0], sim.fleet.acc_lim[0], sim.fleet.jerk_lim[0])
    old = sim.vehicles[0].params.values[name]
    [pv] = _param_set(sim, name, bad)
    assert pv.param_value == old  # PARAM_VALUE with the unchanged value
    assert (sim.fleet.vel_lim[0], sim.fleet.acc_lim[0], sim.fleet.jerk_lim[0]) == before


def test_raised_speed_limit_is_flown():
    sim = _sim()
    _param_set(sim, "WPNAV_SPEED", 1500.0)
    v = sim.vehicles[0]
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    for k in range(50 * 15):
        if k % 5 == 0:
            msg = M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, 15.0, 0, 0, 0, 0, 0, 0, 0)
            msg.pack(mav)
            v.handle(msg, None)
        sim.step()
        assert np.isfinite(sim.fleet.pos).all()
    assert sim.fleet.speed[0] == pytest.approx(15.0, abs=0.01)


def test_bad_airframe_names_refused():
    with pytest.raises(SimConfigError):
        SimConfig(count=1, airframe_name="quadplane")
    with pytest.raises(SimConfigError):
        SimConfig(count=1, autopilot="px4", airframe_name="arducopter")
    r = subprocess.run([sys.executable, "-m", "sim", "--airframe", "bogus"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--airframe" in lines[0] and "ideal" in lines[0]
