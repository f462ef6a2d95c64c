"""``flock-planner``: run scenarios offline, benchmark, and the network pipeline.

Only this module calls ``sys.exit``. Bad input gets one line naming it and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from . import jsonline
from .config import FlockConfig
from .errors import PlannerError
from .metrics import PAPER, PART_NAMES, Metrics, phase_settling, save_run, settling_text, summarise
from .options import out_file, positive_float, positive_int, progress, weight
from .planners import PLANNERS, make_planner
from .runner import run
from .scenario import PAPER_N_MAX, PAPER_N_MIN, Scenario, load_scenario, scenario_names

__all__ = ["main", "build_parser"]

class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def _check_model(args: argparse.Namespace) -> None:
    """A ``--model`` given is loaded up front, whichever planner runs: a bad file is a
    one-line error before any flight, not a surprise after one."""
    if getattr(args, "model", None):
        from .model_file import load_model

        load_model(args.model)


def _scenario(args: argparse.Namespace) -> Scenario:
    scen = load_scenario(args.scenario)
    changes = {}
    if getattr(args, "duration", None) is not None:
        changes["t_max"] = args.duration
    if getattr(args, "ts", None) is not None:
        changes["ts"] = args.ts
    if changes:
        from dataclasses import replace

        scen = replace(scen, **changes)
    return scen


def _metrics_lines(scen: str, planner: str, m: Metrics) -> list[str]:
    paper = PAPER.get((scen, planner))
    lines = [f"{'':22}{'ours':>12}{'paper':>12}"]
    rows = [("CTOHA (s)", m.ctoha, paper[0] if paper else None),
            ("CTOYA (s)", m.ctoya, paper[1] if paper else None),
            ("TST (s)", m.tst, paper[2] if paper else None),
            ("min distance (m)", m.min_distance, None),
            ("min clearance (m)", m.min_clearance, None)]
    for label, ours, theirs in rows:
        t = f"{theirs:12.1f}" if theirs is not None else f"{'-':>12}"
        lines.append(f"{label:22}{ours:12.2f}{t}")
    return lines


def phase_lines(phases) -> list[str]:
    """Terminal lines of :func:`planner.metrics.phase_settling`: one per mission part."""
    return [f"{PART_NAMES.get(p.mode, p.mode):>17} {p.start:5.0f}-{p.end:<5.0f} speed settles "
            f"{settling_text(p.speed_s, p.start):>16}, yaw "
            f"{settling_text(p.yaw_s, p.start):>16}" for p in phases]


def cmd_run(args: argparse.Namespace) -> int:
    from .nn import NNWeights

    _check_model(args)
    scen = _scenario(args)
    planner = make_planner(args.planner, model=args.model, self_weight=args.self_weight,
                           other_weight=args.other_weight, particles=args.particles,
                           generations=args.generations)
    cfg = FlockConfig(ts=scen.ts, **({"c_s": 0.0} if args.no_separation else {}))
    bar, update = progress(f"{scen.name} {planner.name}", args.quiet)
    if bar is not None:
        with bar:
            result = run(scen, planner, cfg, np.random.default_rng(args.seed), progress=update)
    else:
        result = run(scen, planner, cfg, np.random.default_rng(args.seed))
    result.meta["seed"] = args.seed
    metrics = summarise(result, cfg)
    phases = phase_settling(result.t, result.speed, result.yaw, result.delta,
                            scen.segments(), cfg)
    result.meta["phases"] = [p.as_dict() for p in phases]
    if isinstance(planner, NNWeights):
        result.meta["network_clips"] = planner.clips.as_dict()
    if args.out:
        save_run(args.out, result, metrics)
    if args.json:
        extra = {k: result.meta[k] for k in ("phases", "network_clips") if k in result.meta}
        # strict JSON: a settling time that never came (inf) is null, not Infinity
        print(jsonline.dumps(dict(metrics.as_dict(), scenario=scen.name,
                                  planner=planner.name, **extra)))
    else:
        print(f"{scen.name}, {planner.name}, seed {args.seed}: {scen.n} UAVs, "
              f"{scen.steps} ticks of {scen.ts} s")
        print("\n".join(_metrics_lines(scen.name, planner.name, metrics)))
        print("\n".join(phase_lines(phases)))
        if isinstance(planner, NNWeights):
            c = planner.clips
            print(f"network outputs clipped to the weight bounds: {c.clipped} of {c.outputs}"
                  + (f" (largest by {c.largest:.3g})" if c.clipped else ""))
        if args.out:
            print(f"time series written to {args.out}")
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    for name in scenario_names():
        s = load_scenario(name)
        print(f"{name:10} {s.n:3d} UAVs, {len(s.obstacles):2d} obstacles, {s.t_max:6.1f} s")
    print(f"paper-N    the paper-49 mission for N = {PAPER_N_MIN}..{PAPER_N_MAX} UAVs "
          "(generated; the obstacle field spans the flock's width)")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import bench

    _check_model(args)

    return bench(args)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="flock-planner", description=__doc__.splitlines()[0],
                epilog="flock-planner node --fleet F --uavs 1-25: a planner node on the Zenoh "
                "bus (docs/bus.md).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("run", help="fly a scenario offline (Algorithm 1, no MAVLink)")
    r.add_argument("--scenario", default="paper-5",
                   help="packaged name, paper-N (the paper-49 mission for N = 2..1000) "
                   "or TOML path")
    r.add_argument("--planner", default="mopso", choices=PLANNERS)
    r.add_argument("--seed", type=int, default=0, help="seed of numpy's default_rng")
    r.add_argument("--out", type=out_file, help="write the time series to this .npz")
    r.add_argument("--duration", type=positive_float, help="override T_max, s")
    r.add_argument("--ts", type=positive_float, help="override the sampling time, s")
    r.add_argument("--particles", type=positive_int, default=20, help="MOPSO N_P")
    r.add_argument("--generations", type=positive_int, default=58, help="MOPSO M_G")
    r.add_argument("--self-weight", type=weight, default=1.0, help="fixed planner W_ii")
    r.add_argument("--other-weight", type=weight, default=1.0, help="fixed planner W_ij")
    r.add_argument("--model", help="network file for --planner nn (default: shipped)")
    r.add_argument("--no-separation", action="store_true",
                   help="MODEL.md's literal control law: no separation term (docs/model.md)")
    r.add_argument("--json", action="store_true", help="print the metrics as one JSON line")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("scenarios", help="list the packaged scenarios")
    s.set_defaults(func=cmd_scenarios)

    b = sub.add_parser("bench", help="time MOPSO (and the network) against the paper")
    b.add_argument("--scenario", nargs="+", default=["paper-5", "paper-49"])
    b.add_argument("--planner", nargs="+", default=["mopso"], choices=PLANNERS)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--scaling", action="store_true",
                   help="also time one tick against N and against the particle count")
    b.add_argument("--model", help="network file for nn")
    b.set_defaults(func=cmd_bench)
    _extend(sub)
    return p


def _extend(sub) -> None:
    """Subcommands of the network pipeline, when present."""
    try:
        from . import pipeline_cli
    except ImportError:
        return
    pipeline_cli.add_commands(sub, _Parser)


def main(argv: Sequence[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    try:
        code = args.func(args)
    except PlannerError as exc:
        sys.stderr.write(f"flock-planner: error: {exc}\n")
        sys.exit(2)
    except KeyboardInterrupt:
        sys.stderr.write("flock-planner: interrupted\n")
        sys.exit(130)
    sys.exit(code)


if __name__ == "__main__":
    main()
