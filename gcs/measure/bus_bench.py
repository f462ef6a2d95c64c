"""Benchmark of the bus: ``python -m gcs.measure.bus_bench``.

This process stands in for the bridge: it listens on a free 127.0.0.1 port, starts
``--nodes`` planner node processes (``flock-planner node``, the UAVs split evenly) that
connect to it, and publishes the fleet state of ``--uavs`` UAVs at ``--rate`` Hz, every
sample a planner tick (``flock/F/state`` plus one ``flock/F/uav/<sysid>/state`` each).
For each sample it measures the wall time from just before ``publish_state`` to the
arrival of the last of the UAVs' setpoints from the nodes (the round trip the bridge's
``--planner remote`` mode waits for), then publishes the setpoints as sent, like the
bridge. The state is the scenario's start flown straight at its velocities.

Printed: round-trip median and p99 (ms) and the number of samples completed; the CPU of
this process (all its threads, zenoh's included, ``time.process_time``) while publishing,
minus the CPU of the same idle session measured first, as % of one core; the time spent
inside the publishing calls per sample.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence

import numpy as np

from planner import jsonline
from planner.scenario import load_scenario

from ..bus import BusConfig, FleetBus

__all__ = ["free_port", "bench", "main"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _split(n: int, parts: int) -> list[str]:
    edges = np.linspace(0, n, parts + 1).round().astype(int)
    return [f"{a + 1}-{b}" for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


class _Samples:
    """Send and full-answer times (perf_counter s) of the state samples, by ``seq``;
    written on the caller's thread and on zenoh's (:meth:`on_plan`), read under ``lock``."""

    def __init__(self, uavs: int) -> None:
        self.uavs = uavs
        self.sent: dict[int, float] = {}
        self.got: dict[int, set] = {}
        self.done: dict[int, float] = {}
        self.seq = 0
        """Samples published so far (the next one's seq)."""
        self.lock = threading.Lock()

    def on_plan(self, msg: dict) -> None:
        now = time.perf_counter()
        with self.lock:
            s = self.got.setdefault(msg["seq"], set())
            s.update(msg["sysid"])
            if len(s) == self.uavs and msg["seq"] not in self.done:
                self.done[msg["seq"]] = now


class _Fleet:
    """The published fleet: the scenario's start flown straight at its velocities."""

    def __init__(self, bus: FleetBus, samples: _Samples, scenario: str, uavs: int,
                 weights: bool) -> None:
        sc = load_scenario(scenario)
        pos0, vel0 = sc.initial_state(np.random.default_rng(0))
        if len(pos0) < uavs:
            raise SystemExit(f"scenario {scenario} has {len(pos0)} UAVs < {uavs}")
        self.pos0, self.vel0 = pos0[:uavs], vel0[:uavs]
        self.yaw = np.arctan2(self.vel0[:, 1], self.vel0[:, 0])
        self.ids = list(range(1, uavs + 1))
        self.mode, self.armed, self.age = ["GUIDED"] * uavs, [True] * uavs, np.zeros(uavs)
        self.scenario = sc.name
        self.bus, self.samples, self.weights = bus, samples, weights

    def publish(self, k: int, t: float) -> None:
        """Put sample ``seq`` as tick ``k`` at mission ``t`` s, its send time noted."""
        s = self.samples
        with s.lock:
            s.sent[s.seq] = time.perf_counter()
        self.bus.publish_state(t, self.ids, self.pos0 + self.vel0 * t, self.vel0, self.yaw,
                               self.mode, self.armed, self.age, tick=k,
                               scenario=self.scenario, want_weights=self.weights)
        s.seq += 1


def _start_nodes(fleet: str, ep: str, uavs: int, nodes: int, planner: str,
                 scenario: str) -> list[subprocess.Popen]:
    """``nodes`` planner node processes connecting to ``ep``, the UAVs split evenly."""
    return [subprocess.Popen(
        [sys.executable, "-m", "gcs.planner_entry", "node", "--fleet", fleet, "--uavs", r,
         "--planner", planner, "--scenario", scenario, "--zenoh-connect", ep, "--quiet",
         "--name", f"n{j}"], stdout=subprocess.DEVNULL)
        for j, r in enumerate(_split(uavs, nodes))]


def _stop_nodes(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()


def _warm_up(fleet: _Fleet, rate: float) -> int:
    """Publish ticks until every node answers a whole one (imports, compilation); returns
    the next tick."""
    deadline = time.monotonic() + 90.0
    k = 0
    while time.monotonic() < deadline:
        fleet.publish(k, k / rate)
        k += 1
        time.sleep(1.0 / rate)
        with fleet.samples.lock:
            if fleet.samples.done:
                return k
    raise SystemExit("the planner nodes did not answer within 90 s")


def _idle_cpu(idle: float) -> float:
    """CPU of this process (all threads) over ``idle`` wall s, as a fraction of one core."""
    c0, w0 = time.process_time(), time.perf_counter()
    time.sleep(idle)
    return (time.process_time() - c0) / (time.perf_counter() - w0)


def _measure(fleet: _Fleet, k: int, rate: float, duration: float
             ) -> tuple[np.ndarray, int, float, list[float]]:
    """Publish from tick ``k`` at ``rate`` Hz for ``duration`` wall s: (round trips s of
    the samples answered in full, samples sent, CPU fraction of one core, s inside the
    publishing calls per sample)."""
    s = fleet.samples
    with s.lock:
        first = s.seq
    period = 1.0 / rate
    in_calls = []
    c0, w0 = time.process_time(), time.perf_counter()
    nxt = w0
    while time.perf_counter() - w0 < duration:
        nxt += period
        a = time.perf_counter()
        with s.lock:
            answered = (s.seq - 1) in s.done
        fleet.publish(k, k * period)
        k += 1
        if answered:  # the previous sample's setpoints "as sent", as the bridge would
            fleet.bus.publish_setpoints(k * period, fleet.ids, fleet.vel0, "remote")
        in_calls.append(time.perf_counter() - a)
        time.sleep(max(0.0, nxt - time.perf_counter()))
    time.sleep(0.3)
    wall = time.perf_counter() - w0
    busy_cpu = (time.process_time() - c0) / wall
    with s.lock:
        lat = np.array([s.done[q] - s.sent[q] for q in range(first, s.seq) if q in s.done])
        n_sent = s.seq - first
    return lat, n_sent, busy_cpu, in_calls


def bench(uavs: int = 49, rate: float = 10.0, duration: float = 20.0, nodes: int = 2,
          planner: str = "nn", scenario: str = "paper-49", idle: float = 3.0,
          per_uav: bool = True, weights: bool = False) -> dict:
    """Run the benchmark (see the module docstring); returns the figures (ms, %)."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    name = f"bench{os.getpid()}"
    samples = _Samples(uavs)
    bus = FleetBus(BusConfig(fleet=name, listen=(ep,), per_uav_state=per_uav),
                   on_plan=samples.on_plan)
    procs = _start_nodes(name, ep, uavs, nodes, planner, scenario)
    try:
        fleet = _Fleet(bus, samples, scenario, uavs, weights)
        k = _warm_up(fleet, rate)
        time.sleep(0.5)
        idle_cpu = _idle_cpu(idle)  # the same process: session open, nodes connected
        lat, n_sent, busy_cpu, in_calls = _measure(fleet, k, rate, duration)
    finally:
        _stop_nodes(procs)
        bus.close()
    return {"uavs": uavs, "rate_hz": rate, "nodes": len(procs), "planner": planner,
            "samples": int(n_sent), "completed": int(len(lat)),
            "rtt_median_ms": float(np.median(lat) * 1e3) if len(lat) else float("nan"),
            "rtt_p99_ms": float(np.percentile(lat, 99) * 1e3) if len(lat) else float("nan"),
            "rtt_max_ms": float(lat.max() * 1e3) if len(lat) else float("nan"),
            "cpu_idle_pct": 100 * idle_cpu, "cpu_busy_pct": 100 * busy_cpu,
            "cpu_added_pct": 100 * (busy_cpu - idle_cpu),
            "publish_call_ms": float(np.median(in_calls) * 1e3), "per_uav_state": per_uav,
            "weights": weights}


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m gcs.measure.bus_bench [--uavs 49] [--rate 10] [--duration 20] [--nodes 2]``."""
    p = argparse.ArgumentParser(prog="python -m gcs.measure.bus_bench", description=__doc__.split(
        "\n")[0])
    p.add_argument("--uavs", type=int, default=49)
    p.add_argument("--rate", type=float, default=10.0, help="state samples per s")
    p.add_argument("--duration", type=float, default=20.0, help="measured wall s")
    p.add_argument("--nodes", type=int, default=2, help="planner node processes")
    p.add_argument("--planner", default="nn", choices=("nn", "mopso", "fixed"))
    p.add_argument("--scenario", default="paper-49")
    p.add_argument("--no-per-uav", action="store_true",
                   help="publish only flock/F/state (no per-UAV state keys)")
    p.add_argument("--weights", action="store_true",
                   help="ask the nodes for their weight rows too (attach_bus remote mode)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON line")
    args = p.parse_args(argv)
    if not (1 <= args.uavs <= 255 and 1 <= args.nodes <= args.uavs and args.rate > 0
            and args.duration > 0):
        sys.stderr.write("bus_bench: error: need 1 <= --nodes <= --uavs <= 255, --rate > 0, "
                         "--duration > 0\n")
        sys.exit(2)
    r = bench(args.uavs, args.rate, args.duration, args.nodes, args.planner, args.scenario,
              per_uav=not args.no_per_uav, weights=args.weights)
    if args.json:
        print(jsonline.dumps(r))  # strict JSON: an empty figure is null, never NaN
    else:
        print(f"{r['uavs']} UAVs at {r['rate_hz']:g} Hz, {r['nodes']} {r['planner']} node(s), "
              f"loopback; {r['completed']}/{r['samples']} samples answered in full")
        print(f"state published -> setpoints of all UAVs received back: median "
              f"{r['rtt_median_ms']:.2f} ms, p99 {r['rtt_p99_ms']:.2f} ms, "
              f"max {r['rtt_max_ms']:.2f} ms")
        print(f"publisher CPU: {r['cpu_busy_pct']:.2f}% of one core publishing, "
              f"{r['cpu_idle_pct']:.2f}% idle session: added {r['cpu_added_pct']:.2f}%; "
              f"{r['publish_call_ms']:.3f} ms per sample inside the publishing calls")
    sys.exit(0)


if __name__ == "__main__":
    main()
