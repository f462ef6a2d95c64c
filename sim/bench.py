"""``flock-sim bench``: CPU cost, achieved speedup and the largest real-time fleet.

Each measurement starts ``flock-sim`` as a subprocess on 127.0.0.1 with the shared link
pointed at a client in this process that receives and parses *every* message of every
vehicle (pymavlink, whole datagrams). After a warm-up it measures, over a wall-clock
window:

* the simulator's CPU time (user + system, psutil) per wall second, % of one core;
* the achieved speedup: simulated time advanced (``time_boot_ms`` of the vehicles'
  GLOBAL_POSITION_INT, median over vehicles) per wall second;
* the messages received per second and how many vehicles were heard.

``flock-sim bench`` runs the issue's three measurements (49 vehicles in real time, 49 at
``--speedup 10``, and a search for the largest count that holds real time);
``flock-sim bench --count N --speedup K`` runs one.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import psutil

from planner import jsonline

from .client import MavClient
from .streams import DEFAULT_RATES

__all__ = ["Measurement", "measure", "main"]


@dataclass
class Measurement:
    count: int
    speedup_requested: float
    wall_s: float
    cpu_percent: float
    """Simulator CPU, % of one core."""
    achieved_speedup: float
    messages_per_s: float
    vehicles_heard: int
    sim_stats: dict | None = None

    def line(self) -> str:
        return (f"{self.count:4d} vehicles  speedup {self.speedup_requested:g}: "
                f"achieved {self.achieved_speedup:6.2f}x  sim CPU {self.cpu_percent:5.1f}% "
                f"of one core  {self.messages_per_s:8.0f} msg/s received  "
                f"{self.vehicles_heard} vehicles heard")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(count: int, speedup: float = 1.0, seconds: float = 10.0, warmup: float = 2.0,
            extra: Sequence[str] = ()) -> Measurement:
    """One run of ``count`` vehicles at ``speedup`` for ``seconds`` wall s (after warm-up)."""
    port = _free_udp_port()
    # every vehicle asked for the simulator's own set (ArduCopter streams nothing unasked)
    client = MavClient.udp_listen(port, rates=DEFAULT_RATES)
    cmd = [sys.executable, "-m", "sim", "--count", str(count), "--gcs",
           f"udp:127.0.0.1:{port}", "--speedup", str(speedup), "--ekf-delay", "0", "--stats",
           *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        ps = psutil.Process(proc.pid)
        try:
            client.wait("HEARTBEAT", 30)
        except TimeoutError:
            proc.kill()
            raise RuntimeError(f"flock-sim did not start: {proc.communicate()[1].strip()}"
                               ) from None
        t_warm = time.monotonic() + warmup
        while time.monotonic() < t_warm:
            client.recv(0.05)
        first: dict[int, tuple[int, float]] = {}
        last: dict[int, tuple[int, float]] = {}
        received = 0
        c0 = ps.cpu_times()
        t0 = time.monotonic()
        t_end = t0 + seconds
        gpi = "GLOBAL_POSITION_INT"
        while time.monotonic() < t_end:
            batch = client.recv(0.05)
            now = time.monotonic()
            for m in batch:
                received += 1
                if m.get_type() == gpi:
                    s = m.get_srcSystem()
                    first.setdefault(s, (m.time_boot_ms, now))
                    last[s] = (m.time_boot_ms, now)
        t1 = time.monotonic()
        c1 = ps.cpu_times()
    finally:
        client.close()
        proc.terminate()
        try:
            out, _ = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    wall = t1 - t0
    cpu = (c1.user + c1.system) - (c0.user + c0.system)
    # simulated time between the first and last message of each vehicle over the wall
    # time between their arrivals
    rates = [(last[s][0] - first[s][0]) / 1000.0 / (last[s][1] - first[s][1])
             for s in first if last[s][1] > first[s][1]]
    stats = None
    for line in out.splitlines()[::-1]:
        if line.startswith("{"):
            stats = json.loads(line)
            break
    return Measurement(count, speedup, round(wall, 2), round(100.0 * cpu / wall, 1),
                       round(statistics.median(rates), 3) if rates else 0.0,
                       round(received / wall, 1), len(first), stats)


MAX_VEHICLES = 250
"""Sysids 1..250 (the simulator keeps 251..255 for ground stations): one process's limit."""


def find_max_realtime(start: int = 49, seconds: float = 6.0, threshold: float = 0.98,
                      limit: int = MAX_VEHICLES, verbose: bool = True
                      ) -> tuple[int, list[Measurement]]:
    """Largest count (to about 5 %) whose achieved speedup stays >= ``threshold`` at 1x."""
    runs: list[Measurement] = []

    def holds(n: int) -> bool:
        m = measure(n, 1.0, seconds)
        runs.append(m)
        if verbose:
            print("  " + m.line(), flush=True)
        return m.achieved_speedup >= threshold and m.vehicles_heard == n

    lo, hi = 0, None
    n = start
    while True:
        if holds(n):
            lo = n
            if n >= limit:
                break
            n = min(n * 2, limit)
        else:
            hi = n
            break
    if hi is None:
        return lo, runs
    while hi - lo > max(5, lo // 20):
        mid = (lo + hi) // 2
        if holds(mid):
            lo = mid
        else:
            hi = mid
    return lo, runs


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="flock-sim bench", description=__doc__.split("\n")[0])
    p.add_argument("--count", type=int, help="one measurement of this many vehicles")
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--seconds", type=float, default=10.0, help="wall s per measurement")
    p.add_argument("--no-search", action="store_true", help="skip the max-count search")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    args = p.parse_args(argv)
    results: dict[str, object] = {}
    if args.count is not None:
        m = measure(args.count, args.speedup, args.seconds)
        print(m.line())
        results["single"] = asdict(m)
    else:
        rt = measure(49, 1.0, args.seconds)
        print("real time:   " + rt.line(), flush=True)
        fast = measure(49, 10.0, args.seconds)
        print("speedup 10:  " + fast.line(), flush=True)
        results.update(realtime_49=asdict(rt), speedup10_49=asdict(fast))
        if not args.no_search:
            print("searching the largest count that holds real time:", flush=True)
            best, runs = find_max_realtime(seconds=min(args.seconds, 6.0))
            print(f"largest count holding real time (>= 0.98x): {best}"
                  + (" (the sysid limit of one process)" if best >= MAX_VEHICLES else ""))
            results.update(max_realtime=best, search=[asdict(r) for r in runs])
            if best >= MAX_VEHICLES:
                # CPU headroom beyond the sysid limit: the speedup 250 vehicles sustain
                # (vehicle-seconds simulated per wall second / 250).
                print("headroom at the sysid limit:", flush=True)
                for k in (2.0, 4.0, 8.0):
                    m = measure(MAX_VEHICLES, k, min(args.seconds, 6.0))
                    print("  " + m.line(), flush=True)
                    results.setdefault("headroom", []).append(asdict(m))
                    if m.achieved_speedup < 0.98 * k:
                        break
    if args.json:
        print(jsonline.dumps(results))  # strict JSON: non-finite -> null
    return 0
