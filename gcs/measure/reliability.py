"""``python -m gcs.measure.reliability``: fly scenarios over degraded links, print the table.

Each level is one ``gcs --sitl N`` flight (the simulator as a subprocess on 127.0.0.1)
with the simulator's fault hooks (``--loss P``: each packet dropped with probability P,
each way; ``--latency MS``: one-way delay, simulated ms); the figures are the bridge's
JSON summary: CTOHA, CTOYA (s, over the vehicles present at every tick), minimum
inter-UAV distance (the bridge's tick samples, and the simulator's truth: 3-D, every
physics step) and obstacle clearance (m), pairs below D_II = 2 m, collisions the
simulator detected (bodies closer than 2 m, or touching an obstacle), link losses, the
prediction's residual (99th percentile, m: how well the bridge knew where each vehicle
was going, ``gcs.control.loop.FlockController._residual``), and whether the flight
completed (exit 0, every vehicle flew the flock phase to its end and landed). CTOHA,
CTOYA and the distances are over the vehicles present at every tick (the bridge's
summary): "-" when no vehicle was (each was left out of some tick).

```
python -m gcs.measure.reliability                                   # paper-5, the default levels
python -m gcs.measure.reliability --scenario paper-49 --count 49    # speedup 4, the default
python -m gcs.measure.reliability --level 0.3:200                   # LOSS:LATENCY_MS
python -m gcs.measure.reliability --speedup 10 --write docs/reliability.md
python -m gcs.measure.reliability --residual --write docs/sim.md
```

``--write PATH`` writes the table as a generated block of PATH
(:func:`planner.docblocks.write_block`, stamped with the command and the commit), named
``reliability-SCENARIO`` unless ``--block`` names it. Every figure of the table is the
lockstep flight's (``gcs --sitl``'s default), the same on an idle or a loaded machine
and at any speedup; ``tests/test_docs_figures.py`` flies paper-5's clean level again and
compares.

``--residual`` flies instead paper-5 on a clean link on each airframe (``arducopter``, the
default, and ``ideal``), from the ground and airborne, and tabulates the prediction
residual's 99th percentile (docs/sim.md's block ``residual``).

Only :func:`main` exits; a bad flag prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

from ..errors import GcsConfigError

__all__ = ["Level", "LEVELS", "AIRFRAMES", "RESIDUAL_BLOCK", "fly_level", "table",
           "residual_rows", "residual_table", "main"]


@dataclass(frozen=True)
class Level:
    """One link condition."""

    loss: float = 0.0
    """Packet loss probability each way, [0, 1)."""
    latency_ms: float = 0.0
    """One-way latency, simulated ms."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.loss) and 0.0 <= self.loss < 1.0):
            raise GcsConfigError("--level", self.loss, "a loss in [0, 1)")
        if not (math.isfinite(self.latency_ms) and 0.0 <= self.latency_ms <= 10_000):
            raise GcsConfigError("--level", self.latency_ms, "a latency 0 to 10000 ms")

    @property
    def label(self) -> str:
        """"10 % loss, 200 ms" style name."""
        parts = []
        if self.loss:
            parts.append(f"{self.loss * 100:g} % loss")
        if self.latency_ms:
            parts.append(f"{self.latency_ms:g} ms")
        return ", ".join(parts) or "clean"

    def sim_args(self) -> list[str]:
        """The simulator flags of this level."""
        return [f"--sim-arg=--loss={self.loss:g}", f"--sim-arg=--latency={self.latency_ms:g}"]


LEVELS = (Level(), Level(0.1), Level(0.3), Level(0.0, 200.0), Level(0.3, 200.0))
"""The default levels: clean, 10 % and 30 % loss, 200 ms, 30 % loss with 200 ms."""


def fly_level(level: Level, scenario: str, count: int, speedup: float,
              extra: Sequence[str] = (), timeout: float = 900.0,
              airborne: bool = True) -> dict:
    """Fly one level (``airborne``: from the scenario's initial state in the air, else from
    the ground); returns the bridge's summary plus ``command``, ``exit`` and
    ``completed``."""
    cmd = [sys.executable, "-m", "gcs", "--sitl", str(count), "--scenario", scenario,
           "--speedup", f"{speedup:g}", *(["--airborne"] if airborne else []),
           "--no-record", "--json", "--quiet", *level.sim_args(), *extra]
    t0 = time.monotonic()
    load_before = _load()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    out: dict = json.loads(lines[-1]) if lines else {}
    out["exit"] = res.returncode
    # the machine's 1-minute load average before and after: in lockstep it changes only the
    # wall time; a --no-lockstep flight at speedup K sees every stall K times longer
    out["load_before"], out["load_after"] = load_before, _load()
    out["wall_total_s"] = time.monotonic() - t0
    out["command"] = " ".join(["gcs", *cmd[3:]])
    if not lines:
        out["error"] = (res.stderr.strip().splitlines() or ["(no output)"])[-1]
    from planner.scenario import load_scenario
    t_max = load_scenario(scenario).t_max
    out["t_max"] = t_max
    out["completed"] = bool(res.returncode == 0 and out.get("flew")
                            and len(out["flew"]) == count and not out.get("interrupted")
                            and len(out.get("landed") or ()) == count)
    return out


def _load() -> float | None:
    """The 1-minute load average (None where the system has none)."""
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def _f(x: object, digits: int = 1) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return "inf" if math.isinf(x) else f"{x:.{digits}f}"
    return str(x)


def table(rows: list[tuple[Level, dict]]) -> str:
    """A markdown table of the flights."""
    head = ("| link | completed | CTOHA s | CTOYA s | min dist m | sim min dist m | "
            "min clearance m | pairs < 2 m | sim collisions | link losses | "
            "min link quality | residual p99 m |")
    out = [head, "|" + "---|" * 12]
    for level, s in rows:
        sim = s.get("sim") or {}
        out.append(
            f"| {level.label} | {'yes' if s.get('completed') else 'NO'} | "
            f"{_f(s.get('ctoha_s'))} | {_f(s.get('ctoya_s'))} | "
            f"{_f(s.get('min_distance_m'), 2)} | {_f(sim.get('min_distance_m'), 2)} | "
            f"{_f(s.get('min_clearance_m'), 2)} | "
            f"{_f(s.get('collisions'))} | {_f(sim.get('collisions'))} | "
            f"{_f(s.get('link_losses'))} | {_f(s.get('link_quality_min'), 2)} | "
            f"{_f(s.get('prediction_residual_m_p99'), 2)} |")
    return "\n".join(out)


AIRFRAMES = ("arducopter", "ideal")
"""The airframes of the residual table: ArduCopter's GUIDED response (the default of
``--autopilot ardupilot``) and the paper's eq 1."""

RESIDUAL_BLOCK = "residual"
"""The name of the residual table's generated block (docs/sim.md)."""


def residual_rows(speedup: float = 10.0, progress: bool = False) -> list[dict]:
    """paper-5 on a clean link, from the ground and airborne, on each of :data:`AIRFRAMES`:
    one dict a start, ``start`` and each airframe's ``prediction_residual_m_p99``."""
    rows = []
    for airborne in (False, True):
        row: dict = {"start": "airborne" if airborne else "from the ground"}
        for airframe in AIRFRAMES:
            s = fly_level(Level(), "paper-5", 5, speedup, [f"--sim-arg=--airframe={airframe}"],
                          airborne=airborne)
            row[airframe] = s.get("prediction_residual_m_p99")
            row[f"{airframe}_completed"] = s["completed"]
            if progress:
                print(f"# {row['start']}, {airframe}: {s['command']} -> exit {s['exit']}, "
                      f"{s['wall_total_s']:.0f} s wall", file=sys.stderr, flush=True)
        rows.append(row)
    return rows


def residual_table(rows: list[dict]) -> str:
    """The residual rows as a markdown table (p99 in m, 4 decimals; the ratio
    arducopter / ideal)."""
    out = ["| start | " + " | ".join(f"{a} p99 m" for a in AIRFRAMES) + " | ratio |",
           "|" + "---|" * (len(AIRFRAMES) + 2)]
    for r in rows:
        a, i = (r.get(k) for k in AIRFRAMES)
        ratio = f"{a / i:.2f}" if a is not None and i else "-"
        out.append(f"| {r['start']} | {_f(a, 4)} | {_f(i, 4)} | {ratio} |")
    return "\n".join(out)


def _level(text: str) -> Level:
    loss, _, lat = text.partition(":")
    try:
        return Level(float(loss), float(lat or 0.0))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LOSS[:LATENCY_MS], got {text!r}") from None
    except GcsConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        print(f"gcs.measure.reliability: error: {message}", file=sys.stderr)
        sys.exit(2)


def _parser() -> _Parser:
    p = _Parser(prog="python -m gcs.measure.reliability", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper-5")
    p.add_argument("--count", type=int, default=5, help="vehicles (the scenario's count)")
    p.add_argument("--speedup", type=float, default=4.0,
                   help="default 4 (lockstep: the same flights at any speedup, faster or "
                   "slower in wall time)")
    p.add_argument("--level", type=_level, action="append",
                   help="LOSS[:LATENCY_MS] (repeatable; default: the standard levels)")
    p.add_argument("--gcs-arg", action="append", default=[], help="extra gcs flag")
    p.add_argument("--json", action="store_true", help="one JSON line per level too")
    p.add_argument("--residual", action="store_true",
                   help="the residual table instead: paper-5, clean, each airframe, from the "
                   "ground and airborne")
    p.add_argument("--write", metavar="PATH", help="write the table as a generated block of "
                   "PATH (docs/reliability.md; docs/sim.md with --residual)")
    p.add_argument("--block", help="the block's name (default reliability-SCENARIO, or "
                   f"{RESIDUAL_BLOCK} with --residual)")
    return p


def _write(path: str, name: str, body: str, argv: Sequence[str]) -> None:
    from planner.docblocks import write_block
    write_block(path, name, body, " ".join(["python -m gcs.measure.reliability", *argv]))


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = _parser()
    args = p.parse_args(argv)
    if args.write and not os.path.isfile(args.write):
        p.error(f"--write {args.write}: no such file")
    if args.residual:
        rows = residual_rows(args.speedup, progress=True)
        text = residual_table(rows)
        print(text)
        if args.write:
            _write(args.write, args.block or RESIDUAL_BLOCK,
                   "`prediction_residual_m_p99` of `gcs --sitl 5 --scenario paper-5 --speedup "
                   f"{args.speedup:g} --json --quiet --no-record [--airborne] "
                   "--sim-arg=--airframe=A` (lockstep, clean link).\n\n" + text, argv)
        return 0 if all(r[f"{a}_completed"] for r in rows for a in AIRFRAMES) else 1
    levels = args.level or list(LEVELS)
    flights = []
    for level in levels:
        s = fly_level(level, args.scenario, args.count, args.speedup, args.gcs_arg)
        flights.append((level, s))
        if args.json:
            print(json.dumps({"level": level.label, **s}), flush=True)
        else:
            print(f"# {level.label}: {s['command']} -> exit {s['exit']}, "
                  f"{s['wall_total_s']:.0f} s wall", file=sys.stderr, flush=True)
    text = table(flights)
    print(text)
    if args.write:
        command = flights[0][1]["command"].replace(" --sim-arg=--loss=0 --sim-arg=--latency=0",
                                                   "")
        _write(args.write, args.block or f"reliability-{args.scenario}",
               f"Each level one `{command} --sim-arg=--loss=P --sim-arg=--latency=MS` flight "
               "(lockstep: the same flight on any load).\n\n" + text, argv)
    return 0 if all(s["completed"] for _, s in flights) else 1


if __name__ == "__main__":
    sys.exit(main())
