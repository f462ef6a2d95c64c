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
python -m gcs.measure.reliability --scenario paper-49 --count 49 --speedup 10   # a stress test
python -m gcs.measure.reliability --level 0.3:200 --markdown        # LOSS:LATENCY_MS
```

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

__all__ = ["Level", "LEVELS", "fly_level", "table", "main"]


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
              extra: Sequence[str] = (), timeout: float = 900.0) -> dict:
    """Fly one level; returns the bridge's summary plus ``command``, ``exit`` and
    ``completed``."""
    cmd = [sys.executable, "-m", "gcs", "--sitl", str(count), "--scenario", scenario,
           "--speedup", f"{speedup:g}", "--airborne", "--no-record", "--json", "--quiet",
           *level.sim_args(), *extra]
    t0 = time.monotonic()
    load_before = _load()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    out: dict = json.loads(lines[-1]) if lines else {}
    out["exit"] = res.returncode
    # the machine's 1-minute load average before and after: at speedup 10 a loaded machine
    # stretches every stall of the bridge or the simulator tenfold in mission time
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


def main(argv: Sequence[str] | None = None) -> int:
    p = _Parser(prog="python -m gcs.measure.reliability", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper-5")
    p.add_argument("--count", type=int, default=5, help="vehicles (the scenario's count)")
    p.add_argument("--speedup", type=float, default=4.0,
                   help="default 4: at 10 the simulator and the bridge, sharing the "
                   "machine, add delay spikes of up to 0.4 s to a 200 ms link "
                   "(docs/reliability.md)")
    p.add_argument("--level", type=_level, action="append",
                   help="LOSS[:LATENCY_MS] (repeatable; default: the standard levels)")
    p.add_argument("--gcs-arg", action="append", default=[], help="extra gcs flag")
    p.add_argument("--json", action="store_true", help="one JSON line per level too")
    args = p.parse_args(argv)
    rows = []
    for level in args.level or LEVELS:
        s = fly_level(level, args.scenario, args.count, args.speedup, args.gcs_arg)
        rows.append((level, s))
        if args.json:
            print(json.dumps({"level": level.label, **s}), flush=True)
        else:
            print(f"# {level.label}: {s['command']} -> exit {s['exit']}, "
                  f"{s['wall_total_s']:.0f} s wall", file=sys.stderr, flush=True)
    print(table(rows))
    return 0 if all(s["completed"] for _, s in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
