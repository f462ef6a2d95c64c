"""The bridge on the bus: :func:`attach_bus` and the pure helpers it serves commands and
telemetry with (:func:`fleet_telemetry`, :func:`check_command`, :func:`compose_setpoints`)."""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from ..record.flightlog import TickRecord
from .fleetbus import FleetBus
from .keys import DEFAULT_REMOTE_AGE
from .remote import RemoteWeights
from .schema import Command, SetVelocity

__all__ = ["attach_bus", "fleet_telemetry", "check_command", "compose_setpoints"]

log = logging.getLogger("gcs")


def _cause(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def fleet_telemetry(fleet, vehicles: Sequence, now: float) -> dict:
    """Keyword arguments of :meth:`FleetBus.publish_state` (all but ``t``) for the
    bridge's :class:`gcs.mavlink.fleet.Fleet` and a list of its vehicles, at clock time ``now``
    (vehicle s): last received positions/velocities/yaw, mode, armed, link age since the
    last HEARTBEAT. Reads the fleet's arrays only."""
    slots = np.fromiter((v.slot for v in vehicles), dtype=np.intp, count=len(vehicles))
    return {"sysids": [v.sysid for v in vehicles], "positions": fleet.pos[slots],
            "velocities": fleet.vel[slots], "yaw": fleet.yaw[slots],
            "mode": [v.mode for v in vehicles], "armed": [v.armed for v in vehicles],
            "link_age": now - fleet.t_seen[slots]}


def check_command(cmd: Command, v_min: float, v_max: float) -> tuple[bool, str]:
    """(accepted, reason) of a command before the bridge applies it: ``set_velocity``
    needs ``v_min <= speed <= v_max`` (m/s, the planner's FlockConfig limits); the others
    are always acceptable here (the bridge refuses them if its state forbids, e.g.
    ``resume`` before take-off, with its own reason)."""
    if isinstance(cmd, SetVelocity) and not v_min <= cmd.speed_mps <= v_max:
        return False, (f"speed {cmd.speed_mps:g} m/s outside [{v_min:g}, {v_max:g}] m/s "
                       "(V_min, V_max)")
    return True, ""


def compose_setpoints(sysids: Sequence[int], remote: dict[int, np.ndarray],
                      fallback: np.ndarray | None) -> tuple[np.ndarray, list[str]]:
    """The tick's setpoints in remote mode: (v (N, 2) m/s, sources (N,)). Row i is
    ``remote[sysids[i]]`` ("remote") when fresh, else ``fallback[i]`` ("fallback": the
    bridge's own plan of the same snapshot, (N, 2)) or, with ``fallback`` None, (0, 0)
    ("hold"). Pass the result through ``gcs.control.guard.guard_setpoints`` before sending."""
    v = np.zeros((len(sysids), 2))
    sources = []
    for i, sid in enumerate(sysids):
        r = remote.get(int(sid))
        if r is not None:
            v[i], src = r, "remote"
        elif fallback is not None:
            v[i], src = fallback[i], "fallback"
        else:
            src = "hold"
        sources.append(src)
    return v, sources


_EXITS = {"land_all": "land", "rtl": "rtl"}
"""Operator commands that end the flock phase -> the bridge's ``on_exit``."""


class _Attachment:
    """The hooks and the serving task :func:`attach_bus` puts on one bridge: it subscribes
    to the fleet's events (``fleet.event_hooks``) and to each tick
    (``controller.tick_hooks``), after the bridge's own subscribers."""

    def __init__(self, bridge, bus: FleetBus, rate: float,
                 remote_planner: RemoteWeights | None) -> None:
        self.bridge, self.bus, self.rate = bridge, bus, rate
        self.fleet, self.ctl = bridge.fleet, bridge.controller
        self.scenario = bridge.scenario.name
        self.remote_planner = remote_planner
        self.pending: list[tuple[float, float]] = []
        """Accepted set_velocity (heading rad, speed m/s), applied between two ticks."""

    def on_event(self, ev) -> None:
        """Every fleet event to ``flock/F/events``."""
        t0 = self.bridge.t0
        self.bus.publish_event(ev.kind, ev.text, ev.sysid, ev.level,
                               t=None if t0 is None else ev.t - t0)

    def on_tick(self, k: int, t: float, data: TickRecord) -> None:
        """After each tick: its snapshot (local planning only; in remote mode
        :class:`RemoteWeights` put it before planning) and its setpoints as sent."""
        fresh, cols = data.fresh, data.cols
        ids = data.sysids
        rp = self.remote_planner
        if rp is None:  # the arrays the tick planned (predicted, gcs.control.predict)
            fleet, ctl = self.fleet, self.ctl
            planned = data.plan_positions is not None
            pos = data.plan_positions if planned else data.positions
            vel = data.plan_velocities if planned else ctl.log.velocities[k][cols]
            age = self.bridge.clock.now() - fleet.t_seen[[v.slot for v in fresh]]
            self.bus.publish_state(t, ids, pos, vel, data.plan_yaw if planned else data.yaw,
                                   [v.mode for v in fresh], [v.armed for v in fresh], age,
                                   tick=k, scenario=self.scenario,
                                   guidance=ctl.guidance)
        if not data.final and data.v_target is not None:
            src = "local"
            if rp is not None and rp.last_tick == k and len(rp.last_sources) == len(ids):
                src = rp.last_sources
            self.bus.publish_setpoints(t, ids, data.v_target, src)
        self.apply_pending()

    def apply_pending(self) -> None:
        """An operator's set_velocity takes effect between two ticks (or in a hold)."""
        if self.pending:
            from planner.scenario import apply_guidance

            ctl = self.ctl
            heading, speed = self.pending.pop()
            self.pending.clear()
            ctl.scenario, ctl.flock = apply_guidance(ctl.scenario, ctl.flock, heading, speed)
            ctl.guidance = (heading, speed)  # published with every later tick, for the nodes

    def answer(self, cmd: Command) -> tuple[bool, str]:
        """Apply one operator command if the bridge's state allows: (accepted, reason)."""
        bridge, ctl = self.bridge, self.ctl
        flocking = ctl.log is not None and not ctl.stop
        if cmd.name in _EXITS:
            if not flocking:
                return False, "not flocking (no flock phase to end)"
            bridge.mission = replace(bridge.mission, on_exit=_EXITS[cmd.name])
            ctl.stop = True
            return True, f"flock phase ends: {_EXITS[cmd.name]} every vehicle"
        if cmd.name in ("hold", "resume"):
            refused = ctl.hold() if cmd.name == "hold" else ctl.resume()
            return refused is None, refused or (
                "every vehicle holds position (zero velocity), the mission clock stops"
                if cmd.name == "hold" else "flocking continues from the held mission time")
        if isinstance(cmd, SetVelocity) and flocking:
            ok, why = check_command(cmd, ctl.flock.v_min, ctl.flock.v_max)
            if ok:
                self.pending.append((cmd.heading_rad, cmd.speed_mps))  # see on_tick
                why = (f"flock heading {math.degrees(cmd.heading_rad):.1f} deg, "
                       f"speed {cmd.speed_mps:.2f} m/s from the next tick")
                if ctl.paused:
                    self.apply_pending()
            return ok, why
        return False, f"{cmd.name} is not wired into this bridge yet (docs/bus.md)"

    async def serve(self) -> None:
        """At ``rate`` Hz (vehicle clock): the fleet's telemetry, then the commands heard
        since, each answered, acked and recorded as a fleet event."""
        bridge, bus, fleet = self.bridge, self.bus, self.fleet
        while True:
            now = bridge.clock.now()
            t0 = bridge.t0
            bus.publish_state(now - t0 if t0 is not None else now,
                              **fleet_telemetry(fleet, fleet.by_slot, now),
                              scenario=self.scenario)
            for cmd in bus.commands():
                level = "warning"
                try:
                    ok, why = self.answer(cmd)
                except Exception as exc:  # one command's fault: refused, the server serves on
                    log.debug("operator %s", cmd.name, exc_info=exc)
                    ok, why, level = False, f"failed in the bridge: {_cause(exc)}", "error"
                # every command, accepted or refused, is a fleet event: recorded, on the bus
                fleet.event("command", 0, f"operator {cmd.name} "
                            f"{'accepted' if ok else 'refused'}: {why}",
                            "info" if ok else level)
                bus.ack(cmd, ok, why)
            await bridge.clock.sleep(1.0 / self.rate)

    def served(self, task: asyncio.Future) -> None:
        """The serving task ended: a failure is a ``task-failed`` error event (logged, kept
        by the bridge, put on the bus for the operator); the flight flies on without
        operator commands (the bus is optional)."""
        if task.cancelled() or task.exception() is None:
            return
        exc = task.exception()
        log.debug("bus command server", exc_info=exc)
        text = (f"background task bus command server failed: {_cause(exc)}; operator "
                "commands are no longer served, the flight flies on")
        try:
            self.fleet.event("task-failed", 0, text, "error")
        except Exception as hook_exc:  # the bus itself may be what failed
            log.error("%s (not put on the bus: %s)", text, _cause(hook_exc))


def attach_bus(bridge, bus: FleetBus, rate: float = 10.0, *, remote: bool = False,
               max_age: float = DEFAULT_REMOTE_AGE, wait: float = 0.02) -> asyncio.Task:
    """Put a running :class:`gcs.flight.mission.Bridge` on the bus without editing it (local
    planning; call inside its event loop after constructing it, before ``fly``).

    Chains the bridge's hooks: every fleet event goes to ``flock/F/events``; after each tick
    the tick's snapshot (the arrays given to ``plan_tick``: positions, velocities and yaw
    predicted to the tick, :mod:`gcs.control.predict`) is put with ``tick`` set, so shadow planner
    nodes plan the same tick, and the setpoints as sent go to
    ``flock/F/uav/<sysid>/setpoint``. A task at ``rate`` Hz (vehicle clock) puts the whole
    fleet's telemetry and serves commands: ``land_all``, ``rtl`` end the flock phase with
    that exit (the bridge's ``on_exit``); ``hold`` pauses it
    (:meth:`gcs.control.loop.FlockController.hold`: zero velocity to every vehicle, the mission
    clock stopped) and ``resume`` continues it; ``set_velocity`` changes the controller's
    V^e and makes every "track" phase fly the commanded heading from the next tick
    (:func:`planner.scenario.apply_guidance`). Every command is acked and recorded as a fleet event.
    Returns the task (cancel it when done); one that fails is a ``task-failed`` error event
    (the flight flies on without operator commands).

    ``remote``: plan on the bus: the controller's planner is wrapped in
    :class:`RemoteWeights` (the original becomes the fallback), the tick snapshot is put
    before planning instead of after, and each setpoint's source is "remote", "late" or
    "fallback"."""
    ctl = bridge.controller
    remote_planner = None
    if remote:
        remote_planner = RemoteWeights(bus, bridge, ctl.planner, max_age, wait)
    att = _Attachment(bridge, bus, rate, remote_planner)
    if remote_planner is not None:
        ctl.planner = remote_planner
    bridge.fleet.event_hooks.append(att.on_event)
    ctl.tick_hooks.append(att.on_tick)
    task = asyncio.ensure_future(att.serve())
    task.add_done_callback(att.served)
    return task
