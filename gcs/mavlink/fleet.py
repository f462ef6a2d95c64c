"""The fleet: vehicles discovered by HEARTBEAT, and their state in one local frame.

A vehicle is keyed by (link name, MAVLink sysid, compid) and named fleet-wide by its sysid
plus its link's ``id_offset`` (:attr:`Vehicle.sysid`; several links above 250 vehicles).
It is discovered by its first HEARTBEAT (ground stations and components without an
autopilot are ignored) and marked lost after ``lost_after`` vehicle seconds without any
message from it (3 s default); a later HEARTBEAT brings it back. Positions come from
GLOBAL_POSITION_INT and are converted to metres North/East of one *fleet origin* with a
flat-earth approximation (each autopilot's LOCAL_POSITION_NED has its own origin, so it
cannot be mixed across vehicles).

State arrays, one row per vehicle slot (slot = discovery order):

* ``pos`` (cap, 2) m North/East of the origin; ``vel`` (cap, 2) m/s North/East;
* ``alt`` (cap,) m above the vehicle's home (relative_alt); ``yaw`` (cap,) rad from North
  toward East (GLOBAL_POSITION_INT hdg, else the course);
* ``t_pos`` (cap,) clock time (vehicle seconds, :class:`gcs.mavlink.clock.Clock`) at which the
  last position arrived; ``t_seen`` (cap,) the same for the last HEARTBEAT.

Ordered samples. A network reorders: a GLOBAL_POSITION_INT whose
``time_boot_ms`` is older than the newest one accepted from the same vehicle is dropped
(``Vehicle.samples_out_of_order``), and so is one with the same ``time_boot_ms`` (a
duplicate, counted apart: ``Vehicle.samples_duplicate``), so a vehicle never moves back
in time; the first drop of each vehicle is one "out_of_order" event. One that is more than
:data:`REBOOT_BACK` s older is a reboot, not a late datagram (no network holds one that
long): it is accepted, counted (``Vehicle.reboots``, a "rebooted" event) and the
vehicle's boot offset and TIMESYNC estimate start again. A vehicle that reboots less
than :data:`REBOOT_BACK` s after its newest sample has its new samples dropped until
their time passes that sample's (at most :data:`REBOOT_BACK` s; it goes stale meanwhile).
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from planner.geo import EARTH_RADIUS, FlatEarth

from .clock import Clock
from .speedlimit import param_name
from .statustext import CHUNK, Reassembler
from .timesync import TimeSync

__all__ = ["FlatEarth", "Vehicle", "Fleet", "Event", "EARTH_RADIUS", "REBOOT_BACK",
           "autopilot_name", "sysid_ranges"]

M = mavlink2
REBOOT_BACK = 10.0
"""s: a GLOBAL_POSITION_INT this much older than the newest accepted is a reboot (see the
module docstring), not a reordered datagram."""
LATE_SEQ = 32
"""A frame whose sequence number is at most this far behind the newest is a late
(reordered) frame, not the newest after a gap of 224+ lost frames (``link_quality``)."""


def autopilot_name(mav_autopilot: int) -> str:
    """"ardupilot", "px4" or "generic" from a HEARTBEAT autopilot field."""
    if mav_autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    if mav_autopilot == M.MAV_AUTOPILOT_PX4:
        return "px4"
    return "generic"


@dataclass(frozen=True)
class Event:
    """Something worth a line in the log and the recording."""

    t: float
    """Clock time, vehicle s."""
    kind: str
    """"discovered", "lost", "regained", "mode", "armed", "disarmed", "statustext", ..."""
    sysid: int
    """Vehicle sysid (0: the bridge)."""
    text: str
    """Human-readable line."""
    level: str = "info"
    """"info", "warning" or "error"."""


@dataclass
class Vehicle:
    """One discovered vehicle (mutable; the bridge's view of it)."""

    key: tuple[str, int, int]
    """(link name, sysid, compid)."""
    link: Any
    """The :class:`gcs.mavlink.link.Link` it was heard on."""
    addr: Any
    """Remote address it was last heard from (replies go there)."""
    slot: int
    """Row in the fleet arrays."""
    autopilot: str = "generic"
    """"ardupilot", "px4" or "generic"."""
    mav_type: int = 0
    custom_mode: int = 0
    base_mode: int = 0
    mode: str = "?"
    """Decoded mode name."""
    armed: bool = False
    system_status: int = 0
    landed_state: int = 0
    """MAV_LANDED_STATE (EXTENDED_SYS_STATE), 0 when unknown."""
    lost: bool = False
    has_position: bool = False
    home_amsl: float | None = None
    """Home altitude AMSL, m (from GLOBAL_POSITION_INT alt - relative_alt)."""
    time_boot: float = 0.0
    """Last time_boot_ms / 1000 of GLOBAL_POSITION_INT, s."""
    boot_offset: float = math.inf
    """min over samples of (arrival clock time - time_boot): the vehicle's boot, clock s."""
    samples_out_of_order: int = 0
    """GLOBAL_POSITION_INTs dropped for being older than the newest accepted."""
    samples_duplicate: int = 0
    """GLOBAL_POSITION_INTs dropped for carrying the newest accepted one's time_boot_ms."""
    reboots: int = 0
    """Reboots seen (time_boot_ms back by more than :data:`REBOOT_BACK` s)."""
    texts: deque = field(default_factory=lambda: deque(maxlen=20))
    """(clock time, severity, text) of the latest STATUSTEXTs (chunks reassembled)."""
    chunks: Reassembler = field(default_factory=Reassembler)
    msg_ids: dict = field(default_factory=dict)
    """message id -> messages received (what it streams: :mod:`gcs.mavlink.streams`)."""
    quiet_rate: float = float("nan")
    """Messages/s received from it once its unused streams were turned off."""
    silenced: list = field(default_factory=list)
    """Message ids the bridge asked it to stop streaming."""
    params: dict = field(default_factory=dict)
    """name -> (value as PARAM_VALUE carries it, how many PARAM_VALUEs of it were heard)."""
    """Its chunked STATUSTEXTs being put together (:mod:`gcs.mavlink.statustext`)."""
    rx: int = 0
    """Messages received."""
    expected: int = 0
    """Messages the sequence numbers say were sent."""
    last_seq: int = -1
    setpoint_t: float = -math.inf
    """Clock time of the last setpoint sent to it."""
    acks: dict = field(default_factory=dict)
    """command -> callback(ack) of the command waiting for a COMMAND_ACK."""
    commanding: asyncio.Lock = field(default_factory=asyncio.Lock, repr=False, compare=False)
    """Held by the command in flight: one at a time per vehicle, as MAVLink's command
    protocol asks (an ACK names only its command, so two in flight could take each
    other's)."""
    timesync: TimeSync = field(default_factory=TimeSync)
    """Its TIMESYNC replies: the clock offset plus downlink delay (:mod:`gcs.control.predict`)."""

    id_offset: int = 0
    """Added to its MAVLink sysid to name it fleet-wide (its link's ``id_offset``: with one
    simulator per link above 250 vehicles, link k's vehicles are 250 k + 1 ... 250 k + 250)."""

    @property
    def sysid(self) -> int:
        """Its fleet-wide id: the MAVLink sysid plus its link's ``id_offset`` (the same
        number on one link), as events, reports, the summary and the bus name it."""
        return self.key[1] + self.id_offset

    @property
    def target(self) -> int:
        """The MAVLink sysid it answers to (``target_system`` of what is sent to it)."""
        return self.key[1]

    @property
    def compid(self) -> int:
        return self.key[2]

    @property
    def link_quality(self) -> float:
        """Fraction of this vehicle's frames received (sequence-number gaps), 0..1."""
        return self.rx / self.expected if self.expected else 1.0

    def last_text(self, since: float = -math.inf) -> str | None:
        """The latest STATUSTEXT received at or after clock time ``since``."""
        for t, _sev, text in reversed(self.texts):
            if t >= since:
                return text
            break
        return None

    def send(self, msg: Any) -> None:
        """Send ``msg`` to this vehicle on its own link."""
        self.link.send(msg, self.addr)


class Fleet:
    """Discovered vehicles and their state arrays (see the module docstring)."""

    def __init__(self, clock: Clock, origin: tuple[float, float] | None = None,
                 lost_after: float = 3.0, mode_name: Callable[[str, int], str] | None = None,
                 on_event: Callable[[Event], None] | None = None,
                 position_rate: float = 10.0,
                 on_param: Callable[[Vehicle], None] | None = None) -> None:
        self.clock = clock
        self.origin = FlatEarth(*origin) if origin is not None else None
        """Fleet origin; None: the first position heard becomes the origin."""
        self.lost_after = float(lost_after)
        self.mode_name = mode_name or (lambda ap, cm: str(cm))
        self.event_hooks: list[Callable[[Event], None]] = [] if on_event is None \
            else [on_event]
        """Called in turn with each event (subscribers append themselves)."""
        self.on_param = on_param
        """Called with the vehicle after each PARAM_VALUE is recorded (``v.params``)."""
        self.vehicles: dict[tuple[str, int, int], Vehicle] = {}
        self.by_slot: list[Vehicle] = []
        self.events: list[Event] = []
        cap = 8
        self.pos = np.full((cap, 2), np.nan)
        self.vel = np.zeros((cap, 2))
        self.alt = np.zeros(cap)
        self.yaw = np.zeros(cap)
        self.t_pos = np.full(cap, -np.inf)
        self.t_seen = np.full(cap, -np.inf)
        self.ignored = 0
        """Messages from unknown vehicles (before their first HEARTBEAT)."""
        self._asked: dict[tuple[str, int, int], float] = {}
        self.position_rate = position_rate
        """Hz a vehicle heard without positions is asked to stream its positions at
        (:meth:`ask_positions`; the bridge's ``position_rate``)."""
        self._asked_positions: dict[int, float] = {}

    # ------------------------------------------------------------------ events
    def event(self, kind: str, sysid: int, text: str, level: str = "info") -> Event:
        ev = Event(self.clock.now(), kind, sysid, text, level)
        self.events.append(ev)
        for hook in self.event_hooks:
            hook(ev)
        return ev

    # ------------------------------------------------------------------ lookup
    def __len__(self) -> int:
        return len(self.by_slot)

    def sysids(self) -> list[int]:
        return sorted(v.sysid for v in self.by_slot)

    def active(self) -> list[Vehicle]:
        """Vehicles not lost."""
        return [v for v in self.by_slot if not v.lost]

    def _grow(self) -> None:
        cap = 2 * len(self.t_seen)
        for name, fill in (("pos", np.nan), ("vel", 0.0), ("alt", 0.0), ("yaw", 0.0),
                           ("t_pos", -np.inf), ("t_seen", -np.inf)):
            old = getattr(self, name)
            new = np.full((cap,) + old.shape[1:], fill)
            new[: len(old)] = old
            setattr(self, name, new)

    # ------------------------------------------------------------------ input
    def handle(self, link: Any, addr: Any, msg: Any) -> Vehicle | None:
        """Update the fleet from one received message; returns its vehicle (or None)."""
        key = (link.name, msg.get_srcSystem(), msg.get_srcComponent())
        v = self.vehicles.get(key)
        mid = msg.get_msgId()
        if v is None:
            if mid != M.MAVLINK_MSG_ID_HEARTBEAT:
                self.ignored += 1
                self._ask_heartbeat(key, link, addr)
                return None
            if msg.type == M.MAV_TYPE_GCS or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                self.ignored += 1
                return None
            v = self._discover(key, link, addr, msg)
        v.addr = addr
        seq = msg.get_seq()
        gap = 1 if v.last_seq < 0 else ((seq - v.last_seq) & 0xFF) or 1
        if gap < 256 - LATE_SEQ:
            v.expected += gap
            v.last_seq = seq
        # else a frame up to LATE_SEQ behind the newest: a reordered one, arriving after
        # the gap it left was counted (not 255 frames lost)
        v.rx += 1
        v.msg_ids[mid] = v.msg_ids.get(mid, 0) + 1
        # any message shows the link is up: on a lossy link (30 %) three 1 Hz HEARTBEATs
        # in a row are often lost while positions still arrive at 10 Hz
        self.t_seen[v.slot] = self.clock.now()
        handler = _HANDLERS.get(mid)
        if handler is not None:
            handler(self, v, msg)
        return v

    def _ask_heartbeat(self, key: tuple[str, int, int], link: Any, addr: Any) -> None:
        """A system heard before its HEARTBEAT: ask for one (MAV_CMD_REQUEST_MESSAGE), at
        most once a second, so discovery does not wait for the 1 Hz HEARTBEAT."""
        now = self.clock.now()
        if now - self._asked.get(key, -math.inf) < 1.0 or key[1] == 0:
            return
        self._asked[key] = now
        link.send(M.MAVLink_command_long_message(
            key[1], key[2], M.MAV_CMD_REQUEST_MESSAGE, 0, float(M.MAVLINK_MSG_ID_HEARTBEAT),
            0, 0, 0, 0, 0, 0), addr)

    def _discover(self, key: tuple[str, int, int], link: Any, addr: Any, msg: Any) -> Vehicle:
        slot = len(self.by_slot)
        if slot >= len(self.t_seen):
            self._grow()
        v = Vehicle(key=key, link=link, addr=addr, slot=slot,
                    autopilot=autopilot_name(msg.autopilot), mav_type=msg.type,
                    id_offset=getattr(link, "id_offset", 0))
        self.vehicles[key] = v
        self.by_slot.append(v)
        self.event("discovered", v.sysid, f"vehicle {v.sysid} ({v.autopilot}) on {link.name}")
        return v

    def ask_positions(self, vehicles: Iterable[Vehicle], now: float) -> int:
        """Ask each of ``vehicles`` that has sent neither a GLOBAL_POSITION_INT nor a
        COMMAND_ACK yet (one that answers commands gets its rates from the streams step,
        with retries; one whose estimate is still settling sends no position for seconds,
        and asking again would turn LOCAL_POSITION_NED back on) for its position stream at
        ``position_rate`` (REQUEST_DATA_STREAM, MAV_DATA_STREAM_POSITION: GLOBAL_POSITION_INT
        and LOCAL_POSITION_NED), at most once a second each; returns how many were asked.
        Not a PX4 vehicle: PX4 streams its positions unasked (and its REQUEST_DATA_STREAM
        support is not ArduPilot's).
        An ArduCopter port streams nothing but its HEARTBEAT until asked (SRx_ defaults 0),
        so MAVProxy asks at connect; the streams step then sets each message's rate by
        SET_MESSAGE_INTERVAL with its ACK (LOCAL_POSITION_NED off). REQUEST_DATA_STREAM has
        no ACK, so no answer to this can be taken for the streams step's own (a COMMAND_ACK
        names only the command: a second SET_MESSAGE_INTERVAL in flight would make one
        ACK ambiguous). Called from the discover step's loop, never from a message handler:
        in lockstep a send from a task woken by the simulator's report acts at a
        reproducible step, one from a handler does not."""
        asked = 0
        for v in vehicles:
            if v.autopilot == "px4" or M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT in v.msg_ids \
                    or M.MAVLINK_MSG_ID_COMMAND_ACK in v.msg_ids \
                    or now - self._asked_positions.get(v.slot, -math.inf) < 1.0:
                continue
            self._asked_positions[v.slot] = now
            v.send(M.MAVLink_request_data_stream_message(
                v.target, v.compid, M.MAV_DATA_STREAM_POSITION,
                max(1, round(self.position_rate)), 1))
            asked += 1
        return asked

    def _heartbeat(self, v: Vehicle, msg: Any) -> None:
        now = self.clock.now()
        self.t_seen[v.slot] = now
        if v.lost:
            v.lost = False
            self.event("regained", v.sysid, f"vehicle {v.sysid} heard again", "warning")
        if msg.custom_mode != v.custom_mode or v.mode == "?":
            v.custom_mode = msg.custom_mode
            name = self.mode_name(v.autopilot, msg.custom_mode)
            if name != v.mode:
                v.mode = name
                self.event("mode", v.sysid, f"vehicle {v.sysid} mode {name}")
        armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        if armed != v.armed:
            v.armed = armed
            self.event("armed" if armed else "disarmed", v.sysid,
                       f"vehicle {v.sysid} {'armed' if armed else 'disarmed'}")
        v.base_mode = msg.base_mode
        v.system_status = msg.system_status

    def _global_position(self, v: Vehicle, msg: Any) -> None:
        if v.has_position and not self._in_order(v, msg.time_boot_ms * 1e-3):
            return
        now = self.clock.now()
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
        if self.origin is None:
            self.origin = FlatEarth(lat, lon)
            self.event("origin", v.sysid, f"fleet origin {lat:.7f},{lon:.7f} (vehicle {v.sysid})")
        n, e = self.origin.to_ne(lat, lon)
        s = v.slot
        self.pos[s, 0], self.pos[s, 1] = n, e
        vn, ve = msg.vx * 0.01, msg.vy * 0.01
        self.vel[s, 0], self.vel[s, 1] = vn, ve
        self.alt[s] = msg.relative_alt * 1e-3
        if msg.hdg != 65535:
            self.yaw[s] = math.radians(msg.hdg * 0.01)
        elif vn or ve:
            self.yaw[s] = math.atan2(ve, vn)
        self.t_pos[s] = now
        v.has_position = True
        v.home_amsl = msg.alt * 1e-3 - msg.relative_alt * 1e-3
        v.time_boot = msg.time_boot_ms * 1e-3
        self.clock.observe(v.time_boot)
        now = self.clock.now()
        v.boot_offset = min(v.boot_offset, now - v.time_boot)

    def _in_order(self, v: Vehicle, t: float) -> bool:
        """Whether a sample of ``v`` stamped ``t`` (time_boot s) is to be used: newer than
        the newest accepted, or a reboot (see the module docstring); a drop is counted."""
        last = v.time_boot
        if t > last:
            return True
        if last - t > REBOOT_BACK:
            v.reboots += 1
            v.boot_offset = math.inf
            v.timesync = TimeSync()
            self.event("rebooted", v.sysid, f"vehicle {v.sysid} rebooted (position time "
                       f"{t:.3f} s after {last:.3f} s)", "warning")
            return True
        first = not (v.samples_out_of_order or v.samples_duplicate)
        if t == last:
            v.samples_duplicate += 1
        else:
            v.samples_out_of_order += 1
        if first:
            what = "a repeated" if t == last else "an older"
            self.event("out_of_order", v.sysid, f"vehicle {v.sysid}: {what} position "
                       f"({t:.3f} s after {last:.3f} s) dropped (a reordering link; further "
                       "ones only counted)", "warning")
        return False

    def order_stats(self) -> dict[str, int]:
        """Samples dropped as out of order or duplicate, and reboots, over the fleet."""
        vs = self.by_slot
        return {"samples_out_of_order": sum(v.samples_out_of_order for v in vs),
                "samples_duplicate": sum(v.samples_duplicate for v in vs),
                "vehicle_reboots": sum(v.reboots for v in vs)}

    def _statustext(self, v: Vehicle, msg: Any) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
        text = text.split("\x00", 1)[0]
        for severity, whole in v.chunks.add(self.clock.now(), msg.severity, text,
                                            int(getattr(msg, "id", 0) or 0),
                                            int(getattr(msg, "chunk_seq", 0) or 0),
                                            len(text) >= CHUNK):
            self._text(v, severity, whole.strip())

    def _text(self, v: Vehicle, severity: int, text: str) -> None:
        """A whole STATUSTEXT of ``v``: kept in ``v.texts`` and logged as an event."""
        v.texts.append((self.clock.now(), severity, text))
        level = "error" if severity <= M.MAV_SEVERITY_ERROR else \
            "warning" if severity <= M.MAV_SEVERITY_WARNING else "info"
        self.event("statustext", v.sysid, f"vehicle {v.sysid}: {text}", level)

    def _param_value(self, v: Vehicle, msg: Any) -> None:
        if math.isfinite(msg.param_value):
            name = param_name(msg.param_id)
            v.params[name] = (float(msg.param_value), v.params.get(name, (0.0, 0))[1] + 1)
            if self.on_param is not None:
                self.on_param(v)

    def _extended_sys_state(self, v: Vehicle, msg: Any) -> None:
        v.landed_state = msg.landed_state

    def _timesync(self, v: Vehicle, msg: Any) -> None:
        if msg.tc1 != 0:  # a reply to the bridge's request (ts1 = the bridge's clock, ns)
            v.timesync.add(msg.tc1, msg.ts1, self.clock.now())
        elif msg.ts1 > 0:  # the vehicle's own request (PX4 sends them): answer it
            v.send(M.MAVLink_timesync_message(int(self.clock.now() * 1e9) + 1, msg.ts1))

    def sample_start(self, vehicles: list[Vehicle], slack: float = 0.05) -> np.ndarray:
        """(K,) clock s from which setpoints sent act on each vehicle's last position:
        ``time_boot - phi`` (TIMESYNC, :mod:`gcs.control.predict`), kept within [arrival - round
        trip - ``slack``, arrival] (a sample cannot be much older on arrival than the
        longest recent round trip and is overtaken from its arrival at the latest, whatever
        an offset estimate says while the clock follows a slipping simulator; the longest,
        not the shortest: a link whose delay grows would otherwise have its samples taken
        for newer than they are); the arrival time while no reply has come."""
        out = np.empty(len(vehicles))
        # lockstep: a frame is read while the clock still shows the simulator's previous
        # report (up to a grant, 0.1 s, before the sample's instant), so its arrival is no
        # bound; its stamp less phi is exact, and never past the clock's present
        lockstep = self.clock.lockstep
        for j, v in enumerate(vehicles):
            phi, rtt, arrived = v.timesync.phi, v.timesync.rtt_max, self.t_pos[v.slot]
            if lockstep and phi is not None:
                out[j] = min(self.clock.now(), v.time_boot - phi)
            elif phi is None or rtt is None:
                out[j] = arrived
            else:
                out[j] = min(arrived, max(arrived - rtt - slack, v.time_boot - phi))
        return out

    def _command_ack(self, v: Vehicle, msg: Any) -> None:
        # an ACK addressed to another ground station (MAVLink 2's target fields; 0 where
        # an autopilot leaves them unset) answers its command, not ours
        mav = getattr(v.link, "mav", None)
        if mav is not None and (getattr(msg, "target_system", 0) not in (0, mav.srcSystem)
                                or getattr(msg, "target_component", 0)
                                not in (0, mav.srcComponent)):
            return
        callback = v.acks.get(msg.command)
        if callback is not None:
            callback(msg)

    # ------------------------------------------------------------------ timers
    def check_lost(self) -> list[Vehicle]:
        """Mark vehicles not heard for ``lost_after`` s lost; returns the newly lost ones."""
        now = self.clock.now()
        out = []
        for v in self.by_slot:
            for severity, text in v.chunks.expire(now):  # a chunk that never came
                self._text(v, severity, text.strip())
            if not v.lost and now - self.t_seen[v.slot] > self.lost_after:
                v.lost = True
                out.append(v)
                self.event("lost", v.sysid, f"vehicle {v.sysid} lost (nothing heard for "
                           f"{self.lost_after:g} s)", "warning")
        return out

    def fresh(self, vehicles: list[Vehicle], max_age: float) -> tuple[list[Vehicle],
                                                                       list[Vehicle]]:
        """Split ``vehicles`` into (fresh, stale): fresh ones are not lost and have a
        position younger than ``max_age`` vehicle s."""
        now = self.clock.now()
        fresh, stale = [], []
        for v in vehicles:
            ok = not v.lost and v.has_position and now - self.t_pos[v.slot] <= max_age
            (fresh if ok else stale).append(v)
        return fresh, stale

    def snapshot(self, vehicles: list[Vehicle], at: float | None = None,
                 max_extrapolation: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions (K, 2) m, velocities (K, 2) m/s, yaw (K,) rad) of ``vehicles``.

        With ``at`` (clock time), each position is moved along its velocity from the time
        it arrived to ``at`` (at most ``max_extrapolation`` s either way), so every row
        describes the same instant.
        """
        slots = np.fromiter((v.slot for v in vehicles), dtype=np.intp, count=len(vehicles))
        pos = self.pos[slots].copy()
        vel = self.vel[slots].copy()
        if at is not None and len(slots):
            dt = np.clip(at - self.t_pos[slots], -max_extrapolation, max_extrapolation)
            pos += vel * dt[:, None]
        return pos, vel, self.yaw[slots].copy()


_HANDLERS: dict[int, Callable[[Fleet, Vehicle, Any], None]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: Fleet._heartbeat,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: Fleet._global_position,
    M.MAVLINK_MSG_ID_STATUSTEXT: Fleet._statustext,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: Fleet._extended_sys_state,
    M.MAVLINK_MSG_ID_COMMAND_ACK: Fleet._command_ack,
    M.MAVLINK_MSG_ID_TIMESYNC: Fleet._timesync,
    M.MAVLINK_MSG_ID_PARAM_VALUE: Fleet._param_value,
}


def sysid_ranges(ids, sep: str = ", ") -> str:
    """"1-5, 7" from sysids [1, 2, 3, 4, 5, 7] (any order; ``sep`` between the runs)."""
    out, start, prev = [], None, None
    for i in sorted(ids):
        if start is None:
            start = prev = i
        elif i == prev + 1:
            prev = i
        else:
            out.append(f"{start}-{prev}" if prev != start else f"{start}")
            start = prev = i
    if start is not None:
        out.append(f"{start}-{prev}" if prev != start else f"{start}")
    return sep.join(out)
