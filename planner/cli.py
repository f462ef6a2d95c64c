"""``flock-planner``: run scenarios offline, benchmark, and (issue 3) the network pipeline.

Only this module calls ``sys.exit``. Bad input gets one line naming it and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence

import numpy as np

from .config import FlockConfig, MopsoConfig
from .errors import PlannerError
from .metrics import PART_NAMES, Metrics, phase_settling, save_run, settling_text, summarise
from .runner import run
from .scenario import PAPER_N_MAX, PAPER_N_MIN, Scenario, load_scenario, scenario_names
from .weights import FixedWeights, MopsoWeights, WeightPlanner

__all__ = ["main", "make_planner", "PAPER"]

PAPER = {  # the paper's Tables 2-3: (CTOHA s, CTOYA s, TST s)
    ("paper-5", "mopso"): (86.0, 66.0, 785.4),
    ("paper-5", "nn"): (69.5, 7.0, 3.8),
    ("paper-49", "mopso"): (162.5, 161.0, 25847.2),
    ("paper-49", "nn"): (147.5, 161.0, 317.99),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def _whole_at_least(low: int):
    """An argparse type: a whole number >= ``low``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {low}, got {text!r}")
        return value

    return parse


_positive_int = _whole_at_least(1)
_non_negative_int = _whole_at_least(0)


def _out_file(text: str) -> str:
    """An output file path: not a directory, in a directory that exists."""
    from pathlib import Path

    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"expected a file to write, {text!r} is a directory")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"expected a file in an existing directory, got "
                                         f"{text!r}")
    return text


def _out_report(text: str) -> str:
    """A report path: not a directory (missing parent directories are created)."""
    from pathlib import Path

    if Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"expected a file to write, {text!r} is a directory")
    return text


def _check_model(args: argparse.Namespace) -> None:
    """A ``--model`` given is loaded up front, whichever planner runs: a bad file is a
    one-line error before any flight, not a surprise after one."""
    if getattr(args, "model", None):
        from .model_file import load_model

        load_model(args.model)


def _weight(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and 0 <= value <= 10):
        raise argparse.ArgumentTypeError(f"expected a number in [0, 10], got {text!r}")
    return value


def make_planner(name: str, args: argparse.Namespace | None = None) -> WeightPlanner:
    """The weight planner called ``name`` ("fixed", "mopso" or "nn")."""
    if name == "fixed":
        return FixedWeights(getattr(args, "self_weight", 1.0), getattr(args, "other_weight", 1.0))
    if name == "mopso":
        return MopsoWeights(MopsoConfig(particles=getattr(args, "particles", 20),
                                        generations=getattr(args, "generations", 58)))
    if name == "nn":
        from .pipeline_cli import load_weights_planner

        return load_weights_planner(getattr(args, "model", None))
    raise PlannerError(f"unknown planner {name!r}: expected fixed, mopso or nn")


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


def _progress(label: str, quiet: bool):
    """A rich progress bar as a (done, total) callback, or None when quiet."""
    if quiet:
        return None, None
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn(label), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                   TimeRemainingColumn(), transient=True)
    task = bar.add_task(label, total=None)

    def update(done: int, total: int) -> None:
        bar.update(task, completed=done, total=total)

    return bar, update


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
    planner = make_planner(args.planner, args)
    cfg = FlockConfig(ts=scen.ts, **({"c_s": 0.0} if args.no_separation else {}))
    bar, update = _progress(f"{scen.name} {planner.name}", args.quiet)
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
        print(json.dumps(dict(metrics.as_dict(), scenario=scen.name, planner=planner.name,
                              **extra)))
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
    r.add_argument("--planner", default="mopso", choices=("fixed", "mopso", "nn"))
    r.add_argument("--seed", type=int, default=0, help="seed of numpy's default_rng")
    r.add_argument("--out", type=_out_file, help="write the time series to this .npz")
    r.add_argument("--duration", type=_positive_float, help="override T_max, s")
    r.add_argument("--ts", type=_positive_float, help="override the sampling time, s")
    r.add_argument("--particles", type=_positive_int, default=20, help="MOPSO N_P")
    r.add_argument("--generations", type=_positive_int, default=58, help="MOPSO M_G")
    r.add_argument("--self-weight", type=_weight, default=1.0, help="fixed planner W_ii")
    r.add_argument("--other-weight", type=_weight, default=1.0, help="fixed planner W_ij")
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
    b.add_argument("--planner", nargs="+", default=["mopso"], choices=("fixed", "mopso", "nn"))
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--scaling", action="store_true",
                   help="also time one tick against N and against the particle count")
    b.add_argument("--model", help="network file for nn")
    b.set_defaults(func=cmd_bench)
    _extend(sub)
    return p


def _extend(sub) -> None:
    """Subcommands of the network pipeline (issue 3), when present."""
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
