"""Logs a person can read: what the bridge is doing, in a line every few seconds.

* **Phases** (discovered, streams, armed, airborne, flocking, landing, landed) and the
  flight's progress go to the ``gcs.record.progress`` logger; :func:`enable` turns it on at INFO
  when no live table is shown (output not a terminal, or ``--quiet``), so a flight logged
  to a file says what it does instead of nothing until the summary.
* **Refusals while arming**: a vehicle not ready yet refuses on every retry (ArduPilot's
  "PreArm: Need Position Estimate" for ~45 s, PX4's "Arming denied: ...") and repeats its
  reasons in STATUSTEXTs. :class:`RefusalLog` counts each (vehicle, reason) and lets each
  reason through once per group of vehicles, at INFO: the vehicles that give the same
  reason within ``group_window`` s share one line ("vehicles 1-5: Arm: Need Alt
  Estimate"); :meth:`RefusalLog.summary` keeps every reason with its vehicles and count
  for the flight's summary. The ERROR is the bridge's "vehicle N will not fly" when it
  gives up.
* **The wait to arm**: one line every few seconds (:func:`wait_line`), e.g. "waiting for 5
  vehicles to be ready to arm: 0/5, 12 s, Need Position Estimate".
* **Pairs too close** (:class:`PairWatch`): each pair once when it comes closer than D_II.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Container
from typing import Any

import numpy as np

__all__ = ["PROGRESS", "PHASES", "enable", "reason_of", "RefusalLog", "wait_line", "arm_wait",
           "watch_tick", "poll_progress", "FlightProgress", "PairWatch", "pair_distances",
           "closest_pairs",
           "log_event"]

PROGRESS = logging.getLogger("gcs.record.progress")
"""Phases, the wait to arm, flight progress and first refusals (INFO)."""

PHASES = frozenset({"discovered-all", "streams", "armed-all", "airborne", "flock",
                    "landing", "landed-all", "resume", "abort"})
"""Event kinds that mark a phase of the flight sequence."""

_PREFIXES = ("PreArm: ", "Arm: ", "Arming denied: ")

STALE = "(left out of the plan)"
"""The reason :func:`log_event` counts a vehicle going stale under (not a refusal)."""

log = logging.getLogger("gcs")


def enable(on: bool = True) -> None:
    """Progress lines at INFO (on) or at the ``gcs`` logger's level (off)."""
    PROGRESS.setLevel(logging.INFO if on else logging.NOTSET)


def reason_of(text: str) -> str:
    """The reason in a refusal: "PreArm: Need Position Estimate" and "Arm: Need Position
    Estimate" are both "Need Position Estimate"; other texts are returned stripped."""
    text = text.strip()
    for prefix in _PREFIXES:
        if text.startswith(prefix):
            return text[len(prefix):].strip()
    return text


class RefusalLog:
    """Counts refusals per (vehicle, reason) and groups their first lines by reason.

    ``name_ids`` writes a set of sysids for a line ("1-5, 7"); ``group_window`` is how long
    (s of mission clock) a reason's first line waits for other vehicles giving it too.
    """

    def __init__(self, name_ids: Callable[[Any], str] | None = None,
                 group_window: float = 2.0) -> None:
        self.counts: Counter = Counter()
        """(sysid, reason) -> times heard."""
        self.latest: dict[int, str] = {}
        """sysid -> the reason it gave last."""
        self.texts: dict[str, str] = {}
        """reason -> the text it was first heard as ("Arm: Need Alt Estimate")."""
        self.name_ids = name_ids or (lambda ids: ", ".join(str(i) for i in sorted(ids)))
        self.group_window = group_window
        self._pending: dict[str, tuple[float, list[int], str]] = {}
        """A line waiting for its group: text -> (first heard, sysids, the line's tail)."""

    def note(self, sysid: int, text: str) -> bool:
        """Count ``text`` (a STATUSTEXT or a refusal's reason) for ``sysid``; True the
        first time this vehicle gives this reason."""
        key = (sysid, reason_of(text))
        self.counts[key] += 1
        self.latest[sysid] = key[1]
        self.texts.setdefault(key[1], text.strip())
        return self.counts[key] == 1

    def hold(self, sysid: int, text: str, t: float, tail: str = "") -> None:
        """Hold the first line of ``sysid``'s ``text`` (at clock time ``t``) to be said once
        for every vehicle that gives the same text within ``group_window``; ``tail`` ends
        the line."""
        held = self._pending.get(text)
        if held is not None and t - held[0] >= self.group_window:
            self.flush(t)  # its window has passed: said, and this vehicle starts a new one
        first, ids, _ = self._pending.setdefault(text, (t, [], tail))
        if sysid not in ids:
            ids.append(sysid)

    def flush(self, t: float | None = None) -> list[str]:
        """The held lines whose window has passed at clock time ``t`` (every held line when
        ``t`` is None), each said at INFO on the progress logger; returns them."""
        lines = []
        for text, (first, ids, tail) in list(self._pending.items()):
            if t is not None and t - first < self.group_window:
                continue
            del self._pending[text]
            who = f"vehicle {ids[0]}" if len(ids) == 1 else f"vehicles {self.name_ids(ids)}"
            lines.append(f"{who}: {text}{tail}")
            PROGRESS.info("%s", lines[-1])
        return lines

    def summary(self) -> list[dict[str, Any]]:
        """Every reason heard, most vehicles first: {"reason": its first text, "vehicles":
        the sysids giving it, "times": how often it was heard in all}."""
        by: dict[str, list[int]] = {}
        times: Counter = Counter()
        for (sysid, reason), n in self.counts.items():
            if reason == STALE:
                continue
            by.setdefault(reason, []).append(sysid)
            times[reason] += n
        return [{"reason": self.texts.get(r, r), "vehicles": sorted(ids), "times": times[r]}
                for r, ids in sorted(by.items(), key=lambda kv: (-len(kv[1]), kv[0]))]

    def common(self, sysids: list[int]) -> str | None:
        """The latest reason most of ``sysids`` give (None if none gave one)."""
        reasons = Counter(self.latest[s] for s in sysids if s in self.latest)
        return reasons.most_common(1)[0][0] if reasons else None


def wait_line(total: int, ready: int, elapsed: float, reason: str | None) -> str:
    """"waiting for 5 vehicles to be ready to arm: 0/5, 12 s, Need Position Estimate"."""
    noun = "vehicle" if total == 1 else "vehicles"
    line = f"waiting for {total} {noun} to be ready to arm: {ready}/{total}, {elapsed:.0f} s"
    return f"{line}, {reason}" if reason else line


def pair_distances(pos: np.ndarray) -> np.ndarray:
    """(N, N) distances between the rows of ``pos`` (N, 2), m; inf on the diagonal."""
    pos = np.asarray(pos, dtype=float)
    d = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
    d[np.arange(len(pos)), np.arange(len(pos))] = np.inf
    return d


def closest_pairs(pos: np.ndarray, d: float) -> tuple[float, list[tuple[int, int, float]]]:
    """(the smallest distance between two rows of ``pos`` (N, 2) m, inf for fewer than
    two; every pair (i < j, m) closer than ``d`` m, by (i, j)): what :func:`pair_distances`
    gives, from a k-d tree (linear in N: at 1000 vehicles the (N, N) matrix was a sixth
    of the tick). Distances are ``hypot`` as there; a non-finite row takes the matrix."""
    pos = np.asarray(pos, dtype=float).reshape(-1, 2)
    n = len(pos)
    if n < 2:
        return math.inf, []
    if not np.isfinite(pos).all():
        dist = pair_distances(pos)
        i, j = np.nonzero(np.triu(dist < d, 1))
        return float(dist.min()), [(a, b, float(dist[a, b]))
                                   for a, b in zip(i.tolist(), j.tolist(), strict=True)]
    from scipy.spatial import cKDTree
    tree = cKDTree(pos)
    _, nn = tree.query(pos, k=2)
    other = np.where(nn[:, 0] == np.arange(n), nn[:, 1], nn[:, 0])  # coincident rows
    gap = pos[other] - pos
    closest = float(np.hypot(gap[:, 0], gap[:, 1]).min())
    cand = tree.query_pairs(d * (1.0 + 1e-9) + 1e-9, output_type="ndarray")
    out = []
    if len(cand):
        cand = cand[np.lexsort((cand[:, 1], cand[:, 0]))]
        g = pos[cand[:, 1]] - pos[cand[:, 0]]
        m = np.hypot(g[:, 0], g[:, 1])
        keep = m < d
        out = [(a, b, float(x)) for (a, b), x in zip(cand[keep].tolist(), m[keep].tolist(),
                                                     strict=True)]
    return closest, out


class FlightProgress:
    """One line every ``every`` wall seconds of the flock phase: mission time, vehicles,
    the smallest distance between two of them and the tick latency since the last line."""

    def __init__(self, duration: float, every: float = 5.0,
                 wall: Callable[[], float] = time.monotonic) -> None:
        self.duration = duration
        """Flock-phase length, s."""
        self.every = every
        """Wall seconds between two lines."""
        self.wall = wall
        self._last = wall()
        self._min = math.inf
        self._latency: list[float] = []
        self._vehicles = 0

    def tick(self, t: float, vehicles: int, min_distance: float,
             latency_s: float) -> str | None:
        """Account for one tick; the line when one is due, else None."""
        self._min = min(self._min, min_distance)
        if math.isfinite(latency_s):
            self._latency.append(latency_s)
        self._vehicles = vehicles
        return self.poll(t)

    def poll(self, t: float) -> str | None:
        """The line when one is due at mission time ``t`` (also between ticks: a phase in
        which no vehicle is fresh still gets its lines), else None."""
        now = self.wall()
        if now - self._last < self.every:
            return None
        self._last = now
        lat = np.asarray(self._latency) * 1e3
        lat_text = (f"tick latency median {np.median(lat):.1f} ms, max {lat.max():.1f} ms"
                    if lat.size else f"no tick in the last {self.every:g} s")
        dist = f"{self._min:.2f} m" if math.isfinite(self._min) else "-"
        self._min, self._latency = math.inf, []
        return (f"t = {t:.1f} of {self.duration:g} s: {self._vehicles} vehicles, "
                f"min distance {dist}, {lat_text}")


class PairWatch:
    """Pairs closer than ``d``: each reported once when it closes in, again only after
    it has opened beyond ``d`` and closed in once more."""

    def __init__(self, d: float) -> None:
        self.d = d
        """Distance below which a pair counts as a collision, m (D_II)."""
        self.close: set[tuple[int, int]] = set()
        """Sysid pairs (a < b) closer than ``d`` at the last update."""

    def update(self, sysids: list[int], dist: np.ndarray) -> list[tuple[int, int, float]]:
        """The pairs that came closer than ``d`` since the last update: (a, b, m), from the
        (N, N) distances ``dist`` (:func:`pair_distances`)."""
        i, j = np.nonzero(np.triu(dist < self.d, 1))
        return self.update_pairs(sysids, [(a, b, float(dist[a, b])) for a, b
                                          in zip(i.tolist(), j.tolist(), strict=True)])

    def update_pairs(self, sysids: list[int], pairs: list[tuple[int, int, float]]
                     ) -> list[tuple[int, int, float]]:
        """:meth:`update` from the rows (i, j, m) closer than ``d`` (:func:`closest_pairs`)."""
        now = {}
        for a, b, m in pairs:
            sa, sb = sorted((sysids[a], sysids[b]))
            now[(sa, sb)] = m
        new = [(a, b, m) for (a, b), m in sorted(now.items()) if (a, b) not in self.close]
        self.close = set(now)
        return new


def log_event(ev: Any, refusals: RefusalLog, arming: Container[int]) -> bool:
    """Log one fleet event; False (nothing logged) for a refusal this vehicle gave
    already while it retries to arm (the caller leaves it out of the recording too)."""
    if ev.kind in PHASES:
        refusals.flush()  # what was held before the phase is said before it
        PROGRESS.info("%s", ev.text)
        return True
    refusals.flush(ev.t)  # the lines held whose window has passed, before this one
    if ev.kind == "statustext":
        if ev.level == "info":
            log.debug("%s", ev.text)
            return True
        text = ev.text.split(": ", 1)[-1]
        if ev.sysid in arming or text.startswith(_PREFIXES):  # not ready yet (ArduPilot
            if not refusals.note(ev.sysid, text):  # repeats PreArm every 30 s): once
                return False
            refusals.hold(ev.sysid, text, ev.t, " (not ready to arm; retrying, repeats "
                          "not shown)")
            return True
    if ev.kind == "stale" and not refusals.note(ev.sysid, STALE):
        log.debug("%s", ev.text)  # a vehicle going stale again and again: one WARN in the
        return True  # log (every time in the recording)
    level = {"info": logging.INFO, "warning": logging.WARNING}.get(ev.level, logging.ERROR)
    log.log(level, "%s", ev.text)
    return True


async def arm_wait(bridge: Any, vehicles: list, every: float = 5.0) -> None:
    """While ``bridge``'s vehicles retry to arm: a line every ``every`` wall s (how many
    are armed, for how long, the reason most give); then the "armed-all" phase."""
    import asyncio
    loop = asyncio.get_running_loop()
    start, next_line = bridge.clock.now(), loop.time() + every
    while True:
        await asyncio.sleep(0.1)  # the vehicles' arming calls have registered by now
        if not bridge.arming:
            break
        bridge.refusals.flush(bridge.clock.now())
        if loop.time() >= next_line:
            next_line += every
            ready = _armed(bridge, vehicles)
            PROGRESS.info("%s", wait_line(len(vehicles), ready, bridge.clock.now() - start,
                                          bridge.refusals.common(sorted(bridge.arming))))
    armed = _armed(bridge, vehicles)
    bridge.fleet.event("armed-all", 0, f"armed: {armed} of {len(vehicles)} vehicles after "
                       f"{bridge.clock.now() - start:.0f} s")


def _armed(bridge: Any, vehicles: list) -> int:
    """Vehicles done arming without a failure (their HEARTBEAT may not say so yet)."""
    return sum(1 for v in vehicles if v.sysid not in bridge.arming
               and bridge.reports[v.sysid].failure is None)


def poll_progress(bridge: Any) -> None:
    """Between ticks (the bridge's watch loop): the progress line if one is due."""
    if bridge.progress is None or not bridge.controller.running or \
            not PROGRESS.isEnabledFor(logging.INFO):
        return
    line = bridge.progress.poll(bridge.clock.now() - bridge.t0)
    if line:
        PROGRESS.info("%s", line)


def watch_tick(bridge: Any, k: int, t: float, data: Any) -> None:
    """After tick ``k`` (``data`` its :class:`gcs.record.flightlog.TickRecord`): pairs closer
    than D_II (an ERROR event each), the tick's minimum distance into
    ``data.min_distance`` (the recording uses it) and the progress line when one is
    due."""
    pos = data.positions
    data.min_distance, close = closest_pairs(pos, bridge.pairs.d)
    ids = data.sysids
    for a, b, m in bridge.pairs.update_pairs(ids, close):
        bridge.fleet.event("collision", a, f"vehicles {a} and {b} {m:.2f} m apart at "
                           f"t = {t:.1f} s (closer than D_II = {bridge.pairs.d:g} m)", "error")
    if bridge.progress is not None and PROGRESS.isEnabledFor(logging.INFO):
        fl = bridge.controller.log
        latency = float(fl.latency[k]) if fl is not None and k < len(fl.latency) else math.nan
        line = bridge.progress.tick(t, len(ids), data.min_distance, latency)
        if line:
            PROGRESS.info("%s", line)
