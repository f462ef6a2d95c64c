"""Training the weight predictor (paper section 4.2).

:func:`train` does what MATLAB's ``train`` does for the paper's setup
(``feedforwardnet`` + ``trainscg``): min-max normalisation of inputs and targets to
``[-1, 1]`` (ranges taken over the whole data set, as MATLAB configures its processing
functions before dividing), a seeded random 70/15/15 division, MATLAB's default
(Nguyen-Widrow) initialisation, full-batch scaled conjugate gradient on the mean squared
error, at most 1000 epochs, validation stop after ``max_fail = 6`` epochs in which the
validation error rose above its best (an unchanged value, as after a failed SCG step,
does not count), ``min_grad = 1e-6``, and the best-validation weights returned.

Loss space: by default the MSE is taken on the *normalised* targets (MODEL.md). Modern
MATLAB computes it after reverse-mapping the outputs, i.e. in weight units, which
down-weights the self weight (range 0.1) against the others (range 1) by 100;
``loss_space="weight"`` reproduces that.

Its steps, in order: the data set divided, augmented and normalised
(:func:`planner.training_data.prepare_data`), the network initialised, the optimiser's
epochs under the stopping rules (:mod:`planner.training_loop`), the final figures at the
kept weights (:func:`_final_mse`), the report, the model's metadata (:func:`_metadata`)
and the per-kind test scores (:func:`_with_kind_scores`). The data set's functions and
:class:`EpochStats` are re-exported here from those modules.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

import numpy as np
import torch

from .evaluation import kind_scores
from .network import MinMax, WeightModel, layers_from_module, versions
from .scg import SCG
from .training_data import (
    DatasetError,
    PreparedData,
    augment_permutations,
    check_arrays,
    held_out_split,
    load_dataset,
    prepare_data,
    save_dataset,
    split_indices,
    weight_bounds_targets,
)
from .training_loop import EpochStats, Losses, adam_epochs, run_epochs, scg_epochs

__all__ = [
    "DatasetError",
    "EpochStats",
    "TrainReport",
    "train",
    "load_dataset",
    "save_dataset",
    "split_indices",
    "augment_permutations",
    "weight_bounds_targets",
    "held_out_split",
]


@dataclass(frozen=True)
class TrainReport:
    """Outcome of :func:`train`. MSEs are means over samples and all ``k*k`` outputs."""

    optimizer: str
    seed: int
    epochs: int
    """Epochs (optimiser iterations) run."""
    best_epoch: int
    """Epoch whose weights were kept (0 = the initial weights)."""
    stop_reason: str
    n_train: int
    n_val: int
    n_test: int
    train_mse: float
    """At the kept weights, normalised target units."""
    val_mse: float
    test_mse: float
    train_mse_weight: float
    """At the kept weights, in weight units (outputs reverse-mapped, unclipped)."""
    val_mse_weight: float
    test_mse_weight: float
    wall_time_s: float
    loss_space: str
    threads: int
    n_params: int
    head: str = "linear"
    """Output head (``"linear"``, the paper's, or ``"tanh"``)."""
    layout: str = "flock"
    """``"flock"`` (the paper's) or ``"ego"`` (:mod:`planner.ego`)."""
    augment: int = 0
    """Reordered copies added per training sample."""
    precision: str = "float64"
    """Arithmetic of the training passes (``"float64"`` or ``"float32"``)."""
    kinds: list[dict[str, Any]] = field(default_factory=list)
    """Per weight kind on the test set (:func:`planner.evaluation.kind_scores`): kind,
    count, mse, mse_mean, r2."""
    history: list[tuple[int, float, float]] = field(default_factory=list)
    """(epoch, train loss, validation loss) per epoch, epoch 0 = initial weights."""
    scg: dict[str, Any] = field(default_factory=dict)
    """SCG bookkeeping at the end (successes, failures, lambda_k, ...), empty for Adam."""

    def to_dict(self, history: bool = False) -> dict[str, Any]:
        """Plain-python form for model metadata (history left out unless asked)."""
        d = asdict(self)
        if not history:
            d.pop("history")
        else:
            d["history"] = [list(h) for h in self.history]
        return d

    def summary(self) -> str:
        """Three lines for a terminal."""
        return (
            f"{self.optimizer}: {self.epochs} epochs ({self.stop_reason}), best epoch "
            f"{self.best_epoch}, {self.wall_time_s:.1f} s\n"
            f"MSE normalised  train {self.train_mse:.4e}  val {self.val_mse:.4e}  "
            f"test {self.test_mse:.4e}\n"
            f"MSE weights     train {self.train_mse_weight:.4e}  val {self.val_mse_weight:.4e}"
            f"  test {self.test_mse_weight:.4e}"
        ) + "".join(f"\ntest {d['kind']:<12} R^2 {d['r2']:7.4f}  MSE {d['mse']:.4e}  "
                    f"(predicting the mean {d['mse_mean']:.4e})" for d in self.kinds)


# --------------------------------------------------------------------------- training


def train(
    inputs: np.ndarray,
    labels: np.ndarray,
    *,
    seed: int,
    optimizer: Literal["scg", "adam"] = "scg",
    max_epochs: int = 1000,
    max_fail: int = 6,
    min_grad: float = 1e-6,
    split: tuple[float, float, float] = (0.7, 0.15, 0.15),
    loss_space: Literal["normalised", "weight"] = "normalised",
    adam_lr: float = 1e-3,
    adam_batch: int = 256,
    threads: int | Literal["auto"] | None = "auto",
    precision: Literal["float64", "float32"] = "float64",
    head: Literal["linear", "tanh"] = "linear",
    layout: Literal["flock", "ego"] = "flock",
    augment: int = 0,
    provenance: Mapping[str, Any] | None = None,
    progress: Callable[[EpochStats], None] | None = None,
) -> tuple[WeightModel, TrainReport]:
    """Train the paper's network on ``inputs (S, 6k)`` -> ``labels (S, k*k)``.

    ``seed`` fixes the division and the initial weights (and Adam's batches);
    ``optimizer="scg"`` is full-batch :class:`planner.scg.SCG` (one epoch = one SCG
    iteration), ``"adam"`` mini-batch Adam (``adam_lr``, ``adam_batch``; one epoch = one
    pass) for comparison, with the same stopping rules. ``threads``: torch intra-op threads
    during training (restored afterwards). ``"auto"``: up to 2 (this machine's cores) when
    the training set has >= 2,000 samples, else 1 (a tiny batch gains nothing from a second
    thread and suffers badly when the other core is busy); ``None`` leaves the setting
    alone. ``precision``: the arithmetic of the training passes (``"float32"`` about halves
    their cost; the weights kept, the model file and every figure reported are float64,
    computed after training). ``head="tanh"`` ends the network with a tanh and maps the
    targets by the weight bounds (:func:`weight_bounds_targets`) instead of their data
    range, so no output leaves the bounds. ``augment`` adds that many reordered copies
    (:func:`augment_permutations`) of every *training* sample after the division (the
    validation and test sets stay unpermuted originals, so no copy of a test state is
    trained on). ``layout="ego"`` trains :mod:`planner.ego`'s network: each part of the
    division is turned into ego rows after it (all k rows of a test state stay in the test
    set); it needs ``augment`` 0. ``provenance`` is stored in the model's metadata.
    ``progress`` is called with an :class:`EpochStats` after every epoch.

    Returns the model with the best-validation weights (metadata: ``k``, ``layer_sizes``,
    ``provenance``, ``seed``, ``versions``, ``training`` = the report without history)
    and the :class:`TrainReport`.
    """
    x, y, k = check_arrays(inputs, labels, "<arrays>")
    _check_options(optimizer, loss_space, max_epochs, max_fail, head, precision, augment,
                   layout)
    rng = np.random.default_rng(seed)
    data = prepare_data(x, y, split, rng, augment=augment, head=head, layout=layout)
    init = WeightModel.initialise(data.x_norm, data.y_norm, rng, head=head, layout=layout)
    dtype = torch.float32 if precision == "float32" else torch.float64
    module = init.to_module().to(dtype)
    params = list(module.parameters())
    loss = Losses.build(module, data, loss_space, dtype)
    with _intra_op_threads(threads, len(data.train)):
        start = time.perf_counter()
        opt, epoch_step = (scg_epochs(params, loss) if optimizer == "scg"
                           else adam_epochs(params, loss, rng, adam_lr, adam_batch))
        run = run_epochs(epoch_step, loss, params, max_epochs=max_epochs,
                         max_fail=max_fail, min_grad=min_grad, progress=progress)
        final, unit = _final_mse(module, run.best_state, loss.exact, data.y_norm)
        wall = time.perf_counter() - start
        used_threads = torch.get_num_threads()
    report = TrainReport(
        optimizer=optimizer, seed=int(seed), epochs=run.epochs, best_epoch=run.best_epoch,
        stop_reason=run.stop, n_train=len(data.train), n_val=len(data.val),
        n_test=len(data.test), train_mse=final["train"], val_mse=final["val"],
        test_mse=final["test"], train_mse_weight=unit["train"], val_mse_weight=unit["val"],
        test_mse_weight=unit["test"], wall_time_s=wall, loss_space=loss_space, head=head,
        layout=layout, augment=augment, precision=precision, threads=used_threads,
        n_params=sum(p.numel() for p in params), history=run.history, scg=_scg_info(opt),
    )
    meta = _metadata(k, init.sizes, provenance, int(seed), report, data)
    model = WeightModel(layers_from_module(module), data.x_norm, data.y_norm, meta,
                        head=head, layout=layout)
    return _with_kind_scores(model, report, x, y, data.test_samples)


def _check_options(optimizer: str, loss_space: str, max_epochs: Any, max_fail: Any,
                   head: str, precision: str, augment: Any, layout: str) -> None:
    """Raise ``ValueError`` (one line) for an option of :func:`train` it cannot use."""
    if optimizer not in ("scg", "adam"):
        raise ValueError(f"optimizer must be 'scg' or 'adam', got {optimizer!r}")
    if loss_space not in ("normalised", "weight"):
        raise ValueError(f"loss_space must be 'normalised' or 'weight', got {loss_space!r}")
    if not isinstance(max_epochs, int) or max_epochs < 0:
        raise ValueError(f"max_epochs must be an integer >= 0, got {max_epochs!r}")
    if not isinstance(max_fail, int) or max_fail < 1:
        raise ValueError(f"max_fail must be an integer >= 1, got {max_fail!r}")
    if head not in ("linear", "tanh"):
        raise ValueError(f"head must be 'linear' or 'tanh', got {head!r}")
    if precision not in ("float64", "float32"):
        raise ValueError(f"precision must be 'float64' or 'float32', got {precision!r}")
    if not isinstance(augment, int) or augment < 0:
        raise ValueError(f"augment must be an integer >= 0, got {augment!r}")
    if layout not in ("flock", "ego") or (layout == "ego" and augment):
        raise ValueError(f"layout must be 'flock' or 'ego' (ego with augment 0), got "
                         f"{layout!r} with augment {augment}")


@contextmanager
def _intra_op_threads(threads: int | Literal["auto"] | None, n_train: int) -> Iterator[None]:
    """Torch's intra-op threads set for the block and restored after it (see :func:`train`:
    ``"auto"`` is up to 2 for ``n_train >= 2000`` training rows, else 1; ``None`` leaves
    the setting alone)."""
    old_threads = torch.get_num_threads()
    if threads == "auto":
        threads = min(2, os.cpu_count() or 1) if n_train >= 2000 else 1
    if threads is not None:
        torch.set_num_threads(max(1, int(threads)))
    try:
        yield
    finally:
        if threads is not None:
            torch.set_num_threads(old_threads)


def _scg_info(opt: torch.optim.Optimizer) -> dict[str, Any]:
    """SCG's bookkeeping at the end (successes, failures, lambda_k, ...), empty for Adam."""
    if not isinstance(opt, SCG):
        return {}
    info = dict(opt.info)
    info.pop("loss", None)
    return info


def _final_mse(module: torch.nn.Module, best_state: list[torch.Tensor],
               exact: Mapping[str, tuple[torch.Tensor, torch.Tensor]],
               y_norm: MinMax) -> tuple[dict[str, float], dict[str, float]]:
    """Put the kept weights ``best_state`` into ``module`` and make it float64 (in place),
    then its MSE on each part of ``exact`` (normalised rows ``(n, D)``, ``(n, T)``): in
    normalised target units whatever the loss space, and in weight units (outputs
    reverse-mapped by ``y_norm``, unclipped); NaN for an empty part."""
    final: dict[str, float] = {}
    unit: dict[str, float] = {}
    with torch.no_grad():
        for p, b in zip(module.parameters(), best_state, strict=True):
            p.copy_(b)
        module.to(torch.float64)
        for name, (xs, ys) in exact.items():
            if xs.shape[0] == 0:
                final[name], unit[name] = float("nan"), float("nan")
                continue
            out = module(xs)
            final[name] = float(torch.mean((out - ys) ** 2))
            unit[name] = float(torch.mean(((out - ys) ** 2)
                                          * torch.as_tensor(1.0 / y_norm.gain) ** 2))
    return final, unit


def _metadata(k: int, sizes: Any, provenance: Mapping[str, Any] | None, seed: int,
              report: TrainReport, data: PreparedData) -> dict[str, Any]:
    """The trained model's metadata (plain python): ``k``, ``layer_sizes``,
    ``provenance``, ``seed``, ``versions``, ``training`` (the report without history) and
    the ``normalisation`` maps."""
    return {
        "k": k,
        "layer_sizes": list(sizes),
        "provenance": _plain(dict(provenance or {})),
        "seed": seed,
        "versions": versions(),
        "training": _plain(report.to_dict()),
        "normalisation": {"inputs": data.x_norm.to_plain(), "targets": data.y_norm.to_plain(),
                          "fitted_on": "whole data set (MATLAB configure)"},
    }


def _with_kind_scores(model: WeightModel, report: TrainReport, x: np.ndarray, y: np.ndarray,
                      test_samples: np.ndarray) -> tuple[WeightModel, TrainReport]:
    """The report (and the model's ``training`` metadata) with the per-kind scores of
    ``model`` on the test samples (rows of the original ``x (S, 6k)``, ``y (S, k*k)``);
    unchanged when there is no test set."""
    if not len(test_samples):
        return model, report
    train_samples = np.setdiff1d(np.arange(len(x)), test_samples)
    kinds = [asdict(sc) for sc in kind_scores(model, x, y, test_samples, train_samples)]
    report = replace(report, kinds=kinds)
    return model.with_metadata(training=_plain(report.to_dict())), report


def _plain(value: Any) -> Any:
    """JSON round trip: numpy scalars and tuples become plain python."""
    return json.loads(json.dumps(value, default=_json_default))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
