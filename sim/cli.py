"""``flock-sim``: the command line of the simulator (and ``flock-sim bench``).

Only this module calls ``sys.exit``: a bad flag, a bad scenario or a port in use print
one line on stderr and exit with status 2.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import ipaddress
import signal
import sys
from collections.abc import Sequence

from planner import jsonline

from .config import SimConfig, parse_udp_address
from .errors import LinkError, SimError
from .faults import FaultConfig, parse_kill_revive
from .physics import AirframeConfig
from .signing import load_key
from .simulator import Simulator

__all__ = ["main", "build_parser", "config_from_args"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2, no usage dump
        raise _UsageError(message)


class _UsageError(Exception):
    pass


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="flock-sim", description="MAVLink-speaking kinematic simulator of N "
                "vehicles in one process (ArduPilot or PX4 conventions).")
    g = p.add_argument_group("fleet")
    g.add_argument("--count", type=int, default=None, help="number of vehicles (default 1)")
    g.add_argument("--scenario", help="planner scenario (paper-5, paper-49, paper-N for "
                   "N = 2..1000, train, or a TOML path): homes at its initial "
                   "positions, its obstacles")
    g.add_argument("--slice", metavar="START:STOP", default=None,
                   help="with --scenario: only its vehicles START..STOP-1 (sysids from 1; "
                        "one simulator per link when a fleet needs more than 250 sysids)")
    g.add_argument("--sysid-offset", type=int, default=0,
                   help="vehicle i has sysid OFFSET + i + 1 (default 0)")
    g.add_argument("--home", default="-35.363261,149.165230,584",
                   help="fleet origin LAT,LON,ALT (deg, deg, m AMSL)")
    g.add_argument("--spacing", type=float, default=10.0,
                   help="grid spacing of the homes without a scenario, m")
    g.add_argument("--airborne", action="store_true",
                   help="start armed, in GUIDED/OFFBOARD, flying the initial velocity")
    g.add_argument("--airborne-alt", type=float, default=20.0, help="m above home")
    g.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot")
    g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="parameter override for every vehicle (repeatable)")
    g.add_argument("--seed", type=int, default=0, help="seed of random starts and faults")
    lk = p.add_argument_group("links")
    lk.add_argument("--gcs", action="append", default=None,
                    help="shared link: every vehicle sends to udp:HOST:PORT (default "
                    "udp:127.0.0.1:14550; 'none': off; repeat for more ground stations, each "
                    "its own link)")
    lk.add_argument("--gcs-bind", type=int, default=0,
                    help="local UDP port of the shared link (default: any)")
    lk.add_argument("--tcp-base", type=int, help="vehicle i listens on TCP BASE + 10 i")
    lk.add_argument("--udp-base", type=int, help="vehicle i listens on UDP BASE + i")
    lk.add_argument("--udp-out-base", type=int,
                    help="vehicle i sends to UDP BASE + i (PX4 SITL style)")
    lk.add_argument("--bind", default="127.0.0.1", help="address of the per-vehicle ports")
    t = p.add_argument_group("time and physics")
    t.add_argument("--speedup", type=float, default=1.0, help="simulated s per wall s")
    t.add_argument("--rate", type=float, default=50.0, help="physics rate, Hz (sim time)")
    t.add_argument("--ekf-delay", type=float, default=3.0,
                   help="s before the position estimate is ready (arming refused before)")
    t.add_argument("--duration", type=float, help="stop after this many simulated s")
    t.add_argument("--lockstep", action="store_true",
                   help="advance simulated time only as far as the ground station on the "
                        "first --gcs link grants (gcs --lockstep; sim/lockstep.py)")
    t.add_argument("--lockstep-timeout", type=float, default=10.0, metavar="S",
                   help="wall s without a grant before running free (default 10; 6x that "
                        "for the first grant)")
    t.add_argument("--body-radius", type=float, default=1.0, help="collision radius, m")
    t.add_argument("--airframe", default=None, metavar="NAME",
                   help="response to velocity setpoints: ideal (the paper's eqs 1-3), "
                   "arducopter or px4 (jerk- and acceleration-limited, sim/airframe.py); "
                   "default: the --autopilot's own (arducopter / px4)")
    t.add_argument("--tau", type=float, default=1.0,
                   help="velocity-loop time constant of the ideal airframe, s (1 = eq 3)")
    f = p.add_argument_group("faults")
    f.add_argument("--loss", type=float, default=0.0, help="packet loss probability")
    f.add_argument("--loss-burst", type=float, default=1.0, metavar="B",
                   help="mean burst of lost datagrams (Gilbert-Elliott channel each way, "
                   "mean loss --loss); 1 = independent loss")
    f.add_argument("--latency", type=float, default=0.0, help="one-way latency, sim ms")
    f.add_argument("--reorder", type=float, default=0.0, metavar="P",
                   help="probability that a sent datagram is held back behind its channel's "
                   "next one (a swap; seeded by --seed)")
    f.add_argument("--gps-noise", type=float, default=0.0, help="position noise std, m")
    f.add_argument("--kill", action="append", default=[], metavar="SYSID@T[:T_BACK]",
                   help="vehicle falls silent at simulated time T (and its link returns at "
                   "T_BACK; repeatable)")
    sg = p.add_argument_group("security")
    sg.add_argument("--signing-key", metavar="FILE",
                    help="MAVLink 2 signing key (32 raw bytes or 64 hex characters, mode "
                    "600): only correctly signed, fresh frames are obeyed; telemetry is signed")
    p.add_argument("--stats", action="store_true", help="print a JSON summary on exit")
    return p


def _floats(text: str, n: int, flag: str) -> tuple[float, ...]:
    from .errors import SimConfigError
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise SimConfigError(flag, text, f"{n} comma-separated numbers") from None
    if len(values) != n:
        raise SimConfigError(flag, text, f"{n} comma-separated numbers")
    return values


def _parse_slice(text: str, n: int) -> tuple[int, int]:
    """``START:STOP`` of ``n`` vehicles: 0 <= START < STOP <= n, at most 250 (sysids)."""
    from .errors import SimConfigError
    lo_s, sep, hi_s = text.partition(":")
    try:
        lo, hi = int(lo_s), int(hi_s)
    except ValueError:
        lo, hi = -1, -1
    if not sep or not 0 <= lo < hi <= n or hi - lo > 250:
        raise SimConfigError("--slice", text,
                             f"START:STOP with 0 <= START < STOP <= {n}, at most 250 vehicles")
    return lo, hi


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """A validated :class:`SimConfig` from parsed flags (raises SimError or ScenarioError)."""
    from .errors import SimConfigError
    home = _floats(args.home, 3, "--home")
    params = []
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params.append((name.strip(), float(value)))
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise SimConfigError("--param", item, "NAME=VALUE")
    positions = velocities = None
    obstacles: tuple = ()
    count = args.count if args.count is not None else 1
    if args.scenario:
        import numpy as np

        from planner.scenario import load_scenario
        sc = load_scenario(args.scenario)
        pos, vel = sc.initial_state(np.random.default_rng(args.seed))
        if args.count is not None and args.count != len(pos):
            raise SimConfigError("--count", args.count,
                                 f"{len(pos)} (scenario {sc.name}) or no --count")
        if args.slice is not None:
            lo, hi = _parse_slice(args.slice, len(pos))
            pos, vel = pos[lo:hi], vel[lo:hi]
        positions = tuple(map(tuple, pos.tolist()))
        velocities = tuple(map(tuple, vel.tolist()))
        obstacles = tuple(map(tuple, np.asarray(sc.obstacles).tolist()))
        count = len(pos)
    elif args.slice is not None:
        raise SimConfigError("--slice", args.slice, "a --scenario to take the slice of")
    if not (args.body_radius > 0):
        raise SimConfigError("--body-radius", args.body_radius, "a number > 0 m")
    try:
        airframe = AirframeConfig(rate=args.rate, body_radius=args.body_radius,
                                  velocity_tau=args.tau)
    except SimConfigError as exc:
        flag = {"rate": "--rate", "body_radius": "--body-radius", "velocity_tau": "--tau"}
        raise SimConfigError(flag.get(exc.field, exc.field), exc.value, exc.expected) from None
    kills = [parse_kill_revive(k) for k in args.kill]
    faults = FaultConfig(loss=args.loss, loss_burst=args.loss_burst, latency_ms=args.latency,
                         gps_noise=args.gps_noise, reorder=args.reorder,
                         kills=tuple(k for k, _ in kills),
                         revives=tuple(r for _, r in kills if r is not None), seed=args.seed)
    try:
        gcs = [a for a in (parse_udp_address(g) for g in (args.gcs or ["udp:127.0.0.1:14550"]))
               if a is not None]
    except LinkError as exc:
        raise SimConfigError("--gcs", exc.spec, exc.expected) from None
    try:
        ipaddress.ip_address(args.bind)
    except ValueError:
        raise SimConfigError("--bind", args.bind, "an IP address, e.g. 127.0.0.1") from None
    if not 0 <= args.gcs_bind <= 65535:
        raise SimConfigError("--gcs-bind", args.gcs_bind, "a port 0..65535")
    return SimConfig(
        count=count, sysid_offset=args.sysid_offset, autopilot=args.autopilot,
        home=home, spacing=args.spacing, positions=positions, velocities=velocities,
        obstacles=obstacles, airborne=args.airborne, airborne_alt=args.airborne_alt,
        gcs=gcs[0] if gcs else None, extra_gcs=tuple(gcs[1:]),
        shared_bind=(args.bind, args.gcs_bind),
        tcp_base=args.tcp_base, udp_base=args.udp_base, udp_out_base=args.udp_out_base,
        bind_host=args.bind, speedup=args.speedup, airframe=airframe,
        airframe_name=args.airframe,
        ekf_delay=args.ekf_delay, duration=args.duration, faults=faults,
        lockstep=args.lockstep, lockstep_timeout=args.lockstep_timeout,
        params=tuple(params),
        signing_key=load_key(args.signing_key) if args.signing_key else None)


async def _serve(sim: Simulator) -> None:
    await sim.open()
    print(_describe(sim), file=sys.stderr, flush=True)
    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(sim.run())
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, task.cancel)
    try:
        await task
    except asyncio.CancelledError:
        pass
    finally:
        sim.close()


def _describe(sim: Simulator) -> str:
    cfg = sim.cfg
    first, last = sim.vehicles[0].sysid, sim.vehicles[-1].sysid
    parts = [f"flock-sim: {cfg.n} {cfg.autopilot} vehicles ({sim.airframe.name} airframe), "
             f"sysids {first}..{last}"]
    for host, port in ([cfg.gcs] if cfg.gcs else []) + list(cfg.extra_gcs):
        parts.append(f"shared udp -> {host}:{port}")
    if cfg.tcp_base is not None:
        parts.append(f"tcp {cfg.bind_host}:{cfg.tcp_base}+10i")
    if cfg.udp_base is not None:
        parts.append(f"udp {cfg.bind_host}:{cfg.udp_base}+i")
    if cfg.udp_out_base is not None:
        parts.append(f"udp out -> {cfg.bind_host}:{cfg.udp_out_base}+i")
    parts.append(f"speedup {cfg.speedup:g}" + (", lockstep" if cfg.lockstep else ""))
    return ", ".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["bench"]:
        from .bench import main as bench_main
        return bench_main(argv[1:])
    try:
        args = build_parser().parse_args(argv)
        sim = Simulator(config_from_args(args))
        # what the start built lives for the whole flight: out of the cyclic GC's full
        # collections (a long one stalls the physics clock), as the bridge does
        gc.collect()
        gc.freeze()
        asyncio.run(_serve(sim))
    except _UsageError as exc:
        print(f"flock-sim: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except (SimError, ValueError) as exc:  # ScenarioError and ConfigError are ValueErrors
        print(f"flock-sim: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        pass
    else:
        if args.stats:
            print(jsonline.dumps(sim.summary()), flush=True)  # strict: NaN -> null
    return 0
