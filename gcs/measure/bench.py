"""``gcs bench``: the bridge's latency and CPU at N vehicles, whether a speedup holds, and
``--sweep`` over N (issue 17, docs/scaling.md).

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
import json
import subprocess
import sys

__all__ = ["main", "bench_one"]


def bench_one(count: int, speedup: float, duration: float, planner: str,
              scenario: str | None, extra: list[str] | None = None,
              lockstep: bool = False) -> dict:
    """One flight (``extra``: more gcs flags); returns its figures."""
    from ..flight import fly
    from ..options import build_parser, options_from_args
    record = any(a.startswith("--record") for a in extra or ())  # --gcs-arg=--record=F
    argv = ["--sitl", str(count), "--airborne", "--speedup", repr(speedup), "--duration",
            repr(duration), "--planner", planner, "--quiet",
            "--lockstep" if lockstep else "--no-lockstep",
            *([] if record else ["--no-record"]), *(extra or ())]
    if scenario:
        argv += ["--scenario", scenario]
    report = fly(options_from_args(build_parser().parse_args(argv)))
    result, s, sim = report.result, report.summary, report.sim_stats or {}
    lat = result.log.latency if result.log is not None else None
    import numpy as np
    lat = lat[np.isfinite(lat)] * 1e3 if lat is not None else np.zeros(0)
    plan = result.log.plan_latency if result.log is not None else None
    plan = plan[np.isfinite(plan)] * 1e3 if plan is not None else np.zeros(0)
    achieved = sim.get("achieved_speedup")
    cpu = result.log.tick_cpu if result.log is not None else None
    cpu = cpu[np.isfinite(cpu)] * 1e3 if cpu is not None else np.zeros(0)
    wall = result.log.wall_time if result.log is not None else 0.0
    rx, tx = result.log.link_bytes if result.log is not None else (0, 0)
    out = {
        "count": count, "speedup": speedup, "duration_s": duration, "planner": planner,
        "lockstep": lockstep,
        "ticks": s.get("ticks"), "missed_ticks": s.get("missed_ticks"),
        "latency_ms_median": round(float(np.median(lat)), 3) if lat.size else None,
        "latency_ms_p99": round(float(np.percentile(lat, 99)), 3) if lat.size else None,
        "latency_ms_max": round(float(lat.max()), 3) if lat.size else None,
        "plan_ms_median": round(float(np.median(plan)), 3) if plan.size else None,
        "plan_ms_p99": round(float(np.percentile(plan, 99)), 3) if plan.size else None,
        "tick_cpu_ms_median": round(float(np.median(cpu)), 3) if cpu.size else None,
        "tick_cpu_ms_p99": round(float(np.percentile(cpu, 99)), 3) if cpu.size else None,
        "link_rx_bytes_per_s": round(rx / wall) if wall else None,
        "link_tx_bytes_per_s": round(tx / wall) if wall else None,
        "bridge_cpu_percent": round(s["bridge_cpu_percent"], 1)
        if s.get("bridge_cpu_percent") is not None else None,
        "setpoints_sent": s.get("setpoints_sent"),
        "sim_achieved_speedup": achieved, "sim_lag_events": sim.get("lag_events"),
        "sim_cpu_percent": sim.get("cpu_percent"),
    }
    out["holds"] = bool(achieved is not None and achieved >= 0.95 * speedup
                        and not sim.get("lag_events") and not s.get("missed_ticks"))
    return out


SITL_CORE_PER_COPTER = 0.04
"""Share of one core an ArduPilot SITL copter costs here (issue 17's comparison point)."""

def _goal_p99(n: int) -> float:
    return 10.0 if n <= 49 else 20.0


def sweep_rows(counts: list[int], duration: float, planner: str, extra: list[str],
               lockstep: bool = False) -> list[dict]:
    """One real-time flight per N (each in a fresh process), its figures (None: failed)."""
    rows = []
    for n in counts:
        cmd = [sys.executable, "-m", "gcs.measure.bench", "--one", "--count", str(n), "--speedup",
               "1", "--duration", repr(duration), "--planner", planner] \
            + (["--lockstep"] if lockstep else []) + [f"--gcs-arg={a}" for a in extra]
        res = subprocess.run(cmd, capture_output=True, text=True)
        lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
        if res.returncode != 0 or not lines:
            print(f"gcs bench: the flight of {n} failed: "
                  f"{(res.stderr.strip().splitlines() or ['?'])[-1]}", file=sys.stderr)
            rows.append({"count": n, "failed": True})
            continue
        row = json.loads(lines[-1])
        row["load_average"] = _load()
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    return rows


def _load() -> float | None:
    try:
        import os
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def sweep_table(rows: list[dict]) -> str:
    """The sweep as a markdown table, each figure beside its goal."""
    def f(x, spec=".1f"):
        return "-" if x is None else format(x, spec)
    head = ("| N | tick median ms | tick p99 ms (goal) | tick CPU median / p99 ms | bridge CPU % "
            "(goal < 50) | sim CPU % (goal < 50) | link rx / tx kB/s | missed | holds | "
            "load | SITL cores for N |")
    out = [head, "|" + "---|" * 11]
    for r in rows:
        n = r["count"]
        sitl = f"{n * SITL_CORE_PER_COPTER:.1f}"
        if r.get("failed"):
            out.append(f"| {n} | failed | | | | | | | | | {sitl} |")
            continue
        rx, tx = r.get("link_rx_bytes_per_s"), r.get("link_tx_bytes_per_s")
        out.append(
            f"| {n} | {f(r['latency_ms_median'])} | {f(r['latency_ms_p99'])} "
            f"(< {_goal_p99(n):g}) | {f(r.get('tick_cpu_ms_median'))} / "
            f"{f(r.get('tick_cpu_ms_p99'))} | {f(r['bridge_cpu_percent'])} | "
            f"{f(r['sim_cpu_percent'])} | {f(rx and rx / 1e3)} / {f(tx and tx / 1e3)} | "
            f"{r['missed_ticks']} | {'yes' if r['holds'] else 'no'} | "
            f"{f(r.get('load_average'), '.2f')} | {sitl} |")
    return "\n".join(out)


def sweep_plot(rows: list[dict], path: str) -> None:
    """Tick latency, CPU and link bytes against N (matplotlib, no display)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ok = [r for r in rows if not r.get("failed")]
    n = [r["count"] for r in ok]
    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    ax[0].plot(n, [r["latency_ms_median"] for r in ok], "o-", label="tick latency median")
    ax[0].plot(n, [r["latency_ms_p99"] for r in ok], "s-", label="tick latency p99")
    ax[0].plot(n, [r.get("tick_cpu_ms_median") for r in ok], "^--", label="tick CPU median")
    ax[0].axhline(20.0, color="r", ls=":", label="goal p99 at 250 (20 ms)")
    ax[0].axhline(10.0, color="m", ls=":", label="goal p99 at 49 (10 ms)")
    ax[0].set(xlabel="vehicles N", ylabel="ms", title="tick (wall, real time)")
    ax[1].plot(n, [r["bridge_cpu_percent"] for r in ok], "o-", label="bridge")
    ax[1].plot(n, [r["sim_cpu_percent"] for r in ok], "s-", label="flock-sim")
    ax[1].plot(n, [100 * x * SITL_CORE_PER_COPTER for x in n], "k--",
               label="ArduPilot SITL (4 %/copter)")
    ax[1].axhline(50.0, color="r", ls=":", label="goal < 50 %")
    ax[1].set(xlabel="vehicles N", ylabel="% of one core (log)", title="CPU", yscale="log")
    ax[2].plot(n, [(r.get("link_rx_bytes_per_s") or 0) / 1e3 for r in ok], "o-",
               label="received (telemetry)")
    ax[2].plot(n, [(r.get("link_tx_bytes_per_s") or 0) / 1e3 for r in ok], "s-",
               label="sent (setpoints)")
    ax[2].set(xlabel="vehicles N", ylabel="kB/s", title="the bridge's link")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def kernel_costs(counts: list[int], reps: int = 5) -> list[dict]:
    """Per-tick CPU ms of the bridge's kernels at each N, in this process (no flight, no
    simulator: what N > 250 would cost, where one link cannot carry the fleet): the plan
    (:func:`planner.sparse.plan_tick_sparse`, and the dense :func:`planner.runner.plan_tick`
    up to 1000), a tick's and a second's setpoint frames (:func:`gcs.wire.velocity_frame`,
    14 a vehicle second) and a second's positions parsed (:func:`gcs.wire.parse_datagram`,
    10 a vehicle second)."""
    import time

    import numpy as np
    from pymavlink.dialects.v20 import ardupilotmega as m

    from planner.config import FlockConfig
    from planner.planners import make_planner
    from planner.runner import plan_tick
    from planner.scenario import load_scenario
    from planner.sparse import plan_tick_sparse
    from planner.sparse import warm_up as warm_sparse

    from ..link import new_parser
    from ..threads import single_blas_thread
    from ..wire import parse_datagram, velocity_frame

    single_blas_thread()
    warm_sparse()
    planner = make_planner("nn")
    out = []

    def cpu(f, k):
        f()
        t = time.thread_time()
        for _ in range(k):
            f()
        return (time.thread_time() - t) / k * 1e3

    def one(n: int) -> dict:
        sc = load_scenario(f"paper-{n}")
        fl = FlockConfig().replace(ts=sc.ts)
        rng = np.random.default_rng(0)
        pos, vel = sc.initial_state(rng)
        pos = pos + rng.normal(0, 2.0, pos.shape)
        vel = vel + np.array([10.0, 0.0]) + rng.normal(0, 1.0, vel.shape)
        row = {"count": n,
               "plan_sparse_ms": cpu(lambda: plan_tick_sparse(sc, 30.0, pos, vel, -1, planner,
                                                              fl, rng), reps)}
        row["plan_dense_ms"] = cpu(lambda: plan_tick(sc, 30.0, pos, vel, -1, planner, fl, rng),
                                   max(1, reps // 3)) if n <= 1000 else None
        mav = m.MAVLink(None, 255, 190)

        def frames():
            for i in range(n):
                velocity_frame(mav, i % 250 + 1, 1, 3.0, 4.0, 1000)
        row["setpoints_ms_per_tick"] = cpu(frames, reps)
        sim = m.MAVLink(None, 1, 1)
        gpi = m.MAVLink_global_position_int_message(1, 2, 3, 4, 5, 6, 7, 8, 9).pack(sim)
        data = gpi * 20
        parser = new_parser()
        row["positions_ms_per_s"] = cpu(lambda: parse_datagram(parser, data), reps) \
            * (10 * n / 20)
        row["setpoints_ms_per_s"] = row["setpoints_ms_per_tick"] * 14.0 / 1.0
        row["load_average"] = _load()
        return row

    for n in counts:
        row = one(n)
        out.append(row)
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v
                          for k, v in row.items()}), file=sys.stderr, flush=True)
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
    p.add_argument("--sweep", type=int, nargs="+", metavar="N",
                   help="issue 17: one real-time flight per N (e.g. 5 49 100 250); prints "
                   "a table of the figures beside their goals")
    p.add_argument("--plot", metavar="PNG", help="with --sweep: the plot")
    p.add_argument("--out", metavar="JSON", help="with --sweep: the rows")
    p.add_argument("--kernels", type=int, nargs="+", metavar="N",
                   help="issue 17: the tick's kernels' CPU at each N in this process (no "
                   "flight; any N up to 1000)")
    p.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.kernels:
        if any(not 2 <= n <= 1000 for n in args.kernels):
            print("gcs bench: --kernels: 2 to 1000 vehicles (the paper-N scenarios)",
                  file=sys.stderr)
            return 2
        rows = kernel_costs(args.kernels)
        print("| N | plan ms/tick (neighbour pairs) | plan ms/tick (dense) | setpoint frames "
              "ms/s | positions parsed ms/s | load |\n|---|---|---|---|---|---|")
        for r in rows:
            dense = "-" if r["plan_dense_ms"] is None else f"{r['plan_dense_ms']:.1f}"
            print(f"| {r['count']} | {r['plan_sparse_ms']:.1f} | {dense} | "
                  f"{r['setpoints_ms_per_s']:.1f} | {r['positions_ms_per_s']:.1f} | "
                  f"{r['load_average']} |")
        if args.out:
            with open(args.out, "w") as fh:
                json.dump(rows, fh, indent=1)
        return 0
    if args.sweep:
        bad = [n for n in args.sweep if not 1 <= n <= 250]
        if bad:
            print(f"gcs bench: --sweep {bad[0]}: 1 to 250 vehicles (one link carries at most "
                  "250 MAVLink system ids)", file=sys.stderr)
            return 2
        rows = sweep_rows(args.sweep, args.duration, args.planner, args.gcs_arg,
                          args.lockstep)
        print(sweep_table(rows), flush=True)
        if args.out:
            with open(args.out, "w") as fh:
                json.dump(rows, fh, indent=1)
        if args.plot:
            sweep_plot(rows, args.plot)
        return 0 if all(not r.get("failed") for r in rows) else 1
    if args.one:  # one flight in this process (each flight gets a fresh process)
        row = bench_one(args.count, args.speedup[0], args.duration, args.planner,
                        args.scenario, args.gcs_arg, args.lockstep)
        print(json.dumps(row), flush=True)
        return 0
    for k in args.speedup:
        cmd = [sys.executable, "-m", "gcs.measure.bench", "--one", "--count", str(args.count),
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
