"""gcs.control.predict: TIMESYNC delay estimates, the setpoint history, the state prediction, and
the closed loop it fixes (paper-49 at 200 ms each way)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control.predict import MAX_BACK, MAX_WINDOW, Commanded, propagate
from gcs.mavlink.timesync import TimeSync
from planner.config import FlockConfig
from planner.dynamics import integrate, speed_yaw_of, velocity_of
from planner.kernels import integrate_fast
from planner.metrics import min_pair_distance
from planner.runner import plan_tick
from planner.scenario import load_scenario

CFG = FlockConfig()


# ---------------------------------------------------------------------------- TimeSync
def test_timesync_phi_is_the_vehicle_stamp_minus_the_send_time():
    ts = TimeSync()
    # sent at bridge 1.0 s, stamped by the vehicle at 101.25 s, back at bridge 1.4 s
    assert ts.add(101_250_000_000, 1_000_000_000, now=1.4)
    assert ts.phi == pytest.approx(100.25) and ts.rtt == pytest.approx(0.4)
    # a later sample delayed by queueing (phi 100.4): the mean of two, the smallest and
    # the largest round trip
    assert ts.add(102_400_000_000, 2_000_000_000, now=2.5)
    assert ts.phi == pytest.approx(100.325) and ts.rtt == pytest.approx(0.4)
    assert ts.rtt_max == pytest.approx(0.5)
    # a third (phi 100.3): less the largest and the smallest, the middle one
    assert ts.add(103_300_000_000, 3_000_000_000, now=3.4)
    assert ts.phi == pytest.approx(100.3)


def test_timesync_keeps_the_last_eight_and_rejects_what_is_not_a_reply():
    ts = TimeSync()
    assert not ts.add(0, 1_000_000_000, now=1.1)            # a request, not a reply
    assert not ts.add(5_000_000_000, 0, now=1.1)            # not one of ours
    assert not ts.add(5_000_000_000, 2_000_000_000, now=1.0)  # answered before it was sent
    assert not ts.add(5_000_000_000, 1_000_000_000, now=20.0)  # a 19 s round trip
    assert ts.phi is None and ts.rtt is None
    # lockstep: answered within the instant it was sent (the request's stamp is 1 ns on)
    assert ts.add(1_000_000_000, 1_000_000_001, now=1.0) and ts.rtt == 0.0
    assert ts.phi == pytest.approx(0.0, abs=1e-8)
    ts = TimeSync()
    phis = [9.0, 1.0, 2.0, 2.5, 2.0, 1.5, 3.0, 2.5, 2.0]
    for k, phi in enumerate(phis):
        sent = 10.0 + k
        ts.add(int((sent + phi) * 1e9), int(sent * 1e9), now=sent + 0.1 + 0.01 * k)
    # 9.0 has aged out; of the last 8 the largest (3.0) and the smallest (1.0) are dropped
    assert len(ts.phis) == 8 and ts.phi == pytest.approx(np.mean([2.0, 2.5, 2.0, 1.5,
                                                                  2.5, 2.0]))
    assert ts.rtt == pytest.approx(0.11) and ts.rtt_max == pytest.approx(0.18)
    ts.add(int((20.0 + 50.0) * 1e9), int(20.0 * 1e9), now=20.1)  # one wild reply
    # 1.0 has aged out: 1.5 and the wild 50.0 are dropped now
    assert ts.phi == pytest.approx(np.mean([2.0, 2.5, 2.0, 3.0, 2.5, 2.0]))


# ---------------------------------------------------------------------------- Commanded
def test_commanded_history_by_slot_with_gaps():
    c = Commanded(keep=2)
    c.record(1.0, [0, 2], np.array([[1.0, 2.0], [3.0, 4.0]]))
    c.record(1.5, [2], np.array([[5.0, 6.0]]))
    times, targets = c.history([2, 0])
    assert times.tolist() == [1.0, 1.5]
    assert targets[0].tolist() == [[3.0, 4.0], [1.0, 2.0]]
    assert targets[1, 0].tolist() == [5.0, 6.0] and np.isnan(targets[1, 1]).all()
    c.record(2.0, [0], np.array([[7.0, 8.0]]))
    assert c.history([0])[0].tolist() == [1.5, 2.0]          # keeps the last two
    c.clear()
    times, targets = c.history([0, 2])
    assert len(c) == 0 and times.shape == (0,) and targets.shape == (0, 2, 2)


# ---------------------------------------------------------------------------- propagate
def test_no_history_flies_straight_at_the_sampled_velocity():
    # 10 m/s North and 6 m/s East (yaw pi/2), 0.4 s and 0.25 s to go: hand-worked
    p, s, a = propagate(np.array([[0.0, 0.0], [5.0, 5.0]]), np.array([10.0, 6.0]),
                        np.array([0.0, math.pi / 2]), np.array([0.6, 0.75]), np.zeros(0),
                        np.zeros((0, 2, 2)), 1.0, CFG)
    assert np.allclose(p, [[4.0, 0.0], [5.0, 6.5]], atol=1e-12)
    assert np.allclose(s, [10.0, 6.0]) and np.allclose(a, [0.0, math.pi / 2])


def test_a_hovering_vehicle_flies_straight_not_at_v_min():
    # 0.3 m/s East is below V_min = 5 m/s: eq 1 would fly it at 5 m/s; it moves 0.3 * 0.5
    p, s, _ = propagate(np.zeros((1, 2)), np.array([0.3]), np.array([math.pi / 2]),
                        np.array([0.0]), np.array([0.0]), np.array([[[10.0, 0.0]]]), 0.5, CFG)
    assert np.allclose(p, [[0.0, 0.15]]) and s[0] == pytest.approx(0.3)


def _state(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(n, 2)) * 20, rng.uniform(6, 14, n), rng.uniform(-3, 3, n),
            rng.normal(size=(n, 2)) * 8, rng.normal(size=(n, 2)) * 8)


def test_one_setpoint_over_the_window_is_eq_1_integrated():
    p, v, a, t1, _ = _state(6, 0)
    cfg = CFG.replace(substeps=8)
    got = propagate(p, v, a, np.full(6, 2.0), np.array([1.9]), t1[None], 2.4, cfg,
                    max_step=0.05)  # 8 steps of 0.05 s: the same RK4 as integrate's
    want = integrate(p, v, a, t1, cfg, duration=0.4)
    for g, w in zip(got, want, strict=True):
        assert np.allclose(g, w, atol=1e-12)


def test_two_setpoints_each_vehicle_from_its_own_sample():
    p, v, a, t1, t2 = _state(4, 1)
    start = np.array([0.0, 0.1, 0.3, 0.45])        # bridge s: when sent setpoints reach it
    got = propagate(p, v, a, start, np.array([-0.2, 0.2]), np.stack([t1, t2]), 0.6, CFG,
                    max_step=1e-3)
    for i in range(4):  # the oracle: eq 1 integrated segment by segment, vehicle by vehicle
        q, w, b = p[i:i + 1], v[i:i + 1], a[i:i + 1]
        if start[i] < 0.2:
            q, w, b = integrate(q, w, b, t1[i:i + 1], CFG, duration=0.2 - start[i])
        q, w, b = integrate(q, w, b, t2[i:i + 1], CFG, duration=0.6 - max(start[i], 0.2))
        assert np.allclose(got[0][i], q[0], atol=1e-6)
        assert np.allclose(got[1][i], w[0], atol=1e-6) and np.allclose(got[2][i], b[0],
                                                                       atol=1e-6)


def test_a_missing_setpoint_keeps_the_velocity_and_the_window_is_bounded():
    p, v, a, t1, _ = _state(2, 2)
    t1[1] = np.nan                                  # vehicle 1 was not sent one
    got = propagate(p, v, a, np.array([-100.0, 5.0]), np.array([0.0]), t1[None], 1.0, CFG,
                    max_step=1e-3)
    # vehicle 0's window is cut to MAX_WINDOW = 2 s: straight from -1 s to 0 s, then t1
    straight = p[:1] + velocity_of(v[:1], a[:1]) * (MAX_WINDOW - 1.0)
    q, w, b = integrate(straight, v[:1], a[:1], t1[:1], CFG, duration=1.0)
    want = integrate(p[:1], v[:1], a[:1], t1[:1], CFG, duration=1.0)
    assert np.allclose(got[0][0], q[0], atol=1e-6) and got[1][0] == pytest.approx(w[0])
    assert not np.allclose(got[0][0], want[0][0], atol=1e-3)  # the 99 s before were cut
    # vehicle 1's sample (5.0) is newer than the end (1.0): carried back straight, 0.5 s
    assert np.allclose(got[0][1], p[1] - velocity_of(v[1], a[1]) * MAX_BACK)
    assert got[1][1] == v[1]


def _random_case(seed: int, n: int, m: int, yaw: float, times: tuple[float, float],
                 target: float, start: tuple[float, float]):
    """n samples (positions 100 m apart, speeds 0..V_max, yaw within +-``yaw``), m setpoint
    ticks in ``times`` (targets of scale ``target`` m/s, a fifth NaN) and each sample's
    start in ``start``: (p, v, a, start, times, targets)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 2)) * 100
    v = rng.uniform(0.0, CFG.v_max, n)
    a = rng.uniform(-yaw, yaw, n)
    t = np.sort(rng.uniform(*times, m))
    targets = rng.normal(size=(m, n, 2)) * target
    targets[rng.random((m, n)) < 0.2] = np.nan
    return p, v, a, rng.uniform(*start, n), t, targets


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 8), st.integers(0, 3), st.floats(-1.0, 3.0), st.integers(0, 10_000))
def test_prediction_is_finite_and_within_the_speed_limits(n, m, span, seed):
    p, v, a, start, times, targets = _random_case(seed, n, m, yaw=10.0, times=(-2.0, 1.0),
                                                  target=30.0, start=(-3.0, 1.0))
    pp, vv, aa = propagate(p, v, a, start, times, targets, span, CFG)
    assert np.isfinite(pp).all() and np.isfinite(vv).all() and np.isfinite(aa).all()
    flown = (v >= CFG.v_min * 0.9) & (start < span)  # eq 1 integrated (not straight lines)
    assert np.all((vv[flown] >= CFG.v_min) & (vv[flown] <= CFG.v_max))
    assert np.array_equal(vv[~flown], v[~flown])
    assert np.all((aa >= -math.pi) & (aa <= math.pi))
    assert np.all(np.hypot(*(pp - p).T) <= CFG.v_max * MAX_WINDOW + 1e-9)


# ---------------------------------------------------------------------------- closed loop
def _delayed_flight(uplink: float, downlink: float, predict: bool) -> float:
    """paper-49 with the shipped network, the airframe of eq 1 (no snapping, as the
    simulator), a sample ``uplink`` s old at each tick and setpoints acting ``downlink``
    s after it; returns the minimum pair distance over a 0.05 s grid, m."""
    from planner.planners import load_weights_planner

    sc = load_scenario("paper-49")
    cfg = CFG.replace(ts=sc.ts)
    net, rng = load_weights_planner(None), np.random.default_rng(0)
    dt = 0.05
    per_tick, up, down = round(sc.ts / dt), round(uplink / dt), round(downlink / dt)
    pos, vel = sc.initial_state(rng)
    speed, yaw = speed_yaw_of(vel)
    applied = vel.copy()
    past = [(pos, speed, yaw)]                     # the true state at every grid point
    pending: list[tuple[int, np.ndarray]] = []     # (grid step it acts from, v*)
    sent = Commanded()
    obstacle, closest = -1, math.inf
    for i in range(sc.steps * per_tick):
        t = i * dt
        if i % per_tick == 0:
            sp, ss, sy = past[max(0, i - up)]
            if predict:
                sample_t = max(0, i - up) * dt
                times, targets = sent.history(range(len(sp)))
                sp, ss, sy = propagate(sp, ss, sy, np.full(len(sp), sample_t - downlink),
                                       times, targets, t, cfg)
            tick = plan_tick(sc, t, sp, velocity_of(ss, sy), obstacle, net, cfg, rng, ss, sy)
            obstacle = tick.obstacle
            sent.record(t, range(len(sp)), tick.v_target)
            pending.append((i + down, tick.v_target))
        while pending and pending[0][0] <= i:
            applied = pending.pop(0)[1]
        pos, speed, yaw = integrate_fast(pos, speed, yaw, applied, cfg, duration=dt)
        past.append((pos, speed, yaw))
        closest = min(closest, min_pair_distance(pos[None]))
    return closest


def test_prediction_keeps_the_49_uav_crossing_apart_at_200_ms_each_way():
    """Without the prediction 0.2 s each way brings pairs together in the eq-23 crossing;
    with it the loop is the undelayed one shifted in time."""
    assert _delayed_flight(0.2, 0.2, predict=True) > CFG.d_ii + 1.0
    assert _delayed_flight(0.2, 0.2, predict=False) < CFG.d_ii


def test_commanded_history_since_keeps_only_the_setpoints_that_still_act():
    c = Commanded()
    for k in range(5):
        c.record(0.5 * k, [0], np.array([[float(k), 0.0]]))
    times, targets = c.history([0], since=1.2)     # the tick of 1.0 s still acts at 1.2 s
    assert times.tolist() == [1.0, 1.5, 2.0] and targets[:, 0, 0].tolist() == [2.0, 3.0, 4.0]
    assert c.history([0], since=-1.0)[0].tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert np.isnan(c.history([9])[1]).all()        # a slot never sent one


def test_compiled_rows_agree_with_the_numpy_oracle():
    from planner.kernels import integrate_rows, integrate_rows_numpy
    p, v, a, t1, _ = _state(30, 5)
    d = np.random.default_rng(6).uniform(0.0, 0.7, 30)
    d[3] = 0.0
    got = integrate_rows(p, v, a, t1, d, CFG, max_step=0.01)
    for k in range(30):  # row by row, each its own step count: the same arithmetic
        want = integrate_rows_numpy(p[k:k + 1], v[k:k + 1], a[k:k + 1], t1[k:k + 1],
                                    d[k:k + 1], CFG, max_step=0.01)
        for g, w in zip(got, want, strict=True):
            assert np.allclose(g[k], w[0], atol=1e-9)
    common = integrate_rows_numpy(p, v, a, t1, d, CFG, max_step=0.01)  # one step count
    assert np.abs(common[0] - got[0]).max() < 1e-3
    one = integrate(p[:1], v[:1], a[:1], t1[:1], CFG.replace(substeps=70), duration=d[0])
    q = integrate_rows_numpy(p[:1], v[:1], a[:1], t1[:1], d[:1], CFG, max_step=d[0] / 70)
    assert np.allclose(one[0], q[0], atol=1e-12)   # the same arithmetic as eq 1's integrate


def test_sample_start_is_the_vehicle_stamp_less_phi_within_a_round_trip_of_arrival():
    from pymavlink.dialects.v20 import ardupilotmega as M

    from gcs.mavlink.clock import Clock
    from gcs.mavlink.fleet import Fleet

    fleet = Fleet(Clock())
    link = type("L", (), {"name": "l", "send": lambda *a: None})()
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     0, 0, 0, 3)
    hb._header = M.MAVLink_header(hb.id, srcSystem=1, srcComponent=1)
    v = fleet.handle(link, ("127.0.0.1", 1), hb)
    s = v.slot
    fleet.t_pos[s], v.time_boot = 10.0, 109.8        # arrived at 10.0; stamped 109.8
    assert fleet.sample_start([v])[0] == 10.0        # no TIMESYNC yet: the arrival
    v.timesync.add(int(100.1e9), int(5.0e9), now=5.4)  # phi 95.1, round trip 0.4
    assert fleet.sample_start([v])[0] == 10.0        # 109.8 - 95.1 = 14.7: after arrival
    v.time_boot = 104.8                              # 104.8 - 95.1 = 9.7: as measured
    assert fleet.sample_start([v])[0] == pytest.approx(9.7)
    v.time_boot = 100.0                              # 4.9: older than a round trip allows
    assert fleet.sample_start([v])[0] == pytest.approx(10.0 - 0.4 - 0.05)
    v.timesync.add(int(100.2e9), int(6.0e9), now=6.9)  # phi 94.2, a 0.9 s round trip
    assert fleet.sample_start([v])[0] == pytest.approx(10.0 - 0.9 - 0.05)  # the longest
    v.time_boot = 104.0                              # 104.0 - median(95.1, 94.2) = 9.35
    assert fleet.sample_start([v])[0] == pytest.approx(9.35)


def test_sample_start_in_lockstep_is_the_stamp_less_phi_even_after_the_arrival():
    """In lockstep a frame is read while the clock still shows the simulator's previous
    report: its arrival (here 0.08 s before its instant) bounds nothing; the stamp less
    phi is the instant, never past the clock's present."""
    from pymavlink.dialects.v20 import ardupilotmega as M

    from gcs.mavlink.clock import Clock
    from gcs.mavlink.fleet import Fleet

    clock = Clock(lockstep=True)
    fleet = Fleet(clock)
    link = type("L", (), {"name": "l", "send": lambda *a: None})()
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     0, 0, 0, 3)
    hb._header = M.MAVLink_header(hb.id, srcSystem=1, srcComponent=1)
    v = fleet.handle(link, ("127.0.0.1", 1), hb)
    clock.advance(0.0)
    clock.advance(20.0)                                  # the clock reads 20.0 s
    fleet.t_pos[v.slot], v.time_boot = 19.84, 19.92
    assert fleet.sample_start([v])[0] == 19.84           # no TIMESYNC yet: the arrival
    assert v.timesync.add(int(1.0e9), int(1.0e9) + 1, now=1.0)  # answered in its instant
    assert fleet.sample_start([v])[0] == pytest.approx(19.92)
    v.time_boot = 20.3                                   # never past the present
    assert fleet.sample_start([v])[0] == pytest.approx(20.0)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 12), st.integers(0, 4), st.integers(0, 10_000))
def test_the_one_call_kernel_flies_as_the_piecewise_oracle(n, m, seed):
    p, v, a, start, times, targets = _random_case(seed, n, m, yaw=3.0, times=(-1.5, 1.0),
                                                  target=12.0, start=(-2.5, 1.2))
    fast = propagate(p, v, a, start, times, targets, 1.0, CFG)
    slow = propagate(p, v, a, start, times, targets, 1.0, CFG, piecewise=True)
    for f, s in zip(fast, slow, strict=True):
        assert np.allclose(f, s, atol=1e-9), (f, s)


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 10), st.integers(0, 4), st.integers(0, 10_000), st.booleans())
def test_each_row_may_end_at_its_own_instant(n, m, seed, piecewise):
    p, v, a, start, times, targets = _random_case(seed, n, m, yaw=3.0, times=(-1.5, 1.0),
                                                  target=12.0, start=(-2.5, 1.2))
    ends = np.random.default_rng(seed + 1).uniform(-0.5, 1.5, n)
    got = propagate(p, v, a, start, times, targets, ends, CFG, piecewise=piecewise)
    for i in range(n):  # the oracle: each row alone, to its own scalar end
        want = propagate(p[i:i + 1], v[i:i + 1], a[i:i + 1], start[i:i + 1], times,
                         targets[:, i:i + 1], float(ends[i]), CFG, piecewise=True)
        for g, w in zip(got, want, strict=True):
            assert np.allclose(g[i], w[0], atol=1e-9), (i, g[i], w[0])


# ---------------------------------------------------------------------------- residual
def test_the_residual_is_a_new_sample_s_distance_from_its_prediction():
    """Straight north at 10 m/s, sent its own velocity: predicted 5 m on after 0.5 s; the
    new samples lie 0.3 m east of that (residual 0.3), on it (0), or come from a vehicle
    without TIMESYNC before (no base: NaN) or without a new sample (NaN)."""
    from types import SimpleNamespace

    from gcs.control.loop import ControlConfig, FlockController
    from gcs.mavlink.clock import Clock

    ctl = FlockController(None, Clock(), load_scenario("paper-5"), None, CFG,
                          ControlConfig(predict=False), np.random.default_rng(0))
    timed = [SimpleNamespace(slot=s, autopilot="generic", timesync=SimpleNamespace(phi=0.01))
             for s in range(3)]
    untimed = SimpleNamespace(slot=3, autopilot="generic", timesync=SimpleNamespace(phi=None))
    fresh = [*timed, untimed]
    north = np.zeros(4)
    ctl._inputs = (fresh, np.zeros((4, 2)), np.full(4, 10.0), north, np.full(4, 1.0))
    assert np.isnan(ctl._residual(CFG)).all()  # the first tick: nothing to compare with
    ctl.commanded.record(1.2, range(4), np.tile([10.0, 0.0], (4, 1)))
    new = np.array([[5.0, 0.3], [5.0, 0.0], [0.0, 0.0], [5.0, 0.0]])
    ctl._inputs = (fresh, new, np.full(4, 10.0), north, np.array([1.5, 1.5, 1.0, 1.5]))
    got = ctl._residual(CFG)
    assert got[0] == pytest.approx(0.3, abs=1e-9) and got[1] == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(got[2]) and np.isnan(got[3])
    assert ctl.residuals == pytest.approx([0.3, 0.0], abs=1e-9)
