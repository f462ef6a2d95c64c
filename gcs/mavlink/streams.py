"""Turning off the telemetry the bridge does not use, per vehicle.

An autopilot streams much more than the bridge reads: PX4 sends about 220 messages/s per
vehicle by default (LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED, ATTITUDE_TARGET,
SERVO_OUTPUT_RAW at 50 Hz on its onboard link), and setting the rates of the messages the
bridge knows about does not stop the others. :func:`silence_unused` watches what each
vehicle actually sends (``Vehicle.msg_ids``, counted by :mod:`gcs.mavlink.fleet`) for a window of
vehicle time, sends MAV_CMD_SET_MESSAGE_INTERVAL -1 for every streamed message it does not
use, looks again (a slow stream shows up late), and then measures the rate it still
receives (``Vehicle.quiet_rate``): the check that the autopilot did turn them off.

A message id newer than the bridge's dialect (PX4's EVENT, ArduPilot's
AVAILABLE_MODES_MONITOR) cannot be decoded, so it carries no sender the bridge could read:
it is counted on the link (``Link.unknown_ids``), and each vehicle of a link on which a new
one arrives during the window is asked to turn it off too (a vehicle that does not stream
it just acknowledges).
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["USED", "REPLIES", "silence_unused", "unused_streams"]

M = mavlink2
USED = frozenset({M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                  M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_SYS_STATUS})
"""Streams the bridge reads (gcs/mavlink/fleet.py); their rates are set by gcs/flight/mission.py."""
REPLIES = frozenset({M.MAVLINK_MSG_ID_STATUSTEXT, M.MAVLINK_MSG_ID_COMMAND_ACK,
                     M.MAVLINK_MSG_ID_TIMESYNC, M.MAVLINK_MSG_ID_PARAM_VALUE,
                     M.MAVLINK_MSG_ID_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                     M.MAVLINK_MSG_ID_MISSION_COUNT, M.MAVLINK_MSG_ID_MISSION_ACK,
                     M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_HOME_POSITION})
"""Messages that are answers or events, not streams: never turned off (HOME_POSITION is
set off by the stream table but also answers requests)."""

Command = Callable[..., Awaitable[Any]]
"""``command(vehicle, MAV_CMD, *params)`` -> Outcome (gcs.flight.mission.Bridge._command)."""


def _unknown_ids(v: Any) -> dict[int, int]:
    """Unknown message ids counted so far on ``v``'s link (id -> frames)."""
    return dict(v.link.unknown_ids)


def unused_streams(before: dict[int, int], after: dict[int, int],
                   done: set[int] | frozenset[int] = frozenset()) -> list[int]:
    """Message ids (>= 0) that arrived between two counts (id -> messages received) and
    are neither used, a reply, nor in ``done``, ascending."""
    return sorted(m for m, n in after.items()
                  if m >= 0 and n > before.get(m, 0) and m not in USED and m not in REPLIES
                  and m not in done)


async def silence_unused(v: Any, command: Command, sleep: Callable[[float], Awaitable[Any]],
                         now: Callable[[], float], window: float = 1.0, rounds: int = 2
                         ) -> list[int]:
    """Turn off ``v``'s unused streams; returns the ids turned off (accepted or not).

    ``sleep``/``now`` in vehicle seconds; ``window`` s of watching per round, at most
    ``rounds`` rounds (stops early when a round finds nothing new); then ``window`` s more
    to measure ``v.quiet_rate`` (messages/s of every id still received), once the vehicle
    sends positions (or 10 s later without them).
    """
    done: set[int] = set()
    for _ in range(rounds):
        before, unknown = dict(v.msg_ids), _unknown_ids(v)
        await sleep(window)
        new = sorted(set(unused_streams(before, v.msg_ids, done))
                     | set(unused_streams(unknown, _unknown_ids(v), done)))
        if not new:
            break
        for msgid in new:
            done.add(msgid)
            await command(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, -1.0)
    for _ in range(int(10 / window)):  # measured once positions stream (after the estimate)
        if v.has_position:
            break
        await sleep(window)
    rx0, t0 = v.rx, now()
    await sleep(window)
    dt = now() - t0
    v.quiet_rate = (v.rx - rx0) / dt if dt > 0 else float("nan")
    v.silenced = sorted(done)
    return sorted(done)
