"""The bridge's lateness decisions (gcs.control.guard's overrun levels), hand-worked.

Pure functions only: no flight, no clock (nothing here asserts a wall-clock budget)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.control.guard import (
    CAUTION,
    HOLD,
    ON_TIME,
    OverrunStats,
    degrade_setpoints,
    flock_stalled,
    held_vehicles,
    overrun_level,
    sample_ages,
)
from gcs.control.loop import ControlConfig
from gcs.errors import GcsConfigError
from gcs.record.flightlog import FlightLog

CFG = ControlConfig()  # late_caution 0.05, late_hold 0.5, age_caution 0.5, age_hold 1.0


def test_sample_ages_take_the_downlink_off_and_never_go_negative():
    # tick instant 10.0 s; samples act from 9.8, 9.5 and 10.1 (newer than the instant);
    # round trip 0.2 s -> downlink 0.1 s: ages 0.2 - 0.1, 0.5 - 0.1, -0.2 -> 0
    ages = sample_ages(10.0, np.array([9.8, 9.5, 10.1]), 0.2)
    np.testing.assert_allclose(ages, [0.1, 0.4, 0.0])
    # before any TIMESYNC reply there is no downlink to take off
    np.testing.assert_allclose(sample_ages(10.0, np.array([9.8]), None), [0.2])


def test_levels_by_lateness():
    ages = np.array([0.1, 0.12, 0.15])  # on-time samples
    assert overrun_level(-0.002, ages, CFG) == ON_TIME  # the lead: sends a hair early
    assert overrun_level(0.05, ages, CFG) == ON_TIME  # the bound itself is on time
    assert overrun_level(0.051, ages, CFG) == CAUTION
    assert overrun_level(0.5, ages, CFG) == CAUTION
    assert overrun_level(0.501, ages, CFG) == HOLD  # more than ts late
    assert overrun_level(math.nan, ages, CFG) == HOLD  # unknown is not on time


def test_levels_by_the_median_age_not_one_vehicle():
    # one vehicle's 0.9 s sample does not slow the flock (median 0.15 s) ...
    assert overrun_level(0.0, np.array([0.1, 0.15, 0.9]), CFG) == ON_TIME
    # ... two of three at 0.6 s do (median 0.6 > 0.5)
    assert overrun_level(0.0, np.array([0.1, 0.6, 0.6]), CFG) == CAUTION
    assert overrun_level(0.0, np.array([]), CFG) == ON_TIME


def test_held_vehicles_are_those_older_than_two_ticks():
    held = held_vehicles(np.array([0.2, 1.0, 1.01, np.inf, np.nan]), CFG)
    assert held.tolist() == [False, False, True, True, True]


def test_a_flock_stalls_when_more_than_half_go_silent_together():
    assert not flock_stalled(1, 49)  # one link failing: that vehicle is left out
    assert not flock_stalled(24, 49)
    assert flock_stalled(25, 49)  # 25 of 49: the bridge or the clock, not 25 links
    assert not flock_stalled(1, 2) and flock_stalled(2, 3) and not flock_stalled(0, 0)


def test_degraded_setpoints():
    v = np.array([[10.0, 0.0], [12.0, 2.0], [8.0, -2.0]])  # mean (10, 0)
    held = np.array([False, True, False])
    none = np.zeros(3, dtype=bool)
    np.testing.assert_allclose(degrade_setpoints(v, ON_TIME, none, CFG), v)
    # caution: the common velocity x0.8 ((10, 0) -> (8, 0)), each row's difference kept
    np.testing.assert_allclose(degrade_setpoints(v, CAUTION, none, CFG),
                               [[8.0, 0.0], [10.0, 2.0], [6.0, -2.0]])
    # a held vehicle brakes at any level, and is not in the flock's mean
    np.testing.assert_allclose(degrade_setpoints(v, ON_TIME, held, CFG),
                               [[10.0, 0.0], [0.0, 0.0], [8.0, -2.0]])
    # the mean of rows 0 and 2 is (9, -1): each row less 0.2 (9, -1) = (1.8, -0.2)
    np.testing.assert_allclose(degrade_setpoints(v, CAUTION, held, CFG),
                               [[8.2, 0.2], [0.0, 0.0], [6.2, -1.8]])
    np.testing.assert_allclose(degrade_setpoints(v, HOLD, held, CFG), np.zeros((3, 2)))
    np.testing.assert_allclose(degrade_setpoints(v, CAUTION, np.ones(3, bool), CFG),
                               np.zeros((3, 2)))
    assert v[0, 0] == 10.0  # the input is not changed


def test_caution_keeps_every_relative_velocity():
    rng = np.random.default_rng(3)
    v = rng.normal(10.0, 3.0, (49, 2))
    out = degrade_setpoints(v, CAUTION, np.zeros(49, dtype=bool), CFG)
    np.testing.assert_allclose(out[:, None] - out[None], v[:, None] - v[None], atol=1e-12)
    np.testing.assert_allclose(out.mean(axis=0), 0.8 * v.mean(axis=0))


def test_other_bounds_change_the_decisions():
    cfg = ControlConfig(late_caution=0.1, late_hold=0.2, age_caution=0.3, age_hold=0.4,
                        caution_speed=0.5)
    assert overrun_level(0.08, np.array([0.1]), cfg) == ON_TIME
    assert overrun_level(0.15, np.array([0.1]), cfg) == CAUTION
    assert overrun_level(0.25, np.array([0.1]), cfg) == HOLD
    assert overrun_level(0.0, np.array([0.35]), cfg) == CAUTION
    assert held_vehicles(np.array([0.35, 0.45]), cfg).tolist() == [False, True]
    np.testing.assert_allclose(degrade_setpoints([[10.0, 0.0], [10.0, 2.0]], CAUTION,
                                                 [False, False], cfg),
                               [[5.0, -0.5], [5.0, 1.5]])  # mean (10, 1) -> (5, 0.5)


@pytest.mark.parametrize("kw", [dict(late_caution=-0.1), dict(late_hold=math.nan),
                                dict(late_caution=0.3, late_hold=0.2),
                                dict(age_caution=2.0, age_hold=1.0), dict(caution_speed=0.0),
                                dict(caution_speed=1.5), dict(caution_margin=-1.0)])
def test_bad_bounds_are_refused(kw):
    with pytest.raises(GcsConfigError):
        ControlConfig(**kw)


def test_stats_count_every_degradation():
    st = OverrunStats(caution_ticks=3, hold_ticks=1, held_vehicles=4)
    assert st.degradations == 8
    assert st.as_dict()["degradations"] == 8


def test_the_flight_log_keeps_the_lateness_when_truncated():
    log = FlightLog.empty([1, 2], 4, np.zeros((0, 3)), 0.5)
    assert log.late.shape == (4,) and (log.level == -1).all()
    log.late[:2], log.level[:2] = [0.01, 0.07], [ON_TIME, CAUTION]
    short = log.truncated(2)
    assert short.late.tolist() == [0.01, 0.07] and short.level.tolist() == [0, 1]


class _Fleet:
    """The fleet's event sink alone."""

    def __init__(self):
        self.events = []

    def event(self, kind, sysid, text, level="info"):
        self.events.append((kind, text, level))


def _controller():
    from types import SimpleNamespace

    from gcs.control.loop import FlockController
    from gcs.mavlink.clock import Clock
    from planner.config import FlockConfig
    from planner.scenario import load_scenario
    fleet = _Fleet()
    c = FlockController(fleet, Clock(), load_scenario("paper-5"), None, FlockConfig(),
                        ControlConfig(), np.random.default_rng(0))
    return c, fleet, [SimpleNamespace(sysid=i + 1) for i in range(3)]


def test_an_episode_is_one_event_in_and_one_out_and_every_tick_is_counted():
    c, fleet, vs = _controller()
    ok, none = np.array([0.1, 0.1, 0.1]), np.zeros(3, dtype=bool)
    # levels tick by tick: a flapping caution (0 1 1 0 1), then 4 on time end the episode
    for t, level in enumerate([ON_TIME, CAUTION, CAUTION, ON_TIME, CAUTION] + [ON_TIME] * 4):
        c._count_overrun(t, t * 0.5, level, 0.08 if level else 0.0, ok, none, vs)
    texts = [text for kind, text, _ in fleet.events if kind == "overrun"]
    assert len(texts) == 2
    assert texts[0].startswith("late at t = 0.5 s: sends 80 ms past the tick, median sample "
                               "100 ms old: caution (planned for the late sends, the "
                               "flock's speed x0.8, silent vehicles kept 2 m further clear)")
    assert texts[1] == "back on time at t = 4.0 s (degraded since t = 0.5 s)"
    st = c.overrun_stats
    assert (st.caution_ticks, st.hold_ticks, st.held_vehicles, st.episodes) == (3, 0, 0, 1)
    assert st.late_max_s == pytest.approx(0.08) and st.age_max_s == pytest.approx(0.1)


def test_a_held_vehicle_and_a_hold_are_counted_and_named():
    c, fleet, vs = _controller()
    ages = np.array([0.1, 1.4, 0.1])
    c._count_overrun(0, 0.0, ON_TIME, 0.0, ages, held_vehicles(ages, c.cfg), vs)
    c._count_overrun(1, 0.5, HOLD, 0.6, ages, held_vehicles(ages, c.cfg), vs)
    texts = [text for _, text, _ in fleet.events]
    assert texts[0].endswith("silent vehicles kept 2 m further clear); vehicles 2 held "
                             "(samples older than 1 s)")
    assert "hold (zero velocity to every vehicle, the plan not flown)" in texts[1]
    st = c.overrun_stats
    # the held vehicle-tick, then a hold tick (every vehicle held: not counted twice)
    assert (st.caution_ticks, st.hold_ticks, st.held_vehicles, st.episodes) == (0, 1, 1, 1)
    assert st.degradations == 2
