"""The live fleet table (rich): one row per vehicle, readable at 49 vehicles.

Columns: sysid, mode, armed, speed m/s, yaw deg, link age s (since the last HEARTBEAT),
setpoint age s (since the last setpoint sent), link quality %. Above 25 vehicles the rows
are laid out in two or three side-by-side tables so the whole fleet fits one screen.
Refreshed at most 4 times a second (wall).
"""

from __future__ import annotations

import math
import time
from typing import Any

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

__all__ = ["FleetTable"]


class FleetTable:
    """``start()``, ``update(bridge, mission_t)`` (cheap; throttled), ``stop()``."""

    def __init__(self, console: Console | None = None, refresh: float = 0.25) -> None:
        self.console = console or Console(stderr=True)
        self.refresh = refresh
        self._live: Live | None = None
        self._last = 0.0

    def start(self) -> None:
        self._live = Live(Text("waiting for vehicles..."), console=self.console,
                          auto_refresh=False, transient=False)
        self._live.start()

    def stop(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None

    def update(self, bridge: Any, mission_t: float | None) -> None:
        if self._live is None:
            return
        now = time.monotonic()
        if now - self._last < self.refresh:
            return
        self._last = now
        self._live.update(self.render(bridge, mission_t), refresh=True)

    def render(self, bridge: Any, mission_t: float | None) -> Group:
        fleet, clock = bridge.fleet, bridge.clock
        vs = sorted(fleet.by_slot, key=lambda v: v.sysid)
        cols = 1 if len(vs) <= 25 else 2 if len(vs) <= 50 else 3
        per = math.ceil(len(vs) / cols) if vs else 0
        now = clock.now()
        tables = []
        for c in range(cols):
            t = Table(box=None, padding=(0, 1), header_style="bold")
            for name, just in (("id", "right"), ("mode", "left"), ("arm", "left"),
                               ("m/s", "right"), ("yaw", "right"), ("link", "right"),
                               ("sp", "right"), ("q%", "right")):
                t.add_column(name, justify=just)
            for v in vs[c * per:(c + 1) * per]:
                vel = fleet.vel[v.slot]
                link_age = now - fleet.t_seen[v.slot]
                sp_age = now - v.setpoint_t
                style = "red" if v.lost else ("green" if v.armed else "")
                t.add_row(str(v.sysid), v.mode[:10], "A" if v.armed else "-",
                          f"{math.hypot(vel[0], vel[1]):.1f}",
                          f"{math.degrees(fleet.yaw[v.slot]) % 360:.0f}",
                          f"{link_age:.1f}" if math.isfinite(link_age) else "-",
                          f"{sp_age:.1f}" if math.isfinite(sp_age) else "-",
                          f"{100 * v.link_quality:.0f}", style=style)
            tables.append(t)
        grid = Table.grid(padding=(0, 3))
        for _ in tables:
            grid.add_column()
        grid.add_row(*tables)
        head = f"flockbridge  {len(vs)} vehicles  "
        head += f"mission t = {mission_t:6.1f} s" if mission_t is not None else "setting up"
        head += f"  setpoints {bridge.controller.sent}"
        return Group(Text(head, style="bold"), grid)
