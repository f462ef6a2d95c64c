"""``python -m gcs.measure.lossy``: paper-5 from the ground over lossy links, tabulated.

Each run is one ``gcs --sitl 5 --scenario paper-5`` flight from the ground, in lockstep
(``gcs --sitl``'s default: the flight of its seed on any machine and at any speedup), with
the simulator's faults seeded by ``--seed S`` (``--loss P`` each way, ``--loss-burst B``
for bursts of a mean B datagrams, ``--latency MS`` one way) and optionally MAVLink 2
signing. A configuration is flown for seeds 0 .. N-1; its row gives:

* **all flew and landed**: runs in which every vehicle flew the flock phase and landed;
* **refused**: vehicles left out over all runs (each with its reason in the summary);
* **closest pair**: the smallest distance between two vehicles in the simulator's truth
  (3-D, every physics step, takeoff included), m, over all runs, and its **contacts**;
* **CTOHA**: the median over the runs that settled, and how many did;
* **preparation**: vehicle s from the first vehicle heard to the flock phase's start
  (discovery, streams, arming, takeoff), median and largest.

The goal column says whether every run met the goal: all five fly and land, no pair
under D_II = 2 m, no contact.

```
python -m gcs.measure.lossy                                  # the whole grid, 10 seeds
python -m gcs.measure.lossy --seeds 2 --jobs 2               # a quicker sample
python -m gcs.measure.lossy --loss 0.2 --burst 8 --autopilot px4 --signing on
python -m gcs.measure.lossy --seeds 10 --write docs/reliability.md
```

``--write PATH`` writes the table as block ``lossy-ground`` of PATH
(:func:`planner.docblocks.write_block`, stamped with the command and the commit). Only
:func:`main` exits; a bad flag prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Config", "grid", "fly", "row", "table", "main", "BLOCK"]

BLOCK = "lossy-ground"
KEY = bytes(range(32))
"""The signing key of the signed runs (any 32 bytes: both ends read the same file)."""


@dataclass(frozen=True)
class Config:
    """One link condition and vehicle kind."""

    autopilot: str = "ardupilot"
    loss: float = 0.2
    """Probability a datagram is lost, each way."""
    burst: float = 1.0
    """Mean burst of lost datagrams (1: independent loss)."""
    latency_ms: int = 0
    """One-way delay, simulated ms."""
    signed: bool = False

    def args(self, seed: int, key: Path) -> list[str]:
        """``gcs`` arguments of this configuration's flight of ``seed``."""
        out = ["--autopilot", self.autopilot, "--seed", str(seed),
               f"--sim-arg=--loss={self.loss:g}"]
        if self.burst > 1:
            out.append(f"--sim-arg=--loss-burst={self.burst:g}")
        if self.latency_ms:
            out.append(f"--sim-arg=--latency={self.latency_ms}")
        if self.signed:
            out += ["--signing-key", str(key)]
        return out


def grid(losses: Sequence[float], bursts: Sequence[float], autopilots: Sequence[str],
         signings: Sequence[bool], slow: bool = True) -> list[Config]:
    """Every combination, plus (``slow``) 30 % loss with 200 ms each way, independent, for
    each autopilot and signing."""
    out = [Config(a, p, b, 0, s) for a in autopilots for s in signings for b in bursts
           for p in losses]
    if slow:
        out += [Config(a, 0.3, 1.0, 200, s) for a in autopilots for s in signings]
    return out


def fly(cfg: Config, seed: int, key: Path, speedup: float = 10.0,
        timeout: float = 900.0) -> dict:
    """One flight: the bridge's summary, with ``exit`` and ``error`` (its last line)."""
    cmd = [sys.executable, "-m", "gcs", "--sitl", "5", "--scenario", "paper-5", "--speedup",
           f"{speedup:g}", *cfg.args(seed, key), "--no-record", "--json", "--quiet"]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"exit": None, "error": f"no summary within {timeout:g} s"}
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    out: dict = json.loads(lines[-1]) if lines else {}
    out["exit"] = res.returncode
    if not lines:
        out["error"] = (res.stderr.strip().splitlines() or ["(no output)"])[-1]
    return out


def _complete(s: dict) -> bool:
    return s.get("exit") == 0 and len(s.get("flew") or ()) == 5 \
        and len(s.get("landed") or ()) == 5


def row(cfg: Config, runs: list[dict]) -> dict:
    """The table's figures of ``cfg`` over its ``runs`` (summaries)."""
    sim = [s.get("sim") or {} for s in runs]
    closest = [x["min_distance_m"] for x in sim if x.get("min_distance_m") is not None]
    ctoha = [s["ctoha_s"] for s in runs if s.get("ctoha_s") is not None]
    prep = [s["prepare_s"] for s in runs if s.get("prepare_s") is not None]
    contacts = sum(int(x.get("collisions") or 0) for x in sim)
    done = sum(_complete(s) for s in runs)
    low = min(closest) if closest else None
    return {
        "autopilot": cfg.autopilot, "loss": cfg.loss, "burst": cfg.burst,
        "latency_ms": cfg.latency_ms, "signed": cfg.signed, "runs": len(runs),
        "complete": done, "refused": sum(len(s.get("refused") or {}) for s in runs),
        "closest_m": low, "contacts": contacts,
        "ctoha_median_s": statistics.median(ctoha) if ctoha else None,
        "settled": len(ctoha),
        "prepare_median_s": statistics.median(prep) if prep else None,
        "prepare_max_s": max(prep) if prep else None,
        "goal": done == len(runs) and low is not None and low > 2.0 and contacts == 0,
        "errors": sorted({s["error"] for s in runs if s.get("error")}),
    }


def _f(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def table(rows: list[dict]) -> str:
    """The Markdown table of :func:`row` results."""
    out = ["| autopilot | loss | burst | latency ms | signed | all flew and landed | "
           "refused | closest pair m | contacts | CTOHA s (settled) | preparation s "
           "(max) | goal |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(
            f"| {r['autopilot']} | {r['loss']:.0%} | {r['burst']:g} | {r['latency_ms']} | "
            f"{'yes' if r['signed'] else 'no'} | {r['complete']} of {r['runs']} | "
            f"{r['refused']} | {_f(r['closest_m'], 2)} | {r['contacts']} | "
            f"{_f(r['ctoha_median_s'])} ({r['settled']} of {r['runs']}) | "
            f"{_f(r['prepare_median_s'])} ({_f(r['prepare_max_s'])}) | "
            f"{'met' if r['goal'] else '**not met**'} |")
    return "\n".join(out)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m gcs.measure.lossy", allow_abbrev=False,
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--loss", type=float, nargs="+", default=[0.1, 0.2, 0.3])
    p.add_argument("--burst", type=float, nargs="+", default=[1.0, 8.0],
                   help="mean bursts of lost datagrams (1: independent loss)")
    p.add_argument("--autopilot", nargs="+", default=["ardupilot", "px4"],
                   choices=["ardupilot", "px4"])
    p.add_argument("--signing", nargs="+", default=["off", "on"], choices=["off", "on"])
    p.add_argument("--no-slow", action="store_true",
                   help="leave out 30 %% loss with 200 ms each way")
    p.add_argument("--seeds", type=int, default=10, help="seeds 0 .. N-1 for each row")
    p.add_argument("--jobs", type=int, default=1, help="flights at once (1-8)")
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--write", metavar="PATH", help=f"write the table as block {BLOCK!r}")
    return p


def _check(args: argparse.Namespace) -> str | None:
    if not 1 <= args.seeds <= 100:
        return f"--seeds {args.seeds}: expected 1-100"
    if not 1 <= args.jobs <= 8:
        return f"--jobs {args.jobs}: expected 1-8"
    if any(not 0.0 <= p < 1.0 for p in args.loss):
        return f"--loss {args.loss}: expected probabilities in [0, 1)"
    if any(b < 1.0 for b in args.burst):
        return f"--burst {args.burst}: expected mean bursts of at least 1"
    if not 0.1 <= args.speedup <= 100:
        return f"--speedup {args.speedup:g}: expected 0.1-100"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    problem = _check(args)
    if problem is not None:
        print(f"python -m gcs.measure.lossy: {problem}", file=sys.stderr)
        return 2
    configs = grid(args.loss, args.burst, args.autopilot,
                   [s == "on" for s in args.signing], slow=not args.no_slow)
    with tempfile.TemporaryDirectory() as tmp:
        key = Path(tmp) / "key"
        key.write_bytes(KEY)
        key.chmod(0o600)
        jobs = [(c, s) for c in configs for s in range(args.seeds)]
        with ThreadPoolExecutor(args.jobs) as pool:  # each thread waits on a process
            summaries = list(pool.map(lambda j: fly(j[0], j[1], key, args.speedup), jobs))
    by = {c: [s for (cc, _), s in zip(jobs, summaries, strict=True) if cc == c]
          for c in configs}
    rows = [row(c, by[c]) for c in configs]
    text = table(rows)
    print(text, flush=True)
    for r in rows:
        for e in r["errors"]:
            print(f"# {r['autopilot']} {r['loss']:g} {r['burst']:g}: {e}", file=sys.stderr)
    if args.write:
        from planner.docblocks import write_block
        cmd = "python -m gcs.measure.lossy " + " ".join(argv if argv is not None
                                                          else sys.argv[1:])
        intro = (f"paper-5 from the ground, lockstep at speedup {args.speedup:g}, seeds 0-"
                 f"{args.seeds - 1} for each row; closest pair and contacts in the "
                 "simulator's truth; goal: every run all five flew and landed, no pair "
                 "under 2 m, no contact.")
        write_block(args.write, BLOCK, intro + "\n\n" + text, cmd.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
