"""Equivalence of a bridge flight with the offline closed loop.

``python -m gcs.measure.equivalence`` flies ``gcs --sitl 5 --scenario paper-5 --airborne``
(the simulator's ideal airframe, started at the scenario's initial state, mission t = 0
at its boot; in lockstep, ``gcs --sitl``'s default, so the flight is the same at any
``--speedup`` and on any load), runs ``flock-planner run`` of the same scenario and
planner offline (:func:`planner.runner.run`), and prints the largest position deviation
of any UAV over the flight: max over ticks k and UAVs i of |P_bridge(k ts) -
P_offline(k ts)|.

The bridge flies with ``--shaped-lead 0`` and ``--no-braking``: its prior for an
ArduPilot vehicle is the autopilot's shaped response, and a vehicle flying straight never
shows otherwise, so the 0.6 s lead meant for slow airframes would be applied to the ideal
one (4.5-14.9 m of drift instead of under 1 m), and so would the braking guard, which
changes the law's targets (planner/braking.py) where the offline run does not.

Positions on the bridge side are its tick snapshots (GLOBAL_POSITION_INT, 1e-7 deg, carried
to the tick's instant). ``--no-snap`` also runs the offline loop without eq 2's snapping
(the simulator's airframe integrates eqs 1-2 but does not snap), to attribute the
deviation. ``--write PATH`` (implies ``--no-snap``) writes the table as the generated
block ``equivalence`` of PATH (docs/gcs.md; :func:`planner.docblocks.write_block`), which
``tests/test_docs_figures.py`` flies again and compares.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from unittest import mock

import numpy as np

__all__ = ["BLOCK", "max_deviation", "offline", "fly", "measure", "table", "main"]

BLOCK = "equivalence"
"""The name of the generated block in docs/gcs.md (:mod:`planner.docblocks`)."""


def max_deviation(bridge: dict, reference: object) -> tuple[float, np.ndarray]:
    """(largest deviation m, per-sample max over UAVs (K+1,)) of a bridge run (dict of
    :func:`planner.metrics.load_run`) from an offline run (RunResult or dict)."""
    ref = reference["positions"] if isinstance(reference, dict) else reference.positions
    pos = bridge["positions"]
    k = min(len(pos), len(ref))
    d = np.hypot(*(pos[:k] - ref[:k]).transpose(2, 0, 1))
    per = np.nanmax(np.where(np.isfinite(d), d, -np.inf), axis=1)
    if not np.isfinite(d).all():
        per = np.where(np.isfinite(d).all(axis=1), per, np.inf)
    return float(per.max()), per


def offline(scenario: str, planner: str, seed: int = 0, snapping: bool = True,
            duration: float | None = None):
    """``flock-planner run`` of ``scenario`` (optionally without eq 2's snapping)."""
    from dataclasses import replace

    from planner.config import FlockConfig
    from planner.planners import make_planner
    from planner.runner import run
    from planner.scenario import load_scenario
    sc = load_scenario(scenario)
    if duration is not None:
        sc = replace(sc, t_max=duration)
    cfg = FlockConfig(ts=sc.ts)

    def no_snap(speed, yaw, desired_yaw, cfg):
        return speed, yaw
    if snapping:
        return run(sc, make_planner(planner), cfg, np.random.default_rng(seed))
    with mock.patch("planner.runner.snap", no_snap):
        return run(sc, make_planner(planner), cfg, np.random.default_rng(seed))


def fly(scenario: str, planner: str, speedup: float, out: Path, duration: float | None = None,
        extra: list[str] | None = None) -> dict:
    """Fly the bridge airborne against the simulator; returns its summary (JSON)."""
    cmd = [sys.executable, "-m", "gcs", "--sitl", "5", "--scenario", scenario, "--planner",
           planner, "--airborne", "--speedup", repr(speedup), "--quiet", "--no-record",
           "--json", "--save-run", str(out), "--sim-arg=--airframe=ideal", "--shaped-lead=0",
           "--no-braking"
           ] + (["--duration", repr(duration)] if duration
                                              else []) + list(extra or [])
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if res.returncode not in (0, 1) or not res.stdout.strip():
        raise RuntimeError(f"gcs failed ({res.returncode}): {res.stderr.strip()[-500:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def measure(scenario: str = "paper-5", planner: str = "nn", speedups: tuple[float, ...] = (10.0,),
            duration: float | None = None, no_snap: bool = True,
            progress: bool = False) -> list[dict]:
    """One bridge flight per speedup against the offline loop (and, with ``no_snap``, the
    loop without eq 2's snapping); one dict of figures per flight."""
    from planner.metrics import load_run
    ref = offline(scenario, planner, duration=duration)
    ref_ns = offline(scenario, planner, snapping=False, duration=duration) if no_snap else None
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in speedups:
            path = Path(tmp) / f"run-{k:g}.npz"
            s = fly(scenario, planner, k, path, duration)
            b = load_run(path)
            dev, per = max_deviation(b, ref)
            row = {"speedup": k, "max_deviation_m": round(dev, 3),
                   "at_t_s": float(b["t"][int(np.argmax(per))]),
                   "deviation_at_0s_m": round(float(per[0]), 3),
                   "deviation_at_10s_m": round(float(per[min(20, len(per) - 1)]), 3),
                   "missed_ticks": s.get("missed_ticks"),
                   "latency_ms_p99": s.get("latency_ms_p99")}
            if ref_ns is not None:
                row["max_deviation_no_snap_m"] = round(max_deviation(b, ref_ns)[0], 3)
            rows.append(row)
            if progress:
                print(json.dumps(row), flush=True)
    return rows


COLUMNS = ("speedup", "max deviation from `flock-planner run` m", "at t s",
           "from the same loop without eq 2's snapping m", "at t = 0 m", "missed ticks")
"""The block's columns (no timing: every figure is the lockstep flight's)."""


def table(rows: list[dict]) -> str:
    """The flights as a Markdown table (:data:`COLUMNS`)."""
    def f(x: object) -> str:
        return "-" if x is None else f"{x:.2f}" if isinstance(x, float) else str(x)
    out = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        out.append(f"| {r['speedup']:g} | {f(r['max_deviation_m'])} | {r['at_t_s']:.1f} | "
                   f"{f(r.get('max_deviation_no_snap_m'))} | {f(r['deviation_at_0s_m'])} | "
                   f"{f(r['missed_ticks'])} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m gcs.measure.equivalence", description=__doc__)
    p.add_argument("--scenario", default="paper-5")
    p.add_argument("--planner", default="nn", choices=("nn", "mopso", "fixed"))
    p.add_argument("--speedup", type=float, nargs="+", default=[1.0, 10.0],
                   help="one flight each (lockstep: the same flight, faster)")
    p.add_argument("--duration", type=float)
    p.add_argument("--no-snap", action="store_true",
                   help="also compare with an offline loop without eq 2's snapping")
    p.add_argument("--write", metavar="PATH",
                   help=f"write the table as block '{BLOCK}' of PATH (docs/gcs.md)")
    args = p.parse_args(argv)
    if args.write and not Path(args.write).is_file():
        p.error(f"--write {args.write}: no such file")
    rows = measure(args.scenario, args.planner, tuple(args.speedup), args.duration,
                   no_snap=args.no_snap or bool(args.write), progress=True)
    text = table(rows)
    print(text)
    if args.write:
        from planner.docblocks import write_block
        body = (f"`gcs --sitl 5 --scenario {args.scenario} --planner {args.planner} "
                "--airborne --sim-arg=--airframe=ideal --shaped-lead=0 --no-braking` "
                "(lockstep) against `flock-planner run` of the same scenario; deviations are "
                "the largest over every tick and UAV.\n\n" + text)
        write_block(args.write, BLOCK, body, "python -m gcs.measure.equivalence " + " ".join(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
