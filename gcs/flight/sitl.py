"""The built-in simulator (``flock-sim``) as a subprocess of the bridge: ``gcs --sitl N``.

The bridge binds its UDP port first and passes it to the simulator, so there is no port
race; the simulator runs :data:`SIM_PRIORITY` nice levels above the bridge where the
system allows, and :meth:`Sitl.stop` hands back its ``--stats``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from typing import Any

from ..errors import SitlError

__all__ = ["Sitl", "SitlGroup", "DEFAULT_HOME", "SIM_PRIORITY", "PER_LINK", "merge_stats"]

DEFAULT_HOME = (-35.363261, 149.165230, 584.0)
"""Fleet origin of ``--sitl`` (the simulator's default home, ArduPilot's CMAC)."""

PER_LINK = 250
"""Vehicles one simulator (one link) carries at most: a MAVLink sysid is 8 bits."""

SIM_PRIORITY = 10
"""Nice levels the built-in simulator runs above the bridge, where the system allows
(root, CAP_SYS_NICE): it stands in for vehicles with CPUs of their own, which a busy
ground station never starves; only the bridge should feel a busy machine."""


def _above_us() -> None:  # in the child, before exec
    with contextlib.suppress(OSError):
        os.nice(-SIM_PRIORITY)


class Sitl:
    """The built-in simulator as a subprocess (``python -m sim``)."""

    def __init__(self, n: int, gcs_port: int, scenario: Any, *, speedup: float = 1.0,
                 autopilot: str = "ardupilot", seed: int = 0, airborne: bool = False,
                 altitude: float = 20.0, sim_args: Sequence[str] = (),
                 part: tuple[int, int] | None = None) -> None:
        """Start ``n`` vehicles sending to the bridge's UDP port ``gcs_port`` at
        ``speedup``: the scenario's own start where it has one for ``n`` (its fixed
        positions, or its random start drawn from ``seed``), else a grid, its faults seeded
        by ``seed`` (plus the slice's start); ``airborne`` at
        ``altitude`` m; ``sim_args``: more flock-sim arguments; ``part`` (start, stop):
        only those of the scenario's fixed start (``--slice``, sysids from 1). Raises
        SitlError."""
        cmd = [sys.executable, "-m", "sim", "--gcs", f"udp:127.0.0.1:{gcs_port}",
               "--speedup", repr(speedup), "--autopilot", autopilot,
               "--home=" + ",".join(map(repr, DEFAULT_HOME))]
        if part is not None:
            if scenario.initial_positions is None or scenario.n != n:
                raise SitlError(f"a part of {n} vehicles needs a scenario with a fixed start "
                                f"of {n} ({scenario.name})")
            cmd += ["--scenario", scenario.source, f"--slice={part[0]}:{part[1]}"]
        elif scenario.initial_positions is not None and scenario.n == n:
            cmd += ["--scenario", scenario.source]
        elif scenario.random_start is not None and scenario.n == n:
            # a random start (the train scenario's eq 16) drawn from --seed, as
            # flock-planner run --seed draws it: the same start offline and live
            cmd += ["--scenario", scenario.source]
        else:
            cmd += ["--count", str(n)]
        # --seed also seeds the simulator's faults (loss, reordering, noise): a lossy flight
        # is the flight of its seed; each slice's own (its vehicles reuse sysids 1...)
        cmd += ["--seed", str(seed + (part[0] if part is not None else 0))]
        if airborne:
            cmd += ["--airborne", "--airborne-alt", repr(altitude)]
        cmd += ["--stats", *sim_args]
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


_SUMMED = ("vehicles", "sent", "dropped_by_faults", "reordered_by_faults",
           "nonfinite_physics_steps", "collisions", "setpoints", "setpoints_ignored",
           "setpoints_nonfinite", "lag_events", "cpu_percent")


def merge_stats(parts: list[dict]) -> dict:
    """The ``--stats`` of several simulators as one: counts and CPU summed (and the busiest
    one's CPU, ``cpu_percent_max``), the speedup the slowest reached, the closest pair the
    closest within any one simulator (pairs across two simulators are not in any
    simulator's truth: ``min_distance_scope``)."""
    if len(parts) == 1:
        return dict(parts[0])
    out: dict = {"simulators": len(parts), "min_distance_scope": "within each simulator"}
    cpus = [p["cpu_percent"] for p in parts if isinstance(p.get("cpu_percent"), (int, float))]
    if cpus:
        out["cpu_percent_max"] = max(cpus)  # the busiest simulator, % of one core
    for key in {k for p in parts for k in p}:
        vals = [p[key] for p in parts if key in p]
        nums = [v for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if key == "min_distance_m":
            finite = [v for v in vals if v is not None]
            out[key] = min(finite) if finite else None
        elif key == "min_distance_at_s":
            best = min((p for p in parts if p.get("min_distance_m") is not None),
                       key=lambda p: p["min_distance_m"], default=None)
            out[key] = None if best is None else best.get(key)
        elif key == "achieved_speedup" and nums:
            out[key] = min(nums)
        elif key in _SUMMED and len(nums) == len(vals):
            out[key] = round(sum(nums), 3)
        elif nums and len(nums) == len(vals):
            out[key] = max(nums)
        else:
            out[key] = next((v for v in vals if v is not None), None)
    return out


class SitlGroup:
    """``n`` vehicles over ``ceil(n / per_link)`` simulators, one per bridge link (UDP
    ports ``ports``); simulator k hosts vehicles ``k per_link + 1 ...`` of the scenario's
    start as its sysids 1, 2, ... (the bridge names them back by the link's
    ``id_offset``). One simulator for ``n <= per_link``: exactly :class:`Sitl`."""

    def __init__(self, n: int, ports: Sequence[int], scenario: Any,
                 per_link: int = PER_LINK, **kw: Any) -> None:
        if len(ports) != links_for(n, per_link):
            raise SitlError(f"{links_for(n, per_link)} links for {n} vehicles, "
                            f"{len(ports)} given")
        self.members: list[Sitl] = []
        self.stats: dict | None = None
        try:
            if len(ports) == 1:
                self.members.append(Sitl(n, ports[0], scenario, **kw))
                return
            for k, port in enumerate(ports):
                lo, hi = k * per_link, min(n, (k + 1) * per_link)
                self.members.append(Sitl(n, port, scenario, part=(lo, hi), **kw))
        except BaseException:
            self.stop()
            raise

    def check(self) -> None:
        """Raise SitlError if a simulator has exited (naming which, from 1)."""
        for k, m in enumerate(self.members):
            try:
                m.check()
            except SitlError as exc:
                if len(self.members) == 1:
                    raise
                raise SitlError(f"simulator {k + 1} of {len(self.members)}: "
                                f"{exc.reason}") from None

    def stop(self) -> dict | None:
        """Stop every simulator; their merged ``--stats`` (:func:`merge_stats`)."""
        parts = [m.stop() for m in self.members]
        got = [p for p in parts if p]
        self.stats = merge_stats(got) if got else None
        return self.stats


def links_for(n: int, per_link: int = PER_LINK) -> int:
    """Links (simulators) ``n`` vehicles need at ``per_link`` each."""
    return max(1, -(-n // per_link))
