"""Bridge restart: a bridge started again finds the fleet airborne and resumes.

When the bridge dies mid-flight the vehicles' own timeouts act (ArduPilot GUIDED brakes
and holds after GUID_TIMEOUT, PX4 leaves OFFBOARD after COM_OF_LOSS_T; with a GCS
failsafe enabled they RTL or land after FS_GCS_TIMEOUT / COM_DL_LOSS_T). A bridge
started again with the same arguments discovers the vehicles; if **every** one of them is
armed and airborne (EXTENDED_SYS_STATE in air, or more than ``AIRBORNE_ALT`` m above
home), :func:`resume_t0` says so and the flight sequence skips mode, arming and takeoff
(with this flight's state file, a fleet partly on the ground resumes with the airborne
ones; the grounded ones are left out and reported):

* mission time continues where it was: at the flock start the bridge writes a small
  state file (:func:`save`; its path is a hash of the links, the scenario and the
  sysids, so the same arguments find it) holding the mission's t = 0 on the *vehicles'
  boot clock*; the new bridge maps that onto its own clock through the vehicles'
  ``time_boot_ms`` (median over vehicles). The controller counts the ticks before the
  restart as missed and flies from the current one. Without a state file mission time
  is the vehicles' time since boot (as with ``--airborne``);
* vehicles no longer in their guided mode (held by a timeout or returning by a
  failsafe) are put back in it by :func:`take_over` (PX4: after a setpoint stream).

The state file holds no key and no position: mission start (vehicle boot s), sysids,
scenario name and the wall time it was written (Unix s). It is removed when a flight ends
normally.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["AIRBORNE_ALT", "ResumeState", "state_path", "airborne", "save", "load",
           "clear", "resume_t0", "take_over"]

log = logging.getLogger("gcs")

AIRBORNE_ALT = 1.0
"""A vehicle more than this many m above home counts as airborne, m."""
_IN_AIR = 2  # MAV_LANDED_STATE_IN_AIR


@dataclass(frozen=True)
class ResumeState:
    """What a restarted bridge needs to continue a flight."""

    start_boot: float
    """Mission t = 0 on the vehicles' boot clock (median time since boot), s."""
    sysids: tuple[int, ...]
    """Vehicles of the flight."""
    scenario: str
    """Scenario name."""
    written: float
    """Wall time the state was written, Unix s."""

    def __post_init__(self) -> None:
        from ..errors import GcsConfigError
        if not math.isfinite(self.start_boot):
            raise GcsConfigError("resume start_boot", self.start_boot, "a finite time")


def state_path(urls: list[str], scenario: str, sysids: list[int]) -> Path:
    """Where the state of a flight over ``urls`` with ``scenario`` and ``sysids`` is kept
    (the system temporary directory; ``FLOCKBRIDGE_STATE_DIR`` overrides)."""
    base = Path(os.environ.get("FLOCKBRIDGE_STATE_DIR") or tempfile.gettempdir())
    key = json.dumps([sorted(u for u in urls if not u.endswith(":0")), scenario,
                      sorted(sysids)])
    return base / f"flockbridge-{hashlib.sha1(key.encode()).hexdigest()[:16]}.json"


def airborne(v: Any, alt: float) -> bool:
    """Armed and in the air (landed state, else altitude above home)."""
    return bool(v.armed) and (v.landed_state == _IN_AIR or alt > AIRBORNE_ALT)


def _median_boot(vehicles: list) -> float | None:
    offs = sorted(v.boot_offset for v in vehicles if math.isfinite(v.boot_offset))
    return offs[len(offs) // 2] if offs else None


def save(path: Path, bridge: Any, vehicles: list, t0: float,
         sysids: list[int] | None = None) -> None:
    """Record the flock start ``t0`` (bridge clock s) on the ``vehicles``' boot clock, for
    the flight of ``sysids`` (default: the vehicles')."""
    boot = _median_boot(vehicles)
    if boot is None:
        return
    ids = sorted(sysids if sysids is not None else (v.sysid for v in vehicles))
    state = {"start_boot": t0 - boot, "sysids": ids,
             "scenario": bridge.scenario.name, "written": time.time()}
    try:
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state))
        os.replace(tmp, path)
    except OSError as exc:  # resuming is a convenience: never stop a flight for it
        log.warning("cannot write the resume state %s: %s", path, exc)


def load(path: Path) -> ResumeState | None:
    """The state at ``path``, or None: missing, or unreadable or corrupt (one WARNING
    naming the file and what is wrong with it; the flight starts afresh)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as exc:
        log.warning("cannot read the resume state %s (%s): not resuming from it", path, exc)
        return None
    try:
        d = json.loads(text)
        return ResumeState(float(d["start_boot"]), tuple(int(s) for s in d["sysids"]),
                           str(d["scenario"]), float(d["written"]))
    except (ValueError, KeyError, TypeError) as exc:
        what = f"no {exc}" if isinstance(exc, KeyError) else f"{type(exc).__name__}: {exc}"
        log.warning("the resume state %s is corrupt (%s): not resuming from it", path, what)
        return None


def clear(path: Path) -> None:
    """Remove the state (a flight that ended normally)."""
    try:
        path.unlink()
    except OSError:
        pass


def resume_t0(bridge: Any, vehicles: list, path: Path) -> tuple[float, list] | None:
    """(flock start on the bridge's clock, the vehicles to fly) of a restarted bridge, or
    None (fly the whole sequence).

    Every vehicle armed and airborne: resume them all. Some airborne and the rest on the
    ground, with the resume state of this flight (same sysids and scenario): resume the
    airborne ones and leave the grounded ones out (a failsafe or a pilot landed them; a
    takeoff into a flock already flying is not attempted), each reported. Some airborne
    without that state: not a restart of this flight; None (a warning)."""
    alts = bridge.fleet.alt
    up = [v for v in vehicles if airborne(v, float(alts[v.slot]))]
    log.debug("resume check: %s", [(v.sysid, v.armed, v.landed_state,
                                    round(float(alts[v.slot]), 1))
                                  for v in vehicles])
    if not up:
        return None
    state = load(path)
    ours = state is not None and sorted(state.sysids) == sorted(v.sysid for v in vehicles) \
        and state.scenario == bridge.scenario.name
    down = [v for v in vehicles if v not in up]
    if down and not ours:
        log.warning("%d of %d vehicles are already airborne and there is no resume state "
                    "of this flight: not resuming", len(up), len(vehicles))
        return None
    boot = _median_boot(up)
    if boot is None:
        t0, how = bridge.clock.now(), "mission time restarts (no vehicle time)"
    elif ours:
        t0, how = boot + state.start_boot, f"mission time from {path}"
    else:
        t0, how = boot, "mission time = the vehicles' time since boot (no resume state)"
    for v in down:
        bridge.fleet.event("grounded", v.sysid, f"vehicle {v.sysid} is on the ground: left "
                           "out of the resumed flight", "warning")
    bridge.fleet.event("resume", 0, f"{len(up)} vehicles already armed and airborne: "
                       f"resuming at t = {bridge.clock.now() - t0:.1f} s without arming or "
                       f"takeoff ({how})", "warning")
    return t0, up


async def take_over(bridge: Any, vehicles: list) -> None:
    """Put every vehicle back in its guided mode (after a timeout or a failsafe)."""
    await bridge.set_modes(vehicles, "guided")
