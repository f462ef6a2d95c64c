"""``gcs``: fly a flock over MAVLink; ``gcs review FILE.rrd``; ``gcs bench``.

``gcs --sitl N`` starts the built-in simulator (``flock-sim``) with N vehicles on
127.0.0.1 (the bridge binds its UDP port first and tells the simulator, so there is no
port race), flies the scenario and stops the simulator. ``gcs --connect URL ...`` flies
vehicles on the given links. Only this module calls ``sys.exit``: bad input (URL, port in
use, vehicle never appearing, scenario or model that will not load) prints one line
naming it and exits with status 2 before anything is armed.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .control import ControlConfig
from .errors import GcsConfigError, GcsError, PlannerLoadError, SitlError
from .mission import Bridge, FlightResult, MissionConfig

__all__ = ["main", "build_parser", "DEFAULT_HOME"]

DEFAULT_HOME = (-35.363261, 149.165230, 584.0)
"""Fleet origin of ``--sitl`` (the simulator's default home, ArduPilot's CMAC)."""

log = logging.getLogger("gcs")


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2
        raise _UsageError(message)


def _num(kind: type, lo: float, hi: float):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(value) and lo <= value <= hi):
            raise argparse.ArgumentTypeError(f"expected {lo:g} to {hi:g}, got {text!r}")
        return value
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="gcs", description="MAVLink swarm ground-control bridge flying the "
                "He & Wang velocity-controllable flocking controller. Also: gcs review "
                "FILE.rrd, gcs bench.")
    src = p.add_argument_group("vehicles")
    src.add_argument("--sitl", type=_num(int, 1, 250), metavar="N",
                     help="start the built-in simulator with N vehicles")
    src.add_argument("--connect", action="append", default=[], metavar="URL",
                     help="link URL (repeatable): udpin:HOST:PORT, udpout:HOST:PORT, "
                     "tcp:HOST:PORT, serial:DEVICE[:BAUD]")
    src.add_argument("--expect", type=_num(int, 1, 250), metavar="N",
                     help="wait for N vehicles (default: --sitl N, else 1)")
    src.add_argument("--expect-timeout", type=_num(float, 0.1, 3600), default=20.0,
                     help="wall s to wait for them (default 20)")
    src.add_argument("--sysid", type=_num(int, 1, 255), default=255,
                     help="the bridge's MAVLink system id (default 255, SYSID_MYGCS)")
    src.add_argument("--origin", metavar="LAT,LON",
                     help="fleet origin of the scenario frame (default: --sitl home, else "
                     "the first position heard)")
    src.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot",
                     help="autopilot the simulator imitates (--sitl)")
    src.add_argument("--sim-arg", action="append", default=[], metavar="ARG",
                     help="extra flock-sim argument (repeatable, e.g. --sim-arg=--kill=3@20)")
    src.add_argument("--signing-key", metavar="FILE",
                     help="MAVLink 2 signing key (32 raw bytes or 64 hex characters, mode "
                     "600): every frame sent is signed (--sitl: the simulator checks it)")
    src.add_argument("--allow-unsigned", action="store_true",
                     help="with --signing-key: accept unsigned frames from vehicles that "
                     "do not sign yet (counted; never from one heard signed)")
    fl = p.add_argument_group("flight")
    fl.add_argument("--scenario", help="paper-5, paper-49, paper-N (the paper-49 mission "
                    "for N = 2..1000), train or a TOML path (default: paper-5 for 5 "
                    "vehicles or fewer, paper-49 for 49, else paper-N)")
    fl.add_argument("--planner", choices=("nn", "mopso", "fixed", "remote"), default="nn",
                    help="remote: planner nodes on the Zenoh bus, with --fallback-planner "
                    "for any UAV whose plan is older than --remote-age")
    fl.add_argument("--model", help="network file for --planner nn (default: the shipped one)")
    fl.add_argument("--no-separation", action="store_true",
                    help="MODEL.md's literal control law, without the separation term that "
                    "keeps pairs apart (docs/model.md)")
    fl.add_argument("--duration", type=_num(float, 0.1, 1e6),
                    help="flock-phase length, s (default: the scenario's t_max)")
    fl.add_argument("--speedup", type=_num(float, 0.01, 1000), default=1.0,
                    help="simulated s per wall s (--sitl; the bridge's clock follows)")
    fl.add_argument("--airborne", action="store_true",
                    help="vehicles start flying (--sitl: at the scenario's initial state, "
                    "mission t = 0 at the simulator's boot); no arming or takeoff")
    fl.add_argument("--alt", type=_num(float, 1, 1000), default=20.0,
                    help="takeoff altitude above home, m (default 20)")
    fl.add_argument("--alt-step", type=_num(float, 0, 100), default=0.0,
                    help="vehicle i flies at ALT + i * STEP, m (default 0)")
    fl.add_argument("--arm-timeout", type=_num(float, 0, 3600), default=60.0,
                    help="keep retrying to arm for this long, s (default 60)")
    fl.add_argument("--takeoff-timeout", type=_num(float, 1, 3600), default=60.0)
    fl.add_argument("--land-timeout", type=_num(float, 1, 3600), default=120.0)
    fl.add_argument("--on-exit", choices=("land", "rtl", "hold"), default="land",
                    help="after the flock phase and on Ctrl-C (default land)")
    fl.add_argument("--setpoint-rate", type=_num(float, 1, 100), default=10.0,
                    help="setpoints per s to each vehicle (default 10)")
    fl.add_argument("--setpoint-burst", type=_num(int, 1, 10), default=3, metavar="N",
                    help="copies of each tick's new setpoint, 0.02 s apart, before the "
                    "resends (default 3; 1: one)")
    fl.add_argument("--position-rate", type=_num(float, 1, 100), default=10.0,
                    help="GLOBAL_POSITION_INT rate requested, Hz (default 10)")
    fl.add_argument("--stale-after", type=_num(float, 0.05, 60), default=1.0,
                    help="a position older than this (s) leaves its vehicle out (default 1)")
    fl.add_argument("--no-extrapolate", action="store_true",
                    help="do not carry positions to the tick's instant")
    fl.add_argument("--shaped-lead", type=_num(float, 0, 2), default=0.6, metavar="S",
                    help="plan a vehicle with an autopilot's (shaped) response from its "
                         "position S s further along its velocity (default 0.6; 0 = off)")
    fl.add_argument("--no-predict", action="store_true",
                    help="plan from the snapshot, not from each vehicle's state predicted "
                    "to when the setpoint acts (TIMESYNC-measured delay, docs/reliability.md)")
    fl.add_argument("--no-overrun", action="store_true",
                    help="fly every plan however late the bridge is (no caution or hold "
                    "levels, docs/reliability.md)")
    fl.add_argument("--seed", type=int, default=0,
                    help="seed of the planner's generator (and, with --sitl, of a random "
                    "start such as --scenario train's)")
    fl.add_argument("--wall-clock", action="store_true",
                    help="--sitl --no-lockstep: do not follow the simulator's clock when it "
                    "slips")
    fl.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=None,
                    help="the simulator steps only as far as the bridge has caught up, so a "
                    "busy machine slows the flight and never changes it (default: on with "
                    "--sitl; with --connect the simulator needs --lockstep too; docs/sim.md)")
    fl.add_argument("--lockstep-timeout", type=_num(float, 0.1, 3600), default=10.0,
                    metavar="S", help="wall s without a report from the simulator before "
                    "the bridge leaves lockstep (default 10; 6x that for the first)")
    out = p.add_argument_group("output")
    out.add_argument("--record", metavar="PATH", help="recording file (default "
                     "flights/<date-time>.rrd)")
    out.add_argument("--no-record", action="store_true", help="no recording")
    out.add_argument("--view", action="store_true", help="stream live to a rerun viewer")
    out.add_argument("--save-run", metavar="PATH.npz",
                     help="write the flock phase as a flock-planner run file")
    out.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    out.add_argument("--quiet", action="store_true", help="no live table")
    out.add_argument("--log-level", default="warning",
                     choices=("debug", "info", "warning", "error"))
    from .bus import add_bus_arguments

    bus = p.add_argument_group("bus (Eclipse Zenoh, docs/bus.md)")
    bus.add_argument("--zenoh", action="store_true", help="publish state, setpoints and "
                     "events on the bus and accept operator commands (implied by "
                     "--planner remote)")
    bus.add_argument("--remote-age", type=_num(float, 0.05, 60), default=1.0,
                     help="--planner remote: a node's plan older than this (vehicle s) "
                     "falls back (default 1)")
    bus.add_argument("--remote-wait", type=_num(float, 0.0, 1.0), default=0.02,
                     help="--planner remote: wall s a tick waits for the nodes' plans before "
                     "using the freshest ones it has (default 0.02; raise it over a slow "
                     "network)")
    bus.add_argument("--fallback-planner", choices=("nn", "mopso", "fixed"), default="nn",
                     help="--planner remote: the local planner for UAVs without a fresh plan")
    add_bus_arguments(bus)
    return p


# ---------------------------------------------------------------------- set-up
def _load(args: argparse.Namespace, n: int | None) -> tuple[Any, Any]:
    from planner.errors import PlannerError
    from planner.planners import make_planner
    from planner.scenario import load_scenario
    name = args.scenario or _default_scenario(n)
    try:
        scenario = load_scenario(name)
    except PlannerError as exc:
        raise PlannerLoadError("scenario", str(exc)) from None
    local = args.fallback_planner if args.planner == "remote" else args.planner
    try:
        planner = make_planner(local, model=args.model)
    except PlannerError as exc:
        raise PlannerLoadError(f"planner {args.planner}", str(exc)) from None
    except Exception as exc:  # a model file torch cannot read, etc.
        raise PlannerLoadError(f"planner {args.planner}",
                               f"{type(exc).__name__}: {exc}".splitlines()[0]) from None
    _quiet_runtime(local)
    _warm_up(scenario, planner, n or scenario.n)
    return scenario, planner


def _default_scenario(n: int | None) -> str:
    """paper-5 for 5 vehicles or fewer, paper-49 for 49, else paper-N (the paper-49
    mission generated for N, planner.scenario.paper_scenario; issue 17)."""
    if (n or 1) <= 5:
        return "paper-5"
    from planner.scenario import PAPER_N_MAX
    return f"paper-{n}" if n != 49 and n <= PAPER_N_MAX else "paper-49"


def _quiet_runtime(planner_name: str) -> None:
    """One torch thread (a busy second core turns multi-threaded calls into 2-20 ms
    spikes) and a frozen GC heap (fewer long collections inside a tick)."""
    import gc
    if planner_name == "nn":
        with contextlib.suppress(Exception):
            import torch
            torch.set_num_threads(1)
    gc.collect()
    gc.freeze()


def _warm_up(scenario: Any, planner: Any, n: int) -> None:
    """One plan on a made-up state (compiles the kernels, loads the model) so the first
    tick of the flight does not stall the loop; a planner that fails here is bad input."""
    from planner.config import FlockConfig
    from planner.runner import plan_tick
    rng = np.random.default_rng(0)
    cols = max(1, math.ceil(math.sqrt(n)))
    k = np.arange(n)
    pos = np.stack([(k // cols) * 10.0, (k % cols) * 10.0], axis=1)
    vel = np.tile([10.0, 0.0], (n, 1))
    cfg = FlockConfig(ts=scenario.ts)
    try:
        for t in (0.0, scenario.ts):
            plan_tick(scenario, t, pos, vel, -1, planner, cfg, rng)
    except Exception as exc:
        raise PlannerLoadError(f"planner {getattr(planner, 'name', '?')}",
                               f"fails on a test state: {type(exc).__name__}: {exc}") from None


def _flock_config(args: argparse.Namespace) -> Any:
    """The model's constants: the defaults, or MODEL.md's literal law (--no-separation)."""
    from planner.config import FlockConfig

    return FlockConfig(c_s=0.0) if args.no_separation else FlockConfig()


def _lockstep(args: argparse.Namespace) -> bool:
    """--lockstep as given, else on with --sitl (and its simulator told so)."""
    on = args.lockstep if args.lockstep is not None else args.sitl is not None
    if on and args.sitl is not None and "--lockstep" not in args.sim_arg:
        args.sim_arg = [*args.sim_arg, "--lockstep",
                        f"--lockstep-timeout={args.lockstep_timeout!r}"]
    return on


def _origin(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        lat, lon = (float(x) for x in text.split(","))
    except ValueError:
        raise GcsConfigError("--origin", text, "LAT,LON in degrees") from None
    if not (abs(lat) < 85 and abs(lon) <= 180):
        raise GcsConfigError("--origin", text, "LAT,LON with |lat| < 85")
    return lat, lon


SIM_PRIORITY = 10
"""Nice levels the built-in simulator runs above the bridge, where the system allows
(root, CAP_SYS_NICE): it stands in for vehicles with CPUs of their own, which a busy
ground station never starves; only the bridge should feel a busy machine."""


def _above_us() -> None:  # in the child, before exec
    with contextlib.suppress(OSError):
        os.nice(-SIM_PRIORITY)


class Sitl:
    """The built-in simulator as a subprocess (``python -m sim``)."""

    def __init__(self, n: int, gcs_port: int, scenario: Any, args: argparse.Namespace) -> None:
        cmd = [sys.executable, "-m", "sim", "--gcs", f"udp:127.0.0.1:{gcs_port}",
               "--speedup", repr(args.speedup), "--autopilot", args.autopilot,
               "--home=" + ",".join(map(repr, DEFAULT_HOME))]
        if scenario.initial_positions is not None and scenario.n == n:
            cmd += ["--scenario", scenario.source]
        elif scenario.random_start is not None and scenario.n == n:
            # a random start (the train scenario's eq 16) drawn from --seed, as
            # flock-planner run --seed draws it: the same start offline and live
            cmd += ["--scenario", scenario.source, "--seed", str(args.seed)]
        else:
            cmd += ["--count", str(n)]
        if args.airborne:
            cmd += ["--airborne", "--airborne-alt", repr(args.alt)]
        cmd += ["--stats"] + list(args.sim_arg)
        self.cmd = cmd
        self.stats: dict | None = None
        self.log = tempfile.TemporaryFile()
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self.log,
                                         stderr=subprocess.STDOUT, preexec_fn=_above_us)
        except OSError as exc:
            raise SitlError(f"cannot start: {exc}") from None

    def check(self) -> None:
        """Raise SitlError if the simulator has exited."""
        code = self.proc.poll()
        if code is not None:
            raise SitlError(f"exited with status {code}: {self.last_line()}")

    def last_line(self) -> str:
        self.log.seek(0)
        lines = [ln for ln in self.log.read().decode(errors="replace").splitlines() if ln]
        return lines[-1] if lines else "(no output)"

    def stop(self) -> dict | None:
        """Stop the simulator (SIGINT, then SIGKILL after 5 s); returns its --stats."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self.log.seek(0)
        for line in reversed(self.log.read().decode(errors="replace").splitlines()):
            if line.startswith("{"):
                with contextlib.suppress(ValueError):
                    self.stats = json.loads(line)
                break
        self.log.close()
        return self.stats


# ---------------------------------------------------------------------- the flight
def _residual_figures(residuals: list[float]) -> dict:
    """Median, 99th percentile and largest prediction residual, m (None without any)."""
    r = np.asarray(residuals, dtype=float)
    r = r[np.isfinite(r)]
    if not r.size:
        return dict.fromkeys(("prediction_residual_m_median", "prediction_residual_m_p99",
                              "prediction_residual_m_max"))
    return {"prediction_residual_m_median": float(np.median(r)),
            "prediction_residual_m_p99": float(np.percentile(r, 99)),
            "prediction_residual_m_max": float(r.max())}


def _stream_figures(vehicles: list) -> dict:
    """Median messages/s per vehicle once unused streams were off, and the ids turned off
    (gcs/streams.py)."""
    rates = [v.quiet_rate for v in vehicles if math.isfinite(v.quiet_rate)]
    return {"telemetry_msgs_per_s_median": float(np.median(rates)) if rates else None,
            "streams_turned_off": sorted({m for v in vehicles for m in v.silenced})}


def summary(result: FlightResult, bridge: Bridge) -> dict:
    """The figures printed after a flight."""
    from .predict import median_rtt
    reports = result.reports
    rtt = median_rtt(bridge.fleet.by_slot)
    out: dict[str, Any] = {
        "scenario": bridge.scenario.name, "vehicles": len(reports),
        "flew": sorted(s for s, r in reports.items() if r.flew),
        "refused": {str(s): r.failure for s, r in sorted(reports.items()) if r.failure},
        "link_losses": sum(r.lost for r in reports.values()),
        "lost_sysids": sorted(s for s, r in reports.items() if r.lost),
        "landed": sorted(s for s, r in reports.items() if r.landed),
        "arm_attempts": {str(s): r.arm_attempts for s, r in sorted(reports.items())},
        "collision_reports": sum(1 for e in result.events if e.kind == "statustext"
                                 and "Collision" in e.text),
        "interrupted": result.interrupted, "speedup": bridge.clock.speedup,
        "link_quality_min": min((v.link_quality for v in bridge.fleet.by_slot), default=None),
        **bridge.fleet.order_stats(),  # samples_out_of_order, _duplicate (issue 15)
        "timesync_rtt_ms_median": None if rtt is None else rtt * 1e3,
        "links": result.link_stats,
        **_stream_figures(bridge.fleet.by_slot),
        "speed_limits_ms": {str(s): v for s, v in bridge.limits.speed_limits().items()},
        "speed_limits_restored": all(c.settled for c in bridge.limits.changes.values()),
    }
    fl = result.log
    if fl is not None and len(fl.t) > 1:
        lat = fl.latency[np.isfinite(fl.latency)]
        out.update({
            "ticks": int(len(fl.t) - 1), "mission_s": float(fl.t[-1]),
            "first_tick_s": float(fl.t[fl.executed()][0]) if fl.executed().any() else None,
            "setpoints_sent": int(fl.setpoints_sent), "setpoints_guarded": int(fl.guarded),
            "planner_guard": {"fixed": bridge.controller.guard_stats.fixed,
                              "hold": bridge.controller.guard_stats.hold,
                              "raised": bridge.controller.guard_stats.raised,
                              "cleared": bridge.controller.guard_stats.cleared},
            "missed_ticks": int(fl.missed_ticks), "overrun": fl.overrun,  # issue 15
            "prediction_ms_median": float(np.median(bridge.controller.prediction_s) * 1e3)
            if bridge.controller.prediction_s else None,
            **_residual_figures(bridge.controller.residuals),
            "stale_reports": len(fl.stale_reports),
            "stale_sysids": sorted({s for _, s, _ in fl.stale_reports}),
            "latency_ms_median": float(np.median(lat) * 1e3) if lat.size else None,
            "latency_ms_p99": float(np.percentile(lat, 99) * 1e3) if lat.size else None,
            "wall_s": float(fl.wall_time),
            "bridge_cpu_percent": 100.0 * fl.cpu_time / fl.wall_time if fl.wall_time else None,
            "survivors": [fl.sysids[j] for j in fl.survivors()],
            "ctoha_s": None, "ctoya_s": None, "min_distance_m": None, "min_clearance_m": None,
            "collisions": None,
        })
        if len(fl.survivors()):
            from planner.metrics import pair_distance_series, phase_settling, summarise
            run = fl.as_run()
            m = summarise(run, bridge.flock)
            pd = pair_distance_series(run["positions"])
            phases = phase_settling(run["t"], run["speed"], run["yaw"], run["delta"],
                                    bridge.scenario.segments(), bridge.flock)
            out.update({
                "ctoha_s": m.ctoha, "ctoya_s": m.ctoya, "min_distance_m": m.min_distance,
                "min_clearance_m": m.min_clearance,
                "collisions": int(np.triu(pd < bridge.flock.d_ii, 1).any(axis=0).sum()),
                "phases": [p.as_dict() for p in phases],
            })
    clips = _network_clips(bridge.controller.planner)
    if clips is not None:
        out["network_clips"] = clips
    return out


def _network_clips(planner: Any) -> dict | None:
    """The network's clip counts (outputs clipped to the weight bounds), None for another
    planner."""
    from planner.nn import NNWeights

    return planner.clips.as_dict() if isinstance(planner, NNWeights) else None


def _print_summary(s: dict) -> None:
    from planner.metrics import PART_NAMES, settling_text

    def f(x: Any, unit: str = "") -> str:
        if x is None:
            return "-"
        if isinstance(x, float):
            return "inf" if math.isinf(x) else f"{x:.2f}{unit}"
        return str(x)
    lines = [f"flight: {s['scenario']}, {len(s['flew'])} of {s['vehicles']} vehicles flew"
             + (" (interrupted)" if s["interrupted"] else "")]
    if "ticks" in s:
        lines += [
            f"  CTOHA                {f(s['ctoha_s'], ' s')}",
            f"  CTOYA                {f(s['ctoya_s'], ' s')}",
            *(f"  {PART_NAMES.get(p['mode'], p['mode']):<21}{p['start']:.0f}-{p['end']:.0f} s:"
              f" speed settles {settling_text(p['speed_s'], p['start'])}, yaw "
              f"{settling_text(p['yaw_s'], p['start'])}" for p in s.get("phases", [])),
            f"  min inter-UAV dist   {f(s['min_distance_m'], ' m')}",
            f"  min obstacle clear.  {f(s['min_clearance_m'], ' m')}",
            f"  collisions           {f(s['collisions'])} pairs below D_II "
            f"({s['collision_reports']} reported by vehicles)",
            f"  metrics over         {len(s['survivors'])} vehicles present at every tick"
            + (f"; left out at times: {', '.join(map(str, s['stale_sysids']))}"
               if s['stale_sysids'] else ""),
            f"  setpoints sent       {s['setpoints_sent']} ({s['setpoints_guarded']} guarded)",
            f"  ticks                {s['ticks']} ({s['missed_ticks']} missed), tick latency "
            f"median {f(s['latency_ms_median'], ' ms')}, p99 {f(s['latency_ms_p99'], ' ms')}",
            f"  bridge CPU           {f(s['bridge_cpu_percent'], ' %')} of one core "
            f"over {f(s['wall_s'], ' s')} wall",
        ]
    lines.append(f"  link losses          {s['link_losses']}"
                 + (f" (sysids {', '.join(map(str, s['lost_sysids']))})" if s['lost_sysids']
                    else ""))
    for sysid, why in s["refused"].items():
        lines.append(f"  vehicle {sysid} did not fly: {why}")
    lines.append(f"  landed               {len(s['landed'])} of {len(s['flew'])}")
    if s.get("sim"):
        lines.append(f"  simulator            achieved speedup {s['sim']['achieved_speedup']}, "
                     f"{s['sim']['collisions']} collisions, "
                     f"{s['sim']['setpoints_nonfinite']} non-finite setpoints")
    if s.get("capacity"):
        from .capacity import verdict_line
        lines.append(verdict_line(s["capacity"], len(s["flew"])))
    if s.get("recording"):
        lines.append(f"  recording            {s['recording']}")
    print("\n".join(lines), flush=True)


async def _fly(args: argparse.Namespace) -> tuple[FlightResult, Bridge, dict]:
    n = args.sitl
    from .paths import check_output_path
    if args.record and not args.no_record:
        check_output_path("--record", args.record)
    if args.save_run:
        check_output_path("--save-run", args.save_run, ".npz")
    scenario, planner = _load(args, n or args.expect)
    if n is not None and args.scenario and scenario.initial_positions is not None \
            and scenario.n != n:
        raise GcsConfigError("--scenario", args.scenario,
                             f"a scenario of {n} vehicles for --sitl {n} ({scenario.n} given)")
    urls = list(args.connect)
    if n is not None:
        urls = ["udpin:127.0.0.1:0"] + urls
    if not urls:
        raise GcsConfigError("--connect", None, "at least one link URL, or --sitl N")
    expect = args.expect or n or 1
    origin = _origin(args.origin) or (DEFAULT_HOME[:2] if n is not None else None)
    mission = MissionConfig(
        expect=expect, expect_timeout=args.expect_timeout, altitude=args.alt,
        altitude_step=args.alt_step, arm_timeout=args.arm_timeout,
        takeoff_timeout=args.takeoff_timeout, land_timeout=args.land_timeout,
        on_exit=args.on_exit, airborne=args.airborne, position_rate=args.position_rate,
        duration=args.duration,
        expect_sysids=tuple(range(1, expect + 1)))
    control = ControlConfig(setpoint_rate=args.setpoint_rate, stale_after=args.stale_after,
                            extrapolate=not args.no_extrapolate, predict=not args.no_predict,
                            burst=args.setpoint_burst, shaped_lead=args.shaped_lead,
                            overrun=not args.no_overrun)
    signing = None
    if args.allow_unsigned and not args.signing_key:
        raise GcsConfigError("--allow-unsigned", True, "only with --signing-key")
    if args.signing_key:
        from .signing import load_key
        signing = load_key(args.signing_key)
        if n is not None:
            args.sim_arg = list(args.sim_arg) + [f"--signing-key={args.signing_key}"]
    recorder = None
    rec_path = None
    if not args.no_record:
        from .recording import Recorder, default_path
        rec_path = Path(args.record) if args.record else default_path()
        recorder = Recorder(rec_path, view=args.view)
    elif args.view:
        from .recording import Recorder
        recorder = Recorder(None, view=True)
    table = None
    if not args.quiet and sys.stderr.isatty():
        from .table import FleetTable
        table = FleetTable()
    from .progress import enable
    enable(table is None and args.log_level != "error")  # phases and progress to the log
    bridge = Bridge(urls, scenario, planner, mission, control, sysid=args.sysid,
                    speedup=args.speedup, origin=origin, seed=args.seed, recorder=recorder,
                    table=table, follow_clock=n is not None and not args.wall_clock,
                    flock=_flock_config(args), lockstep=_lockstep(args),
                    lockstep_timeout=args.lockstep_timeout)
    if signing is not None:
        from .signing import enable_signing
        enable_signing(bridge.links, signing, allow_unsigned=args.allow_unsigned)
    bus = bus_task = None
    if args.zenoh or args.planner == "remote":
        from .bus import DEFAULT_ENDPOINT, FleetBus, bus_config_from_args

        bus = FleetBus(bus_config_from_args(args, default_listen=(DEFAULT_ENDPOINT,)),
                       clock=bridge.clock.now)
    sitl = None
    await bridge.open()
    if bus is not None:
        from .bus import attach_bus

        bus_task = attach_bus(bridge, bus, remote=args.planner == "remote",
                              max_age=args.remote_age, wait=args.remote_wait)
    loop = asyncio.get_running_loop()
    try:
        if n is not None:
            sitl = Sitl(n, bridge.links.links[0].local_port, scenario, args)
        task = asyncio.ensure_future(_guarded(bridge, sitl))
        presses = []

        def on_signal() -> None:
            presses.append(time.monotonic())
            if len(presses) == 1:
                log.warning("interrupt: %s every vehicle (Ctrl-C again to quit now)",
                            args.on_exit)
                if bridge.controller.log is not None and not bridge.controller.stop:
                    bridge.controller.stop = True
                    bridge.interrupted = True
                else:
                    task.cancel()
            else:
                raise KeyboardInterrupt
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, on_signal)
        if table is not None:
            table.start()
        try:
            result = await task
        finally:
            if table is not None:
                table.stop()
        extra: dict[str, Any] = {}
        if recorder is not None:
            recorder.close(result.log)
            extra["recording"] = str(rec_path) if rec_path else "viewer"
        if args.save_run and result.log is not None:
            from planner.metrics import save_run
            save_run(args.save_run, result.log)
            extra["run_file"] = args.save_run
        return result, bridge, extra
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(sig)
        if bus_task is not None:
            bus_task.cancel()
        if bus is not None:
            bus.close()
        bridge.close()
        if sitl is not None:
            stats = sitl.stop()
            if stats:
                bridge.sim_stats = stats


async def _guarded(bridge: Bridge, sitl: Sitl | None) -> FlightResult:
    """Fly, failing fast if the simulator dies during discovery."""
    fly = asyncio.ensure_future(bridge.fly())
    try:
        while not fly.done():
            if sitl is not None and len(bridge.fleet) < bridge.mission.expect:
                sitl.check()
            await asyncio.wait([fly], timeout=0.1)
        return fly.result()
    except asyncio.CancelledError:
        fly.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            return await fly
        raise
    finally:
        if not fly.done():
            fly.cancel()


def _plain(x: Any) -> Any:
    """JSON-safe copy: non-finite floats become None."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (np.floating, np.integer)):
        return _plain(x.item())
    return x


def _review(argv: list[str]) -> int:
    from .review import main as review_main
    try:
        return review_main(argv)
    except ValueError as exc:  # its arguments
        raise _UsageError(f"gcs review: {exc}") from None


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv[:1] == ["review"]:
            sys.exit(_review(argv[1:]))
        if argv[:1] == ["monitor"]:
            from .monitor import main as monitor_main
            monitor_main(argv[1:])
            sys.exit(0)
        if argv[:1] == ["bench"]:
            from .bench import main as bench_main
            sys.exit(bench_main(argv[1:]))
        args = build_parser().parse_args(argv)
        logging.basicConfig(level=getattr(logging, args.log_level.upper()),
                            format="gcs: %(levelname)s: %(message)s", stream=sys.stderr)
        if args.sitl is None and not args.connect:
            raise _UsageError("give --sitl N or --connect URL")
        os.environ.setdefault("MAVLINK20", "1")
        result, bridge, extra = asyncio.run(_fly(args))
    except _UsageError as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except GcsError as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("gcs: interrupted", file=sys.stderr)
        sys.exit(130)
    s = summary(result, bridge)
    s.update(extra)
    remote = getattr(bridge.controller, "planner", None)
    if getattr(remote, "name", None) == "remote":  # --planner remote: how the plans came
        s["remote_ticks_exact"] = len(remote.exact_ticks)
    s["clock_slip_s"] = bridge.clock.slip
    if bridge.lockstep is not None:
        s["lockstep"] = bridge.lockstep.stats()
    gate = getattr(bridge.links, "signature_check", None)
    if gate is not None:
        s["signing"] = dict(gate.counters)
    sim = getattr(bridge, "sim_stats", None)
    if sim:
        s["sim"] = {k: sim.get(k) for k in ("achieved_speedup", "cpu_percent", "sim_time_s",
                                            "collisions", "setpoints", "setpoints_ignored",
                                            "setpoints_nonfinite", "lag_events",
                                            "min_distance_m", "min_distance_at_s")}
        s["sim"].update({k: v for k, v in sim.items() if k.startswith(("signing_",
                                                                         "lockstep_"))})
    from .capacity import verdict  # issue 17: did this machine hold the flight
    s["capacity"] = verdict(s)
    if args.json:
        print(json.dumps(_plain(s)))
    else:
        _print_summary(s)
    flew = bool(s["flew"])
    sys.exit(0 if flew and not result.interrupted else 1)
