"""MAVLink's command protocol on the bridge's side (gcs.mavlink.commands.command): one
command in flight per vehicle, ACKs taken only from the vehicle and only when addressed to
this ground station, ``confirmation`` counted up on each resend."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.mavlink.clock import Clock
from gcs.mavlink.commands import command
from gcs.mavlink.fleet import Fleet


def _fleet_and_vehicle():
    sent: list = []
    mav = SimpleNamespace(srcSystem=255, srcComponent=190)
    link = SimpleNamespace(name="l", id_offset=0, mav=mav,
                           send=lambda m, addr=None: sent.append(m))
    fleet = Fleet(Clock(), origin=(-35.363261, 149.165230))
    beat = M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3, 3)
    beat._header = M.MAVLink_header(0, srcSystem=1, srcComponent=1)
    v = fleet.handle(link, ("h", 1), beat)
    return fleet, link, v, sent


async def _settle(until=lambda: False, turns: int = 100) -> None:
    """Let the loop run until ``until()`` holds or nothing is left to run (``turns`` passes
    of the loop, no time: the tasks here wait only on each other and on the ACKs)."""
    for _ in range(turns):
        if until():
            return
        await asyncio.sleep(0)


def _ack(cmd: int, result: int, target_system: int = 0, target_component: int = 0,
         src: int = 1):
    msg = M.MAVLink_command_ack_message(cmd, result, 0, 0, target_system, target_component)
    msg._header = M.MAVLink_header(M.MAVLINK_MSG_ID_COMMAND_ACK, srcSystem=src, srcComponent=1)
    return msg


def test_an_ack_for_another_ground_station_is_not_ours() -> None:
    fleet, link, v, sent = _fleet_and_vehicle()

    async def fly():
        task = asyncio.ensure_future(command(v, fleet.clock, M.MAV_CMD_COMPONENT_ARM_DISARM,
                                             (1.0,), timeout=5.0, retries=0))
        await _settle(lambda: len(sent) == 1)
        # MAVProxy (sysid 254) hears the same vehicle: its ACK is not ours; nor is an ACK
        # from another vehicle
        fleet.handle(link, ("h", 1), _ack(M.MAV_CMD_COMPONENT_ARM_DISARM,
                                          M.MAV_RESULT_DENIED, target_system=254))
        fleet.handle(link, ("h", 1), _ack(M.MAV_CMD_COMPONENT_ARM_DISARM,
                                          M.MAV_RESULT_DENIED, target_system=255,
                                          target_component=1))
        await _settle(task.done)  # nothing to run: the task still waits for its ACK
        assert not task.done()
        fleet.handle(link, ("h", 1), _ack(M.MAV_CMD_COMPONENT_ARM_DISARM,
                                          M.MAV_RESULT_ACCEPTED, target_system=255,
                                          target_component=190))
        return await task

    out = asyncio.run(fly())
    assert out.ok and out.attempts == 1 and len(sent) == 1


def test_an_ack_without_target_fields_is_taken() -> None:
    """Older autopilots leave MAVLink 2's target fields 0: the ACK is the vehicle's answer."""
    fleet, link, v, _ = _fleet_and_vehicle()

    async def fly():
        task = asyncio.ensure_future(command(v, fleet.clock, M.MAV_CMD_NAV_LAND, (),
                                             timeout=5.0, retries=0))
        await _settle(lambda: M.MAV_CMD_NAV_LAND in v.acks)
        fleet.handle(link, ("h", 1), _ack(M.MAV_CMD_NAV_LAND, M.MAV_RESULT_ACCEPTED))
        return await task

    assert asyncio.run(fly()).ok


def test_one_command_in_flight_per_vehicle() -> None:
    """A second command to the same vehicle is sent only once the first has its ACK, so two
    commands of the same id (two SET_MESSAGE_INTERVALs) cannot take each other's ACK."""
    fleet, link, v, sent = _fleet_and_vehicle()
    interval = M.MAV_CMD_SET_MESSAGE_INTERVAL

    async def fly():
        first = asyncio.ensure_future(command(v, fleet.clock, interval, (33.0, 1e5),
                                              timeout=5.0, retries=0))
        second = asyncio.ensure_future(command(v, fleet.clock, interval, (24.0, 1e6),
                                               timeout=5.0, retries=0))
        await _settle(lambda: len(sent) > 1)  # all that can run runs: the second waits
        assert [m.param1 for m in sent] == [33.0]
        fleet.handle(link, ("h", 1), _ack(interval, M.MAV_RESULT_ACCEPTED))
        await _settle(lambda: len(sent) == 2)
        assert [m.param1 for m in sent] == [33.0, 24.0] and first.done()
        assert not second.done()
        fleet.handle(link, ("h", 1), _ack(interval, M.MAV_RESULT_DENIED))
        return await first, await second

    a, b = asyncio.run(fly())
    assert a.ok and b.result == M.MAV_RESULT_DENIED


def test_confirmation_counts_up_on_each_resend() -> None:
    fleet, link, v, sent = _fleet_and_vehicle()
    out = asyncio.run(command(v, fleet.clock, M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 5.0),
                              timeout=0.01, retries=3))
    assert out.result is None and out.attempts == 4
    assert [m.confirmation for m in sent] == [0, 1, 2, 3]
