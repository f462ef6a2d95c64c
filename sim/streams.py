"""Stream rates: what each vehicle streams on each channel, and how often.

The default rates of each autopilot profile (:func:`default_rates`: ArduCopter's SRx_
defaults, :data:`ARDUCOPTER_PORT_RATES`, and :data:`PX4_RATES`), the
REQUEST_DATA_STREAM groups (:data:`STREAM_GROUPS`) and :class:`StreamTable`, the message
intervals of one vehicle on one channel (MAV_CMD_SET_MESSAGE_INTERVAL,
REQUEST_DATA_STREAM) and when each message is next due. The messages themselves are
:mod:`sim.telemetry`'s.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .telemetry import EVENT_ID, MODES_MONITOR_ID, MSG

__all__ = ["DEFAULT_RATES", "PX4_RATES", "ARDUCOPTER_SR_DEFAULTS",
           "ARDUCOPTER_PORT_RATES", "STREAM_GROUPS", "StreamTable", "default_rates"]

M = mavlink2

DEFAULT_RATES: dict[int, float] = {
    MSG["HEARTBEAT"]: 1.0,
    MSG["SYS_STATUS"]: 1.0,
    MSG["GPS_RAW_INT"]: 2.0,
    MSG["GLOBAL_POSITION_INT"]: 10.0,
    MSG["LOCAL_POSITION_NED"]: 10.0,
    MSG["ATTITUDE"]: 10.0,
    MSG["VFR_HUD"]: 4.0,
    MSG["HOME_POSITION"]: 0.5,
    MSG["EXTENDED_SYS_STATE"]: 1.0,
    MSG["POSITION_TARGET_LOCAL_NED"]: 4.0,
}
"""The simulator's own set (SYSTEM_TIME: on request only): what a stream table made without
``defaults`` streams, and the ``--autopilot ardupilot`` profile's rates before it took
ArduCopter's SRx_ defaults (:data:`ARDUCOPTER_PORT_RATES`, 18 December 2026)."""

PX4_RATES: dict[int, float] = {
    **DEFAULT_RATES,
    MSG["GPS_RAW_INT"]: 1.0,
    MSG["GLOBAL_POSITION_INT"]: 5.0,
    MSG["LOCAL_POSITION_NED"]: 50.0,
    MSG["POSITION_TARGET_LOCAL_NED"]: 50.0,
    MSG["ATTITUDE_TARGET"]: 50.0,
    MSG["SERVO_OUTPUT_RAW"]: 50.0,
    EVENT_ID: 2.0,
}
"""PX4's defaults (its onboard link as PX4 1.15 SITL streams it: about 225 messages/s per
vehicle, LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED, ATTITUDE_TARGET and
SERVO_OUTPUT_RAW at 50 Hz, EVENTs now and then)."""


def default_rates(autopilot: str, airborne: bool = False) -> dict[int, float]:
    """The default stream rates of ``autopilot`` (``ardupilot`` or ``px4``), Hz by id.
    ``airborne``: an ArduPilot fleet already flying at the simulator's boot (``--airborne``)
    has had a ground station all along, which asked for its streams: the simulator's own
    set (:data:`DEFAULT_RATES`), so its positions are there at mission t = 0."""
    if autopilot == "px4":
        return PX4_RATES
    return {**DEFAULT_RATES, MODES_MONITOR_ID: 1.0} if airborne else ARDUCOPTER_PORT_RATES

STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (MSG["SYS_STATUS"], MSG["GPS_RAW_INT"],
                                        MSG["POSITION_TARGET_LOCAL_NED"]),
    M.MAV_DATA_STREAM_POSITION: (MSG["GLOBAL_POSITION_INT"], MSG["LOCAL_POSITION_NED"]),
    M.MAV_DATA_STREAM_EXTRA1: (MSG["ATTITUDE"],),
    M.MAV_DATA_STREAM_EXTRA2: (MSG["VFR_HUD"],),
    M.MAV_DATA_STREAM_EXTRA3: (MSG["EXTENDED_SYS_STATE"], MSG["SYSTEM_TIME"]),
}
"""REQUEST_DATA_STREAM groups (ArduPilot's SRn_ layout, reduced to what is simulated)."""
STREAM_GROUPS[M.MAV_DATA_STREAM_ALL] = tuple(m for g in list(STREAM_GROUPS.values()) for m in g)

ARDUCOPTER_SR_DEFAULTS: dict[str, float] = {
    "RAW_SENS": 0.0, "EXT_STAT": 0.0, "RC_CHAN": 0.0, "RAW_CTRL": 0.0, "POSITION": 0.0,
    "EXTRA1": 0.0, "EXTRA2": 0.0, "EXTRA3": 0.0, "PARAMS": 0.0, "ADSB": 0.0}
"""ArduCopter's SRx_ (MAVx_) stream rates, Hz: ArduPilot's GCS_MAVLink_Parameters.cpp
defaults every AP_MAV_DEFAULT_STREAM_RATE_* to 0 for a Copter build (read from ArduPilot
master, 4.7-dev, the reference's firmware; Sub, Rover and Plane differ). A Copter port
streams nothing but its HEARTBEAT until a ground station asks (MAVProxy and Mission
Planner ask at connect; the bridge asks by SET_MESSAGE_INTERVAL)."""

_SR_GROUPS = {"EXT_STAT": (MSG["SYS_STATUS"], MSG["GPS_RAW_INT"]),
              "RC_CHAN": (MSG["SERVO_OUTPUT_RAW"],),
              "POSITION": (MSG["GLOBAL_POSITION_INT"], MSG["LOCAL_POSITION_NED"]),
              "EXTRA1": (MSG["ATTITUDE"],), "EXTRA2": (MSG["VFR_HUD"],),
              "EXTRA3": (MSG["SYSTEM_TIME"],)}
"""The simulated messages of each SRx_ group (ArduPilot's STREAM_*_msgs lists)."""

ARDUCOPTER_PORT_RATES: dict[int, float] = {
    MSG["HEARTBEAT"]: 1.0,
    **{m: hz for g, hz in ARDUCOPTER_SR_DEFAULTS.items() if hz > 0 for m in _SR_GROUPS.get(g, ())},
    MODES_MONITOR_ID: 1.0,
}
"""What an ArduCopter port streams by its SRx_ defaults, the ``--autopilot ardupilot``
profile's: the HEARTBEAT (1 Hz on every port) and nothing of :data:`ARDUCOPTER_SR_DEFAULTS`;
with AVAILABLE_MODES_MONITOR once a second (the rate is the simulator's, not read from
ArduPilot: a message id the bridge's dialect lacks, so its unknown-id counting and stream
turn-off are exercised on ArduPilot too). A ground station asks for the rest
(:class:`sim.client.MavClient` as MAVProxy does, REQUEST_DATA_STREAM; the bridge by
SET_MESSAGE_INTERVAL for what it uses)."""


def _us(interval: float) -> int:
    """An interval in whole microseconds (1/10 s from a rate and 100000 us from a command's
    float32 parameter are the same interval)."""
    return round(interval * 1e6)


class StreamTable:
    """Message intervals of one vehicle on one channel, and when each is next due.

    Intervals are simulated seconds; a rate above the physics rate is served once per
    physics step.
    """

    def __init__(self, phase: float = 0.0, supported: set[int] | None = None,
                 clock: Callable[[], float] | None = None,
                 defaults: dict[int, float] | None = None) -> None:
        self.defaults = DEFAULT_RATES if defaults is None else defaults
        """Default rates, Hz by message id (what MAV_CMD_SET_MESSAGE_INTERVAL 0 restores)."""
        self.supported = (set(DEFAULT_RATES) | {MSG["SYSTEM_TIME"]}) if supported is None \
            else set(supported)
        self.clock = clock or (lambda: 0.0)
        self.phase = phase % 1.0
        """Fraction of each interval by which this table's messages are staggered."""
        now = self.clock()
        self.intervals: dict[int, float] = {k: 1.0 / v for k, v in self.defaults.items()
                                            if k in self.supported}
        self.next_due: dict[int, float] = {k: self._grid(now, iv)
                                           for k, iv in self.intervals.items()}
        self.earliest = min(self.next_due.values(), default=math.inf)

    def interval_us(self, msgid: int) -> int:
        """MESSAGE_INTERVAL value: us, -1 disabled, 0 not available."""
        if msgid not in self.supported:
            return 0
        iv = self.intervals.get(msgid)
        return -1 if iv is None else int(round(iv * 1e6))

    def set_interval(self, msgid: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: us > 0 sets, -1 disables, 0 restores the default.
        Returns False for a message this simulator cannot stream."""
        if msgid not in self.supported or not math.isfinite(interval_us):
            return False
        iv: float | None
        if interval_us < 0:
            iv = None
        elif interval_us == 0:
            rate = self.defaults.get(msgid)
            iv = None if rate is None else 1.0 / rate
        else:
            iv = max(interval_us * 1e-6, 1e-4)
        if iv is None:
            self.intervals.pop(msgid, None)
            self.next_due.pop(msgid, None)
        elif msgid not in self.intervals or _us(self.intervals[msgid]) != _us(iv):
            # (the same interval, in whole us as the command carries it, keeps its schedule)
            self.intervals[msgid] = iv
            self.next_due[msgid] = self._grid(self.clock(), iv)
        self._recompute()
        return True

    def _grid(self, now: float, iv: float) -> float:
        """The first time at or after ``now`` on this table's grid for interval ``iv``
        (``phase * min(iv, 1)`` past a multiple of ``iv``): when a stream starts does not
        depend on the moment it was asked for, only on the simulated clock (ArduPilot
        sends each interval's messages together, from its scheduler's own timers)."""
        off = self.phase * min(iv, 1.0)
        return off + math.ceil((now - off) / iv - 1e-9) * iv

    def set_group(self, stream_id: int, rate_hz: float, start: bool) -> bool:
        """REQUEST_DATA_STREAM: set (or stop) every message of a group."""
        group = STREAM_GROUPS.get(stream_id)
        if group is None or not math.isfinite(rate_hz):
            return False
        for msgid in group:
            if start and rate_hz > 0:
                self.set_interval(msgid, 1e6 / rate_hz)
            else:
                self.set_interval(msgid, -1)
        return True

    def _recompute(self) -> None:
        self.earliest = min(self.next_due.values(), default=math.inf)

    def due(self, now: float) -> list[int]:
        """Message ids due at ``now`` (their next due time advanced)."""
        if now < self.earliest:
            return []
        out = []
        nd = self.next_due
        for msgid, t in nd.items():
            if now >= t:
                out.append(msgid)
                iv = self.intervals[msgid]
                t += iv
                if t <= now:  # fell behind (or rate above the physics rate): skip ahead
                    t = now + iv
                nd[msgid] = t
        self._recompute()
        return out
