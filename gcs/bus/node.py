"""A distributed planner node: ``flock-planner node --fleet F --uavs 1-25``.

The node subscribes to ``flock/F/state``. Every payload with a ``tick`` (the bridge's
planner snapshot) is planned with :func:`planner.runner.plan_tick` (computed over
neighbour pairs, :func:`planner.sparse.plan_tick_sparse`, linear in N) from the WHOLE
snapshot (every row with a position and a velocity), exactly as the bridge would plan it
in-process, and the rows of the node's own UAVs are put on ``flock/F/plan/<node>``. The
nn planner gives each UAV weights from itself and its 4 nearest neighbours, so nodes
splitting a fleet reproduce the in-process setpoints (to float rounding; tested to 1e-9).
The node carries the current obstacle from tick to tick as the bridge does.

Planning runs on the node's main thread; the subscriber callback only keeps the latest
snapshot under a lock, so a node slower than the tick rate plans the newest snapshot and
skips older ones (counted).

The yaw given to the planner is the course where the speed exceeds 0.5 m/s, else the
published heading, as in :class:`gcs.control.loop.FlockController`. An operator's guidance
override carried in the snapshot (``guidance``: heading, speed) is applied with
:func:`planner.scenario.apply_guidance`, which the bridge uses in-process too.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.config import FlockConfig
from planner.dynamics import speed_and_yaw
from planner.errors import PlannerError
from planner.scenario import apply_guidance, load_scenario
from planner.sparse import plan_tick_sparse as plan_tick

from ..errors import GcsError
from .keys import DEFAULT_ENDPOINT, BusConfig, BusError, open_session
from .options import add_bus_arguments, bus_config_from_args
from .schema import MAX_VEHICLE_ID, SCHEMA_VERSION, SchemaError, decode, encode

__all__ = ["NodeConfig", "PlannerNode", "parse_uavs", "snapshot_arrays",
           "main"]

log = logging.getLogger("gcs.node")


def parse_uavs(text: str) -> tuple[int, ...]:
    """Vehicle ids of ``"1-25"``, ``"1,3,5-7"`` (each 1..:data:`MAX_VEHICLE_ID`, the
    fleet-wide ids the bridge publishes; ranges ascending); raises
    :class:`BusError` naming the bad part."""
    out: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        lo_s, sep, hi_s = part.partition("-")
        try:
            lo = int(lo_s)
            hi = int(hi_s) if sep else lo
        except ValueError:
            raise BusError(f"--uavs {text!r}: {part!r} is not N or N-M") from None
        if not (1 <= lo <= hi <= MAX_VEHICLE_ID):
            raise BusError(f"--uavs {text!r}: {part!r} must be within 1..{MAX_VEHICLE_ID}, "
                           "low to high")
        out.update(range(lo, hi + 1))
    return tuple(sorted(out))


def snapshot_arrays(msg: dict) -> tuple[list[int], np.ndarray, np.ndarray, np.ndarray,
                                        np.ndarray]:
    """(sysids, positions (K, 2) m, velocities (K, 2) m/s, speed (K,) m/s, yaw (K,) rad)
    of the rows of a ``fleet_state`` payload with a position and a velocity. yaw: course or
    the published heading (0 if none), :func:`planner.dynamics.speed_and_yaw`."""
    rows = [i for i, (p, v) in enumerate(zip(msg["pos"], msg["vel"], strict=True))
            if p is not None and v is not None]
    ids = [msg["sysid"][i] for i in rows]
    pos = np.array([msg["pos"][i] for i in rows], dtype=float).reshape(-1, 2)
    vel = np.array([msg["vel"][i] for i in rows], dtype=float).reshape(-1, 2)
    hdg = np.array([msg["yaw"][i] if msg["yaw"][i] is not None else 0.0 for i in rows],
                   dtype=float)
    speed, yaw = speed_and_yaw(vel, hdg)
    return ids, pos, vel, speed, yaw


@dataclass(frozen=True)
class NodeConfig:
    """What one planner node plans."""

    uavs: tuple[int, ...]
    """Fleet-wide vehicle ids whose setpoints this node publishes (each
    1..:data:`~gcs.bus.schema.MAX_VEHICLE_ID`)."""
    planner: str = "nn"
    """Weight planner: "nn", "mopso" or "fixed"."""
    scenario: str = "paper-49"
    """Scenario (packaged name or TOML path): obstacles and the dcore schedule; must be the
    bridge's."""
    name: str = ""
    """Node name, the last element of ``flock/F/plan/<name>`` (default: node-<pid>)."""
    model: str | None = None
    """Network file for nn (default: the shipped one)."""
    seed: int = 0
    """Seed of the planner's random generator (MOPSO)."""

    def __post_init__(self) -> None:
        if not self.uavs or not all(isinstance(s, int) and 1 <= s <= MAX_VEHICLE_ID
                                    for s in self.uavs):
            raise BusError(f"uavs {self.uavs!r}: expected vehicle ids 1..{MAX_VEHICLE_ID}")
        if self.planner not in ("nn", "mopso", "fixed"):
            raise BusError(f"planner {self.planner!r}: expected nn, mopso or fixed")
        name = self.name or f"node-{os.getpid()}"
        if not all(c.isalnum() or c in "_-" for c in name) or len(name) > 64:
            raise BusError(f"node name {name!r}: expected 1-64 of A-Za-z0-9_-")
        object.__setattr__(self, "name", name)


class PlannerNode:
    """Plans the node's UAVs from each ticked fleet snapshot (see the module docstring)."""

    def __init__(self, cfg: NodeConfig, bus: BusConfig | None) -> None:
        """``bus`` None: no session (:meth:`plan` only, as a test plans a snapshot)."""
        from planner.planners import make_planner

        self.cfg = cfg
        self.bus_cfg = bus
        self.keys = bus.keys if bus is not None else None
        self.scenario = load_scenario(cfg.scenario)
        self.flock = FlockConfig(ts=self.scenario.ts)
        self.planner = make_planner(cfg.planner, model=cfg.model)
        self.rng = np.random.default_rng(cfg.seed)
        self.mine = set(cfg.uavs)
        self.obstacle = -1
        self.planned = 0
        """Snapshots planned."""
        self.skipped = 0
        """Snapshots superseded before they could be planned."""
        self.refused = 0
        """Payloads refused (version, malformed)."""
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._latest: dict | None = None
        self._warm()
        self.session = None
        if bus is None:
            return
        self.session = open_session(bus)
        self._pub = self.session.declare_publisher(self.keys.plan(cfg.name), express=True)
        self._pub_events = self.session.declare_publisher(self.keys.events)
        self._sub = self.session.declare_subscriber(self.keys.state, self._on_state)
        self._token = self.session.liveliness().declare_token(
            f"{self.keys.root}/node/{cfg.name}")

    def _warm(self) -> None:
        """Plan once from the scenario's start so compilation happens before flight."""
        pos, vel = self.scenario.initial_state(np.random.default_rng(0))
        plan_tick(self.scenario, 0.0, pos, vel, -1, self.planner, self.flock,
                  np.random.default_rng(0))

    def _on_state(self, sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), "fleet_state")
        except SchemaError as exc:
            self.refused += 1
            log.warning("refused a payload on %s: %s", sample.key_expr, exc.reason)
            return
        except Exception as exc:  # never let a payload kill zenoh's thread
            self.refused += 1
            log.warning("refused a payload on %s: unreadable (%r)", sample.key_expr, exc)
            return
        if msg["tick"] is None:
            return
        with self._lock:
            if self._latest is not None:
                self.skipped += 1
            self._latest = msg
        self._ready.set()

    def plan(self, msg: dict) -> dict | None:
        """The ``plan`` payload of one ``fleet_state`` (None if none of the node's UAVs is
        in it)."""
        started = time.perf_counter()
        ids, pos, vel, speed, yaw = snapshot_arrays(msg)
        rows = [i for i, s in enumerate(ids) if s in self.mine]
        if not rows:
            return None
        scen, flock = self.scenario, self.flock
        g = msg["guidance"]
        if g is not None:
            scen, flock = apply_guidance(scen, flock, g["heading"], g["speed"])
        tick = plan_tick(scen, msg["t"], pos, vel, self.obstacle, self.planner, flock,
                         self.rng, speed, yaw)
        self.obstacle = tick.obstacle
        v = tick.v_target[rows]
        out = {"v": SCHEMA_VERSION, "kind": "plan", "t": msg["t"], "tick": msg["tick"],
                "seq": msg["seq"], "sent": msg["sent"], "node": self.cfg.name,
                "planner": self.planner.name, "sysid": [ids[i] for i in rows],
                "v_target": [[float(a), float(b)] for a, b in v.tolist()],
                "dcore": float(tick.dcore), "obstacle": int(tick.obstacle)}
        if msg.get("want_weights"):
            w = tick.weights[rows]
            i, j = np.nonzero(w)
            if 3 * len(i) < w.size:  # sparse (an nn planner's k per row): triplets
                out.update(columns=ids, weights_nz=[[int(a), int(b), float(c)] for a, b, c
                                                    in zip(i, j, w[i, j], strict=True)])
            else:
                out.update(columns=ids, weights=w.tolist())
        out["compute"] = time.perf_counter() - started
        return out

    def run(self, duration: float | None = None, stop: threading.Event | None = None) -> None:
        """Plan until ``stop`` is set or ``duration`` wall s have passed."""
        stop = stop or threading.Event()
        end = math.inf if duration is None else time.monotonic() + duration
        warned: set[str] = set()
        while not stop.is_set() and time.monotonic() < end:
            if not self._ready.wait(0.1):
                continue
            with self._lock:
                msg, self._latest = self._latest, None
                self._ready.clear()
            if msg is None:
                continue
            if msg["scenario"] and msg["scenario"] != self.scenario.name and \
                    msg["scenario"] not in warned:
                warned.add(msg["scenario"])
                log.warning("the bridge flies scenario %r, this node plans %r",
                            msg["scenario"], self.scenario.name)
            try:
                out = self.plan(msg)
            except Exception as exc:  # a bad snapshot must not stop the node
                log.warning("tick %s not planned: %s", msg["tick"], exc)
                continue
            if out is not None:
                self._pub.put(encode(out))
                self.planned += 1

    def close(self) -> None:
        """Leave the bus."""
        if self.session is None:
            return
        try:
            self._token.undeclare()
        finally:
            self.session.close()


def _parser() -> argparse.ArgumentParser:
    class Parser(argparse.ArgumentParser):
        def error(self, message: str) -> None:  # one line, exit 2
            sys.stderr.write(f"{self.prog}: error: {message}\n")
            sys.exit(2)

    p = Parser(prog="flock-planner node",
               description="plan a group of UAVs from the fleet's state on the Zenoh bus")
    p.add_argument("--uavs", required=True, help="sysids this node plans: 1-25 or 1,3,5-7")
    p.add_argument("--planner", default="nn", choices=("nn", "mopso", "fixed"))
    p.add_argument("--scenario", default="paper-49",
                   help="the bridge's scenario (packaged name or TOML path)")
    p.add_argument("--model", help="network file for nn (default: shipped)")
    p.add_argument("--name", default="", help="node name (default node-<pid>)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, help="stop after this many wall s")
    p.add_argument("--quiet", action="store_true", help="no ready/exit lines on stdout")
    add_bus_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> None:
    """``flock-planner node ...`` (see the module docstring); exit 2 on bad input."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    try:
        cfg = NodeConfig(uavs=parse_uavs(args.uavs), planner=args.planner,
                         scenario=args.scenario, name=args.name, model=args.model,
                         seed=args.seed)
        bus = bus_config_from_args(args, default_connect=(DEFAULT_ENDPOINT,))
        node = PlannerNode(cfg, bus)
    except (GcsError, PlannerError, OSError) as exc:  # one line
        sys.stderr.write(f"flock-planner node: error: {exc}\n")
        sys.exit(2)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    if not args.quiet:
        print(f"node {cfg.name} ready: fleet {bus.fleet}, UAVs {args.uavs}, "
              f"planner {node.planner.name}", flush=True)
    try:
        node.run(args.duration, stop)
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
    if not args.quiet:
        print(f"node {cfg.name}: {node.planned} planned, {node.skipped} skipped, "
              f"{node.refused} refused", flush=True)
    sys.exit(0)


if __name__ == "__main__":
    main()
