"""The planner on the shaped airframes' own response (sim/closedloop.py): no link."""

from __future__ import annotations

import pytest

from gcs.control.loop import ControlConfig
from gcs.mavlink.speedlimit import FLOCK_ACCEL, FLOCK_JERK
from sim.closedloop import fly


@pytest.mark.parametrize("airframe,hover", [("arducopter", False), ("arducopter", True),
                                            ("px4", True)])
def test_the_49_uav_crossing_keeps_apart_as_the_bridge_flies_it(airframe, hover):
    """The shipped network at the acceleration and jerk limits the bridge raises the
    autopilots to (5 m/s^2, 20 m/s^3), planning ControlConfig.shaped_lead ahead, through
    the bridge's braking guard (ControlConfig.braking): paper-49 flown closed loop keeps
    every pair above D_II = 2 m and clear of every obstacle. Without the guard the shipped
    network's crossing collides on arducopter (0.19 m in the air; docs/reliability.md)."""
    cc = ControlConfig()
    r = fly(airframe, "paper-49", "nn", None, accel=FLOCK_ACCEL, jerk=FLOCK_JERK,
            lead=cc.shaped_lead, hover=hover, braking=cc.braking)
    assert r["min_pair_m"] > 2.0 and r["min_clearance_m"] > 0.0, r
