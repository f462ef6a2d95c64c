"""``gcs monitor --fleet F``: the live fleet table from the Zenoh bus alone.

A monitor opens its own session (peer by default, connecting to the bridge's
:data:`gcs.bus.DEFAULT_ENDPOINT`, or wherever ``--zenoh-connect`` says), asks the bridge's
``flock/F/status`` queryable for the current snapshot at once (so a late joiner has the
table before the next telemetry sample), then follows ``flock/F/state``,
``flock/F/uav/*/setpoint``, ``flock/F/events`` and ``flock/F/ack``. Payloads of another
schema version or malformed are refused with a logged reason and counted in the header.

``--once`` prints the snapshot once and exits (0; 1 if no bridge answered);
``--send NAME`` sends one operator command (``set_velocity`` with ``--heading`` deg and
``--speed`` m/s, ``hold``, ``resume``, ``land_all``, ``rtl``), waits for its ack and exits
0 if accepted, 1 if refused or unanswered.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence

import zenoh
from rich.console import Console, Group
from rich.table import Table
from rich.text import Text

from ..errors import GcsError
from .keys import DEFAULT_ENDPOINT, BusConfig, open_session
from .options import add_bus_arguments, bus_config_from_args
from .schema import COMMAND_NAMES, RTL, Hold, LandAll, Resume, SchemaError, SetVelocity, decode
from .send import send_command

__all__ = ["FleetMonitor", "render", "main"]

log = logging.getLogger("gcs.monitor")


class FleetMonitor:
    """The bus's view of one fleet, updated on zenoh threads, read under a lock."""

    def __init__(self, cfg: BusConfig, session: zenoh.Session | None = None) -> None:
        self.cfg = cfg
        self.keys = cfg.keys
        self.session = session or open_session(cfg)
        self._lock = threading.Lock()
        self.state: dict | None = None
        """Latest ``fleet_state`` payload."""
        self.state_at = -math.inf
        """time.monotonic() when it arrived."""
        self.setpoints: dict[int, tuple[list, str, float]] = {}
        """sysid -> (vel m/s, source, arrival monotonic s)."""
        self.events: deque[dict] = deque(maxlen=8)
        self.acks: deque[dict] = deque(maxlen=4)
        self.remote: dict | None = None
        self.refused = 0
        self.from_status = False
        """The table came from the status queryable (no live state yet)."""
        k = self.keys
        self._subs = [
            self.session.declare_subscriber(k.state, self._on_state),
            self.session.declare_subscriber(f"{k.root}/uav/*/setpoint", self._on_setpoint),
            self.session.declare_subscriber(k.events, self._on_event),
            self.session.declare_subscriber(k.ack, self._on_ack)]

    def _decode(self, sample: zenoh.Sample, kind: str) -> dict | None:
        try:
            return decode(sample.payload.to_bytes(), kind)
        except SchemaError as exc:
            reason = exc.reason
        except Exception as exc:  # never let a payload kill zenoh's thread
            reason = f"unreadable ({exc!r})"
        with self._lock:
            self.refused += 1
        log.warning("refused a payload on %s: %s", sample.key_expr, reason)
        return None

    def _on_state(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample, "fleet_state")
        if msg is not None:
            with self._lock:
                self.state, self.state_at, self.from_status = msg, time.monotonic(), False

    def _on_setpoint(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample, "setpoint")
        if msg is not None:
            with self._lock:
                self.setpoints[msg["sysid"]] = (msg["vel"], msg["source"], time.monotonic())

    def _on_event(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample, "event")
        if msg is not None:
            with self._lock:
                self.events.append(msg)

    def _on_ack(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample, "ack")
        if msg is not None:
            with self._lock:
                self.acks.append(msg)

    def query_status(self, timeout: float = 2.0) -> bool:
        """Ask ``flock/F/status``; True if a valid answer came within ``timeout`` s."""
        try:
            replies = self.session.get(self.keys.status, timeout=timeout)
        except Exception as exc:
            log.warning("status query failed: %s", exc)
            return False
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                msg = decode(reply.ok.payload.to_bytes(), "status")
            except SchemaError as exc:
                with self._lock:
                    self.refused += 1
                log.warning("refused a payload on %s: %s", self.keys.status, exc.reason)
                continue
            with self._lock:
                if msg["state"] is not None and self.state is None:
                    self.state, self.state_at, self.from_status = \
                        msg["state"], time.monotonic(), True
                for ev in msg["events"]:
                    if ev not in self.events:
                        self.events.append(ev)
                self.remote = msg["remote"]
            return True
        return False

    def view(self) -> dict:
        """A consistent copy of what the monitor knows."""
        with self._lock:
            return {"state": self.state, "state_age": time.monotonic() - self.state_at,
                    "setpoints": dict(self.setpoints), "events": list(self.events),
                    "acks": list(self.acks), "remote": self.remote, "refused": self.refused,
                    "from_status": self.from_status, "fleet": self.cfg.fleet}

    def close(self) -> None:
        """Leave the bus."""
        self.session.close()


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, spec)


def render(view: dict) -> Group:
    """The fleet table of :meth:`FleetMonitor.view` (rich): one row per vehicle: sysid,
    mode, armed, north/east m, speed m/s, yaw deg, link age s, setpoint m/s and source."""
    state = view["state"]
    now = time.monotonic()
    head = f"flockbridge bus  fleet {view['fleet']}  "
    if state is None:
        return Group(Text(head + "waiting for the bridge...", style="bold"))
    n = len(state["sysid"])
    head += (f"{n} vehicles  mission t = {state['t']:7.1f} s  "
             f"state age {view['state_age']:.1f} s")
    if view["from_status"]:
        head += "  (snapshot from flock/F/status)"
    if state["guidance"]:
        g = state["guidance"]
        head += f"  guidance {math.degrees(g['heading']):.0f} deg {g['speed']:.1f} m/s"
    if view["refused"]:
        head += f"  refused {view['refused']}"
    order = sorted(range(n), key=lambda i: state["sysid"][i])
    cols = 1 if n <= 25 else 2 if n <= 50 else 3
    per = math.ceil(n / cols) if n else 0
    tables = []
    for c in range(cols):
        t = Table(box=None, padding=(0, 1), header_style="bold")
        for name in ("id", "mode", "arm", "N m", "E m", "m/s", "yaw", "link", "sp m/s", "src"):
            t.add_column(name, justify="left" if name in ("mode", "arm", "src") else "right",
                         no_wrap=True)
        for i in order[c * per:(c + 1) * per]:
            sid = state["sysid"][i]
            pos, vel = state["pos"][i], state["vel"][i]
            sp = view["setpoints"].get(sid)
            sp_txt, src = "-", "-"
            if sp is not None and now - sp[2] < 5.0:
                sp_txt, src = f"{math.hypot(*sp[0]):.1f}", sp[1][:8]
            yaw = state["yaw"][i]
            t.add_row(str(sid), state["mode"][i][:10], "A" if state["armed"][i] else "-",
                      _fmt(pos[0] if pos else None, ".0f"), _fmt(pos[1] if pos else None, ".0f"),
                      _fmt(math.hypot(*vel) if vel else None, ".1f"),
                      _fmt(math.degrees(yaw) % 360 if yaw is not None else None, ".0f"),
                      _fmt(state["link_age"][i], ".1f"), sp_txt, src,
                      style="green" if state["armed"][i] else "")
        tables.append(t)
    grid = Table.grid(padding=(0, 3))
    for _ in tables:
        grid.add_column()
    grid.add_row(*tables)
    lines = [Text(head, style="bold"), grid]
    remote = view["remote"]
    if remote and remote.get("nodes"):
        lines.append(Text(f"planner nodes: {', '.join(remote['nodes'])}"))
    if remote and remote["stale"]:
        lines.append(Text(f"remote planner stale for UAVs {remote['stale']}", style="yellow"))
    for ack in view["acks"][-2:]:
        lines.append(Text(f"ack {ack['name']} ({ack['id']}): "
                          f"{'accepted' if ack['accepted'] else 'refused'} {ack['reason']}"))
    for ev in view["events"][-5:]:
        lines.append(Text(f"[{ev['t']:7.1f}] {ev['kind_of']}: {ev['text']}",
                          style="yellow" if ev["level"] != "info" else "dim"))
    return Group(*lines)


def _parser() -> argparse.ArgumentParser:
    class Parser(argparse.ArgumentParser):
        def error(self, message: str) -> None:  # one line, exit 2
            sys.stderr.write(f"{self.prog}: error: {message}\n")
            sys.exit(2)

    p = Parser(prog="gcs monitor", description="the live fleet table from the Zenoh bus")
    add_bus_arguments(p)
    p.add_argument("--once", action="store_true", help="print the current snapshot and exit")
    p.add_argument("--duration", type=float, help="stop after this many wall s")
    p.add_argument("--timeout", type=float, default=3.0,
                   help="wall s to wait for the status answer or an ack")
    p.add_argument("--send", choices=COMMAND_NAMES,
                   help="send this operator command, wait for its ack, exit")
    p.add_argument("--heading", type=float, help="set_velocity: dcore, deg from North to East")
    p.add_argument("--speed", type=float, help="set_velocity: V^e_xy, m/s")
    return p


def _send(args: argparse.Namespace, cfg: BusConfig) -> int:
    cid = f"op-{os.getpid()}-{int(time.time() * 1000) % 10**9}"
    if args.send == "set_velocity":
        if args.heading is None or args.speed is None:
            sys.stderr.write("gcs monitor: error: --send set_velocity needs --heading and "
                             "--speed\n")
            return 2
        cmd = SetVelocity(cid, math.radians(args.heading), args.speed)
    else:
        cmd = {"hold": Hold, "resume": Resume, "land_all": LandAll,
               "rtl": RTL}[args.send](cid)
    session = open_session(cfg)
    try:
        ack = send_command(session, cfg.keys, cmd, args.timeout)
    finally:
        session.close()
    if ack is None:
        print(f"{cmd.name} ({cid}): no ack within {args.timeout:g} s")
        return 1
    verdict = "accepted" if ack["accepted"] else "refused"
    print(f"{cmd.name} ({cid}): {verdict}{': ' + ack['reason'] if ack['reason'] else ''}")
    return 0 if ack["accepted"] else 1


def main(argv: Sequence[str] | None = None) -> None:
    """``gcs monitor ...`` (see the module docstring)."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    try:
        cfg = bus_config_from_args(args, default_connect=(DEFAULT_ENDPOINT,))
        if args.send:
            sys.exit(_send(args, cfg))
        mon = FleetMonitor(cfg)
    except (GcsError, SchemaError) as exc:
        sys.stderr.write(f"gcs monitor: error: {exc}\n")
        sys.exit(2)
    console = Console(width=max(150, Console().width))
    try:
        got = mon.query_status(args.timeout)
        if args.once:
            console.print(render(mon.view()))
            sys.exit(0 if got or mon.view()["state"] is not None else 1)
        from rich.live import Live

        end = math.inf if args.duration is None else time.monotonic() + args.duration
        with Live(render(mon.view()), console=console, auto_refresh=False) as live:
            while time.monotonic() < end:
                time.sleep(0.25)
                live.update(render(mon.view()), refresh=True)
    except KeyboardInterrupt:
        pass
    finally:
        mon.close()
    sys.exit(0)


if __name__ == "__main__":
    main()
