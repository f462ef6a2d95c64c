"""``gcs bench``: the bridge's latency and CPU at N vehicles, whether a speedup holds, and
``--sweep`` over N (docs/scaling.md).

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
instead, where the achieved speedup is what lockstep costs.

``--sweep N...`` flies one real-time flight per N and prints a table of the figures beside
their goals (tick p99 under 10 ms up to 49 vehicles and under 20 ms above, the bridge and
each simulator under half a core, 10 setpoints a vehicle second); ``--write PATH`` writes
that table as the generated block ``sweep`` of PATH (docs/scaling.md;
:func:`planner.docblocks.write_block`). Every figure of it is a wall-clock or CPU sample of
one flight on whatever machine ran it, beside whatever else ran: the block says the load
average, and no test compares its figures (``tests/test_docs_figures.py`` checks only that
it is there and stamped).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

__all__ = ["main", "bench_one", "PlannerNodes"]


def bench_one(count: int, speedup: float, duration: float, planner: str,
              scenario: str | None, extra: list[str] | None = None,
              lockstep: bool = False, nodes: int = 0) -> dict:
    """One flight (``extra``: more gcs flags; ``nodes``: that many ``flock-planner node``
    processes plan the fleet, split in equal ranges, on a loopback Zenoh endpoint, and the
    bridge flies ``--planner remote`` with ``planner`` as its fallback); returns its
    figures."""
    from ..flight.assemble import default_scenario, fly
    from ..flight.options import build_parser, options_from_args
    record = any(a.startswith("--record") for a in extra or ())  # --gcs-arg=--record=F
    argv = ["--sitl", str(count), "--airborne", "--speedup", repr(speedup), "--duration",
            repr(duration), "--quiet",
            "--lockstep" if lockstep else "--no-lockstep",
            *([] if record else ["--no-record"]), *(extra or ())]
    scenario = scenario or default_scenario(count)
    argv += ["--scenario", scenario]
    with PlannerNodes(nodes, count, planner, scenario) as group:
        if nodes:
            argv += ["--planner", "remote", "--fallback-planner", planner,
                     *group.bridge_args()]
        else:
            argv += ["--planner", planner]
        report = fly(options_from_args(build_parser().parse_args(argv)))
        node_cpu, router_cpu = group.cpu_percent(), group.router_cpu_percent()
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
        "simulators": sim.get("simulators", 1),
        "sim_cpu_percent_max": sim.get("cpu_percent_max", sim.get("cpu_percent")),
        "setpoint_hz": _setpoint_hz(s, count, wall),
        "nodes": nodes, "node_cpu_percent": node_cpu, "router_cpu_percent": router_cpu,
        "remote_ticks_exact": s.get("remote_ticks_exact"),
    }
    out["holds"] = bool(achieved is not None and achieved >= 0.95 * speedup
                        and not sim.get("lag_events") and not s.get("missed_ticks")
                        and (out["setpoint_hz"] or 0.0) >= 0.95 * SETPOINT_HZ * speedup)
    return out


SETPOINT_HZ = 10.0
"""Velocity setpoints a vehicle must get each vehicle second: the bridge resends each
vehicle's setpoint at 10 Hz between the 2 Hz ticks (PX4 leaves offboard control when the
stream falls below 2 Hz), so a flight the machine holds gives at least this."""


def _setpoint_hz(summary: dict, count: int, wall: float) -> float | None:
    """Setpoints sent a vehicle per wall s of the flock phase."""
    sent = summary.get("setpoints_sent")
    if not sent or not wall or not count:
        return None
    return round(sent / count / wall, 2)


class PlannerNodes:
    """``n`` ``flock-planner node`` processes planning vehicles 1..count in equal ranges,
    as the deployment in docs/scaling.md has them: a Zenoh router (``python -m gcs.bus
    --router``) on a loopback ``endpoint``, the nodes its clients under a fleet name of
    their own (``fleet``), and the bridge another (:meth:`bridge_args`). Started on entry
    (the router and each node have printed their ready lines, so the bridge's first
    state finds them connected), stopped on exit. ``n = 0``: nothing."""

    def __init__(self, n: int, count: int, planner: str, scenario: str) -> None:
        self.n, self.count, self.planner, self.scenario = n, count, planner, scenario
        self.procs: list[subprocess.Popen] = []
        self.fleet = f"bench{os.getpid()}"
        self.endpoint = f"tcp/127.0.0.1:{_free_port()}" if n else ""
        self._t0 = 0.0

    def ranges(self) -> list[str]:
        """The ``--uavs`` of each node."""
        cuts = [round(k * self.count / self.n) for k in range(self.n + 1)]
        return [f"{lo + 1}-{hi}" for lo, hi in zip(cuts, cuts[1:], strict=False) if hi > lo]

    def bridge_args(self) -> list[str]:
        """The gcs flags that put the bridge on this bus (a client of the router)."""
        return ["--fleet", self.fleet, "--zenoh-mode", "client", "--zenoh-connect",
                self.endpoint]

    def _start(self, argv: list[str], ready: str, what: str) -> None:
        proc = subprocess.Popen([sys.executable, "-m", *argv], stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        self.procs.append(proc)
        line = proc.stdout.readline() if proc.stdout else ""
        if ready not in line:
            raise RuntimeError(f"{what} did not start (exit {proc.poll()})")

    def __enter__(self) -> PlannerNodes:
        import time
        try:
            if self.n:
                self._start(["gcs.bus", "--router", "--zenoh-listen", self.endpoint],
                            "router listening", "the Zenoh router")
            for k, uavs in enumerate(self.ranges() if self.n else []):
                self._start(["gcs.planner_entry", "node", "--fleet", self.fleet, "--uavs", uavs,
                             "--name", f"n{k + 1}", "--planner", self.planner, "--scenario",
                             self.scenario, "--zenoh-mode", "client", "--zenoh-connect",
                             self.endpoint], "ready", f"planner node {k + 1}")
        except BaseException:
            self.__exit__()
            raise
        self._t0 = time.monotonic()
        self._cpu0 = [_cpu_s(p.pid) for p in self.procs]
        return self

    def cpu_percent(self) -> list[float] | None:
        """Each node's CPU since it was ready, % of one core (None: no nodes)."""
        return self._cpu()[1:] if self.procs else None

    def router_cpu_percent(self) -> float | None:
        """The router's CPU since the nodes were ready, % of one core."""
        return self._cpu()[0] if self.procs else None

    def _cpu(self) -> list[float]:
        import time
        wall = max(time.monotonic() - self._t0, 1e-9)
        return [round(100.0 * (_cpu_s(p.pid) - c0) / wall, 1)
                for p, c0 in zip(self.procs, self._cpu0, strict=True)]

    def __exit__(self, *exc: object) -> None:
        for proc in self.procs[::-1]:  # the nodes, then the router
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs[::-1]:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


def _cpu_s(pid: int) -> float:
    """CPU s (user + system) process ``pid`` has used (Linux /proc; nan elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def _free_port() -> int:
    import socket
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        return sk.getsockname()[1]


SITL_MAX = 1000
"""The most vehicles ``gcs --sitl`` flies (250 a simulator and link)."""

SITL_CORE_PER_COPTER = 0.04
"""Share of one core an ArduPilot SITL copter costs here (the comparison point: what the
same fleet would cost as SITL instances)."""

def _goal_p99(n: int) -> float:
    return 10.0 if n <= 49 else 20.0


def sweep_rows(counts: list[int], duration: float, planner: str, extra: list[str],
               lockstep: bool = False, nodes: int = 0) -> list[dict]:
    """One real-time flight per N (each in a fresh process), its figures (None: failed)."""
    rows = []
    for n in counts:
        cmd = _one_cmd(n, 1.0, duration, planner, None, lockstep, nodes, extra)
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


def _one_cmd(n: int, speedup: float, duration: float, planner: str, scenario: str | None,
             lockstep: bool, nodes: int, extra: list[str]) -> list[str]:
    """The command flying one benchmark flight in a fresh process."""
    return [sys.executable, "-m", "gcs.measure.bench", "--one", "--count", str(n),
            "--speedup", repr(speedup), "--duration", repr(duration), "--planner", planner,
            "--nodes", str(nodes)] + (["--scenario", scenario] if scenario else []) \
        + (["--lockstep"] if lockstep else []) + [f"--gcs-arg={a}" for a in extra]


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
    head = ("| N | simulators | tick median ms | tick p99 ms (goal) | tick CPU median / p99 ms "
            "| bridge CPU % (goal < 50) | sim CPU %, all (each, goal < 50) | node CPU % | "
            "setpoints Hz a vehicle (goal 10) | link rx / tx kB/s | missed | holds | load | "
            "SITL cores for N |")
    out = [head, "|" + "---|" * 14]
    for r in rows:
        n = r["count"]
        sitl = f"{n * SITL_CORE_PER_COPTER:.1f}"
        if r.get("failed"):
            out.append(f"| {n} | | failed | | | | | | | | | | | {sitl} |")
            continue
        rx, tx = r.get("link_rx_bytes_per_s"), r.get("link_tx_bytes_per_s")
        nodes = r.get("node_cpu_percent")
        node_txt = "-" if not nodes else f"{sum(nodes):.1f} ({len(nodes)} nodes)"
        out.append(
            f"| {n} | {r.get('simulators', 1)} | {f(r['latency_ms_median'])} | "
            f"{f(r['latency_ms_p99'])} (< {_goal_p99(n):g}) | "
            f"{f(r.get('tick_cpu_ms_median'))} / {f(r.get('tick_cpu_ms_p99'))} | "
            f"{f(r['bridge_cpu_percent'])} | {f(r['sim_cpu_percent'])} "
            f"({f(r.get('sim_cpu_percent_max', r['sim_cpu_percent']))}) | {node_txt} | "
            f"{f(r.get('setpoint_hz'))} | {f(rx and rx / 1e3)} / {f(tx and tx / 1e3)} | "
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
    up to 1000), a tick's and a second's setpoint frames (:func:`gcs.mavlink.wire.velocity_frame`,
    14 a vehicle second) and a second's positions parsed (:func:`gcs.mavlink.wire.parse_datagram`,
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

    from ..control.threads import single_blas_thread
    from ..mavlink.link import new_parser
    from ..mavlink.wire import parse_datagram, velocity_frame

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


SWEEP_BLOCK = "sweep"
"""The name of the sweep table's generated block (docs/scaling.md)."""


def _kernels(args: argparse.Namespace) -> int:
    """``--kernels``: the table of the tick's kernels per N (and ``--out``)."""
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


def _sweep(args: argparse.Namespace, argv: list[str]) -> int:
    """``--sweep``: one flight per N, the table (and ``--out``, ``--plot``, ``--write``)."""
    bad = [n for n in args.sweep if not 1 <= n <= SITL_MAX]
    if bad:
        print(f"gcs bench: --sweep {bad[0]}: 1 to {SITL_MAX} vehicles (gcs --sitl's "
              "range; above 250 they fly over several simulators and links)",
              file=sys.stderr)
        return 2
    load_before = _load()
    rows = sweep_rows(args.sweep, args.duration, args.planner, args.gcs_arg,
                      args.lockstep, args.nodes)
    text = sweep_table(rows)
    print(text, flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(rows, fh, indent=1)
    if args.plot:
        sweep_plot(rows, args.plot)
    if args.write:
        from planner.docblocks import write_block
        mode = "in lockstep" if args.lockstep else "on the wall clock (`--no-lockstep`)"
        body = (f"One flight per N at real time {mode}, `--sitl N --airborne`, the paper-N "
                f"mission's first {args.duration:g} s, each in a fresh process. **Every figure "
                "is one sample of a shared machine** (tick and CPU times, link rates, holds): "
                f"{os.cpu_count()} cores, load average {load_before} before the sweep and in "
                "the load column after each flight, other jobs beside it; a sample, not a "
                "bound, and no test compares it.\n\n" + text)
        write_block(args.write, SWEEP_BLOCK, body, " ".join(["gcs bench", *argv]))
    return 0 if all(not r.get("failed") for r in rows) else 1


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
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
                   help="one real-time flight per N (e.g. 5 49 100 250); prints a table of "
                   "the figures beside their goals")
    p.add_argument("--plot", metavar="PNG", help="with --sweep: the plot")
    p.add_argument("--out", metavar="JSON", help="with --sweep: the rows")
    p.add_argument("--write", metavar="PATH", help=f"with --sweep: write the table as block "
                   f"'{SWEEP_BLOCK}' of PATH (docs/scaling.md)")
    p.add_argument("--kernels", type=int, nargs="+", metavar="N",
                   help="the tick's kernels' CPU at each N in this process (no "
                   "flight; any N up to 1000)")
    p.add_argument("--nodes", type=int, default=0, metavar="K",
                   help="plan on K flock-planner node processes (0-16; the bridge flies "
                   "--planner remote, --planner its fallback)")
    p.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.write and not (args.sweep and os.path.isfile(args.write)):
        print(f"gcs bench: --write {args.write}: an existing file, with --sweep",
              file=sys.stderr)
        return 2
    if not 0 <= args.nodes <= 16:
        print(f"gcs bench: --nodes {args.nodes}: 0 to 16 planner nodes", file=sys.stderr)
        return 2
    if args.kernels:
        return _kernels(args)
    if args.sweep:
        return _sweep(args, argv)
    if args.one:  # one flight in this process (each flight gets a fresh process)
        row = bench_one(args.count, args.speedup[0], args.duration, args.planner,
                        args.scenario, args.gcs_arg, args.lockstep, args.nodes)
        print(json.dumps(row), flush=True)
        return 0
    for k in args.speedup:
        cmd = _one_cmd(args.count, k, args.duration, args.planner, args.scenario,
                       args.lockstep, args.nodes, args.gcs_arg)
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
