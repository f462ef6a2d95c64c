"""``flock-planner`` subcommands of the network pipeline (issue 3): datagen, train,
reproduce. Registered by :mod:`planner.cli`; only that module exits."""

from __future__ import annotations

import argparse
import contextlib
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import PlannerError

__all__ = ["add_commands", "default_model_path", "augment_permutations", "DEFAULT_MODEL"]

DEFAULT_MODEL = "paper-k5.pt"
"""The shipped network (k = 5), in ``planner/models``."""


def default_model_path(name: str = DEFAULT_MODEL) -> Path:
    """Path of a network shipped in the package."""
    return Path(str(resources.files("planner") / "models" / name))


def augment_permutations(inputs: np.ndarray, labels: np.ndarray, copies: int,
                         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Add ``copies`` randomly reordered copies of every sample (inputs (S, 6k), labels
    (S, k*k)): slots permuted in the input, rows and columns alike in the label."""
    s, k = len(inputs), int(round(np.sqrt(labels.shape[1])))
    xs, ys = [inputs], [labels]
    x3, y3 = inputs.reshape(s, k, 6), labels.reshape(s, k, k)
    rows = np.arange(s)[:, None]
    for _ in range(copies):
        perm = np.argsort(rng.random((s, k)), axis=1)
        xs.append(x3[rows, perm].reshape(s, 6 * k))
        ys.append(y3[rows[:, :, None], perm[:, :, None], perm[:, None, :]].reshape(s, k * k))
    return np.concatenate(xs), np.concatenate(ys)


def _progress_bar(label: str, quiet: bool):
    from .cli import _progress

    return _progress(label, quiet)


def cmd_datagen(args: argparse.Namespace) -> int:
    from .config import MopsoConfig
    from .datagen import generate

    bar, update = _progress_bar("datagen runs", args.quiet)
    mopso = MopsoConfig(particles=args.particles, generations=args.generations)
    if bar is not None:
        with bar:
            prov = generate(args.out, runs=args.runs, seed=args.seed, mopso=mopso,
                            workers=args.workers, resume=args.resume, progress=update)
    else:
        prov = generate(args.out, runs=args.runs, seed=args.seed, mopso=mopso,
                        workers=args.workers, resume=args.resume)
    print(f"{prov['samples']} samples from {args.runs} MOPSO runs written to {args.out}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from .network import save_model
    from .training import load_dataset, train

    x, y, prov = load_dataset(args.data)
    if args.augment_permutations:
        x, y = augment_permutations(x, y, args.augment_permutations,
                                    np.random.default_rng(args.seed))
        prov = dict(prov, augmented_permutations=args.augment_permutations)
    bar, update = _progress_bar(f"train {args.optimizer}", args.quiet)

    def progress(stats) -> None:
        if update is not None:
            update(stats.epoch, args.max_epochs)
        if args.log_epochs:
            print(f"epoch {stats.epoch} train {stats.train_mse:.6g} val {stats.val_mse:.6g} "
                  f"best val {stats.best_val_mse:.6g} fails {stats.val_fail}", flush=True)

    hook = progress if (update is not None or args.log_epochs) else None
    with bar if bar is not None else contextlib.nullcontext():
        model, report = train(x, y, seed=args.seed, optimizer=args.optimizer,
                              max_epochs=args.max_epochs, provenance=prov, progress=hook)
    save_model(args.out, model)
    print(report.summary())
    print(f"model written to {args.out}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import reproduce

    return reproduce(args)


def add_commands(sub, parser_class) -> None:
    """Register datagen, train and reproduce on ``sub`` (argparse subparsers)."""
    from .cli import _out_file, _out_report, _positive_int

    d = sub.add_parser("datagen", help="MOPSO training data (eq 16) over all cores")
    d.add_argument("--runs", type=_positive_int, default=100)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", required=True, type=_out_file, help="data set to write (.npz)")
    d.add_argument("--resume", action="store_true", help="continue an interrupted run")
    d.add_argument("--workers", type=_positive_int, help="processes (default: cores)")
    d.add_argument("--particles", type=_positive_int, default=20)
    d.add_argument("--generations", type=_positive_int, default=58)
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(func=cmd_datagen)

    t = sub.add_parser("train", help="train the weight network (SCG, or Adam)")
    t.add_argument("data", help="data set from datagen (.npz)")
    t.add_argument("--out", required=True, type=_out_file, help="model file to write (.pt)")
    t.add_argument("--optimizer", choices=("scg", "adam"), default="scg")
    t.add_argument("--max-epochs", type=_positive_int, default=1000)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--augment-permutations", type=int, default=0, metavar="COPIES",
                   help="add COPIES reordered copies of each sample (order-invariance)")
    t.add_argument("--log-epochs", action="store_true",
                   help="print one line per epoch on stdout (for logs, where no bar shows)")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=cmd_train)

    r = sub.add_parser("reproduce", help="the paper's Tables 2-3 and Figs 3-6")
    r.add_argument("--model", help="network (default: the shipped one)")
    r.add_argument("--perm-model", help="permutation-augmented network to compare")
    r.add_argument("--out", default="docs/results.md", type=_out_report,
                   help="report to write")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--scenario", nargs="+", default=["paper-5", "paper-49"])
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=cmd_reproduce)


def load_weights_planner(model: str | None):
    """The NN planner from ``model`` (a path) or the shipped network."""
    from .network import load_model
    from .nn import NNWeights

    path = Path(model) if model else default_model_path()
    if not model and not path.exists():
        raise PlannerError(f"{path}: the shipped network is missing; train one with "
                           "flock-planner datagen + train, or pass --model")
    return NNWeights(load_model(path))
