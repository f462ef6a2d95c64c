"""Key space, configuration and sessions of a fleet's Zenoh bus.

Key space (``F`` = fleet name; payloads in :mod:`gcs.bus.schema`, compact JSON, ``"v": 1``):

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
``flock/F/node/<name>``               (token)      planner node: its liveliness token
====================================  ===========  ===========================================
"""

from __future__ import annotations

import re
import threading
import weakref
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from ..errors import GcsError

__all__ = ["BusError", "BusConfig", "FleetKeys", "open_session", "parse_endpoint",
           "DEFAULT_ENDPOINT", "DEFAULT_REMOTE_AGE"]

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
