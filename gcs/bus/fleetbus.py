"""The bridge's end of the bus: :class:`FleetBus`.

Every callback of a subscriber or queryable runs on one of zenoh's threads; this module
hands the data over under a lock (the bridge polls :meth:`FleetBus.commands` and
:meth:`FleetBus.remote_setpoints` from its own loop). A payload of another schema version,
or malformed, is logged with its reason (logger ``gcs.bus``), counted in
:attr:`FleetBus.refused`, and dropped; a malformed command that carries a readable id is
also acknowledged as refused.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import zenoh

from ..mavlink.fleet import sysid_ranges
from .keys import DEFAULT_REMOTE_AGE, BusConfig, _close_at_exit, open_session
from .schema import (
    MAX_VEHICLE_ID,
    SCHEMA_VERSION,
    Command,
    SchemaError,
    command_from_payload,
    decode,
    encode,
    plan_weights,
)

__all__ = ["FleetBus"]

log = logging.getLogger("gcs.bus")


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
        self._plan_arrived = threading.Condition(self._lock)
        """Notified (under ``_lock``) by every plan accepted: :meth:`wait_weights`."""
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
        msg = {"v": SCHEMA_VERSION, "kind": "fleet_state", "t": float(t),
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
        data = encode(msg)
        self._pub_state.put(data)
        published = 1
        if self.cfg.per_uav_state:
            for i, sid in enumerate(ids):
                pub = self._pub_uav.get(sid)
                if pub is None:
                    pub = self._pub_uav[sid] = self.session.declare_publisher(
                        self.keys.uav_state(sid))
                pub.put(encode({
                    "v": SCHEMA_VERSION, "kind": "uav_state", "t": msg["t"],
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
            pub.put(encode({"v": SCHEMA_VERSION, "kind": "setpoint",
                            "t": float(t), "sysid": sid, "vel": row,
                            "source": str(src)[:32]}))
        with self._lock:
            self.counters.published += len(v)

    def publish_event(self, kind: str, text: str, sysid: int = 0, level: str = "info",
                      t: float | None = None) -> dict:
        """Put an event on ``flock/F/events`` (``t`` mission s, default the last state's)."""
        if level not in ("info", "warning", "error"):
            level = "info"
        msg = {"v": SCHEMA_VERSION, "kind": "event",
               "t": float(self._t if t is None or not math.isfinite(t) else t),
               "kind_of": str(kind)[:64],
               "sysid": int(sysid) if 0 <= int(sysid) <= MAX_VEHICLE_ID else 0,
               "text": str(text)[:2000], "level": level}
        self._pub_events.put(encode(msg))
        with self._lock:
            self._events.append(msg)
            self.counters.published += 1
        return msg

    # ------------------------------------------------------------------ commands
    def _on_command(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = decode(sample.payload.to_bytes(), "command")
            cmd = command_from_payload(msg, key.rsplit("/", 1)[-1])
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
        data = encode({"v": SCHEMA_VERSION, "kind": "ack", "id": cid,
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
            msg = decode(sample.payload.to_bytes(), "plan")
        except SchemaError as exc:
            self._refuse(key, exc.reason)
            return
        except Exception as exc:
            self._refuse(key, f"unreadable ({exc!r})")
            return
        now = self.clock()
        v = np.asarray(msg["v_target"], dtype=float).reshape(-1, 2)
        cols = tuple(msg["columns"]) if msg.get("columns") is not None else None
        w = plan_weights(msg)
        if w is None:
            w = [None] * len(v)
        with self._lock:
            for sid, row, wrow in zip(msg["sysid"], v, w, strict=True):
                self._remote[sid] = _Remote(row, now, msg["tick"], msg["t"], msg["node"],
                                            wrow, cols)
            self.counters.received += 1
            self._plan_arrived.notify_all()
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
            return self._weights(cols, now, max_age)

    def _weights(self, cols: tuple[int, ...], now: float, max_age: float
                 ) -> dict[int, tuple[np.ndarray, int]]:
        """:meth:`remote_weights` (the caller holds ``_lock``)."""
        return {s: (r.w.copy(), r.tick) for s in cols
                if (r := self._remote.get(s)) is not None and r.columns == cols
                and r.w is not None and now - r.received <= max_age}

    def wait_weights(self, columns: Sequence[int], tick: int, timeout: float,
                     max_age: float = DEFAULT_REMOTE_AGE) -> dict[int, tuple[np.ndarray, int]]:
        """:meth:`remote_weights` as soon as every row it holds is of ``tick``, or after
        ``timeout`` wall s. Rows of UAVs whose nodes are dead (no fresh plan) or planned
        from other ``columns`` are not waited for. Blocks the calling thread, woken by each
        plan's arrival (and every 5 ms, for rows that age out meanwhile), not polling."""
        cols = tuple(int(c) for c in columns)
        deadline = time.monotonic() + timeout
        with self._plan_arrived:
            while True:
                rows = self._weights(cols, self.clock(), max_age)
                left = deadline - time.monotonic()
                if all(tk == tick for _, tk in rows.values()) or left <= 0:
                    return rows
                self._plan_arrived.wait(min(left, 0.005))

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
            return {"v": SCHEMA_VERSION, "kind": "status", "state": self._last_state,
                    "events": list(self._events),
                    "remote": {"fresh": seen, "stale": stale, "nodes": sorted(self._nodes)}
                    if (stale or seen or self._nodes) else None}

    def _on_status(self, query: zenoh.Query) -> None:
        try:
            query.reply(self.keys.status, encode(self.status_payload()))
        except Exception as exc:
            log.warning("status query not answered: %s", exc)


def _ranges(ids: Sequence[int]) -> str:
    """"1-3,7" of [1, 2, 3, 7]."""
    return sysid_ranges(ids, sep=",")
