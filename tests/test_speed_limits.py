"""Speed limits on the way in: the bridge raises each vehicle's speed
limit parameter to V_max, confirms it by the PARAM_VALUE echoed, reports a vehicle that
stays below, and puts back what it changed."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.mavlink.speedlimit import SpeedLimits, param_name
from sim.simulator import SimConfig, Simulator


class Bridged:
    """The bridge's view of one vehicle (gcs.mavlink.fleet.Vehicle's fields the limits use), wired
    in process to a simulated autopilot: what it sends is handled by the autopilot, the
    PARAM_VALUEs it answers land in ``params`` as gcs.mavlink.fleet records them."""

    compid = 1

    def __init__(self, autopilot: str, clock) -> None:
        self.sim = Simulator(SimConfig(count=1, gcs=None, autopilot=autopilot, airborne=True))
        self.autopilot, self.sysid, self.target, self.clock = autopilot, 1, 1, clock
        self.params: dict = {}
        self.sim.vehicles[0]._emit = self._heard

    def _heard(self, msg) -> None:
        if msg.get_type() == "PARAM_VALUE":  # as gcs.mavlink.fleet records it
            name = param_name(msg.param_id)
            self.params[name] = (float(msg.param_value), self.params.get(name, (0, 0))[1] + 1)

    def send(self, msg) -> None:
        msg.pack(M.MAVLink(None, srcSystem=255, srcComponent=190))
        self.sim.vehicles[0].handle(msg, self._Reply(self._heard))  # a read's answer

    class _Reply:
        streams = None

        def __init__(self, heard) -> None:
            self.send = heard

    def value(self, name: str) -> float:
        return self.sim.vehicles[0].params.values[name]


def _run(autopilot: str, v_max: float):
    t = [0.0]

    async def sleep(dt: float) -> None:
        t[0] += dt

    async def go():
        v = Bridged(autopilot, lambda: t[0])
        limits = SpeedLimits(lambda: t[0], sleep)
        lines = await limits.raise_all([v], v_max)
        during = dict(v.sim.vehicles[0].params.values)
        fleet = v.sim.fleet
        flown = float(fleet.vel_lim[0])
        restored = await limits.restore_all([v])
        return v, limits, lines, during, flown, restored

    return asyncio.run(go())


@pytest.mark.parametrize("autopilot,name,before,raised,others", [
    ("ardupilot", "WPNAV_SPEED", 1000.0, 1500.0,
     {"WPNAV_ACCEL": (250.0, 500.0), "PSC_JERK_XY": (5.0, 20.0)}),
    ("px4", "MPC_XY_VEL_MAX", 12.0, 15.0,
     {"MPC_ACC_HOR": (3.0, 5.0), "MPC_JERK_AUTO": (4.0, 20.0)})])
def test_raised_to_v_max_and_put_back(autopilot, name, before, raised, others):
    v, limits, lines, during, flown, restored = _run(autopilot, 15.0)
    assert lines == []
    assert during[name] == raised and flown == 15.0  # the airframe flies the new limit
    c = limits.changes[(1, name)]
    assert (c.before, c.after, c.limit_ms) == (before, raised, 15.0)
    assert limits.speed_limits() == {1: 15.0}
    for other, (was, now) in others.items():  # acceleration and jerk: 5 m/s^2, 20 m/s^3
        assert during[other] == now and v.value(other) == was
    assert restored == [1] and v.value(name) == before and c.settled
    assert v.sim.fleet.vel_lim[0] == before * c.scale
    # and the airframe flies its own limits again (m/s^2, m/s^3)
    expect = {"ardupilot": (2.5, 5.0), "px4": (3.0, 4.0)}[autopilot]
    assert (v.sim.fleet.acc_lim[0], v.sim.fleet.jerk_lim[0]) == expect


@pytest.mark.parametrize("autopilot,name,before", [
    ("ardupilot", "WPNAV_SPEED", 1000.0), ("px4", "MPC_XY_VEL_MAX", 12.0)])
def test_a_limit_the_autopilot_refuses_is_reported(autopilot, name, before):
    """25 m/s is beyond both parameters' ranges (2000 cm/s, 20 m/s): PARAM_VALUE comes back
    unchanged, the vehicle keeps its limit and is reported in one line."""
    v, limits, lines, during, flown, restored = _run(autopilot, 25.0)
    assert during[name] == before and limits.changes[(1, name)].after is None
    assert len(lines) == 1 and "stays at" in lines[0] and name in lines[0]
    assert restored == [1]  # the acceleration and jerk limits it did raise
    assert all(c.settled for c in limits.changes.values())


def test_an_autopilot_already_fast_enough_is_left_alone():
    v, limits, lines, during, flown, restored = _run("px4", 10.0)  # 12 >= 10
    assert lines == [] and limits.changes[(1, "MPC_XY_VEL_MAX")].after == 12.0
    assert limits.changes[(1, "MPC_XY_VEL_MAX")].before == 12.0 and restored == [1]


def test_a_vehicle_that_never_answers_is_reported():
    class Mute:
        autopilot, sysid, target, compid = "ardupilot", 4, 4, 1
        params: dict = {}
        sent: list = []

        def send(self, msg):
            self.sent.append(msg)

    t = [0.0]

    async def sleep(dt):
        t[0] += dt

    mute = Mute()
    lines = asyncio.run(SpeedLimits(lambda: t[0], sleep, timeout=0.5, retries=2)
                        .raise_all([mute], 15.0))
    assert lines == ["vehicle 4: WPNAV_SPEED not read; its speed limit is unknown"]
    assert len(mute.sent) == 9  # three reads (speed, acceleration, jerk), each resent twice


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_a_flight_raises_and_restores(autopilot):
    """A real flight (processes on 127.0.0.1): the limits the vehicles flew with and their
    restoration, as the summary reports them."""
    res = subprocess.run(
        [sys.executable, "-m", "gcs", "--sitl", "2", "--autopilot", autopilot, "--planner",
         "fixed", "--speedup", "10", "--duration", "3", "--no-record", "--json", "--quiet"],
        capture_output=True, text=True, timeout=180)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    assert lines, res.stderr[-2000:]
    out = json.loads(lines[-1])
    assert out["flew"] == [1, 2]
    assert out["speed_limits_ms"] == {"1": 15.0, "2": 15.0}
    assert out["speed_limits_restored"] is True


def test_notified_exchanges_wait_for_the_answer_not_a_rate():
    """With ``notified`` (the bridge calls ``heard`` on each PARAM_VALUE) an exchange
    sleeps once per try, for what is left of its timeout, and an answer wakes it at once:
    no 20 Hz looking per vehicle (1000 vehicles' exchanges were 20,000 wake-ups
    a second)."""
    t = [0.0]
    sleeps: list[float] = []

    async def sleep(dt: float) -> None:  # a clock that never moves: only heard wakes
        sleeps.append(dt)
        await asyncio.get_running_loop().create_future()

    class Late:  # answers each read on a later turn of the loop
        autopilot, sysid, target, compid = "ardupilot", 3, 3, 1
        params: dict = {}

        def __init__(self, limits: SpeedLimits) -> None:
            self.limits = limits

        def send(self, msg) -> None:
            def answer() -> None:
                name = param_name(msg.param_id)
                self.params[name] = (1000.0, self.params.get(name, (0, 0))[1] + 1)
                self.limits.heard(self)
            asyncio.get_running_loop().call_soon(answer)

    async def main() -> float | None:
        limits = SpeedLimits(lambda: t[0], sleep, notified=True)
        late = Late(limits)
        return await asyncio.wait_for(limits._exchange(late, "WPNAV_SPEED", lambda: late.send(
            M.MAVLink_param_request_read_message(3, 1, b"WPNAV_SPEED", -1))), 60.0)

    assert asyncio.run(main()) == 1000.0  # woken by the answer: the timer never ends
    assert sleeps == [3.0]  # one wait, for the whole timeout left
