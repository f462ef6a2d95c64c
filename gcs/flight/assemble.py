"""One flight, assembled: ``fly(FlightOptions(...)) -> FlightReport``.

This is the bridge's public entry point: ``gcs`` (:mod:`gcs.cli`) only parses its
arguments into a :class:`FlightOptions`, and the measurement tools (:mod:`gcs.measure`)
call :func:`fly` or run ``gcs`` as a process. :func:`fly` loads the scenario and the
planner, opens the links (and the built-in simulator for ``sitl``, the recording, the
Zenoh bus), flies :meth:`gcs.flight.mission.Bridge.fly` and closes everything it opened, in
reverse order, whatever happens. Bad input (a scenario or model that will not load, a
wrong URL, a port in use) raises a :class:`gcs.errors.GcsError` naming it before
anything is armed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..control.config import CONTROL_LIMITS
from ..control.loop import ControlConfig
from ..errors import GcsConfigError, PlannerLoadError
from .mission import MISSION_LIMITS, Bridge, FlightResult, MissionConfig
from .sitl import DEFAULT_HOME, SitlGroup, links_for
from .summary import summary

__all__ = ["FlightOptions", "FlightReport", "fly", "fly_async", "LIMITS", "default_scenario"]

log = logging.getLogger("gcs")

OWN_LIMITS: dict[str, tuple[float, float]] = {
    "sitl": (1, 1000), "sitl_per_link": (1, 250), "sysid": (1, 255), "speedup": (0.01, 1000),
    "lockstep_timeout": (0.1, 3600), "remote_age": (0.05, 60), "remote_wait": (0.0, 1.0),
}
"""The ranges of the options only a flight has (a MAVLink system id is 8 bits, so one
link carries at most 250 vehicles: ``sitl`` above ``sitl_per_link`` starts one simulator
per link)."""

_MISSION = {"expect": "expect", "expect_timeout": "expect_timeout", "alt": "altitude",
            "alt_step": "altitude_step", "arm_timeout": "arm_timeout",
            "takeoff_timeout": "takeoff_timeout", "land_timeout": "land_timeout",
            "position_rate": "position_rate", "duration": "duration"}
_CONTROL = {"setpoint_rate": "setpoint_rate", "setpoint_burst": "burst",
            "stale_after": "stale_after", "shaped_lead": "shaped_lead"}

LIMITS: dict[str, tuple[float, float]] = {
    **OWN_LIMITS, **{k: MISSION_LIMITS[v] for k, v in _MISSION.items()},
    **{k: CONTROL_LIMITS[v] for k, v in _CONTROL.items()}}
"""Each numeric option's range, inclusive, by option: its own, or the
:class:`gcs.flight.mission.MissionConfig` / :class:`gcs.control.loop.ControlConfig` setting's it
becomes (written once, there). ``gcs``'s parser shows them."""


@dataclass(frozen=True)
class FlightOptions:
    """Everything a flight needs to know, validated on construction (GcsConfigError)."""

    sitl: int | None = None
    """Start the built-in simulator with this many vehicles on 127.0.0.1."""
    sitl_per_link: int = 250
    """``sitl``: vehicles per simulator process and bridge link (above it, one simulator
    per link, link k's vehicles named k * sitl_per_link + sysid:
    :class:`gcs.flight.sitl.SitlGroup`)."""
    connect: tuple[str, ...] = ()
    """Link URLs: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, serial:DEVICE[:BAUD]."""
    expect: int | None = None
    """Vehicles to wait for (default: ``sitl``, else 1)."""
    expect_timeout: float | None = None
    """Wall s to wait for them (default 20; 120 with ``sitl``, whose simulator may first
    compile its kernels on a busy machine)."""
    sysid: int = 255
    """The bridge's MAVLink system id (255, SYSID_MYGCS)."""
    origin: tuple[float, float] | None = None
    """Fleet origin (lat, lon) degrees (default: ``sitl``'s home, else the first position)."""
    autopilot: str = "ardupilot"
    """The autopilot the built-in simulator imitates: ardupilot or px4."""
    sim_args: tuple[str, ...] = ()
    """More flock-sim arguments (``sitl``)."""
    signing_key: str | None = None
    """MAVLink 2 signing key file: every frame sent is signed."""
    allow_unsigned: bool = False
    """With ``signing_key``: accept unsigned frames from vehicles that never signed."""
    scenario: str | None = None
    """paper-5, paper-49, paper-N, train or a TOML path (default: :func:`default_scenario`)."""
    planner: str = "nn"
    """nn, mopso, fixed or remote (planner nodes on the Zenoh bus)."""
    model: str | None = None
    """Network file for planner nn (default: the shipped one)."""
    separation: bool = True
    """The separation term (False: MODEL.md's literal law, docs/model.md)."""
    duration: float | None = None
    """Flock-phase length, s (default: the scenario's t_max)."""
    speedup: float = 1.0
    """Simulated s per wall s (``sitl``; the bridge's clock follows)."""
    airborne: bool = False
    """Vehicles start flying (no arming or takeoff)."""
    alt: float = 20.0
    """Takeoff altitude above home, m."""
    alt_step: float = 0.0
    """Vehicle i flies at ``alt`` + i * ``alt_step``, m."""
    arm_timeout: float = 60.0
    """Keep retrying to arm for this long, s."""
    takeoff_timeout: float = 60.0
    """s to reach the takeoff altitude."""
    land_timeout: float = 120.0
    """s to land and disarm."""
    on_exit: str = "land"
    """After the flock phase and on Ctrl-C: land, rtl or hold."""
    setpoint_rate: float = 10.0
    """Setpoints per s to each vehicle."""
    setpoint_burst: int = 3
    """Copies of each tick's new setpoint, 0.02 s apart."""
    position_rate: float = 10.0
    """GLOBAL_POSITION_INT rate requested, Hz."""
    stale_after: float = 1.0
    """A position older than this (s) leaves its vehicle out of the plan."""
    extrapolate: bool = True
    """Carry positions to the tick's instant."""
    shaped_lead: float = 0.6
    """Plan a vehicle with a shaped response from this many s further along (0: off)."""
    predict: bool = True
    """Plan from each vehicle's state predicted to when the setpoint acts."""
    braking: bool = True
    """The braking guard on vehicles of a shaped response (``ControlConfig.braking``)."""
    overrun: bool = True
    """Degrade on purpose when the bridge is late (docs/reliability.md)."""
    seed: int = 0
    """Seed of the planner's generator (and of ``sitl``'s random start)."""
    wall_clock: bool = False
    """``sitl`` without lockstep: do not follow the simulator's clock when it slips."""
    lockstep: bool | None = None
    """Lockstep with the simulator (default: on with ``sitl``)."""
    lockstep_timeout: float = 10.0
    """Wall s without a simulator report before leaving lockstep."""
    record: str | None = None
    """Recording file (default flights/<date-time>.rrd, with ``recording``)."""
    recording: bool = True
    """Record the flight."""
    view: bool = False
    """Stream live to a rerun viewer."""
    save_run: str | None = None
    """Write the flock phase as a flock-planner run file (.npz)."""
    table: bool = True
    """The live table (on a terminal)."""
    progress: bool = True
    """Phases and progress to the log."""
    zenoh: bool = False
    """Publish on the Zenoh bus and accept operator commands (implied by planner remote)."""
    bus: Any = None
    """The bus session (a :class:`gcs.bus.BusConfig`; default: listen on its default
    endpoint)."""
    remote_age: float = 1.0
    """planner remote: a node's plan older than this (vehicle s) falls back."""
    remote_wait: float = 0.02
    """planner remote: wall s a tick waits for the nodes' plans."""
    fallback_planner: str = "nn"
    """planner remote: the local planner for UAVs without a fresh plan."""

    def __post_init__(self) -> None:
        for name, (lo, hi) in OWN_LIMITS.items():
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float))
                                          and math.isfinite(value) and lo <= value <= hi):
                raise GcsConfigError(name, value, f"{lo:g} to {hi:g}")
        self.mission_config()  # the sequence's and the loop's settings check themselves
        self.control_config()
        for name, allowed in (("autopilot", ("ardupilot", "px4")),
                              ("planner", ("nn", "mopso", "fixed", "remote")),
                              ("fallback_planner", ("nn", "mopso", "fixed"))):
            if getattr(self, name) not in allowed:
                raise GcsConfigError(name, getattr(self, name), " or ".join(allowed))
        if self.sitl is None and not self.connect:
            raise GcsConfigError("connect", None,
                                 "at least one link URL, or a built-in simulator (sitl)")
        if self.allow_unsigned and not self.signing_key:
            raise GcsConfigError("allow_unsigned", True, "only with a signing key")
        if self.origin is not None and not (len(self.origin) == 2
                                            and abs(self.origin[0]) < 85
                                            and abs(self.origin[1]) <= 180):
            raise GcsConfigError("origin", self.origin, "(lat, lon) degrees with |lat| < 85")
        object.__setattr__(self, "connect", tuple(self.connect))
        object.__setattr__(self, "sim_args", tuple(self.sim_args))

    def mission_config(self) -> MissionConfig:
        """The flight sequence's settings (validated there)."""
        expect = self.expect or self.sitl or 1
        return MissionConfig(
            expect=expect, expect_timeout=self.expect_timeout if self.expect_timeout
            is not None else (120.0 if self.sitl is not None else 20.0), altitude=self.alt,
            altitude_step=self.alt_step, arm_timeout=self.arm_timeout,
            takeoff_timeout=self.takeoff_timeout, land_timeout=self.land_timeout,
            on_exit=self.on_exit, airborne=self.airborne, position_rate=self.position_rate,
            duration=self.duration, expect_sysids=tuple(range(1, expect + 1)))

    def control_config(self) -> ControlConfig:
        """The control loop's settings (validated there)."""
        return ControlConfig(setpoint_rate=self.setpoint_rate, stale_after=self.stale_after,
                             extrapolate=self.extrapolate, predict=self.predict,
                             burst=self.setpoint_burst, shaped_lead=self.shaped_lead,
                             overrun=self.overrun,
                             **({} if self.braking else {"braking": None}))

    @property
    def lockstepped(self) -> bool:
        """Lockstep as asked, else on with ``sitl``."""
        return self.lockstep if self.lockstep is not None else self.sitl is not None



@dataclass
class FlightReport:
    """What one flight gave: the bridge's result, the summary ``gcs`` prints (also as
    ``gcs --json``), the simulator's ``--stats`` (``sitl``) and the files written."""

    result: FlightResult
    bridge: Bridge
    summary: dict
    sim_stats: dict | None = None
    recording: str | None = None
    """The recording's path ("viewer" for a live view only), or None."""
    run_file: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def flew(self) -> bool:
        """At least one vehicle flew and the flight was not interrupted."""
        return bool(self.summary["flew"]) and not self.result.interrupted


def default_scenario(n: int | None) -> str:
    """paper-5 for 5 vehicles or fewer, paper-49 for 49, else paper-N (the paper-49
    mission generated for N, planner.scenario.paper_scenario)."""
    if (n or 1) <= 5:
        return "paper-5"
    from planner.scenario import PAPER_N_MAX
    return f"paper-{n}" if n != 49 and n <= PAPER_N_MAX else "paper-49"


def fly(options: FlightOptions) -> FlightReport:
    """Fly one flight on a new event loop (:func:`fly_async`)."""
    return asyncio.run(fly_async(options))


async def fly_async(options: FlightOptions) -> FlightReport:
    """Fly one flight on the running loop; Ctrl-C (SIGINT, SIGTERM) lands the flock (its
    ``on_exit``) and a second press cancels. Raises GcsError for bad input."""
    o = options
    n = o.sitl
    from .paths import check_output_path
    if o.record and o.recording:
        check_output_path("record", o.record)
    if o.save_run:
        check_output_path("save_run", o.save_run, ".npz")
    scenario, planner = _load(o, n or o.expect)
    if n is not None and o.scenario and scenario.initial_positions is not None \
            and scenario.n != n:
        raise GcsConfigError("scenario", o.scenario,
                             f"a scenario of {n} vehicles for sitl {n} ({scenario.n} given)")
    sims = links_for(n, o.sitl_per_link) if n is not None else 0
    if sims > 1 and (scenario.initial_positions is None or scenario.n != n):
        raise GcsConfigError("scenario", o.scenario or scenario.name,
                             f"a fixed start of {n} vehicles to share over {sims} simulators")
    urls = ["udpin:127.0.0.1:0"] * sims + list(o.connect)
    signing = None
    if o.signing_key:
        from ..mavlink.signing import load_key
        signing = load_key(o.signing_key)
    async with contextlib.AsyncExitStack() as stack:
        recorder, rec_name = _recorder(o)
        bridge = _bridge(o, urls, scenario, planner, recorder, peers=max(1, sims))
        for k, link in enumerate(bridge.links.links[:sims]):
            link.id_offset = k * o.sitl_per_link
        if signing is not None:
            from ..mavlink.signing import enable_signing
            enable_signing(bridge.links, signing, allow_unsigned=o.allow_unsigned)
        sitl: list[SitlGroup] = []
        stats: dict = {}

        def stop_sitl() -> None:
            if sitl:
                stats.update(sitl[0].stop() or {})
        stack.callback(stop_sitl)  # last: the simulator outlives the bridge's links
        stack.callback(bridge.close)
        bus = _open_bus(o, bridge, stack)
        await bridge.open()
        if bus is not None:
            from ..bus import attach_bus
            task = attach_bus(bridge, bus, remote=o.planner == "remote",
                              max_age=o.remote_age, wait=o.remote_wait)
            stack.callback(task.cancel)
        if n is not None:
            sitl.append(SitlGroup(n, [ln.local_port for ln in bridge.links.links[:sims]],
                                  scenario, o.sitl_per_link, speedup=o.speedup,
                                  autopilot=o.autopilot, seed=o.seed, airborne=o.airborne,
                                  altitude=o.alt, sim_args=_sim_args(o)))
        result = await _fly_interruptible(bridge, sitl[0] if sitl else None, o, stack)
        if recorder is not None:
            recorder.close(result.log)
        run_file = None
        if o.save_run and result.log is not None:
            from planner.metrics import save_run
            save_run(o.save_run, result.log)
            run_file = o.save_run
    report = FlightReport(result, bridge, summary(result, bridge, stats or None),
                          sim_stats=stats or None, recording=rec_name, run_file=run_file)
    if rec_name is not None:
        report.summary["recording"] = rec_name
    if run_file is not None:
        report.summary["run_file"] = run_file
    return report


# ---------------------------------------------------------------------- set-up
def _load(o: FlightOptions, n: int | None) -> tuple[Any, Any]:
    """The scenario and the local planner, warmed up; PlannerLoadError if one will not."""
    from planner.errors import PlannerError
    from planner.planners import make_planner
    from planner.scenario import load_scenario
    name = o.scenario or default_scenario(n)
    try:
        scenario = load_scenario(name)
    except PlannerError as exc:
        raise PlannerLoadError("scenario", str(exc)) from None
    local = o.fallback_planner if o.planner == "remote" else o.planner
    try:
        planner = make_planner(local, model=o.model)
    except PlannerError as exc:
        raise PlannerLoadError(f"planner {o.planner}", str(exc)) from None
    except Exception as exc:  # a model file torch cannot read, etc.
        raise PlannerLoadError(f"planner {o.planner}",
                               f"{type(exc).__name__}: {exc}".splitlines()[0]) from None
    _quiet_runtime(local)
    _warm_up(scenario, planner, n or scenario.n)
    return scenario, planner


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
        raise PlannerLoadError(f"planner {planner.name}",
                               f"fails on a test state: {type(exc).__name__}: {exc}") from None


def _sim_args(o: FlightOptions) -> list[str]:
    """flock-sim's arguments: the given ones, lockstep's and the signing key's."""
    args = list(o.sim_args)
    if o.lockstepped and "--lockstep" not in args:
        args += ["--lockstep", f"--lockstep-timeout={o.lockstep_timeout!r}"]
    if o.signing_key:
        args.append(f"--signing-key={o.signing_key}")
    return args


def _recorder(o: FlightOptions) -> tuple[Any, str | None]:
    """The recorder (None without one) and the name the summary gives it."""
    if o.recording:
        from ..record.recording import Recorder, default_path
        path = Path(o.record) if o.record else default_path()
        return Recorder(path, view=o.view), str(path)
    if o.view:
        from ..record.recording import Recorder
        return Recorder(None, view=True), "viewer"
    return None, None


def _bridge(o: FlightOptions, urls: list[str], scenario: Any, planner: Any,
            recorder: Any, peers: int = 1) -> Bridge:
    from planner.config import FlockConfig
    mission, control = o.mission_config(), o.control_config()
    table = None
    if o.table and sys.stderr.isatty():
        from ..record.table import FleetTable
        table = FleetTable()
    from ..record.progress import enable
    enable(table is None and o.progress)
    origin = o.origin or (DEFAULT_HOME[:2] if o.sitl is not None else None)
    return Bridge(urls, scenario, planner, mission, control, sysid=o.sysid,
                  speedup=o.speedup, origin=origin, seed=o.seed, recorder=recorder,
                  table=table, follow_clock=o.sitl is not None and not o.wall_clock,
                  flock=FlockConfig() if o.separation else FlockConfig(c_s=0.0),
                  lockstep=o.lockstepped, lockstep_timeout=o.lockstep_timeout,
                  lockstep_peers=peers)


def _open_bus(o: FlightOptions, bridge: Bridge, stack: contextlib.AsyncExitStack) -> Any:
    """The Zenoh bus (``zenoh`` or planner remote), closed by ``stack``; else None."""
    if not (o.zenoh or o.planner == "remote"):
        return None
    from ..bus import DEFAULT_ENDPOINT, BusConfig, FleetBus
    cfg = o.bus if o.bus is not None else BusConfig(listen=(DEFAULT_ENDPOINT,))
    bus = FleetBus(cfg, clock=bridge.clock.now)
    stack.callback(bus.close)
    return bus


async def _fly_interruptible(bridge: Bridge, sitl: SitlGroup | None, o: FlightOptions,
                             stack: contextlib.AsyncExitStack) -> FlightResult:
    """:meth:`Bridge.fly` with Ctrl-C handled: the first press lands the flock
    (``on_exit``), the second cancels; the live table around it."""
    task = asyncio.ensure_future(_guarded(bridge, sitl))
    presses: list[float] = []

    def on_signal() -> None:
        presses.append(time.monotonic())
        if len(presses) == 1:
            log.warning("interrupt: %s every vehicle (Ctrl-C again to quit now)", o.on_exit)
            if bridge.controller.log is not None and not bridge.controller.stop:
                bridge.controller.stop = True
                bridge.interrupted = True
            else:
                task.cancel()
        else:
            raise KeyboardInterrupt
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, on_signal)
            stack.callback(loop.remove_signal_handler, sig)
    if bridge.table is not None:
        bridge.table.start()
        stack.callback(bridge.table.stop)
    return await task


async def _guarded(bridge: Bridge, sitl: SitlGroup | None) -> FlightResult:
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
