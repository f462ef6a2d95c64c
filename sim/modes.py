"""Flight modes of the two autopilot conventions the simulator speaks.

Each autopilot profile maps mode names to the HEARTBEAT ``custom_mode`` number and to a
*kind*, the behaviour the simulated autopilot gives the mode:

* ``manual``  - pilot modes (no RC here): the vehicle holds position and altitude in the air;
* ``guided``  - accepts setpoints (ArduPilot GUIDED, PX4 OFFBOARD);
* ``hold``    - brake and hold (LOITER, BRAKE, PX4 AUTO.LOITER);
* ``takeoff`` - PX4 AUTO.TAKEOFF (ArduPilot takes off inside GUIDED);
* ``land``, ``rtl`` - descend and disarm / return home, then land;
* ``auto``    - mission modes; the simulator has no missions, so they are refused.

ArduPilot's numbers are pymavlink's COPTER_MODE_*; PX4 packs its mode as
``main << 16 | sub << 24`` (px4_custom_mode.h, which pymavlink has no enum of).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["Mode", "AutopilotProfile", "ARDUPILOT", "PX4", "profile_named", "px4_mode"]


@dataclass(frozen=True)
class Mode:
    """One flight mode: its name, ``custom_mode`` number and behaviour kind."""

    name: str
    number: int
    kind: str
    armable: bool


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4 ``custom_mode`` of a main mode and sub mode."""
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class AutopilotProfile:
    """Conventions of one autopilot family (modes, refusal results, heartbeat ids)."""

    name: str
    mav_autopilot: int
    """HEARTBEAT autopilot field (MAV_AUTOPILOT_*)."""
    modes: tuple[Mode, ...]
    boot_mode: str
    guided_mode: str
    """The mode that flies setpoints."""
    hold_mode: str
    land_mode: str
    rtl_mode: str
    takeoff_mode: str | None
    """Mode a NAV_TAKEOFF switches to (None: take off in the current guided mode)."""
    refuse_result: int
    """MAV_RESULT of a command refused because of vehicle state."""
    by_name: dict[str, Mode] = field(init=False, repr=False, compare=False)
    by_number: dict[int, Mode] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "by_name", {m.name: m for m in self.modes})
        object.__setattr__(self, "by_number", {m.number: m for m in self.modes})

    def mode(self, name: str) -> Mode:
        """The mode called ``name`` (KeyError if unknown)."""
        return self.by_name[name]

    def decode(self, custom_mode: int) -> Mode | None:
        """The mode of a ``custom_mode`` number, or None."""
        if self.name == "px4":
            main = (custom_mode >> 16) & 0xFF
            sub = (custom_mode >> 24) & 0xFF
            mode = self.by_number.get(px4_mode(main, sub))
            if mode is None and main == 4 and sub == 0:  # AUTO without sub mode: loiter
                mode = self.by_name["AUTO.LOITER"]
            return mode
        return self.by_number.get(custom_mode)


_A = mavlink2
ARDUPILOT = AutopilotProfile(
    name="ardupilot",
    mav_autopilot=_A.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=(
        Mode("STABILIZE", _A.COPTER_MODE_STABILIZE, "manual", True),
        Mode("ACRO", _A.COPTER_MODE_ACRO, "manual", True),
        Mode("ALT_HOLD", _A.COPTER_MODE_ALT_HOLD, "manual", True),
        Mode("AUTO", _A.COPTER_MODE_AUTO, "auto", False),
        Mode("GUIDED", _A.COPTER_MODE_GUIDED, "guided", True),
        Mode("LOITER", _A.COPTER_MODE_LOITER, "hold", True),
        Mode("RTL", _A.COPTER_MODE_RTL, "rtl", False),
        Mode("CIRCLE", _A.COPTER_MODE_CIRCLE, "auto", False),
        Mode("LAND", _A.COPTER_MODE_LAND, "land", False),
        Mode("DRIFT", _A.COPTER_MODE_DRIFT, "manual", True),
        Mode("SPORT", _A.COPTER_MODE_SPORT, "manual", True),
        Mode("POSHOLD", _A.COPTER_MODE_POSHOLD, "hold", True),
        Mode("BRAKE", _A.COPTER_MODE_BRAKE, "hold", False),
        Mode("SMART_RTL", _A.COPTER_MODE_SMART_RTL, "rtl", False),
    ),
    boot_mode="STABILIZE",
    guided_mode="GUIDED",
    hold_mode="LOITER",
    land_mode="LAND",
    rtl_mode="RTL",
    takeoff_mode=None,
    refuse_result=_A.MAV_RESULT_FAILED,
)

PX4 = AutopilotProfile(
    name="px4",
    mav_autopilot=_A.MAV_AUTOPILOT_PX4,
    modes=(
        Mode("MANUAL", px4_mode(1), "manual", True),
        Mode("ALTCTL", px4_mode(2), "manual", True),
        Mode("POSCTL", px4_mode(3), "manual", True),
        Mode("AUTO.READY", px4_mode(4, 1), "hold", True),
        Mode("AUTO.TAKEOFF", px4_mode(4, 2), "takeoff", True),
        Mode("AUTO.LOITER", px4_mode(4, 3), "hold", True),
        Mode("AUTO.MISSION", px4_mode(4, 4), "auto", False),
        Mode("AUTO.RTL", px4_mode(4, 5), "rtl", False),
        Mode("AUTO.LAND", px4_mode(4, 6), "land", False),
        Mode("ACRO", px4_mode(5), "manual", True),
        Mode("OFFBOARD", px4_mode(6), "guided", True),
        Mode("STABILIZED", px4_mode(7), "manual", True),
    ),
    boot_mode="AUTO.LOITER",
    guided_mode="OFFBOARD",
    hold_mode="AUTO.LOITER",
    land_mode="AUTO.LAND",
    rtl_mode="AUTO.RTL",
    takeoff_mode="AUTO.TAKEOFF",
    refuse_result=_A.MAV_RESULT_TEMPORARILY_REJECTED,
)


def profile_named(name: str) -> AutopilotProfile:
    """``"ardupilot"`` or ``"px4"`` (KeyError otherwise)."""
    return {"ardupilot": ARDUPILOT, "px4": PX4}[name]
