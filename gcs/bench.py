"""``gcs bench``: the bridge's latency and CPU at 49 vehicles, and whether a speedup holds.

For each speedup the bridge flies ``--count`` simulated vehicles (``gcs --sitl N
--airborne``, the scenario's initial state; the flock phase only, so the figures are
those of the control loop) for ``--duration`` mission seconds, in this process, and
reports:

* tick latency, wall ms from the tick's fleet snapshot to the last setpoint sent
  (median, p99, max);
* the bridge's CPU during the flock phase, % of one core (this process only; the
  simulator is a separate process);
* the simulator's achieved speedup and lag events (its clock slips when its process
  cannot keep up), and ticks the bridge missed.

A speedup "holds" when the simulator achieved at least 95 % of it, had no lag events
during the flight and the bridge missed no tick. The flights are on the wall clock
(``--no-lockstep``: what real vehicles do); ``--lockstep`` flies them in lockstep
instead, where the achieved speedup is what lockstep costs (issue 15).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import subprocess
import sys

__all__ = ["main", "bench_one"]


def bench_one(count: int, speedup: float, duration: float, planner: str,
              scenario: str | None, extra: list[str] | None = None,
              lockstep: bool = False) -> dict:
    """One flight (``extra``: more gcs flags); returns its figures."""
    from .cli import _fly, build_parser, summary
    record = any(a.startswith("--record") for a in extra or ())  # --gcs-arg=--record=F
    argv = ["--sitl", str(count), "--airborne", "--speedup", repr(speedup), "--duration",
            repr(duration), "--planner", planner, "--quiet",
            "--lockstep" if lockstep else "--no-lockstep",
            *([] if record else ["--no-record"]), *(extra or ())]
    if scenario:
        argv += ["--scenario", scenario]
    args = build_parser().parse_args(argv)
    result, bridge, _ = asyncio.run(_fly(args))
    s = summary(result, bridge)
    sim = getattr(bridge, "sim_stats", None) or {}
    lat = result.log.latency if result.log is not None else None
    import numpy as np
    lat = lat[np.isfinite(lat)] * 1e3 if lat is not None else np.zeros(0)
    plan = result.log.plan_latency if result.log is not None else None
    plan = plan[np.isfinite(plan)] * 1e3 if plan is not None else np.zeros(0)
    achieved = sim.get("achieved_speedup")
    out = {
        "count": count, "speedup": speedup, "duration_s": duration, "planner": planner,
        "lockstep": lockstep,
        "ticks": s.get("ticks"), "missed_ticks": s.get("missed_ticks"),
        "latency_ms_median": round(float(np.median(lat)), 3) if lat.size else None,
        "latency_ms_p99": round(float(np.percentile(lat, 99)), 3) if lat.size else None,
        "latency_ms_max": round(float(lat.max()), 3) if lat.size else None,
        "plan_ms_median": round(float(np.median(plan)), 3) if plan.size else None,
        "plan_ms_p99": round(float(np.percentile(plan, 99)), 3) if plan.size else None,
        "bridge_cpu_percent": round(s["bridge_cpu_percent"], 1)
        if s.get("bridge_cpu_percent") is not None else None,
        "setpoints_sent": s.get("setpoints_sent"),
        "sim_achieved_speedup": achieved, "sim_lag_events": sim.get("lag_events"),
        "sim_cpu_percent": sim.get("cpu_percent"),
    }
    out["holds"] = bool(achieved is not None and achieved >= 0.95 * speedup
                        and not sim.get("lag_events") and not s.get("missed_ticks"))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs bench", description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=49)
    p.add_argument("--speedup", type=float, nargs="+", default=[1.0, 10.0])
    p.add_argument("--duration", type=float, default=30.0, help="mission s per flight")
    p.add_argument("--planner", default="nn", choices=("nn", "mopso", "fixed"))
    p.add_argument("--scenario", help="default paper-49 for 49, paper-5 for 5 vehicles or "
                   "fewer, else paper-N (the paper-49 mission for N)")
    p.add_argument("--gcs-arg", action="append", default=[], metavar="ARG",
                   help="extra gcs flag (repeatable, e.g. --gcs-arg=--no-predict)")
    p.add_argument("--lockstep", action="store_true",
                   help="fly in lockstep (default: the wall clock, as real vehicles)")
    p.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.one:  # one flight in this process (each flight gets a fresh process)
        row = bench_one(args.count, args.speedup[0], args.duration, args.planner,
                        args.scenario, args.gcs_arg, args.lockstep)
        print(json.dumps(row), flush=True)
        return 0
    for k in args.speedup:
        cmd = [sys.executable, "-m", "gcs.bench", "--one", "--count", str(args.count),
               "--speedup", repr(k), "--duration", repr(args.duration), "--planner",
               args.planner] + (["--scenario", args.scenario] if args.scenario else []) \
            + (["--lockstep"] if args.lockstep else []) \
            + [f"--gcs-arg={a}" for a in args.gcs_arg]
        res = subprocess.run(cmd, capture_output=True, text=True)
        lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
        if res.returncode != 0 or not lines:
            print(f"gcs bench: flight at speedup {k:g} failed: "
                  f"{(res.stderr.strip().splitlines() or ['?'])[-1]}", file=sys.stderr)
            return 1
        print(lines[-1], flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
