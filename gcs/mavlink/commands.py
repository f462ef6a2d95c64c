"""Commands: COMMAND_LONG with COMMAND_ACK wait and retries, and the autopilots' modes.

:func:`command` sends one COMMAND_LONG to one vehicle and waits for its COMMAND_ACK;
without one it resends with ``confirmation`` incremented (MAVLink's rule for
retransmissions), up to ``retries`` times. One command is in flight per vehicle at a
time (a second waits for the first's ACK or time-out), and only an ACK from that vehicle
addressed to this ground station answers it (:meth:`gcs.mavlink.fleet.Fleet.handle`).
MAV_RESULT_IN_PROGRESS keeps waiting for the final ACK. The :class:`Outcome` carries the
result and, for a refusal, the autopilot's reason: the STATUSTEXT it sent with the refusal
(ArduPilot's "PreArm: ...").

Mode encodings (:func:`mode_params`, :func:`mode_name`):

* ArduPilot (copter): ``custom_mode`` numbers (GUIDED 4, LOITER 5, RTL 6, LAND 9, ...);
  DO_SET_MODE param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1), param2 = the number.
* PX4: ``custom_mode = main << 16 | sub << 24`` (px4_custom_mode.h); DO_SET_MODE
  param1 = 1, param2 = main, param3 = sub (OFFBOARD: main 6; AUTO.LAND: 4, 6; AUTO.RTL:
  4, 5; AUTO.LOITER: 4, 3; AUTO.TAKEOFF: 4, 2).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .fleet import Vehicle

__all__ = ["Outcome", "command", "mode_params", "mode_name", "guided_mode_name",
           "ARDUPILOT_MODES", "PX4_MODES", "RESULT_NAMES"]

M = mavlink2

ARDUPILOT_MODES = {value: entry.name.removeprefix("COPTER_MODE_")
                   for value, entry in M.enums["COPTER_MODE"].items()
                   if not entry.name.endswith("_ENUM_END")}
"""ArduCopter custom_mode numbers (pymavlink's COPTER_MODE enum): 4 GUIDED, 5 LOITER, ..."""

PX4_MODES = {
    (1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 1): "AUTO.READY",
    (4, 2): "AUTO.TAKEOFF", (4, 3): "AUTO.LOITER", (4, 4): "AUTO.MISSION", (4, 5): "AUTO.RTL",
    (4, 6): "AUTO.LAND", (4, 7): "AUTO.RTGS", (4, 8): "AUTO.FOLLOW_TARGET",
    (4, 9): "AUTO.PRECLAND", (5, 0): "ACRO", (6, 0): "OFFBOARD", (7, 0): "STABILIZED",
    (8, 0): "RATTITUDE",
}
"""PX4 (main, sub) modes."""

_ROLES = {
    "ardupilot": {"guided": "GUIDED", "hold": "LOITER", "land": "LAND", "rtl": "RTL",
                  "brake": "BRAKE"},
    "px4": {"guided": "OFFBOARD", "hold": "AUTO.LOITER", "land": "AUTO.LAND",
            "rtl": "AUTO.RTL", "brake": "AUTO.LOITER"},
}

RESULT_NAMES = {
    M.MAV_RESULT_ACCEPTED: "accepted", M.MAV_RESULT_TEMPORARILY_REJECTED: "temporarily rejected",
    M.MAV_RESULT_DENIED: "denied", M.MAV_RESULT_UNSUPPORTED: "unsupported",
    M.MAV_RESULT_FAILED: "failed", M.MAV_RESULT_IN_PROGRESS: "in progress",
    6: "cancelled",  # MAV_RESULT_CANCELLED, newer than pymavlink's ardupilotmega
}


def mode_name(autopilot: str, custom_mode: int) -> str:
    """Name of a HEARTBEAT ``custom_mode`` for an autopilot ("ardupilot", "px4")."""
    if autopilot == "px4":
        key = ((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
        return PX4_MODES.get(key, PX4_MODES.get((key[0], 0), f"PX4({key[0]},{key[1]})"))
    if autopilot == "ardupilot":
        return ARDUPILOT_MODES.get(custom_mode, f"MODE{custom_mode}")
    return f"MODE{custom_mode}"


def guided_mode_name(autopilot: str) -> str:
    """The mode that flies external setpoints: GUIDED (ArduPilot) or OFFBOARD (PX4)."""
    return _ROLES.get(autopilot, _ROLES["ardupilot"])["guided"]


def mode_params(autopilot: str, role: str) -> tuple[str, tuple[float, float, float]]:
    """(mode name, DO_SET_MODE params 1-3) of a role ("guided", "hold", "land", "rtl")."""
    table = _ROLES.get(autopilot, _ROLES["ardupilot"])
    name = table[role]
    flag = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    if autopilot == "px4":
        (main, sub), = [k for k, v in PX4_MODES.items() if v == name]
        return name, (flag, float(main), float(sub))
    (number,), = [(k,) for k, v in ARDUPILOT_MODES.items() if v == name]
    return name, (flag, float(number), 0.0)


@dataclass(frozen=True)
class Outcome:
    """What became of one command sent to one vehicle."""

    sysid: int
    """The vehicle."""
    command: int
    """MAV_CMD number."""
    result: int | None
    """MAV_RESULT of the final COMMAND_ACK, or None if none came."""
    attempts: int
    """COMMAND_LONGs sent (confirmation 0 .. attempts - 1)."""
    reason: str | None = None
    """The STATUSTEXT that came with a refusal, if any."""

    @property
    def ok(self) -> bool:
        return self.result == M.MAV_RESULT_ACCEPTED

    def describe(self) -> str:
        """One line: "accepted", "failed: PreArm: Need Position Estimate", "no ACK"."""
        if self.result is None:
            return f"no COMMAND_ACK after {self.attempts} attempts"
        text = RESULT_NAMES.get(self.result, f"result {self.result}")
        return f"{text}: {self.reason}" if self.reason and not self.ok else text


async def command(vehicle: Vehicle, clock, cmd: int, params: tuple[float, ...] = (),
                  *, timeout: float = 1.0, retries: int = 3,
                  progress_timeout: float = 10.0) -> Outcome:
    """Send COMMAND_LONG ``cmd`` with ``params`` (up to 7, rest 0) to ``vehicle`` and wait
    for its ACK: ``timeout`` wall s per attempt, ``retries`` resends, ``progress_timeout``
    wall s more after MAV_RESULT_IN_PROGRESS. ``clock`` stamps the refusal reason lookup."""
    async with vehicle.commanding:  # one command in flight per vehicle
        return await _command(vehicle, clock, cmd, params, timeout, retries,
                              progress_timeout)


async def _command(vehicle: Vehicle, clock, cmd: int, params: tuple[float, ...],
                   timeout: float, retries: int, progress_timeout: float) -> Outcome:
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    acks: asyncio.Queue = asyncio.Queue()
    vehicle.acks[cmd] = acks.put_nowait
    sent_at = clock.now()
    attempts = 0
    try:
        for confirmation in range(retries + 1):
            attempts += 1
            vehicle.send(M.MAVLink_command_long_message(
                vehicle.target, vehicle.compid, cmd, min(confirmation, 255), *p))
            # wall s, or in lockstep the simulator's (a stalled machine times nothing out)
            deadline = clock.wall_now() + timeout
            while True:
                left = deadline - clock.wall_now()
                if left <= 0:
                    break
                try:
                    ack = await clock.wait_for(acks.get(), left)
                except TimeoutError:
                    break
                if ack.result == M.MAV_RESULT_IN_PROGRESS:
                    deadline = clock.wall_now() + progress_timeout
                    continue
                reason = None
                if ack.result != M.MAV_RESULT_ACCEPTED:
                    reason = vehicle.last_text(since=sent_at - 0.5)
                    if reason is None:  # the reason may trail the ACK by a datagram
                        await asyncio.sleep(0.02)
                        reason = vehicle.last_text(since=sent_at - 0.5)
                return Outcome(vehicle.sysid, cmd, int(ack.result), attempts, reason)
        return Outcome(vehicle.sysid, cmd, None, attempts, vehicle.last_text(sent_at))
    finally:
        if vehicle.acks.get(cmd) == acks.put_nowait:
            del vehicle.acks[cmd]
