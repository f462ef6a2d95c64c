"""gcs.flight.capacity (bad input): a flight the machine did not hold says so, with why."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from gcs.flight.capacity import verdict, verdict_line


def _summary(**kw):
    s = {"ticks": 60, "missed_ticks": 0, "overrun": {"caution_ticks": 0, "hold_ticks": 0},
         "latency_ms_p99": 8.0, "speedup": 1.0, "clock_slip_s": 0.0,
         "setpoint_hz": 16.1, "setpoint_rate_hz": 10.0,
         "sim": {"achieved_speedup": 1.0, "lag_events": 0}}
    s.update(kw)
    return s


def test_a_held_flight():
    v = verdict(_summary())
    assert v["held"] and not v["reasons"]
    assert "held 49 vehicles" in verdict_line(v, 49)


def test_each_way_of_not_holding_is_named():
    v = verdict(_summary(missed_ticks=3, overrun={"caution_ticks": 2, "hold_ticks": 1},
                         latency_ms_p99=45.0, clock_slip_s=2.5, setpoint_hz=9.4,
                         sim={"achieved_speedup": 0.8, "lag_events": 4}))
    assert not v["held"]
    text = " ".join(v["reasons"])
    for part in ("3 ticks missed", "3 ticks flown degraded", "p99 45.0 ms",
                 "simulator at 0.80x", "slipped 4 times", "2.5 s behind",
                 "setpoints 9.4 Hz a vehicle < 10 Hz"):
        assert part in text, part
    line = verdict_line(v, 400)
    assert "did NOT hold 400" in line and "largest measured" in line


def test_lockstep_is_judged_by_the_speedup_it_kept():
    v = verdict(_summary(lockstep={"grants": 10}, latency_ms_p99=45.0,
                         sim={"achieved_speedup": 0.98, "lag_events": 0}))
    assert v["held"]  # no tick is late in lockstep: its wall latency is not the question
    v = verdict(_summary(lockstep={"grants": 10}, sim={"achieved_speedup": 0.78}))
    assert not v["held"] and "lockstep ran at 0.78x of 1x" in v["reasons"][0]
    assert verdict({"vehicles": 3}) is None


def test_a_lockstep_flight_slower_than_its_speedup_is_reported_while_flying():
    from gcs.control.loop import FlockController

    events = []
    clock = SimpleNamespace(slip=0.0, speedup=1.0, lockstep=True, t=0.0)
    clock.now = lambda: clock.t
    ctl = SimpleNamespace(clock=clock, _slip_reported=0.0, _pace=None, _pace_reported=1.0,
                          fleet=SimpleNamespace(event=lambda *a: events.append(a)))
    wall = [100.0]
    for _ in range(40):  # 0.5 mission s a tick, 0.7 wall s: 0.71x
        FlockController._watch_slip(ctl, clock.t, 250, wall[0])
        clock.t += 0.5
        wall[0] += 0.7
    assert len(events) == 1 and "0.71x of 1x" in events[0][2], events


def test_a_slipping_simulator_is_reported_while_flying():
    from gcs.control.loop import FlockController

    events = []
    ctl = SimpleNamespace(clock=SimpleNamespace(slip=0.0, speedup=1.0, lockstep=False),
                          _slip_reported=0.0, _pace=None, _pace_reported=1.0,
                          fleet=SimpleNamespace(event=lambda *a: events.append(a)))
    for slip in (0.1, 0.4, 0.7, 0.9, 1.3):
        ctl.clock.slip = slip
        FlockController._watch_slip(ctl, 10.0, 250, 0.0)
    assert len(events) == 2 and "slipping" in events[0][2] and "250 vehicles" in events[0][2]
    assert np.isclose(ctl._slip_reported, 1.3)
