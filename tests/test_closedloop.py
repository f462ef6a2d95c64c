"""The planner on the shaped airframes' own response (sim/closedloop.py): no link."""

from __future__ import annotations

from pathlib import Path

import pytest

import planner
from gcs.control import ControlConfig
from gcs.speedlimit import FLOCK_ACCEL, FLOCK_JERK
from sim.closedloop import fly


@pytest.mark.parametrize("airframe,hover", [("arducopter", False), ("arducopter", True),
                                            ("px4", True)])
def test_the_49_uav_crossing_keeps_apart_as_the_bridge_flies_it(airframe, hover):
    """At the acceleration and jerk limits the bridge raises the autopilots to (5 m/s^2,
    20 m/s^3) and planning ControlConfig.shaped_lead ahead (at the defaults, or without the
    lead from rest, the crossing collides: docs/reliability.md), paper-49 flown closed loop
    keeps every pair above D_II = 2 m and clear of every obstacle (measured on arducopter
    with ArduCopter 4.5's shaping 2.99 m in the air, 2.47 m from rest; 3.60 / 3.15 m with
    the straight-line slew before; the fixed-weight law collides even on the ideal
    airframe, so the test flies the network, paper-k5)."""
    model = str(Path(planner.__file__).parent / "models" / "paper-k5.pt")  # the network
    r = fly(airframe, "paper-49", "nn", model, accel=FLOCK_ACCEL, jerk=FLOCK_JERK,
            lead=ControlConfig().shaped_lead, hover=hover)
    assert r["min_pair_m"] > 2.0 and r["min_clearance_m"] > 0.0, r
