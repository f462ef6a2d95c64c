"""The Zenoh bus of a fleet: key space, sessions, and the bridge's side (:class:`FleetBus`).

Key space (``F`` = fleet name; payloads in :mod:`gcs.schema`, compact JSON, ``"v": 1``):

====================================  ===========  ===========================================
key                                   kind         who puts it, when
====================================  ===========  ===========================================
``flock/F/state``                     fleet_state  bridge: the whole fleet, at the telemetry
                                                   rate; with ``tick`` set: the planner's
                                                   snapshot of that tick
``flock/F/uav/<sysid>/state``         uav_state    bridge: one vehicle (same instant)
``flock/F/uav/<sysid>/setpoint``      setpoint     bridge: each setpoint as sent (tick)
``flock/F/plan/<node>``               plan         planner node: v* of its UAVs per tick
``flock/F/events``                    event        bridge (and nodes): discoveries, losses,
                                                   remote hand-overs, command outcomes
``flock/F/cmd/<name>``                command      operators: set_velocity, hold, resume,
                                                   land_all, rtl
``flock/F/ack``                       ack          bridge: every command accepted or refused
``flock/F/status``                    status       bridge's queryable: the latest snapshot
====================================  ===========  ===========================================

Every callback of a subscriber or queryable runs on one of zenoh's threads; this module
hands the data over under a lock (the bridge polls :meth:`FleetBus.commands` and
:meth:`FleetBus.remote_setpoints` from its own loop). A payload of another schema version,
or malformed, is logged with its reason (logger ``gcs.bus``), counted in
:attr:`FleetBus.refused`, and dropped; a malformed command that carries a readable id is
also acknowledged as refused.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import re
import threading
import time
import weakref
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from . import schema
from .errors import GcsError
from .fleet import sysid_ranges
from .schema import Command, SchemaError

__all__ = ["BusError", "BusConfig", "FleetKeys", "FleetBus", "open_session",
           "parse_endpoint", "add_bus_arguments", "bus_config_from_args", "send_command",
           "fleet_telemetry", "check_command", "compose_setpoints", "attach_bus", "RemoteWeights",
           "DEFAULT_ENDPOINT", "DEFAULT_REMOTE_AGE", "main"]

log = logging.getLogger("gcs.bus")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""The bridge listens here by default; nodes and monitors connect here by default."""
DEFAULT_REMOTE_AGE = 1.0
"""A remote setpoint older than this (clock s, two ticks of 0.5 s) is stale."""

_FLEET = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/(.+)$")


class BusError(GcsError):
    """The bus cannot be configured or opened. Attribute: ``reason``."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"zenoh: {reason}")


def parse_endpoint(text: str) -> str:
    """Check a Zenoh locator ``proto/host:port`` (``tcp/127.0.0.1:7447``); returns it.

    Raises :class:`BusError` naming it."""
    m = _ENDPOINT.match(text.strip()) if isinstance(text, str) else None
    if m is None:
        raise BusError(f"endpoint {text!r}: expected proto/host:port, e.g. {DEFAULT_ENDPOINT}")
    proto, rest = m.groups()
    if proto == "unixsock-stream":
        return text.strip()
    addr = rest.split("#", 1)[0]
    host, sep, port = addr.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise BusError(f"endpoint {text!r}: expected {proto}/host:port with port 1..65535")
    return text.strip()


@dataclass(frozen=True)
class BusConfig:
    """How to open a Zenoh session on a fleet's key space."""

    fleet: str = "default"
    """Fleet name, the second element of every key (1-64 of ``A-Za-z0-9_-``)."""
    mode: str = "peer"
    """Zenoh mode: "peer" (default), "client" (needs a router) or "router"."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to (``tcp/host:port``)."""
    listen: tuple[str, ...] = ()
    """Endpoints to listen on."""
    config_file: str | None = None
    """A Zenoh JSON5 config file, loaded first; the fields above then override it (mode
    always, endpoints and scouting only when given)."""
    multicast: bool = False
    """Multicast scouting (off: peers find each other through the endpoints only)."""
    per_uav_state: bool = True
    """Also put ``flock/F/uav/<sysid>/state`` for every vehicle with each fleet state."""

    def __post_init__(self) -> None:
        if not isinstance(self.fleet, str) or not _FLEET.match(self.fleet):
            raise BusError(f"fleet name {self.fleet!r}: expected 1-64 of A-Za-z0-9_-")
        if self.mode not in ("peer", "client", "router"):
            raise BusError(f"mode {self.mode!r}: expected peer, client or router")
        object.__setattr__(self, "connect", tuple(parse_endpoint(e) for e in self.connect))
        object.__setattr__(self, "listen", tuple(parse_endpoint(e) for e in self.listen))
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise BusError(f"config file {self.config_file!r}: no such file")
        if self.mode == "client" and not self.connect and self.config_file is None:
            raise BusError("client mode needs --zenoh-connect (a router's endpoint)")

    @property
    def keys(self) -> FleetKeys:
        """The fleet's key expressions."""
        return FleetKeys(self.fleet)


@dataclass(frozen=True)
class FleetKeys:
    """Key expressions of one fleet (see the module docstring)."""

    fleet: str
    """Fleet name."""

    @property
    def root(self) -> str:
        """``flock/F``."""
        return f"flock/{self.fleet}"

    @property
    def state(self) -> str:
        return f"{self.root}/state"

    def uav_state(self, sysid: int) -> str:
        return f"{self.root}/uav/{int(sysid)}/state"

    def uav_setpoint(self, sysid: int) -> str:
        return f"{self.root}/uav/{int(sysid)}/setpoint"

    def plan(self, node: str) -> str:
        return f"{self.root}/plan/{node}"

    @property
    def plans(self) -> str:
        return f"{self.root}/plan/*"

    @property
    def events(self) -> str:
        return f"{self.root}/events"

    def cmd(self, name: str) -> str:
        return f"{self.root}/cmd/{name}"

    @property
    def cmds(self) -> str:
        return f"{self.root}/cmd/*"

    @property
    def ack(self) -> str:
        return f"{self.root}/ack"

    @property
    def status(self) -> str:
        return f"{self.root}/status"


def _close_at_exit(obj: object) -> None:
    """Close ``obj`` (weakly held) when the interpreter exits: zenoh runs callbacks on a
    non-daemon Python thread, so a session left open would keep the process alive. The
    hook runs before Python joins its threads (``threading._register_atexit``)."""
    ref = weakref.ref(obj)

    def hook() -> None:
        o = ref()
        if o is not None:
            o.close()

    getattr(threading, "_register_atexit", __import__("atexit").register)(hook)


def open_session(cfg: BusConfig) -> zenoh.Session:
    """A Zenoh session per ``cfg``; raises :class:`BusError` with zenoh's reason."""
    try:
        z = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
        z.insert_json5("mode", f'"{cfg.mode}"')
        if cfg.listen:
            z.insert_json5("listen/endpoints", _json_list(cfg.listen))
        if cfg.connect:
            z.insert_json5("connect/endpoints", _json_list(cfg.connect))
        if cfg.config_file is None or cfg.multicast:
            z.insert_json5("scouting/multicast/enabled", "true" if cfg.multicast else "false")
    except Exception as exc:  # zenoh raises ZError for a bad file or value
        raise BusError(f"bad configuration: {exc}") from None
    try:
        return zenoh.open(z)
    except Exception as exc:
        raise BusError(f"cannot open a {cfg.mode} session "
                       f"(listen {list(cfg.listen)}, connect {list(cfg.connect)}): {exc}"
                       ) from None


def _json_list(items: Iterable[str]) -> str:
    return "[" + ",".join(f'"{e}"' for e in items) + "]"


def _rows(a: np.ndarray | None, n: int, width: int) -> list:
    if a is None:
        return [None] * n
    a = np.asarray(a, dtype=float).reshape(n, width) if width > 1 else \
        np.asarray(a, dtype=float).reshape(n)
    if width == 1:
        return [float(x) if math.isfinite(x) else None for x in a.tolist()]
    ok = np.isfinite(a).all(axis=1).tolist()
    return [row if good else None for row, good in zip(a.tolist(), ok, strict=True)]


@dataclass
class _Remote:
    v: np.ndarray
    received: float
    tick: int | None
    t: float
    node: str
    w: np.ndarray | None = None
    columns: tuple | None = None


@dataclass
class _Counters:
    published: int = 0
    """Payloads put."""
    received: int = 0
    """Payloads accepted."""
    refused: dict = field(default_factory=dict)
    """key -> payloads refused there."""


class FleetBus:
    """The bridge's end of the bus: publishes state, setpoints and events; hears operator
    commands and planner nodes; answers ``flock/F/status``.

    ``clock`` gives the time used for remote-setpoint ages (s; pass the bridge's
    ``Clock.now`` so ages are vehicle seconds; default ``time.monotonic``). ``on_command``
    and ``on_plan``, if given, are called on a zenoh thread with each accepted command /
    plan payload (hand over with ``loop.call_soon_threadsafe``). Use as a context manager
    or call :meth:`close`.
    """

    def __init__(self, cfg: BusConfig, *, clock: Callable[[], float] = time.monotonic,
                 on_command: Callable[[Command], None] | None = None,
                 on_plan: Callable[[dict], None] | None = None,
                 history: int = 20) -> None:
        self.cfg = cfg
        self.keys = cfg.keys
        self.clock = clock
        self.on_command = on_command
        self.on_plan = on_plan
        self.counters = _Counters()
        self._lock = threading.Lock()
        self._commands: deque[Command] = deque(maxlen=1000)
        self._pending: set[str] = set()
        """Ids of commands delivered by :meth:`commands` and not yet acknowledged."""
        self._answered: OrderedDict[str, bytes] = OrderedDict()
        """id -> its ack payload, for the last 256 commands (a resend is answered again)."""
        self._remote: dict[int, _Remote] = {}
        self._remote_stale: set[int] = set()
        self._remote_seen: set[int] = set()
        self._last_state: dict | None = None
        self._last_state_bytes: bytes | None = None
        self._events: deque[dict] = deque(maxlen=history)
        self._seq = 0
        self._t = 0.0
        self.session = open_session(cfg)
        try:
            s, k = self.session, self.keys
            self._pub_state = s.declare_publisher(k.state, express=True)
            self._pub_events = s.declare_publisher(k.events)
            self._pub_ack = s.declare_publisher(k.ack)
            self._pub_uav: dict[int, zenoh.Publisher] = {}
            self._pub_sp: dict[int, zenoh.Publisher] = {}
            self._subs = [s.declare_subscriber(k.cmds, self._on_command),
                          s.declare_subscriber(k.plans, self._on_plan)]
            self._queryable = s.declare_queryable(k.status, self._on_status)
            self._nodes: set[str] = set()
            self._node_sub = s.liveliness().declare_subscriber(
                f"{k.root}/node/*", self._on_node, history=True)
        except Exception:
            self.session.close()
            raise
        _close_at_exit(self)

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        with contextlib.suppress(Exception):
            if not self.session.is_closed():
                self.session.close()

    def __enter__(self) -> FleetBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def refused(self) -> dict[str, int]:
        """key -> payloads refused on it (bad version, malformed)."""
        with self._lock:
            return dict(self.counters.refused)

    def _refuse(self, key: str, reason: str) -> None:
        with self._lock:
            self.counters.refused[key] = self.counters.refused.get(key, 0) + 1
        log.warning("refused a payload on %s: %s", key, reason)

    # ------------------------------------------------------------------ publishing
    def publish_state(self, t: float, sysids: Sequence[int], positions: np.ndarray,
                      velocities: np.ndarray, yaw: np.ndarray | None = None,
                      mode: Sequence[str] | None = None, armed: Sequence[bool] | None = None,
                      link_age: Sequence[float] | None = None, *, tick: int | None = None,
                      guidance: tuple[float, float] | None = None,
                      scenario: str | None = None, want_weights: bool = False) -> dict:
        """Put the fleet's state (``flock/F/state``, and one ``uav/<sysid>/state`` per
        vehicle unless ``per_uav_state`` is off). Returns the payload.

        ``t`` mission s; ``sysids`` (N,); ``positions`` (N, 2) m N/E of the fleet origin;
        ``velocities`` (N, 2) m/s; ``yaw`` (N,) rad (heading); ``mode`` (N,) names;
        ``armed`` (N,); ``link_age`` (N,) s since the last HEARTBEAT. Non-finite rows go
        out as null. ``tick``: the planner tick this snapshot is (planner nodes plan only
        from payloads with a tick; pass the exact arrays given to ``plan_tick``).
        ``guidance``: the operator's (heading rad, speed m/s) override in force, or None.
        ``want_weights``: ask the nodes for their weight rows too (:class:`RemoteWeights`).
        """
        ids = [int(s) for s in sysids]
        n = len(ids)
        msg = {"v": schema.SCHEMA_VERSION, "kind": "fleet_state", "t": float(t),
               "seq": self._seq, "tick": None if tick is None else int(tick),
               "sent": time.time(), "sysid": ids, "pos": _rows(positions, n, 2),
               "vel": _rows(velocities, n, 2), "yaw": _rows(yaw, n, 1),
               "mode": [str(m)[:32] for m in mode] if mode is not None else ["?"] * n,
               "armed": [bool(a) for a in armed] if armed is not None else [False] * n,
               "link_age": _rows(link_age, n, 1),
               "guidance": None if guidance is None else
               {"heading": float(guidance[0]), "speed": float(guidance[1])},
               "scenario": scenario}
        if want_weights:
            msg["want_weights"] = True
        self._seq += 1
        self._t = float(t)
        data = schema.encode(msg)
        self._pub_state.put(data)
        published = 1
        if self.cfg.per_uav_state:
            for i, sid in enumerate(ids):
                pub = self._pub_uav.get(sid)
                if pub is None:
                    pub = self._pub_uav[sid] = self.session.declare_publisher(
                        self.keys.uav_state(sid))
                pub.put(schema.encode({
                    "v": schema.SCHEMA_VERSION, "kind": "uav_state", "t": msg["t"],
                    "sysid": sid, "pos": msg["pos"][i], "vel": msg["vel"][i],
                    "yaw": msg["yaw"][i], "mode": msg["mode"][i], "armed": msg["armed"][i],
                    "link_age": msg["link_age"][i]}))
                published += 1
        with self._lock:
            self._last_state, self._last_state_bytes = msg, data
            self.counters.published += published
        return msg

    def publish_setpoints(self, t: float, sysids: Sequence[int], v_target: np.ndarray,
                          source: str | Sequence[str] = "local") -> None:
        """Put each setpoint as sent: ``flock/F/uav/<sysid>/setpoint``; ``v_target``
        (N, 2) m/s N/E; ``source``: "local", "remote" (a node's), "fallback", "hold", ...
        for all, or one per row."""
        v = np.asarray(v_target, dtype=float).reshape(len(sysids), 2).tolist()
        sources = [source] * len(v) if isinstance(source, str) else list(source)
        for sid, row, src in zip(sysids, v, sources, strict=True):
            sid = int(sid)
            pub = self._pub_sp.get(sid)
            if pub is None:
                pub = self._pub_sp[sid] = self.session.declare_publisher(
                    self.keys.uav_setpoint(sid))
            if not all(map(math.isfinite, row)):
                continue
            pub.put(schema.encode({"v": schema.SCHEMA_VERSION, "kind": "setpoint",
                                   "t": float(t), "sysid": sid, "vel": row,
                                   "source": str(src)[:32]}))
        with self._lock:
            self.counters.published += len(v)

    def publish_event(self, kind: str, text: str, sysid: int = 0, level: str = "info",
                      t: float | None = None) -> dict:
        """Put an event on ``flock/F/events`` (``t`` mission s, default the last state's)."""
        if level not in ("info", "warning", "error"):
            level = "info"
        msg = {"v": schema.SCHEMA_VERSION, "kind": "event",
               "t": float(self._t if t is None or not math.isfinite(t) else t),
               "kind_of": str(kind)[:64], "sysid": int(sysid) if 0 <= int(sysid) <= 255 else 0,
               "text": str(text)[:2000], "level": level}
        self._pub_events.put(schema.encode(msg))
        with self._lock:
            self._events.append(msg)
            self.counters.published += 1
        return msg

    # ------------------------------------------------------------------ commands
    def _on_command(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = schema.decode(sample.payload.to_bytes(), "command")
            cmd = schema.command_from_payload(msg, key.rsplit("/", 1)[-1])
        except SchemaError as exc:
            self._refuse(key, exc.reason)
            if exc.payload_id is not None:
                self._put_ack(exc.payload_id, key.rsplit("/", 1)[-1], False,
                              f"refused: {exc.reason}")
            return
        except Exception as exc:  # never let a payload kill zenoh's thread
            self._refuse(key, f"unreadable ({exc!r})")
            return
        with self._lock:
            again = self._answered.get(cmd.id)
            repeat = again is not None or cmd.id in self._pending
            if not repeat:
                self._pending.add(cmd.id)
                self._commands.append(cmd)
                self.counters.received += 1
        if again is not None:  # a resend of an answered command: the same answer, once more
            self._pub_ack.put(again)
        if repeat:
            return
        if self.on_command is not None:
            self.on_command(cmd)

    def commands(self) -> list[Command]:
        """Accepted operator commands since the last call, oldest first (the caller must
        :meth:`ack` each one). Each command id is delivered once: a resend before the ack
        is dropped, one after it is answered again with the same ack."""
        with self._lock:
            out = list(self._commands)
            self._commands.clear()
        return out

    def ack(self, cmd: Command, accepted: bool, reason: str = "") -> None:
        """Acknowledge ``cmd`` on ``flock/F/ack`` (and as an event)."""
        self._put_ack(cmd.id, cmd.name, accepted, reason)

    def _put_ack(self, cid: str, name: str, accepted: bool, reason: str) -> None:
        data = schema.encode({"v": schema.SCHEMA_VERSION, "kind": "ack", "id": cid,
                              "name": name[:64], "accepted": bool(accepted),
                              "reason": str(reason)[:2000]})
        with self._lock:
            self._pending.discard(cid)
            self._answered[cid] = data
            while len(self._answered) > 256:
                self._answered.popitem(last=False)
        self._pub_ack.put(data)
        self.publish_event("command", f"command {name} ({cid}) "
                           f"{'accepted' if accepted else 'refused'}"
                           f"{': ' + reason if reason else ''}",
                           level="info" if accepted else "warning")

    # ------------------------------------------------------------------ remote plans
    def _on_plan(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = schema.decode(sample.payload.to_bytes(), "plan")
        except SchemaError as exc:
            self._refuse(key, exc.reason)
            return
        except Exception as exc:
            self._refuse(key, f"unreadable ({exc!r})")
            return
        now = self.clock()
        v = np.asarray(msg["v_target"], dtype=float).reshape(-1, 2)
        cols = tuple(msg["columns"]) if msg.get("columns") is not None else None
        w = schema.plan_weights(msg)
        if w is None:
            w = [None] * len(v)
        with self._lock:
            for sid, row, wrow in zip(msg["sysid"], v, w, strict=True):
                self._remote[sid] = _Remote(row, now, msg["tick"], msg["t"], msg["node"],
                                            wrow, cols)
            self.counters.received += 1
        if self.on_plan is not None:
            self.on_plan(msg)

    def remote_setpoints(self, now: float | None = None,
                         max_age: float = DEFAULT_REMOTE_AGE,
                         sysids: Iterable[int] | None = None
                         ) -> tuple[dict[int, np.ndarray], list[int]]:
        """(fresh {sysid: v* (2,) m/s}, stale [sysid]) of remote planner nodes.

        A setpoint is fresh when it arrived at most ``max_age`` s (``clock`` time) before
        ``now`` (default ``clock()``). ``sysids``: the vehicles wanted (default: those of
        the last published state); any without a fresh setpoint is stale. A vehicle going
        stale or fresh again is reported once on ``flock/F/events``
        ("remote_stale" / "remote_fresh")."""
        now = self.clock() if now is None else now
        with self._lock:
            if sysids is None:
                sysids = self._last_state["sysid"] if self._last_state else list(self._remote)
            want = [int(s) for s in sysids]
            fresh, stale = {}, []
            for sid in want:
                r = self._remote.get(sid)
                if r is not None and now - r.received <= max_age:
                    fresh[sid] = r.v.copy()
                else:
                    stale.append(sid)
            went_stale = sorted(set(stale) - self._remote_stale)
            came_back = sorted(set(fresh) & self._remote_stale)
            first = sorted(set(fresh) - self._remote_seen)
            self._remote_stale = (self._remote_stale | set(stale)) - set(fresh)
            self._remote_seen |= set(fresh)
        if went_stale:
            self.publish_event("remote_stale", "no remote setpoint younger than "
                               f"{max_age:g} s for UAVs {_ranges(went_stale)}: fallback",
                               level="warning")
        if came_back or first:
            self.publish_event("remote_fresh", "remote setpoints for UAVs "
                               f"{_ranges(sorted(set(came_back) | set(first)))}")
        return fresh, stale

    def remote_weights(self, columns: Sequence[int], now: float | None = None,
                       max_age: float = DEFAULT_REMOTE_AGE) -> dict[int, tuple[np.ndarray, int]]:
        """sysid -> (weight row W^i (K,), tick) of the fresh remote plans made from a
        snapshot with exactly these ``columns`` (sysids in row order)."""
        now = self.clock() if now is None else now
        cols = tuple(int(c) for c in columns)
        with self._lock:
            return {s: (r.w.copy(), r.tick) for s in cols
                    if (r := self._remote.get(s)) is not None and r.columns == cols
                    and r.w is not None and now - r.received <= max_age}

    def remote_tick(self, sysids: Iterable[int]) -> dict[int, int | None]:
        """sysid -> the tick of its latest remote setpoint (None: none yet)."""
        with self._lock:
            return {int(s): (self._remote[int(s)].tick if int(s) in self._remote else None)
                    for s in sysids}

    async def wait_remote(self, tick: int, sysids: Iterable[int], timeout: float,
                          max_age: float = DEFAULT_REMOTE_AGE) -> bool:
        """Wait (asyncio, polling every ms), at most ``timeout`` wall s, until every one
        of ``sysids`` whose node is alive (a plan younger than ``max_age`` clock s) has a
        plan of ``tick`` or later; UAVs of dead nodes are not waited for. True if every
        one of ``sysids`` has such a plan."""
        want = [int(s) for s in sysids]
        deadline = time.monotonic() + timeout
        while True:
            now = self.clock()
            with self._lock:
                rs = [self._remote.get(s) for s in want]
            have = [r is not None and r.tick is not None and r.tick >= tick for r in rs]
            alive = [r is not None and now - r.received <= max_age for r in rs]
            if all(h or not a for h, a in zip(have, alive, strict=True)) or \
                    time.monotonic() >= deadline:
                return all(have)
            await asyncio.sleep(0.001)

    def _on_node(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._nodes.add(name)
            else:
                self._nodes.discard(name)

    def nodes(self) -> list[str]:
        """Names of the planner nodes alive now (their liveliness tokens
        ``flock/F/node/<name>``; a node whose process dies vanishes when its link drops)."""
        with self._lock:
            return sorted(self._nodes)

    # ------------------------------------------------------------------ status
    def status_payload(self) -> dict:
        """The ``status`` payload the queryable answers with."""
        with self._lock:
            stale = sorted(self._remote_stale)
            seen = sorted(self._remote_seen - self._remote_stale)
            return {"v": schema.SCHEMA_VERSION, "kind": "status", "state": self._last_state,
                    "events": list(self._events),
                    "remote": {"fresh": seen, "stale": stale, "nodes": sorted(self._nodes)}
                    if (stale or seen or self._nodes) else None}

    def _on_status(self, query: zenoh.Query) -> None:
        try:
            query.reply(self.keys.status, schema.encode(self.status_payload()))
        except Exception as exc:
            log.warning("status query not answered: %s", exc)


def fleet_telemetry(fleet, vehicles: Sequence, now: float) -> dict:
    """Keyword arguments of :meth:`FleetBus.publish_state` (all but ``t``) for the
    bridge's :class:`gcs.fleet.Fleet` and a list of its vehicles, at clock time ``now``
    (vehicle s): last received positions/velocities/yaw, mode, armed, link age since the
    last HEARTBEAT. Reads the fleet's arrays only."""
    slots = np.fromiter((v.slot for v in vehicles), dtype=np.intp, count=len(vehicles))
    return {"sysids": [v.sysid for v in vehicles], "positions": fleet.pos[slots],
            "velocities": fleet.vel[slots], "yaw": fleet.yaw[slots],
            "mode": [v.mode for v in vehicles], "armed": [v.armed for v in vehicles],
            "link_age": now - fleet.t_seen[slots]}


def check_command(cmd: Command, v_min: float, v_max: float) -> tuple[bool, str]:
    """(accepted, reason) of a command before the bridge applies it: ``set_velocity``
    needs ``v_min <= speed <= v_max`` (m/s, the planner's FlockConfig limits); the others
    are always acceptable here (the bridge refuses them if its state forbids, e.g.
    ``resume`` before take-off, with its own reason)."""
    if isinstance(cmd, schema.SetVelocity) and not v_min <= cmd.speed_mps <= v_max:
        return False, (f"speed {cmd.speed_mps:g} m/s outside [{v_min:g}, {v_max:g}] m/s "
                       "(V_min, V_max)")
    return True, ""


def compose_setpoints(sysids: Sequence[int], remote: dict[int, np.ndarray],
                      fallback: np.ndarray | None) -> tuple[np.ndarray, list[str]]:
    """The tick's setpoints in remote mode: (v (N, 2) m/s, sources (N,)). Row i is
    ``remote[sysids[i]]`` ("remote") when fresh, else ``fallback[i]`` ("fallback": the
    bridge's own plan of the same snapshot, (N, 2)) or, with ``fallback`` None, (0, 0)
    ("hold"). Pass the result through ``gcs.control.guard_setpoints`` before sending."""
    v = np.zeros((len(sysids), 2))
    sources = []
    for i, sid in enumerate(sysids):
        r = remote.get(int(sid))
        if r is not None:
            v[i], src = r, "remote"
        elif fallback is not None:
            v[i], src = fallback[i], "fallback"
        else:
            src = "hold"
        sources.append(src)
    return v, sources


LOCKSTEP_WAIT = 2.0
"""Wall s :class:`RemoteWeights` waits for the live nodes' plans in lockstep."""


class RemoteWeights:
    """A weight planner for the bridge's controller that plans on the bus (``--planner
    remote`` with no edit of :mod:`gcs.control`): :meth:`weights` puts the tick's snapshot
    on ``flock/F/state`` (with ``tick``), waits up to ``wait`` wall s for the nodes' plans
    of that tick, and returns their weight rows; ``plan_tick`` then computes the same v*
    as the nodes. Rows of UAVs without a fresh plan (older than ``max_age`` clock s, or
    made from another set of vehicles) come from ``fallback`` (the local planner), and
    the bus reports them (``remote_stale`` events). Installed by :func:`attach_bus`.

    ``last_sources``: per row of the last tick, "remote" (this tick's plan), "late" (an
    earlier tick's, still fresh) or "fallback"."""

    name = "remote"

    def __init__(self, bus: FleetBus, bridge, fallback, max_age: float = DEFAULT_REMOTE_AGE,
                 wait: float = 0.02) -> None:
        self.bus, self.bridge, self.fallback = bus, bridge, fallback
        self.max_age, self.wait = float(max_age), float(wait)
        self.last_sources: list[str] = []
        self.last_tick: int | None = None
        self.exact_ticks: list[int] = []
        """Ticks whose every row came from a node's plan of that tick."""

    def _fresh_vehicles(self, snap) -> list | None:
        """The controller's fresh vehicles of this tick, in its row order (None if they
        cannot be matched exactly to the snapshot)."""
        ctl = self.bridge.controller
        fresh = getattr(ctl, "tick_vehicles", None)
        if ctl.log is None or not fresh or len(fresh) != len(snap.velocities):
            return None
        return list(fresh)

    def weights(self, snap, cfg, rng) -> np.ndarray:
        """(K, K) weights of the snapshot (see the class docstring)."""
        fresh = self._fresh_vehicles(snap)
        if fresh is None:
            self.last_sources = ["fallback"] * len(snap.velocities)
            return self.fallback.weights(snap, cfg, rng)
        bridge, fleet = self.bridge, self.bridge.fleet
        log = bridge.controller.log
        # the controller marks its tick's rows included just before planning: that is k
        k = int(np.flatnonzero(log.included.any(axis=1)).max())
        ids = [v.sysid for v in fresh]
        self.bus.publish_state(float(log.t[k]), ids, snap.positions, snap.velocities,
                               snap.yaw, [v.mode for v in fresh], [v.armed for v in fresh],
                               bridge.clock.now() - fleet.t_seen[[v.slot for v in fresh]],
                               tick=k, scenario=getattr(bridge.scenario, "name", None),
                               want_weights=True,
                               guidance=getattr(bridge.controller, "guidance", None))
        # in lockstep the simulator waits too: a busy machine's slow node costs wall time,
        # not a fallback row
        wait = max(self.wait, LOCKSTEP_WAIT) if getattr(bridge.clock, "lockstep", False) \
            else self.wait
        deadline = time.monotonic() + wait
        while True:  # blocks the loop at most ``wait`` s (the round trip is ~5-10 ms)
            rows = self.bus.remote_weights(ids, max_age=self.max_age)
            # wait only for the UAVs whose planners are alive (a fresh plan of any tick)
            if all(tk == k for _, tk in rows.values()) or time.monotonic() >= deadline:
                break
            time.sleep(0.0005)
        self.bus.remote_setpoints(max_age=self.max_age, sysids=ids)  # reports hand-overs
        w = None
        sources = []
        out = np.zeros((len(ids), len(ids)))
        for i, s in enumerate(ids):
            if s in rows:
                out[i] = rows[s][0]
                sources.append("remote" if rows[s][1] == k else "late")
            else:
                if w is None:
                    w = self.fallback.weights(snap, cfg, rng)
                out[i] = w[i]
                sources.append("fallback")
        self.last_sources, self.last_tick = sources, k
        if all(src == "remote" for src in sources):
            self.exact_ticks.append(k)
        return out


def attach_bus(bridge, bus: FleetBus, rate: float = 10.0, *, remote: bool = False,
               max_age: float = DEFAULT_REMOTE_AGE, wait: float = 0.02) -> asyncio.Task:
    """Put a running :class:`gcs.mission.Bridge` on the bus without editing it (local
    planning; call inside its event loop after constructing it, before ``fly``).

    Chains the bridge's hooks: every fleet event goes to ``flock/F/events``; after each tick
    the tick's snapshot (the arrays given to ``plan_tick``: positions, velocities and yaw
    predicted to the tick, :mod:`gcs.predict`) is put with ``tick`` set, so shadow planner
    nodes plan the same tick, and the setpoints as sent go to
    ``flock/F/uav/<sysid>/setpoint``. A task at ``rate`` Hz (vehicle clock) puts the whole
    fleet's telemetry and serves commands: ``land_all``, ``rtl`` end the flock phase with
    that exit (the bridge's ``on_exit``); ``hold`` pauses it
    (:meth:`gcs.control.FlockController.hold`: zero velocity to every vehicle, the mission
    clock stopped) and ``resume`` continues it; ``set_velocity`` changes the controller's
    V^e and makes every "track" phase fly the commanded heading from the next tick
    (:func:`planner.scenario.apply_guidance`). Every command is acked and recorded as a fleet event.
    Returns the task (cancel it when done).

    ``remote``: plan on the bus: the controller's planner is wrapped in
    :class:`RemoteWeights` (the original becomes the fallback), the tick snapshot is put
    before planning instead of after, and each setpoint's source is "remote", "late" or
    "fallback"."""
    from dataclasses import replace as _replace

    fleet, ctl = bridge.fleet, bridge.controller
    scenario = getattr(bridge.scenario, "name", None)
    prev_event, prev_tick = fleet.on_event, ctl.on_tick

    def on_event(ev) -> None:
        if prev_event is not None:
            prev_event(ev)
        t0 = getattr(bridge, "t0", None)
        bus.publish_event(ev.kind, ev.text, ev.sysid, ev.level,
                          t=None if t0 is None else ev.t - t0)

    def on_tick(k: int, t: float, data: dict) -> None:
        if prev_tick is not None:
            prev_tick(k, t, data)
        fresh, cols = data["fresh"], data["cols"]
        ids = [v.sysid for v in fresh]
        if remote_planner is None:  # the arrays the tick planned (predicted, gcs.predict)
            pos = data.get("plan_positions", data["positions"])
            vel = data.get("plan_velocities", ctl.log.velocities[k][cols])
            bus.publish_state(t, ids, pos, vel, data.get("plan_yaw", data["yaw"]),
                              [v.mode for v in fresh], [v.armed for v in fresh],
                              bridge.clock.now() - fleet.t_seen[[v.slot for v in fresh]],
                              tick=k, scenario=scenario, guidance=getattr(ctl, "guidance", None))
        if not data.get("final") and "v_target" in data:
            src = "local"
            if remote_planner is not None and remote_planner.last_tick == k and \
                    len(remote_planner.last_sources) == len(ids):
                src = remote_planner.last_sources
            bus.publish_setpoints(t, ids, data["v_target"], src)
        apply_pending()

    def apply_pending() -> None:
        """An operator's set_velocity takes effect between two ticks (or in a hold)."""
        if pending:
            from planner.scenario import apply_guidance

            heading, speed = pending.pop()
            pending.clear()
            ctl.scenario, ctl.flock = apply_guidance(ctl.scenario, ctl.flock, heading, speed)
            ctl.guidance = (heading, speed)  # published with every later tick, for the nodes

    remote_planner = None
    if remote:
        remote_planner = RemoteWeights(bus, bridge, ctl.planner, max_age, wait)
        ctl.planner = remote_planner

    pending: list[tuple[float, float]] = []
    fleet.on_event, ctl.on_tick = on_event, on_tick
    exits = {"land_all": "land", "rtl": "rtl"}

    async def serve() -> None:
        while True:
            now = bridge.clock.now()
            t0 = getattr(bridge, "t0", None)
            bus.publish_state(now - t0 if t0 is not None else now,
                              **fleet_telemetry(fleet, fleet.by_slot, now), scenario=scenario)
            for cmd in bus.commands():
                ok, why = False, f"{cmd.name} is not wired into this bridge yet (docs/bus.md)"
                if cmd.name in exits and ctl.log is not None and not ctl.stop:
                    bridge.mission = _replace(bridge.mission, on_exit=exits[cmd.name])
                    ctl.stop = True
                    ok, why = True, f"flock phase ends: {exits[cmd.name]} every vehicle"
                elif cmd.name in exits:
                    why = "not flocking (no flock phase to end)"
                elif cmd.name in ("hold", "resume"):
                    refused = ctl.hold() if cmd.name == "hold" else ctl.resume()
                    ok = refused is None
                    why = refused or ("every vehicle holds position (zero velocity), the "
                                      "mission clock stops" if cmd.name == "hold" else
                                      "flocking continues from the held mission time")
                elif isinstance(cmd, schema.SetVelocity) and ctl.log is not None \
                        and not ctl.stop:
                    ok, why = check_command(cmd, ctl.flock.v_min, ctl.flock.v_max)
                    if ok:
                        pending.append((cmd.heading_rad, cmd.speed_mps))  # see on_tick
                        why = (f"flock heading {math.degrees(cmd.heading_rad):.1f} deg, "
                               f"speed {cmd.speed_mps:.2f} m/s from the next tick")
                        if ctl.paused:
                            apply_pending()
                # every command, accepted or refused, is a fleet event: recorded, on the bus
                fleet.event("command", 0, f"operator {cmd.name} "
                            f"{'accepted' if ok else 'refused'}: {why}",
                            "info" if ok else "warning")
                bus.ack(cmd, ok, why)
            await bridge.clock.sleep(1.0 / rate)

    return asyncio.ensure_future(serve())


def _ranges(ids: Sequence[int]) -> str:
    """"1-3,7" of [1, 2, 3, 7]."""
    return sysid_ranges(ids, sep=",")


# ---------------------------------------------------------------------------- operators
def send_command(session: zenoh.Session, keys: FleetKeys, cmd: Command,
                 timeout: float = 2.0) -> dict | None:
    """Put ``cmd`` on ``flock/F/cmd/<name>`` and wait up to ``timeout`` wall s for its ack;
    returns the ``ack`` payload, or None if none came. Resent every 0.5 s until then (the
    bridge applies an id once and answers a resend with the same ack)."""
    got: list[dict] = []
    ready = threading.Event()

    def on_ack(sample: zenoh.Sample) -> None:
        try:
            msg = schema.decode(sample.payload.to_bytes(), "ack")
        except SchemaError as exc:
            log.warning("refused a payload on %s: %s", keys.ack, exc.reason)
            return
        if msg["id"] == cmd.id and not ready.is_set():
            got.append(msg)
            ready.set()

    sub = session.declare_subscriber(keys.ack, on_ack)
    try:
        data = schema.encode(schema.command_payload(cmd))
        deadline = time.monotonic() + timeout
        while not ready.is_set():
            session.put(keys.cmd(cmd.name), data)
            left = deadline - time.monotonic()
            if left <= 0 or ready.wait(min(0.5, left)):
                break
        return got[0] if got else None
    finally:
        sub.undeclare()


# ---------------------------------------------------------------------------- CLI helpers
def add_bus_arguments(p: argparse.ArgumentParser, *, with_fleet: bool = True) -> None:
    """Add ``--fleet``, ``--zenoh-connect``, ``--zenoh-listen``, ``--zenoh-config``,
    ``--zenoh-mode`` and ``--zenoh-multicast`` to a parser."""
    if with_fleet:
        p.add_argument("--fleet", default="default", help="fleet name (keys flock/<fleet>/...)")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to connect to, repeatable (e.g. {DEFAULT_ENDPOINT})")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, repeatable")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file")
    p.add_argument("--zenoh-mode", default="peer", choices=("peer", "client", "router"))
    p.add_argument("--zenoh-multicast", action="store_true",
                   help="enable multicast scouting (off by default)")


def bus_config_from_args(args: argparse.Namespace, *, default_connect: Sequence[str] = (),
                         default_listen: Sequence[str] = (), **extra: object) -> BusConfig:
    """A :class:`BusConfig` from :func:`add_bus_arguments`'s options. Without any endpoint
    or config file the defaults apply (the bridge listens on :data:`DEFAULT_ENDPOINT`,
    nodes and monitors connect to it). Raises :class:`BusError`."""
    connect, listen = list(args.zenoh_connect), list(args.zenoh_listen)
    if not connect and not listen and not args.zenoh_config and not args.zenoh_multicast:
        connect, listen = list(default_connect), list(default_listen)
    return BusConfig(fleet=getattr(args, "fleet", "default"), mode=args.zenoh_mode,
                     connect=tuple(connect), listen=tuple(listen),
                     config_file=args.zenoh_config, multicast=args.zenoh_multicast,
                     **extra)  # type: ignore[arg-type]


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m gcs.bus --router --zenoh-listen tcp/HOST:PORT``: a Zenoh router in
    Python (no zenohd binary needed), until interrupted."""
    import sys

    p = argparse.ArgumentParser(prog="python -m gcs.bus", description=main.__doc__)
    p.add_argument("--router", action="store_true", help="run a router (required)")
    add_bus_arguments(p, with_fleet=False)
    p.error = lambda message: (sys.stderr.write(f"{p.prog}: error: {message}\n"),  # type: ignore
                               sys.exit(2))
    args = p.parse_args(argv)
    if not args.router:
        p.error("nothing to do: pass --router")
    try:
        args.zenoh_mode = "router"
        cfg = bus_config_from_args(args, default_listen=(DEFAULT_ENDPOINT,))
        session = open_session(cfg)
    except BusError as exc:
        sys.stderr.write(f"gcs.bus: error: {exc}\n")
        sys.exit(2)
    print(f"zenoh router listening on {', '.join(cfg.listen) or '(config file)'}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    sys.exit(0)


if __name__ == "__main__":
    main()
