"""``python -m gcs.measure.live``: the live rows of docs/results.md, each a real ``gcs`` flight.

Each row is one command a user can type (``gcs --sitl N ...``), flown here as a process
exactly as shown, plus ``--json --no-record --quiet`` (the summary as one JSON line, no
recording, no live table), in lockstep (``gcs --sitl``'s default: a busy machine slows the
flight and never changes it). The bridge's JSON summary gives the row's cells:

* CTOHA s, CTOYA s: mission s from which every UAV stays within V^l of the desired speed
  (phi^l of the desired yaw) to the end (``never``: not before the end), the bridge's own
  samples;
* closest pair m: the bridge's closest pair over the flock phase / the simulator's over
  its whole run (its truth, the ``sim`` figures of the summary, takeoff included);
* collisions: pairs closer than D_II in the bridge's samples / contacts the simulator
  counted;
* flew / landed: vehicles that flew the flock phase / that landed and disarmed;
* wall s: wall seconds of the flock phase (machine dependent, never compared).

``--write PATH`` writes the table as the generated block ``live`` of PATH
(:func:`planner.docblocks.write_block`: its stamp names this command and the commit);
``tests/test_docs_live.py`` re-flies the 5-vehicle row through :func:`measure` and fails
when the block's figures are no longer what the code flies.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Row", "ROWS", "COLUMNS", "STRAIGHT_TOML", "LiveError", "fly_gcs", "cells",
           "measure", "table", "same_flight_note", "main"]

REPO = Path(__file__).resolve().parents[2]
"""The checkout the flights run in (relative model paths are resolved from it)."""

BLOCK = "live"
"""The name of the generated block in docs/results.md."""

STRAIGHT_TOML = (
    'name = "short"\nt_max = 20.0\nts = 0.5\n'
    'obstacles = [[400.0, 40.0, 5.0]]\n[start]\nkind = "fixed"\n'
    'positions = [[22.0, 108.0], [25.6, 114.5], [24.7, 117.0], [10.5, 113.9], '
    '[8.5, 120.7]]\nvelocities = [[10.0, 0.0]]\n'
    '[[phases]]\nmode = "track"\ndcore = { kind = "constant", deg = 0.0 }\n')
"""``straight.toml``: paper-5's five UAVs tracking north for 20 s (t_max s, ts s, positions
m North/East, velocities m/s), the scenario of tests/test_live_convergence.py
(``flight_files.short_scenario(20.0, sine=False)``; a test checks they are equal)."""

COLUMNS = ("command", "CTOHA s", "CTOYA s", "closest pair m (bridge / simulator)",
           "collisions (bridge / simulator)", "flew / landed", "wall s")
"""The table's headers; every column but ``wall s`` is deterministic in lockstep."""

INTRO = ("Each row is the command shown, flown as a process in lockstep with `--json "
         "--no-record --quiet`. Closest pair: the bridge's over the flock phase / the "
         "simulator's over its whole run, takeoff included; collisions: pairs below D_II "
         "in the bridge's samples / contacts the simulator counted; wall s: the flock "
         "phase's. `straight.toml`: paper-5's five UAVs tracking north for 20 s, the "
         "scenario of tests/test_live_convergence.py (written by gcs/measure/live.py).")
"""The block's first paragraph, under the stamp."""

FLIGHT_TIMEOUT_S = 1800.0
"""Wall s one flight may take (the real-time 49-vehicle flight takes about 250 s idle)."""


class LiveError(RuntimeError):
    """A flight that gave no summary, or a row that cannot be measured."""


@dataclass(frozen=True)
class Row:
    """One row: ``argv`` are gcs's arguments as shown (``{seed}`` stands for each of
    ``seeds``, ``{straight}`` for the path of :data:`STRAIGHT_TOML`); ``note`` follows the
    command in its cell."""

    key: str
    argv: tuple[str, ...]
    seeds: tuple[int, ...] = ()
    note: str = ""

    def command(self) -> str:
        """The command cell: the command as a user types it, then the note."""
        shown = " ".join("S" if a == "{seed}" else "straight.toml" if a == "{straight}"
                         else a for a in self.argv)
        return f"`gcs {shown}`" + (f", {self.note}" if self.note else "")

    def flights(self, straight: Path) -> list[list[str]]:
        """The gcs argument lists this row flies, one per seed (or one)."""
        def fill(seed: int | None) -> list[str]:
            return [str(seed) if a == "{seed}" else str(straight) if a == "{straight}"
                    else a for a in self.argv]
        return [fill(s) for s in self.seeds] if self.seeds else [fill(None)]


_HELD = tuple(range(1000, 1010))
_ROWS = (
    Row("paper-5", ("--sitl", "5", "--scenario", "paper-5", "--speedup", "10"),
        note="from the ground"),
    Row("paper-49", ("--sitl", "49", "--speedup", "10"), note="the main job at x10"),
    Row("paper-49-real", ("--sitl", "49"), note="the main job at real time"),
    Row("held-out", ("--sitl", "5", "--scenario", "train", "--seed", "{seed}", "--airborne",
                     "--speedup", "10"),
        seeds=_HELD, note=f"S = {_HELD[0]}-{_HELD[-1]} (the held-out starts)"),
    Row("straight", ("--sitl", "5", "--scenario", "{straight}", "--airborne", "--speedup",
                     "4"), note="20 s straight tracking"),
    Row("straight-paper", ("--sitl", "5", "--scenario", "{straight}", "--airborne",
                           "--speedup", "4", "--model", "planner/models/paper-k5.pt"),
        note="the same, the paper's network"),
)
ROWS: dict[str, Row] = {r.key: r for r in _ROWS}
"""The live rows by key, in the table's order."""


def fly_gcs(argv: Sequence[str], timeout: float = FLIGHT_TIMEOUT_S) -> dict:
    """Fly ``gcs ARGV --json --no-record --quiet`` as a process in the checkout; returns
    its JSON summary (non-finite figures are None). Raises :class:`LiveError` when it
    printed none (its last stderr line named)."""
    cmd = [sys.executable, "-m", "gcs", *argv, "--json", "--no-record", "--quiet"]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO)
    except subprocess.TimeoutExpired:
        raise LiveError(f"gcs {' '.join(argv)}: no summary within {timeout:g} s") from None
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        last = (res.stderr.strip().splitlines() or ["no output"])[-1]
        raise LiveError(f"gcs {' '.join(argv)}: exit {res.returncode}: {last}")
    return json.loads(lines[-1])


def _s(x: float | None) -> str:
    """A settling time, s, as the docs print it (None or inf: never)."""
    return "never" if x is None or math.isinf(x) else f"{x:.1f}"


def _span(values: list[float | None], total: int) -> str:
    """Settling times of several flights: their range and how many settled."""
    done = sorted(v for v in values if v is not None and math.isfinite(v))
    if not done:
        return f"never (0 of {total} settle)"
    span = _s(done[0]) if done[0] == done[-1] else f"{_s(done[0])}-{_s(done[-1])}"
    return f"{span} ({len(done)} of {total} settle)"


def _m(x: float | None) -> str:
    """A distance, m, to the centimetre (None: no figure)."""
    return "-" if x is None else f"{x:.2f}"


def cells(summaries: Sequence[dict]) -> dict[str, str]:
    """The row's cells (all :data:`COLUMNS` but ``command``) of one flight's summary, or
    of several (the held-out starts: ranges, the worst pair, sums)."""
    if not summaries:
        raise LiveError("a row needs at least one flight")
    sim = [s.get("sim") or {} for s in summaries]
    bridge_min = [s["min_distance_m"] for s in summaries if s.get("min_distance_m") is not None]
    sim_min = [x["min_distance_m"] for x in sim if x.get("min_distance_m") is not None]
    closest = f"{_m(min(bridge_min, default=None))} / {_m(min(sim_min, default=None))}"
    hits = sum(s.get("collisions") or 0 for s in summaries)
    contacts = sum(x.get("collisions") or 0 for x in sim)
    out = {"collisions (bridge / simulator)": f"{hits} / {contacts}",
           "flew / landed": f"{sum(len(s['flew']) for s in summaries)} / "
                            f"{sum(len(s['landed']) for s in summaries)}",
           "wall s": f"{sum(s.get('wall_s') or 0.0 for s in summaries):.0f}"}
    if len(summaries) == 1:
        out["CTOHA s"], out["CTOYA s"] = _s(summaries[0]["ctoha_s"]), _s(summaries[0]["ctoya_s"])
        out["closest pair m (bridge / simulator)"] = closest
    else:
        n = len(summaries)
        out["CTOHA s"] = _span([s["ctoha_s"] for s in summaries], n)
        out["CTOYA s"] = _span([s["ctoya_s"] for s in summaries], n)
        out["closest pair m (bridge / simulator)"] = f"worst {closest}"
    return out


def measure(key: str, progress: bool = False) -> dict[str, str]:
    """Fly row ``key`` of :data:`ROWS` (every seed of it); returns its cells, by
    :data:`COLUMNS` header."""
    if key not in ROWS:
        raise LiveError(f"no live row {key!r} (rows: {', '.join(ROWS)})")
    row = ROWS[key]
    with tempfile.TemporaryDirectory(prefix="flockbridge-live-") as tmp:
        straight = Path(tmp) / "straight.toml"
        straight.write_text(STRAIGHT_TOML, encoding="utf-8")
        summaries = []
        for argv in row.flights(straight):
            started = time.monotonic()
            summaries.append(fly_gcs(argv))
            if progress:
                print(f"live: {key}: gcs {' '.join(argv)}: "
                      f"{time.monotonic() - started:.0f} s wall", file=sys.stderr, flush=True)
    return {"command": row.command(), **cells(summaries)}


def table(rows: Sequence[dict[str, str]]) -> str:
    """The rows as a Markdown table under :data:`COLUMNS`."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(r[c] for c in COLUMNS) + " |" for r in rows]
    return "\n".join(lines)


def same_flight_note(measured: dict[str, dict[str, str]]) -> str | None:
    """Whether the main job flew the same at real time as at x10 (every column but the
    command and wall s equal), as a sentence; None unless both rows were flown."""
    fast, real = measured.get("paper-49"), measured.get("paper-49-real")
    if fast is None or real is None:
        return None
    differ = [c for c in COLUMNS[1:-1] if fast[c] != real[c]]
    walls = f"{real['wall s']} s wall against {fast['wall s']} s"
    if not differ:
        return (f"`gcs --sitl 49` at real time and at `--speedup 10` gave the same figures "
                f"({walls}): in lockstep the speedup changes the wall time, not the flight.")
    return (f"`gcs --sitl 49` at real time and at `--speedup 10` differ in "
            f"{', '.join(differ)} ({walls}).")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2
        print(f"gcs.measure.live: error: {message}", file=sys.stderr)
        sys.exit(2)


def main(argv: Sequence[str] | None = None) -> int:
    """Fly the rows, print the table (and write the block); 0 when every vehicle flew."""
    argv = list(sys.argv[1:] if argv is None else argv)
    p = _Parser(prog="python -m gcs.measure.live", description=__doc__.splitlines()[0])
    p.add_argument("--write", metavar="PATH", help="write the table as block 'live' of PATH "
                   "(docs/results.md)")
    p.add_argument("--rows", nargs="+", choices=list(ROWS), default=list(ROWS),
                   metavar="ROW", help=f"rows to fly (default all: {' '.join(ROWS)})")
    args = p.parse_args(argv)
    if args.write and not Path(args.write).is_file():
        p.error(f"--write {args.write}: no such file")
    from planner.docblocks import commit_of, write_block
    commit = commit_of(REPO)  # the code the flights start from, not where the run ends
    try:
        measured = {key: measure(key, progress=True) for key in args.rows}
    except LiveError as exc:
        print(f"gcs.measure.live: error: {exc}", file=sys.stderr)
        return 2
    text = table([measured[k] for k in args.rows])
    note = same_flight_note(measured)
    print(text + (f"\n\n{note}" if note else ""))
    if args.write:
        body = f"{INTRO}\n\n{text}" + (f"\n\n{note}" if note else "")
        write_block(args.write, BLOCK, body, "python -m gcs.measure.live " + " ".join(argv),
                    commit)
    complete = all(r["flew / landed"].split(" / ")[0] == str(_vehicles(ROWS[k]))
                   for k, r in measured.items())
    return 0 if complete else 1


def _vehicles(row: Row) -> int:
    """Vehicles a row should have flown (the --sitl count times its flights)."""
    return int(row.argv[row.argv.index("--sitl") + 1]) * max(1, len(row.seeds))


if __name__ == "__main__":
    sys.exit(main())
