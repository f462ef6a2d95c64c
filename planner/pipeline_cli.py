"""``flock-planner`` subcommands of the network pipeline: datagen, train,
reproduce. Registered by :mod:`planner.cli`; only that module exits."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

import numpy as np

from .errors import PlannerError
from .options import non_negative_int, out_file, out_report, positive_int
from .options import progress as progress_bar
from .planners import LITERAL_MODEL

__all__ = ["add_commands", "LABEL_REPEATS"]

LABEL_REPEATS = {"paper": 1, "unsnapped": 4}
"""MOPSO runs per state of each label rule of ``flock-planner datagen --labels``."""

def cmd_datagen(args: argparse.Namespace) -> int:
    from .config import MopsoConfig
    from .datagen import generate

    bar, update = progress_bar("datagen runs", args.quiet)
    mopso = MopsoConfig(particles=args.particles, generations=args.generations,
                        snap_prediction=args.labels == "paper")
    repeats = args.repeats if args.repeats is not None else LABEL_REPEATS[args.labels]
    with bar if bar is not None else contextlib.nullcontext():
        prov = generate(args.out, runs=args.runs, seed=args.seed, mopso=mopso,
                        repeats=repeats, scenario=args.scenario, workers=args.workers,
                        resume=args.resume, progress=update)
    print(f"{prov['samples']} samples from {args.runs} MOPSO runs written to {args.out}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from .model_file import save_model
    from .training import train

    x, y, prov = _load_datasets(args.data)
    if args.augment_permutations:
        prov = dict(prov, augmented_permutations=args.augment_permutations)
    bar, update = progress_bar(f"train {args.optimizer}", args.quiet)

    def progress(stats) -> None:
        if update is not None:
            update(stats.epoch, args.max_epochs)
        if args.log_epochs:
            print(f"epoch {stats.epoch} train {stats.train_mse:.6g} val {stats.val_mse:.6g} "
                  f"best val {stats.best_val_mse:.6g} fails {stats.val_fail}", flush=True)

    hook = progress if (update is not None or args.log_epochs) else None
    with bar if bar is not None else contextlib.nullcontext():
        model, report = train(x, y, seed=args.seed, optimizer=args.optimizer,
                              max_epochs=args.max_epochs, head=args.head,
                              layout=args.layout, augment=args.augment_permutations,
                              provenance=prov, precision=args.precision,
                              threads=args.threads or "auto", progress=hook)
    names = [Path(d).name for d in args.data]  # file names only: no paths of this machine
    model = model.with_metadata(made_by={
        "data": names, "data_provenance": prov,
        "datagen_command": _datagen_command(prov), "command": " ".join(
            ["flock-planner train", *names, "--out", Path(args.out).name, "--head",
             args.head, "--layout", args.layout,
             "--augment-permutations", str(args.augment_permutations),
             "--optimizer", args.optimizer, "--max-epochs", str(args.max_epochs),
             "--precision", args.precision,
             *(["--threads", str(args.threads)] if args.threads else []),
             "--seed", str(args.seed)]),
        "epochs": report.epochs, "best_epoch": report.best_epoch})
    save_model(args.out, model)
    print(report.summary())
    print(f"model written to {args.out}")
    return 0


def _packaged_scenario(text: str) -> str:
    """A scenario for datagen: a packaged name or a TOML path that loads (checked while the
    arguments are parsed, so a bad one is refused before any run starts)."""
    from .scenario import load_scenario

    try:
        load_scenario(text)
    except PlannerError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _load_datasets(paths: list[str]):
    """The data sets ``paths`` joined in order: inputs, labels and the provenance (the one
    file's, or ``{"parts": [...]}``)."""
    from .training import load_dataset

    parts = [load_dataset(p) for p in paths]
    if len(parts) == 1:
        return parts[0]
    if len({x.shape[1] for x, _, _ in parts}) != 1:
        raise PlannerError(f"{', '.join(paths)}: data sets of different k cannot be joined")
    return (np.concatenate([x for x, _, _ in parts]), np.concatenate([y for _, y, _ in parts]),
            {"parts": [dict(p, file=Path(f).name)
                       for (_, _, p), f in zip(parts, paths, strict=True)],
             "samples": int(sum(len(x) for x, _, _ in parts))})


def _datagen_command(prov: dict) -> str | list | None:
    """The ``flock-planner datagen`` command(s) that made a data set, from its provenance."""
    if "parts" in prov:
        return [_datagen_command(p) for p in prov["parts"]]
    if not all(k in prov for k in ("runs", "seed", "particles", "generations")):
        return None
    labels = "paper" if prov.get("snap_prediction", True) else "unsnapped"
    scen = prov.get("scenario", "train")
    return (f"flock-planner datagen --runs {prov['runs']} --seed {prov['seed']}"
            + ("" if scen == "train" else f" --scenario {scen}") + " --labels "
            f"{labels} --repeats {prov.get('repeats', 1)} --particles {prov['particles']} "
            f"--generations {prov['generations']}")


def cmd_evaluate(args: argparse.Namespace) -> int:
    from .evaluation import kind_scores
    from .model_file import load_model
    from .training import held_out_split, load_dataset

    model = load_model(args.model)
    x, y, _ = load_dataset(args.data)
    if x.shape[1] != 6 * model.k:
        raise PlannerError(f"{args.data}: inputs of k = {x.shape[1] // 6}, the model takes "
                           f"k = {model.k}")
    seed = args.seed if args.seed is not None else int(model.metadata.get("seed", 0))
    train_idx, test_idx = held_out_split(len(x), seed)
    print(f"{args.model} on the {len(test_idx)} test states of {args.data} (division seed "
          f"{seed}):")
    for sc in kind_scores(model, x, y, test_idx, train_idx):
        print(f"  {sc.kind:<12} R^2 {sc.r2:7.4f}  MSE {sc.mse:.4e}  (predicting the mean "
              f"{sc.mse_mean:.4e})")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import reproduce

    return reproduce(args)


def add_commands(sub, parser_class) -> None:
    """Register datagen, train and reproduce on ``sub`` (argparse subparsers)."""
    d = sub.add_parser("datagen", help="MOPSO training data (eq 16) over all cores")
    d.add_argument("--runs", type=positive_int, default=100)
    d.add_argument("--scenario", default="train", type=_packaged_scenario,
                   help="scenario flown (default train, eq 16; train-dense: compact starts)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", required=True, type=out_file, help="data set to write (.npz)")
    d.add_argument("--resume", action="store_true", help="continue an interrupted run")
    d.add_argument("--workers", type=positive_int, help="processes (default: cores)")
    d.add_argument("--particles", type=positive_int, default=20)
    d.add_argument("--generations", type=positive_int, default=58)
    d.add_argument("--labels", choices=sorted(LABEL_REPEATS), default="unsnapped",
                   help="unsnapped (default): objectives scored on the unsnapped predicted "
                        "state, mean of --repeats MOPSO runs per state; paper: MODEL.md's "
                        "reading (snapped, one run)")
    d.add_argument("--repeats", type=positive_int, default=None,
                   help="MOPSO runs per state, answers averaged (default: "
                        + ", ".join(f"{k} {v}" for k, v in sorted(LABEL_REPEATS.items()))
                        + ")")
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(func=cmd_datagen)

    t = sub.add_parser("train", help="train the weight network (SCG, or Adam)")
    t.add_argument("data", nargs="+", help="data set(s) from datagen (.npz), joined in order")
    t.add_argument("--out", required=True, type=out_file, help="model file to write (.pt)")
    t.add_argument("--optimizer", choices=("scg", "adam"), default="scg")
    t.add_argument("--max-epochs", type=positive_int, default=1000)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--augment-permutations", type=non_negative_int, default=0,
                   metavar="COPIES",
                   help="add COPIES reordered copies of each training sample "
                        "(order-invariance for --layout flock)")
    t.add_argument("--head", choices=("tanh", "linear"), default="tanh",
                   help="output head: tanh within the weight bounds (default) or the "
                        "paper's linear one")
    t.add_argument("--layout", choices=("ego", "flock"), default="ego",
                   help="ego (default): one UAV's neighbourhood in, its own row out, "
                        "positions relative to it; flock: the paper's eq 17-18")
    t.add_argument("--precision", choices=("float64", "float32"), default="float64",
                   help="arithmetic of the training passes (float32 about halves their "
                        "cost; the model and its figures stay float64)")
    t.add_argument("--threads", type=positive_int, default=None,
                   help="torch threads while training (default: 2 for a large set, else 1; "
                        "the count changes the sums' rounding, so the model)")
    t.add_argument("--log-epochs", action="store_true",
                   help="print one line per epoch on stdout (for logs, where no bar shows)")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("evaluate", help="per weight kind R^2 and MSE of a network on the "
                                        "test states of a data set")
    e.add_argument("model", help="network file (.pt)")
    e.add_argument("data", help="data set from datagen (.npz)")
    e.add_argument("--seed", type=int, default=None,
                   help="the division seed (default: the one the model was trained with)")
    e.set_defaults(func=cmd_evaluate)

    r = sub.add_parser("reproduce", help="the paper's Tables 2-3 and Figs 3-6")
    r.add_argument("--model", help="network (default: the shipped one)")
    r.add_argument("--paper-model", help="the paper-literal network (default: the shipped "
                   f"{LITERAL_MODEL})")
    r.add_argument("--perm-model", help="permutation-augmented network to compare")
    r.add_argument("--out", default="docs/results.md", type=out_report,
                   help="report to write")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--scenario", nargs="+", default=["paper-5", "paper-49"])
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=cmd_reproduce)
