"""``gcs``'s arguments: the parser (one declarative table; each numeric option's range
and default are :class:`gcs.flight.assemble.FlightOptions`' own,
:data:`gcs.flight.assemble.LIMITS`) and
:func:`options_from_args`, which turns what it parsed into the options of a flight."""

from __future__ import annotations

import argparse
import math
from dataclasses import fields

from ..errors import GcsConfigError
from .assemble import LIMITS, FlightOptions

__all__ = ["build_parser", "options_from_args", "UsageError"]


class UsageError(Exception):
    """A command line ``gcs`` cannot parse (printed as one line, status 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2
        raise UsageError(message)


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


_DEFAULTS = {f.name: f.default for f in fields(FlightOptions)}


def _opt(name: str, kind: type) -> dict:
    """A numeric option's type (its range: :data:`gcs.flight.assemble.LIMITS`) and default (the
    :class:`gcs.flight.assemble.FlightOptions` field's), so each is written once."""
    return {"type": _num(kind, *LIMITS[name]), "default": _DEFAULTS[name]}


def build_parser() -> argparse.ArgumentParser:
    """``gcs``'s parser: one declarative table of options (longer than a function should
    be, on purpose: one ``add_argument`` per flag, read top to bottom like ``gcs --help``).
    Numeric ranges and defaults come from :data:`gcs.flight.assemble.LIMITS` and
    :class:`gcs.flight.assemble.FlightOptions`."""
    p = _Parser(prog="gcs", description="MAVLink swarm ground-control bridge flying the "
                "He & Wang velocity-controllable flocking controller. Also: gcs review "
                "FILE.rrd, gcs bench.")
    src = p.add_argument_group("vehicles")
    src.add_argument("--sitl", **_opt("sitl", int), metavar="N",
                     help="start the built-in simulator with N vehicles (above "
                     "--sitl-per-link, one simulator per link)")
    src.add_argument("--sitl-per-link", **_opt("sitl_per_link", int), metavar="K",
                     help="vehicles per simulator process and link (default 250, the most "
                     "8-bit sysids give)")
    src.add_argument("--connect", action="append", default=[], metavar="URL",
                     help="link URL (repeatable): udpin:HOST:PORT, udpout:HOST:PORT, "
                     "tcp:HOST:PORT, serial:DEVICE[:BAUD]")
    src.add_argument("--expect", **_opt("expect", int), metavar="N",
                     help="wait for N vehicles (default: --sitl N, else 1)")
    src.add_argument("--expect-timeout", **_opt("expect_timeout", float),
                     help="wall s to wait for them (default 20; 120 with --sitl, whose "
                     "simulator may first compile its kernels)")
    src.add_argument("--sysid", **_opt("sysid", int),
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
    fl.add_argument("--duration", **_opt("duration", float),
                    help="flock-phase length, s (default: the scenario's t_max)")
    fl.add_argument("--speedup", **_opt("speedup", float),
                    help="simulated s per wall s (--sitl; the bridge's clock follows)")
    fl.add_argument("--airborne", action="store_true",
                    help="vehicles start flying (--sitl: at the scenario's initial state, "
                    "mission t = 0 at the simulator's boot); no arming or takeoff")
    fl.add_argument("--alt", **_opt("alt", float),
                    help="takeoff altitude above home, m (default 20)")
    fl.add_argument("--alt-step", **_opt("alt_step", float),
                    help="vehicle i flies at ALT + i * STEP, m (default 0)")
    fl.add_argument("--arm-timeout", **_opt("arm_timeout", float),
                    help="keep retrying to arm for this long, s (default 60)")
    fl.add_argument("--takeoff-timeout", **_opt("takeoff_timeout", float))
    fl.add_argument("--land-timeout", **_opt("land_timeout", float))
    fl.add_argument("--on-exit", choices=("land", "rtl", "hold"), default="land",
                    help="after the flock phase and on Ctrl-C (default land)")
    fl.add_argument("--setpoint-rate", **_opt("setpoint_rate", float),
                    help="setpoints per s to each vehicle (default 10)")
    fl.add_argument("--setpoint-burst", **_opt("setpoint_burst", int), metavar="N",
                    help="copies of each tick's new setpoint, 0.02 s apart, before the "
                    "resends (default 3; 1: one)")
    fl.add_argument("--position-rate", **_opt("position_rate", float),
                    help="GLOBAL_POSITION_INT rate requested, Hz (default 10)")
    fl.add_argument("--stale-after", **_opt("stale_after", float),
                    help="a position older than this (s) leaves its vehicle out (default 1)")
    fl.add_argument("--no-extrapolate", action="store_true",
                    help="do not carry positions to the tick's instant")
    fl.add_argument("--shaped-lead", **_opt("shaped_lead", float), metavar="S",
                    help="plan a vehicle with an autopilot's (shaped) response from its "
                         "position S s further along its velocity (default 0.6; 0 = off)")
    fl.add_argument("--no-braking", action="store_true",
                    help="no braking guard: do not hold a pair's commanded closing speed to "
                    "what its vehicles can brake from (docs/reliability.md)")
    fl.add_argument("--no-predict", action="store_true",
                    help="plan from the snapshot, not from each vehicle's state predicted "
                    "to when the setpoint acts (TIMESYNC-measured delay, docs/reliability.md)")
    fl.add_argument("--no-overrun", action="store_true",
                    help="fly every plan however late the bridge is (no caution or hold "
                    "levels, docs/reliability.md)")
    fl.add_argument("--seed", type=int, default=0,
                    help="seed of the planner's generator (and, with --sitl, of a random "
                    "start such as --scenario train's and of the simulator's faults: "
                    "--sim-arg=--loss=0.2 is the same flight for the same seed)")
    fl.add_argument("--wall-clock", action="store_true",
                    help="--sitl --no-lockstep: do not follow the simulator's clock when it "
                    "slips")
    fl.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=None,
                    help="the simulator steps only as far as the bridge has caught up, so a "
                    "busy machine slows the flight and never changes it (default: on with "
                    "--sitl; with --connect the simulator needs --lockstep too; docs/sim.md)")
    fl.add_argument("--lockstep-timeout", **_opt("lockstep_timeout", float),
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
    from ..bus import add_bus_arguments

    bus = p.add_argument_group("bus (Eclipse Zenoh, docs/bus.md)")
    bus.add_argument("--zenoh", action="store_true", help="publish state, setpoints and "
                     "events on the bus and accept operator commands (implied by "
                     "--planner remote)")
    bus.add_argument("--remote-age", **_opt("remote_age", float),
                     help="--planner remote: a node's plan older than this (vehicle s) "
                     "falls back (default 1)")
    bus.add_argument("--remote-wait", **_opt("remote_wait", float),
                     help="--planner remote: wall s a tick waits for the nodes' plans before "
                     "using the freshest ones it has (default 0.02; raise it over a slow "
                     "network)")
    bus.add_argument("--fallback-planner", choices=("nn", "mopso", "fixed"), default="nn",
                     help="--planner remote: the local planner for UAVs without a fresh plan")
    add_bus_arguments(bus)
    return p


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


def options_from_args(args: argparse.Namespace) -> FlightOptions:
    """The :class:`gcs.flight.assemble.FlightOptions` of ``gcs``'s parsed arguments."""
    bus = None
    if args.zenoh or args.planner == "remote":
        from ..bus import DEFAULT_ENDPOINT, bus_config_from_args
        bus = bus_config_from_args(args, default_listen=(DEFAULT_ENDPOINT,))
    return FlightOptions(
        sitl=args.sitl, sitl_per_link=args.sitl_per_link, connect=tuple(args.connect),
        expect=args.expect,
        expect_timeout=args.expect_timeout, sysid=args.sysid, origin=_origin(args.origin),
        autopilot=args.autopilot, sim_args=tuple(args.sim_arg), signing_key=args.signing_key,
        allow_unsigned=args.allow_unsigned, scenario=args.scenario, planner=args.planner,
        model=args.model, separation=not args.no_separation, duration=args.duration,
        speedup=args.speedup, airborne=args.airborne, alt=args.alt, alt_step=args.alt_step,
        arm_timeout=args.arm_timeout, takeoff_timeout=args.takeoff_timeout,
        land_timeout=args.land_timeout, on_exit=args.on_exit,
        setpoint_rate=args.setpoint_rate, setpoint_burst=args.setpoint_burst,
        position_rate=args.position_rate, stale_after=args.stale_after,
        extrapolate=not args.no_extrapolate, shaped_lead=args.shaped_lead,
        predict=not args.no_predict, braking=not args.no_braking,
        overrun=not args.no_overrun, seed=args.seed,
        wall_clock=args.wall_clock, lockstep=args.lockstep,
        lockstep_timeout=args.lockstep_timeout, record=args.record,
        recording=not args.no_record, view=args.view, save_run=args.save_run,
        table=not args.quiet, progress=args.log_level != "error", zenoh=args.zenoh, bus=bus,
        remote_age=args.remote_age, remote_wait=args.remote_wait,
        fallback_planner=args.fallback_planner)
