"""Logs a person can read: a refusal repeated while retrying is one line per
vehicle and reason, the wait to arm is a progress line, and with no live table the
phases and the flight's progress go to the log. Unit tests with hand-worked values, a
property of the pair watch, and a flight of processes on 127.0.0.1 (speedup 10)."""

from __future__ import annotations

import logging
import math
import re
import subprocess
import sys

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.mavlink.fleet import Event
from gcs.record.progress import (
    PROGRESS,
    FlightProgress,
    PairWatch,
    RefusalLog,
    closest_pairs,
    log_event,
    pair_distances,
    reason_of,
    wait_line,
)


def test_reason_of_strips_the_autopilots_prefixes() -> None:
    assert reason_of("PreArm: Need Position Estimate") == "Need Position Estimate"
    assert reason_of("Arm: Need Position Estimate") == "Need Position Estimate"
    assert reason_of("Arming denied: Resolve system health failures first") == \
        "Resolve system health failures first"
    assert reason_of("  EKF3 IMU0 is using GPS ") == "EKF3 IMU0 is using GPS"


def test_refusal_log_first_per_vehicle_and_reason() -> None:
    r = RefusalLog()
    assert r.note(1, "PreArm: Need Position Estimate") is True
    assert r.note(1, "Arm: Need Position Estimate") is False  # the same reason
    assert r.note(2, "PreArm: Need Position Estimate") is True  # another vehicle
    assert r.note(1, "PreArm: Gyros inconsistent") is True  # another reason
    assert r.counts[(1, "Need Position Estimate")] == 2
    assert r.common([1, 2, 3]) in ("Gyros inconsistent", "Need Position Estimate")
    r.note(3, "PreArm: Need Position Estimate")
    assert r.common([1, 2, 3]) == "Need Position Estimate"  # 2 of 3 give it last
    assert r.common([7]) is None


def test_wait_line_reads_as_the_issue_asks() -> None:
    assert wait_line(5, 0, 12.4, "Need Position Estimate") == \
        "waiting for 5 vehicles to be ready to arm: 0/5, 12 s, Need Position Estimate"
    assert wait_line(1, 0, 3.0, None) == "waiting for 1 vehicle to be ready to arm: 0/1, 3 s"


def test_pair_distances_hand_worked() -> None:
    d = pair_distances(np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0]]))
    assert d[0, 1] == 5.0 and d[1, 0] == 5.0 and d[0, 2] == 1.0
    assert math.isclose(d[1, 2], math.hypot(3.0, 3.0))
    assert np.isinf(np.diag(d)).all()


def test_flight_progress_one_line_per_interval() -> None:
    now = [0.0]
    p = FlightProgress(180.0, every=5.0, wall=lambda: now[0])
    assert p.tick(0.0, 49, 6.0, 0.002) is None
    now[0] = 2.0
    assert p.tick(0.5, 49, 4.5, 0.004) is None
    now[0] = 5.0
    line = p.tick(1.0, 48, 5.0, 0.009)
    # min over the interval 4.5 m; latencies 2, 4, 9 ms: median 4, max 9
    assert line == ("t = 1.0 of 180 s: 48 vehicles, min distance 4.50 m, "
                    "tick latency median 4.0 ms, max 9.0 ms")
    now[0] = 10.0
    assert p.tick(1.5, 48, math.inf, math.nan) == \
        "t = 1.5 of 180 s: 48 vehicles, min distance -, no tick in the last 5 s"
    now[0] = 12.0
    assert p.poll(2.0) is None
    now[0] = 15.5  # no tick since: the line still comes, from the watch loop
    assert p.poll(9.0) == "t = 9.0 of 180 s: 48 vehicles, min distance -, no tick in the last 5 s"


def test_pair_watch_reports_a_pair_once_until_it_opens() -> None:
    w = PairWatch(2.0)
    ids = [4, 9, 11]
    far = pair_distances(np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]))
    close = pair_distances(np.array([[0.0, 0.0], [1.5, 0.0], [20.0, 0.0]]))
    assert w.update(ids, far) == []
    assert w.update(ids, close) == [(4, 9, 1.5)]
    assert w.update(ids, close) == []  # still close: not again
    assert w.update(ids, far) == []
    assert w.update(ids[::-1], close) == [(9, 11, 1.5)]  # order of sysids as given


@given(st.lists(st.booleans(), min_size=1, max_size=40))
def test_pair_watch_counts_each_closing(closes: list[bool]) -> None:
    """For one pair, reports = the number of times it goes from apart to closer than d."""
    w = PairWatch(2.0)
    reports = 0
    for c in closes:
        d = np.array([[np.inf, 1.0 if c else 3.0], [1.0 if c else 3.0, np.inf]])
        reports += len(w.update([1, 2], d))
    closings = sum(1 for i, c in enumerate(closes) if c and (i == 0 or not closes[i - 1]))
    assert reports == closings


def test_log_event_repeated_refusal_while_arming_is_one_info_line(caplog) -> None:
    refusals = RefusalLog(group_window=2.0)
    ev = Event(1.0, "statustext", 3, "vehicle 3: PreArm: Need Position Estimate", "error")
    again = Event(2.0, "statustext", 3, "vehicle 3: Arm: Need Position Estimate", "error")
    with caplog.at_level(logging.DEBUG, logger="gcs"):
        assert log_event(ev, refusals, {3}) is True
        assert log_event(again, refusals, {3}) is False  # not logged, not recorded
        crash = Event(2.5, "statustext", 3, "vehicle 3: Crash: Disarming", "error")
        assert log_event(crash, refusals, set()) is True  # not a refusal: an ERROR
        # a phase says what was held before it (vehicle 3's refusal, 2 s not yet past)
        assert log_event(Event(2.6, "flock", 0, "flocking 5 vehicles"), refusals, set())
        assert log_event(Event(3.0, "statustext", 3, "vehicle 3: EKF3 IMU0 is using GPS"),
                         refusals, {3})
        # before (or after) its arming attempts: a PreArm repeat is still not an ERROR
        assert log_event(Event(4.0, "statustext", 4, "vehicle 4: PreArm: Gyros not healthy",
                               "error"), refusals, set())
        assert not log_event(Event(34.0, "statustext", 4, "vehicle 4: PreArm: Gyros not "
                                   "healthy", "error"), refusals, set())
        for t in (1.0, 3.0):  # flapping: the second time is recorded, not a WARN again
            assert log_event(Event(t, "stale", 5, f"vehicle 5 left out of the plan at t = "
                                   f"{t:.1f} s (no fresh position)", "warning"), refusals, set())
    recs = [(r.name, r.levelname, r.getMessage()) for r in caplog.records]
    assert recs == [
        ("gcs", "ERROR", "vehicle 3: Crash: Disarming"),
        ("gcs.record.progress", "INFO", "vehicle 3: PreArm: Need Position Estimate (not ready "
         "to arm; retrying, repeats not shown)"),
        ("gcs.record.progress", "INFO", "flocking 5 vehicles"),
        ("gcs", "DEBUG", "vehicle 3: EKF3 IMU0 is using GPS"),
        # vehicle 4's first refusal at t = 4 is said when its window has passed: at t = 34
        ("gcs.record.progress", "INFO", "vehicle 4: PreArm: Gyros not healthy (not ready to "
         "arm; retrying, repeats not shown)"),
        ("gcs", "WARNING", "vehicle 5 left out of the plan at t = 1.0 s (no fresh position)"),
        ("gcs", "DEBUG", "vehicle 5 left out of the plan at t = 3.0 s (no fresh position)"),
    ]
    assert PROGRESS.parent.name == "gcs"


def _named(line: str) -> set[int]:
    """The sysids a progress line names: "vehicle 3: ..." or "vehicles 1-3, 5: ..."."""
    m = re.match(r"gcs: INFO: vehicles? ([\d, -]+):", line)
    ids: set[int] = set()
    for run in (m.group(1).split(", ") if m else []):
        a, _, b = run.partition("-")
        ids |= set(range(int(a), int(b or a) + 1))
    return ids


def test_refusals_of_several_vehicles_share_a_line_and_stay_counted(caplog) -> None:
    from gcs.mavlink.fleet import sysid_ranges
    r = RefusalLog(name_ids=sysid_ranges, group_window=2.0)
    with caplog.at_level(logging.INFO, logger="gcs"):
        for t, sysid in ((10.0, 1), (10.2, 2), (10.4, 3), (11.9, 5)):  # within 2 s of 10.0
            assert r.note(sysid, "Arm: Need Alt Estimate")
            r.hold(sysid, "Arm: Need Alt Estimate", t, " (retrying)")
            assert r.flush(t) == []  # the window of the first (10.0) has not passed
        assert r.flush(12.0) == ["vehicles 1-3, 5: Arm: Need Alt Estimate (retrying)"]
        r.note(4, "Arm: Need Alt Estimate")
        r.hold(4, "Arm: Need Alt Estimate", 12.5, " (retrying)")  # after the window: its own
        r.note(2, "PreArm: Need Alt Estimate")  # a repeat: counted, no line
        r.note(2, "PreArm: Compass not calibrated")
        r.hold(2, "PreArm: Compass not calibrated", 12.6)
        assert r.flush() == ["vehicle 4: Arm: Need Alt Estimate (retrying)",
                             "vehicle 2: PreArm: Compass not calibrated"]
    assert [rec.getMessage() for rec in caplog.records] == [
        "vehicles 1-3, 5: Arm: Need Alt Estimate (retrying)",
        "vehicle 4: Arm: Need Alt Estimate (retrying)",
        "vehicle 2: PreArm: Compass not calibrated"]
    # never dropped from the summary: every reason, its vehicles and how often it was heard
    assert r.summary() == [
        {"reason": "Arm: Need Alt Estimate", "vehicles": [1, 2, 3, 4, 5], "times": 6},
        {"reason": "PreArm: Compass not calibrated", "vehicles": [2], "times": 1}]


def test_flight_log_without_a_terminal_tells_what_happens(tmp_path) -> None:
    """5 simulated ArduPilot vehicles that refuse to arm for their first 60 s (EKF
    warm-up), stderr to a pipe: each vehicle's refusal appears once per reason, a waiting
    line reports the wait, the phases are in order, flight progress lines come, and
    nothing is an ERROR."""
    scen = tmp_path / "short.toml"
    from flight_files import short_scenario
    scen.write_text(short_scenario(60.0, 300.0))
    res = subprocess.run([sys.executable, "-m", "gcs", "--sitl", "5", "--speedup", "10",
                          "--scenario", str(scen), "--planner", "fixed", "--alt", "5",
                          "--arm-timeout", "120", "--no-record",
                          "--sim-arg=--ekf-delay=60"],
                         capture_output=True, text=True, timeout=300)
    err = res.stderr
    assert res.returncode == 0, err[-3000:]
    assert "ERROR" not in err, err
    refusals = [ln for ln in err.splitlines() if "retrying" in ln and ln.startswith(
        ("gcs: INFO: vehicle ", "gcs: INFO: vehicles "))]
    for sysid in (1, 2, 3, 4, 5):
        mine = [ln for ln in refusals if sysid in _named(ln)]
        assert 1 <= len(mine) <= 2, mine  # one per reason (mode change, arming)
        assert len({ln.split(": ", 3)[-1] for ln in mine}) == len(mine)
    # the five vehicles refuse together, for the same reasons: one line a reason
    assert any(_named(ln) == {1, 2, 3, 4, 5} for ln in refusals), refusals
    assert len(refusals) <= 4, refusals
    # the summary keeps every reason, with its vehicles and how often it was heard
    heard = re.findall(r"not ready +vehicles? ([\d, -]+): .* \(heard (\d+) times\)",
                       res.stdout)
    assert heard and any(ids == "1-5" and int(n) >= 5 for ids, n in heard), res.stdout
    assert re.search(r"waiting for 5 vehicles to be ready to arm: 0/5, \d+ s, .*position", err,
                     re.IGNORECASE), err
    phases = ["telemetry streams set on 5 vehicles", "discovered 5 vehicles",
              "armed: 5 of 5 vehicles", "airborne: 5 of 5 vehicles", "flocking 5 vehicles",
              "landing 5 vehicles", "landed: 5 of 5 vehicles disarmed"]
    at = [err.find(p) for p in phases]
    assert -1 not in at, list(zip(phases, at, strict=True))
    assert at[1:] == sorted(at[1:]), list(zip(phases, at, strict=True))
    assert re.search(r"t = [\d.]+ of 60 s: 5 vehicles, min distance [\d.]+ m, tick latency "
                     r"median [\d.]+ ms, max [\d.]+ ms", err), err
    assert len(err.splitlines()) < 40, err  # not hundreds


def test_setpoint_turned_away_is_one_warning_per_vehicle() -> None:
    from types import SimpleNamespace

    from gcs.control.guard import GuardStats, report_cleared
    events = []
    fleet = SimpleNamespace(event=lambda *a: events.append(a))
    vs = [SimpleNamespace(sysid=s) for s in (4, 5, 6)]
    stats = GuardStats()
    report_cleared(fleet, vs, np.array([True, False, True]), 12.0, stats)
    report_cleared(fleet, vs, np.array([True, True, False]), 12.5, stats)
    assert [(e[0], e[1], e[3]) for e in events] == [("planner-guard", 4, "warning"),
                                                     ("planner-guard", 6, "warning"),
                                                     ("planner-guard", 5, "warning")]
    assert events[0][2] == ("vehicle 4: setpoint turned away from a silent vehicle's "
                            "predicted stop at t = 12.0 s")


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 80), st.floats(1.0, 200.0),
       st.booleans())
def test_closest_pairs_from_a_tree_are_the_distance_matrix_s(seed, n, spread, twins):
    """The tick's collision watch (k-d tree) against the (N, N) matrix it replaced: the
    same closest distance and the same pairs under D_II, coincident vehicles included."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, spread, (n, 2))
    if twins and n > 3:
        pos[3] = pos[1]                      # two vehicles on one point
        pos[2] = pos[0] + [2.0, 0.0]         # a pair exactly D_II apart: not closer
    closest, close = closest_pairs(pos, 2.0)
    if n < 2:
        assert closest == math.inf and close == []
        return
    dist = pair_distances(pos)
    assert closest == dist.min()
    i, j = np.nonzero(np.triu(dist < 2.0, 1))
    assert close == [(a, b, float(dist[a, b]))
                     for a, b in zip(i.tolist(), j.tolist(), strict=True)]
    watch, oracle = PairWatch(2.0), PairWatch(2.0)
    ids = list(range(101, 101 + n))
    assert watch.update_pairs(ids, close) == oracle.update(ids, dist)
