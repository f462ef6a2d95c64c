"""Payloads of the Zenoh bus: compact JSON (UTF-8), schema version 1, units stated per field.

Every payload is one JSON object with ``"v": 1`` (the schema version) and ``"kind"`` (what
it is). :func:`encode` writes compact JSON (no spaces, floats by ``repr``, so a float64
survives the round trip bit for bit); non-finite numbers are written as ``null``.
:func:`decode` checks the version, the kind expected on that key and every field; a payload
that fails raises :class:`SchemaError` whose ``reason`` is one line naming the field.
Receivers log that reason and drop the payload; nothing else happens (see docs/bus.md).

Kinds (fields beyond ``v`` and ``kind``; t is mission time in vehicle s, positions m
North/East of the fleet origin, velocities m/s North/East, angles rad from North toward
East):

* ``fleet_state``: t, seq (publisher's counter), tick (planner tick number or null:
  telemetry only), sent (publisher's wall clock, s, for latency), sysid [int: fleet-wide
  vehicle ids, 1..:data:`MAX_VEHICLE_ID`],
  pos [[n, e] | null], vel [[vn, ve] | null], yaw [rad | null], mode [str], armed [bool],
  link_age [s | null], guidance (null or {heading rad, speed m/s}), scenario (str | null),
  optional want_weights (bool: planner nodes add their weight rows to their plans);
* ``uav_state``: one row of the above: t, sysid, pos, vel, yaw, mode, armed, link_age;
* ``setpoint``: t, sysid, vel [vn, ve] m/s (as sent to the vehicle), source ("local",
  "remote", "hold", ...);
* ``plan``: a planner node's setpoints for its UAVs: t and tick and seq of the
  ``fleet_state`` it planned from, sent (copied from it), node (name), planner, sysid [int],
  v_target [[vn, ve]] m/s, dcore rad, obstacle (index or -1), compute (s of planning);
  columns [int] (the snapshot's sysids, in its row order) and the weights behind
  v_target, only when asked (``want_weights``): weights (one row W^i of len(columns) per
  sysid) or weights_nz ([[row, column, w], ...] of the entries that are not 0);
* ``event``: t, kind_of (event kind), sysid (0: the bridge), text, level;
* ``command``: id (str, chosen by the sender), name (one of :data:`COMMAND_NAMES`),
  heading (rad) and speed (m/s) for ``set_velocity``;
* ``ack``: id, name, accepted (bool), reason (str);
* ``status``: the latest ``fleet_state`` (or null before the first), events (the last
  few ``event`` payloads), remote (null or {fresh [int], stale [int]}).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import GcsError

__all__ = ["SCHEMA_VERSION", "MAX_VEHICLE_ID", "SchemaError", "COMMAND_NAMES", "SetVelocity",
           "Hold", "Resume", "LandAll", "RTL", "Command", "encode", "decode", "command_payload",
           "command_from_payload", "finite_or_none", "plan_weights"]

SCHEMA_VERSION = 1

MAX_VEHICLE_ID = 65535
"""Largest vehicle id on the bus. A ``sysid`` field holds the vehicle's fleet-wide id:
its MAVLink system id (1..250 on one link) plus its link's id offset, so a fleet over
several links (``gcs --sitl 1000``: 250 a link) has ids past 255 (docs/bus.md)."""
"""The ``"v"`` of every payload this module writes and the only one it accepts."""

COMMAND_NAMES = ("set_velocity", "hold", "resume", "land_all", "rtl")
"""Operator commands, also the last element of their key ``flock/<fleet>/cmd/<name>``."""

_ID = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")


class SchemaError(GcsError, ValueError):
    """A payload refused. Attributes: ``reason`` (one line), ``payload_id`` (the command id
    if one could be read, else None: lets a receiver refuse a command with an ack)."""

    def __init__(self, reason: str, payload_id: str | None = None) -> None:
        self.reason = reason
        self.payload_id = payload_id
        super().__init__(reason)


# ---------------------------------------------------------------------------- commands
@dataclass(frozen=True)
class SetVelocity:
    """Set the desired flock velocity live: dcore := heading, V^e_xy := speed."""

    id: str
    """Sender's command id (1-64 of ``A-Za-z0-9_.:-``); the ack carries it back."""
    heading_rad: float
    """Desired core heading dcore, rad from North toward East (any finite value)."""
    speed_mps: float
    """Desired flocking speed V^e_xy, m/s (the bridge checks it against [V_min, V_max])."""
    name: str = "set_velocity"
    """Command name (fixed)."""

    def __post_init__(self) -> None:
        _check_id(self.id)
        if not math.isfinite(self.heading_rad):
            raise SchemaError(f"set_velocity heading = {self.heading_rad!r}: expected a "
                              "finite number of rad", self.id)
        if not (math.isfinite(self.speed_mps) and self.speed_mps > 0):
            raise SchemaError(f"set_velocity speed = {self.speed_mps!r}: expected a finite "
                              "number > 0 m/s", self.id)


@dataclass(frozen=True)
class Hold:
    """Stop flocking and hold position (the autopilot's hold/loiter mode)."""

    id: str
    """Sender's command id."""
    name: str = "hold"
    """Command name (fixed)."""

    def __post_init__(self) -> None:
        _check_id(self.id)


@dataclass(frozen=True)
class Resume:
    """Resume flocking after a hold."""

    id: str
    """Sender's command id."""
    name: str = "resume"
    """Command name (fixed)."""

    def __post_init__(self) -> None:
        _check_id(self.id)


@dataclass(frozen=True)
class LandAll:
    """Land every vehicle where it is."""

    id: str
    """Sender's command id."""
    name: str = "land_all"
    """Command name (fixed)."""

    def __post_init__(self) -> None:
        _check_id(self.id)


@dataclass(frozen=True)
class RTL:
    """Every vehicle returns to its launch point."""

    id: str
    """Sender's command id."""
    name: str = "rtl"
    """Command name (fixed)."""

    def __post_init__(self) -> None:
        _check_id(self.id)


Command = SetVelocity | Hold | Resume | LandAll | RTL
"""Any operator command."""

_COMMAND_TYPES = {"hold": Hold, "resume": Resume, "land_all": LandAll, "rtl": RTL}


def _check_id(cid: object) -> None:
    if not isinstance(cid, str) or not _ID.match(cid):
        raise SchemaError(f"command id = {cid!r}: expected 1-64 of A-Za-z0-9_.:-")


def command_payload(cmd: Command) -> dict:
    """The ``command`` payload of ``cmd``."""
    out = {"v": SCHEMA_VERSION, "kind": "command", "id": cmd.id, "name": cmd.name}
    if isinstance(cmd, SetVelocity):
        out.update(heading=cmd.heading_rad, speed=cmd.speed_mps)
    return out


def command_from_payload(msg: dict, key_name: str | None = None) -> Command:
    """The typed command of a decoded ``command`` payload (``key_name``: the last element of
    the key it came on, which must agree with ``name``)."""
    cid = msg.get("id")
    payload_id = cid if isinstance(cid, str) and _ID.match(cid) else None
    name = msg.get("name")
    if name not in COMMAND_NAMES:
        raise SchemaError(f"command name = {name!r}: expected one of "
                          f"{', '.join(COMMAND_NAMES)}", payload_id)
    if key_name is not None and key_name != name:
        raise SchemaError(f"command name {name!r} sent on key .../cmd/{key_name}", payload_id)
    if name == "set_velocity":
        heading, speed = msg.get("heading"), msg.get("speed")
        for field_, value in (("heading", heading), ("speed", speed)):
            if not _is_number(value):
                raise SchemaError(f"set_velocity {field_} = {value!r}: expected a number",
                                  payload_id)
        return SetVelocity(cid, float(heading), float(speed))
    return _COMMAND_TYPES[name](cid)


# ---------------------------------------------------------------------------- encoding
def finite_or_none(x: Any) -> float | None:
    """``float(x)`` if finite, else None (JSON has no NaN or inf)."""
    x = float(x)
    return x if math.isfinite(x) else None


def encode(msg: dict) -> bytes:
    """Compact JSON of a payload dict (which must carry ``v`` and ``kind``)."""
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()


def decode(data: bytes | bytearray | memoryview | str, kind: str | tuple[str, ...]) -> dict:
    """Parse and validate a payload of ``kind`` (or one of several); raises SchemaError."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        if len(data) > 4_000_000:
            raise SchemaError(f"payload of {len(data)} bytes: expected at most 4 MB")
        try:
            text = bytes(data).decode("utf-8")
        except UnicodeDecodeError:
            raise SchemaError("payload is not UTF-8") from None
    else:
        text = data
    try:
        msg = json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError) as exc:
        raise SchemaError(f"payload is not JSON ({str(exc)[:80]})") from None
    if not isinstance(msg, dict):
        raise SchemaError(f"payload is a JSON {type(msg).__name__}: expected an object")
    version = msg.get("v")
    if version != SCHEMA_VERSION or isinstance(version, bool):
        raise SchemaError(f"schema version v = {version!r}: expected {SCHEMA_VERSION}",
                          msg.get("id") if isinstance(msg.get("id"), str) else None)
    got = msg.get("kind")
    kinds = (kind,) if isinstance(kind, str) else kind
    if got not in kinds:
        raise SchemaError(f"kind = {got!r}: expected {' or '.join(map(repr, kinds))}")
    _VALIDATORS[got](msg)
    return msg


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not allowed")


def _is_number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _need(msg: dict, field_: str, test, expected: str) -> Any:
    value = msg.get(field_, _MISSING)
    if value is _MISSING:
        raise SchemaError(f"{msg['kind']}.{field_} missing: expected {expected}")
    if not test(value):
        raise SchemaError(f"{msg['kind']}.{field_} = {_short(value)}: expected {expected}")
    return value


_MISSING = object()


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _sysid(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= MAX_VEHICLE_ID


def _vec2_or_none(x: object) -> bool:
    return x is None or (isinstance(x, list) and len(x) == 2 and all(map(_is_number, x)))


def _vec2(x: object) -> bool:
    return x is not None and _vec2_or_none(x)


def _num_or_none(x: object) -> bool:
    return x is None or _is_number(x)


def _list_of(test):
    return lambda x: isinstance(x, list) and all(test(e) for e in x)


def _str(x: object) -> bool:
    return isinstance(x, str) and len(x) <= 200


def _guidance(x: object) -> bool:
    return x is None or (isinstance(x, dict) and _is_number(x.get("heading"))
                         and _is_number(x.get("speed")) and x["speed"] > 0)


def _fleet_state(msg: dict) -> None:
    _need(msg, "t", _is_number, "mission time, s")
    _need(msg, "seq", lambda x: isinstance(x, int) and not isinstance(x, bool) and x >= 0,
          "an int >= 0")
    _need(msg, "tick", lambda x: x is None or (isinstance(x, int) and not isinstance(x, bool)),
          "an int or null")
    _need(msg, "sent", _is_number, "wall s")
    ids = _need(msg, "sysid", _list_of(_sysid), f"a list of vehicle ids 1..{MAX_VEHICLE_ID}")
    if len(set(ids)) != len(ids):
        raise SchemaError("fleet_state.sysid has duplicates")
    n = len(ids)
    for field_, test, expected in (
            ("pos", _vec2_or_none, "[north, east] m or null"),
            ("vel", _vec2_or_none, "[vn, ve] m/s or null"),
            ("yaw", _num_or_none, "rad or null"),
            ("mode", _str, "a mode name"),
            ("armed", lambda x: isinstance(x, bool), "true or false"),
            ("link_age", _num_or_none, "s or null")):
        rows = _need(msg, field_, lambda x: isinstance(x, list), f"a list of {n}")
        if len(rows) != n:
            raise SchemaError(f"fleet_state.{field_} has {len(rows)} rows: expected {n} "
                              "(one per sysid)")
        for i, row in enumerate(rows):
            if not test(row):
                raise SchemaError(f"fleet_state.{field_}[{i}] = {_short(row)}: expected "
                                  f"{expected}")
    _need(msg, "guidance", _guidance, "null or {heading rad, speed m/s > 0}")
    _need(msg, "scenario", lambda x: x is None or _str(x), "a scenario name or null")
    if not isinstance(msg.get("want_weights", False), bool):
        raise SchemaError("fleet_state.want_weights: expected true or false")


def _uav_state(msg: dict) -> None:
    _need(msg, "t", _is_number, "mission time, s")
    _need(msg, "sysid", _sysid, f"a vehicle id 1..{MAX_VEHICLE_ID}")
    _need(msg, "pos", _vec2_or_none, "[north, east] m or null")
    _need(msg, "vel", _vec2_or_none, "[vn, ve] m/s or null")
    _need(msg, "yaw", _num_or_none, "rad or null")
    _need(msg, "mode", _str, "a mode name")
    _need(msg, "armed", lambda x: isinstance(x, bool), "true or false")
    _need(msg, "link_age", _num_or_none, "s or null")


def _setpoint(msg: dict) -> None:
    _need(msg, "t", _is_number, "mission time, s")
    _need(msg, "sysid", _sysid, f"a vehicle id 1..{MAX_VEHICLE_ID}")
    _need(msg, "vel", _vec2, "[vn, ve] m/s")
    _need(msg, "source", _str, "a string")


def _plan(msg: dict) -> None:
    _need(msg, "t", _is_number, "mission time, s")
    _need(msg, "tick", lambda x: x is None or (isinstance(x, int) and not isinstance(x, bool)),
          "an int or null")
    _need(msg, "seq", lambda x: isinstance(x, int) and not isinstance(x, bool), "an int")
    _need(msg, "sent", _is_number, "wall s")
    _need(msg, "node", _str, "the node's name")
    _need(msg, "planner", _str, "the planner's name")
    ids = _need(msg, "sysid", _list_of(_sysid), f"a list of vehicle ids 1..{MAX_VEHICLE_ID}")
    rows = _need(msg, "v_target", _list_of(_vec2), "a list of [vn, ve] m/s")
    if len(rows) != len(ids):
        raise SchemaError(f"plan.v_target has {len(rows)} rows: expected {len(ids)}")
    _need(msg, "dcore", _is_number, "rad")
    _need(msg, "obstacle", lambda x: isinstance(x, int) and not isinstance(x, bool), "an int")
    _need(msg, "compute", _is_number, "s")
    plan_weights(msg)


def plan_weights(msg: dict) -> np.ndarray | None:
    """The (len(sysid), len(columns)) weight rows of a ``plan``, from ``weights`` (dense
    rows) or ``weights_nz`` ([[row, column, w], ...], the entries that are not 0: an nn
    planner's rows have k of them), or None when the plan carries none. Raises
    :class:`SchemaError` on a malformed one."""
    cols, w, nz = msg.get("columns"), msg.get("weights"), msg.get("weights_nz")
    if cols is None and w is None and nz is None:
        return None
    if not _list_of(_sysid)(cols):
        raise SchemaError(f"plan.columns = {_short(cols)}: expected the snapshot's sysids")
    shape = (len(msg["sysid"]), len(cols))
    if (w is None) == (nz is None):
        raise SchemaError("plan.weights, plan.weights_nz: expected one of them with columns")
    if w is not None:
        try:
            arr = np.array(w, dtype=float)
        except (ValueError, TypeError):
            arr = None
        if arr is None or arr.shape != shape or not np.isfinite(arr).all():
            raise SchemaError(f"plan.weights: expected {shape[0]} rows of {shape[1]} finite "
                              "numbers")
        return arr
    try:
        trip = np.array(nz, dtype=float).reshape(-1, 3)
    except (ValueError, TypeError):
        trip = None
    ok = trip is not None and len(trip) == (len(nz) if isinstance(nz, list) else -1) \
        and np.isfinite(trip).all()
    if ok:
        i, j = trip[:, 0], trip[:, 1]
        ok = bool(np.all((i == np.round(i)) & (j == np.round(j)) & (i >= 0) & (j >= 0)
                         & (i < shape[0]) & (j < shape[1])))
    if not ok:
        raise SchemaError(f"plan.weights_nz: expected [row < {shape[0]}, column < {shape[1]}, "
                          "finite w] triplets")
    arr = np.zeros(shape)
    arr[trip[:, 0].astype(np.intp), trip[:, 1].astype(np.intp)] = trip[:, 2]
    return arr


def _event(msg: dict) -> None:
    _need(msg, "t", _is_number, "s")
    _need(msg, "kind_of", _str, "an event kind")
    _need(msg, "sysid", lambda x: isinstance(x, int) and not isinstance(x, bool)
          and 0 <= x <= MAX_VEHICLE_ID, f"0..{MAX_VEHICLE_ID}")
    _need(msg, "text", lambda x: isinstance(x, str) and len(x) <= 2000, "a string")
    _need(msg, "level", lambda x: x in ("info", "warning", "error"), "info, warning or error")


def _command(msg: dict) -> None:
    command_from_payload(msg)


def _ack(msg: dict) -> None:
    _need(msg, "id", _str, "the command id")
    _need(msg, "name", _str, "the command name")
    _need(msg, "accepted", lambda x: isinstance(x, bool), "true or false")
    _need(msg, "reason", lambda x: isinstance(x, str) and len(x) <= 2000, "a string")


def _status(msg: dict) -> None:
    state = msg.get("state", _MISSING)
    if state is _MISSING:
        raise SchemaError("status.state missing: expected a fleet_state or null")
    if state is not None:
        if not isinstance(state, dict) or state.get("kind") != "fleet_state":
            raise SchemaError("status.state: expected a fleet_state object or null")
        _fleet_state(state)
    events = _need(msg, "events", lambda x: isinstance(x, list), "a list of events")
    for ev in events:
        if not isinstance(ev, dict) or ev.get("kind") != "event":
            raise SchemaError("status.events: expected event objects")
        _event(ev)
    _need(msg, "remote", lambda x: x is None or (
        isinstance(x, dict) and _list_of(_sysid)(x.get("fresh"))
        and _list_of(_sysid)(x.get("stale"))), "null or {fresh, stale}")


_VALIDATORS = {"fleet_state": _fleet_state, "uav_state": _uav_state, "setpoint": _setpoint,
               "plan": _plan, "event": _event, "command": _command, "ack": _ack,
               "status": _status}
