"""Training the weight predictor (paper section 4.2) and reading its data set.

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

:func:`load_dataset` / :func:`save_dataset` read and write the ``.npz`` data set
(``inputs`` ``(S, 6k)``, ``labels`` ``(S, k*k)``, ``provenance`` a 0-d str array of JSON).
"""

from __future__ import annotations

import json
import math
import os
import time
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from .ego import ego_dataset
from .errors import PlannerError
from .evaluation import kind_scores
from .files import atomic_write
from .network import MinMax, WeightModel, layers_from_module, versions
from .scg import SCG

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


class DatasetError(PlannerError, ValueError):
    """A training data set (file or arrays) cannot be used.

    Attributes: ``path`` (the file, or ``"<arrays>"``) and ``reason`` (one line).
    """

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.path = os.fspath(path)
        self.reason = " ".join(str(reason).split())
        super().__init__(f"{self.path}: {self.reason}")


@dataclass(frozen=True)
class EpochStats:
    """What :func:`train` hands its ``progress`` callable after every epoch."""

    epoch: int
    """Epochs done so far (1-based)."""
    max_epochs: int
    train_mse: float
    """Training loss at the current weights (normalised or weight units, see loss_space)."""
    val_mse: float
    best_val_mse: float
    val_fail: int
    """Epochs since the last validation improvement (stop at max_fail)."""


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


# --------------------------------------------------------------------------- data set


def _check_arrays(inputs: Any, labels: Any, source: str) -> tuple[np.ndarray, np.ndarray, int]:
    try:
        x = np.asarray(inputs, dtype=np.float64)
        y = np.asarray(labels, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DatasetError(source, f"inputs/labels are not numeric arrays ({exc})") from exc
    if x.ndim != 2 or x.shape[1] < 6 or x.shape[1] % 6:
        raise DatasetError(source, f"inputs have shape {x.shape}, expected (S, 6k)")
    k = x.shape[1] // 6
    if y.ndim != 2 or y.shape != (x.shape[0], k * k):
        raise DatasetError(source, f"labels have shape {y.shape}, expected ({x.shape[0]}, "
                                   f"{k * k}) for inputs {x.shape} (k = {k})")
    if x.shape[0] < 1:
        raise DatasetError(source, "no samples")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise DatasetError(source, "inputs or labels contain NaN or infinity")
    return x, y, k


def load_dataset(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Read a data set ``.npz``: returns ``inputs (S, 6k)``, ``labels (S, k*k)`` (float64)
    and the provenance dict. Never unpickles. Raises :class:`DatasetError` (one line) when
    the file is missing, not an npz, lacks an array, has wrong shapes or non-finite
    values, or its provenance is not a JSON object in a 0-d string array.
    """
    source = os.fspath(path)
    if not os.path.isfile(source):
        raise DatasetError(source, "no such file")
    try:
        with np.load(source, allow_pickle=False) as npz:
            missing = [k for k in ("inputs", "labels", "provenance") if k not in npz.files]
            if missing:
                raise DatasetError(source, f"missing array(s) {', '.join(missing)} "
                                           f"(has {', '.join(npz.files) or 'none'})")
            x, y, prov = npz["inputs"], npz["labels"], npz["provenance"]
    except DatasetError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as exc:
        text = " ".join(str(exc).split())[:160]
        raise DatasetError(source, f"not a readable .npz data set ({type(exc).__name__}: "
                                   f"{text})") from exc
    if x.dtype.kind not in "fiu" or y.dtype.kind not in "fiu":
        raise DatasetError(source, f"inputs/labels have dtypes {x.dtype}/{y.dtype}, expected "
                                   "float64")
    x, y, _ = _check_arrays(x, y, source)
    if prov.shape != () or prov.dtype.kind != "U":
        raise DatasetError(source, f"provenance must be a 0-d str array, got dtype "
                                   f"{prov.dtype} shape {prov.shape}")
    try:
        provenance = json.loads(str(prov[()]))
    except json.JSONDecodeError as exc:
        raise DatasetError(source, f"provenance is not JSON ({exc.msg})") from exc
    if not isinstance(provenance, dict):
        raise DatasetError(source, "provenance JSON is not an object")
    return x, y, provenance


def save_dataset(
    path: str | os.PathLike[str],
    inputs: np.ndarray,
    labels: np.ndarray,
    provenance: Mapping[str, Any],
) -> Path:
    """Write a data set that :func:`load_dataset` reads (atomically: temp file + rename)."""
    x, y, _ = _check_arrays(inputs, labels, os.fspath(path))
    text = json.dumps(dict(provenance), sort_keys=True)
    return atomic_write(path, lambda tmp: np.savez(tmp, inputs=x, labels=y,
                                                   provenance=np.array(text)), ".tmp.npz")


def split_indices(
    n: int, split: tuple[float, float, float], rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random division of ``range(n)`` into train/validation/test (MATLAB ``dividerand``).

    Sizes: ``n_val = round(split[1] n)``, ``n_test = round(split[2] n)``, the rest train.
    """
    if len(split) != 3 or any(not (math.isfinite(s) and s >= 0) for s in split):
        raise ValueError(f"split must be three fractions >= 0, got {split}")
    total = sum(split)
    if total <= 0 or split[0] <= 0:
        raise ValueError(f"split needs a positive training fraction, got {split}")
    fr = [s / total for s in split]
    n_val = int(round(fr[1] * n))
    n_test = int(round(fr[2] * n))
    n_train = n - n_val - n_test
    if n_train < 1:
        raise ValueError(f"{n} samples leave no training set for split {split}")
    perm = rng.permutation(n)
    return perm[:n_train], perm[n_train:n_train + n_val], perm[n_train + n_val:]


def held_out_split(n: int, seed: int,
                   split: tuple[float, float, float] = (0.7, 0.15, 0.15)
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(training + validation, test) sample indices of :func:`train`'s division for ``n``
    samples and ``seed`` (its first draws), for scoring a trained network afterwards."""
    tr, va, te = split_indices(n, split, np.random.default_rng(seed))
    return np.sort(np.concatenate([tr, va])), te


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


def weight_bounds_targets(k: int, self_weight: tuple[float, float] = (1.0, 1.1),
                          other_weight: tuple[float, float] = (0.0, 1.0),
                          layout: str = "flock") -> MinMax:
    """The target map of the tanh head: each output's weight bounds onto [-1, 1]: the
    ``k*k`` outputs (self on the diagonal, neighbour elsewhere, row-major), or for
    ``layout="ego"`` the ``k`` outputs of one row (self first)."""
    diag = (np.arange(k) == 0) if layout == "ego" else np.eye(k, dtype=bool).reshape(-1)
    return MinMax(np.where(diag, self_weight[0], other_weight[0]),
                  np.where(diag, self_weight[1], other_weight[1]))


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
    x, y, k = _check_arrays(inputs, labels, "<arrays>")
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
    rng = np.random.default_rng(seed)
    i_tr, i_va, i_te = split_indices(x.shape[0], split, rng)
    samples, sample_labels, test_samples = x, y, i_te
    if augment:
        xa, ya = augment_permutations(x[i_tr], y[i_tr], augment, rng)
        i_tr = np.arange(x.shape[0], x.shape[0] + len(xa))
        x, y = np.concatenate([x, xa]), np.concatenate([y, ya])
    if layout == "ego":  # sample s becomes rows s*k .. s*k + k-1
        x, y = ego_dataset(x, y)
        i_tr, i_va, i_te = ((idx[:, None] * k + np.arange(k)).reshape(-1)
                            for idx in (i_tr, i_va, i_te))
    x_norm = MinMax.fit(x)
    y_norm = (weight_bounds_targets(k, layout=layout) if head == "tanh" else MinMax.fit(y))
    init = WeightModel.initialise(x_norm, y_norm, rng, head=head, layout=layout)
    dtype = torch.float32 if precision == "float32" else torch.float64
    module = init.to_module().to(dtype)
    params = list(module.parameters())

    xn = torch.as_tensor(x_norm.apply(x))
    yn = torch.as_tensor(y_norm.apply(y))
    # Per-output loss weights: 1 (normalised) or (1/gain)^2 (weight units).
    scale = torch.ones(y_norm.size, dtype=torch.float64)
    if loss_space == "weight":
        scale = torch.as_tensor(1.0 / y_norm.gain) ** 2
    scale = scale.to(dtype)
    index = (("train", torch.as_tensor(i_tr)), ("val", torch.as_tensor(i_va)),
             ("test", torch.as_tensor(i_te)))
    exact = {name: (xn[idx], yn[idx]) for name, idx in index}  # float64: the report
    parts = {name: (xs.to(dtype), ys.to(dtype)) for name, (xs, ys) in exact.items()}

    def mse(name: str) -> torch.Tensor:
        xs, ys = parts[name]
        if xs.shape[0] == 0:
            return torch.tensor(float("nan"), dtype=dtype)
        return torch.mean(((module(xs) - ys) ** 2) * scale)

    old_threads = torch.get_num_threads()
    if threads == "auto":
        threads = min(2, os.cpu_count() or 1) if len(i_tr) >= 2000 else 1
    if threads is not None:
        torch.set_num_threads(max(1, int(threads)))
    start = time.perf_counter()
    try:
        history: list[tuple[int, float, float]] = []
        has_val = len(i_va) > 0
        with torch.no_grad():
            tr_loss, va_loss = float(mse("train")), float(mse("val"))
        history.append((0, tr_loss, va_loss))
        best_state = [p.detach().clone() for p in params]
        best_val, best_train, best_epoch, val_fail = va_loss, tr_loss, 0, 0
        stop = "maximum epoch reached"
        scg_info: dict[str, Any] = {}

        if optimizer == "scg":
            opt: torch.optim.Optimizer = SCG(params)

            def closure() -> torch.Tensor:
                opt.zero_grad(set_to_none=False)
                loss = mse("train")
                loss.backward()
                return loss
        else:
            opt = torch.optim.Adam(params, lr=adam_lr)
            gen = torch.Generator().manual_seed(int(rng.integers(2**62)))

        epoch = 0
        try:
            for epoch in range(1, max_epochs + 1):
                if optimizer == "scg":
                    tr_loss = float(opt.step(closure))
                    grad_norm = opt.info["grad_norm"]  # type: ignore[attr-defined]
                else:
                    xs, ys = parts["train"]
                    order = torch.randperm(xs.shape[0], generator=gen)
                    for b0 in range(0, xs.shape[0], adam_batch):
                        idx = order[b0:b0 + adam_batch]
                        opt.zero_grad()
                        loss = torch.mean(((module(xs[idx]) - ys[idx]) ** 2) * scale)
                        loss.backward()
                        opt.step()
                    with torch.no_grad():
                        tr_loss = float(mse("train"))
                    grad_norm = float("inf")
                with torch.no_grad():
                    va_loss = float(mse("val"))
                history.append((epoch, tr_loss, va_loss))
                if has_val:
                    if va_loss < best_val:
                        best_val, best_train, best_epoch, val_fail = va_loss, tr_loss, epoch, 0
                        best_state = [p.detach().clone() for p in params]
                    elif va_loss > best_val:
                        val_fail += 1
                elif tr_loss < best_train:
                    best_train, best_epoch = tr_loss, epoch
                    best_state = [p.detach().clone() for p in params]
                if progress is not None:
                    progress(EpochStats(epoch, max_epochs, tr_loss, va_loss, best_val, val_fail))
                if not math.isfinite(tr_loss):
                    stop = "training loss is not finite"
                    break
                if tr_loss <= 0.0:
                    stop = "performance goal met"
                    break
                if grad_norm <= min_grad:
                    stop = "minimum gradient reached"
                    break
                if has_val and val_fail >= max_fail:
                    stop = "validation stop"
                    break
        except KeyboardInterrupt:  # keep what was learnt: the best weights so far
            stop = "interrupted"
        if optimizer == "scg":
            scg_info = dict(opt.info)  # type: ignore[attr-defined]
            scg_info.pop("loss", None)
        with torch.no_grad():
            for p, b in zip(params, best_state, strict=True):
                p.copy_(b)
            module = module.to(torch.float64)
            # Normalised-unit MSE regardless of loss_space, and weight-unit MSE.
            final: dict[str, float] = {}
            unit: dict[str, float] = {}
            for name in exact:
                xs, ys = exact[name]
                if xs.shape[0] == 0:
                    final[name], unit[name] = float("nan"), float("nan")
                    continue
                out = module(xs)
                final[name] = float(torch.mean((out - ys) ** 2))
                unit[name] = float(torch.mean(((out - ys) ** 2)
                                              * torch.as_tensor(1.0 / y_norm.gain) ** 2))
        wall = time.perf_counter() - start
        used_threads = torch.get_num_threads()
    finally:
        if threads is not None:
            torch.set_num_threads(old_threads)

    report = TrainReport(
        optimizer=optimizer, seed=int(seed), epochs=epoch if max_epochs else 0,
        best_epoch=best_epoch, stop_reason=stop, n_train=len(i_tr), n_val=len(i_va),
        n_test=len(i_te), train_mse=final["train"], val_mse=final["val"],
        test_mse=final["test"], train_mse_weight=unit["train"], val_mse_weight=unit["val"],
        test_mse_weight=unit["test"], wall_time_s=wall, loss_space=loss_space, head=head,
        layout=layout,
        augment=augment, precision=precision,
        threads=used_threads, n_params=sum(p.numel() for p in params), history=history,
        scg=scg_info,
    )
    meta = {
        "k": k,
        "layer_sizes": list(init.sizes),
        "provenance": _plain(dict(provenance or {})),
        "seed": int(seed),
        "versions": versions(),
        "training": _plain(report.to_dict()),
        "normalisation": {"inputs": x_norm.to_plain(), "targets": y_norm.to_plain(),
                          "fitted_on": "whole data set (MATLAB configure)"},
    }
    model = WeightModel(layers_from_module(module), x_norm, y_norm, meta, head=head,
                        layout=layout)
    if len(i_te):
        train_samples = np.setdiff1d(np.arange(len(samples)), test_samples)
        kinds = [asdict(sc) for sc in kind_scores(model, samples, sample_labels, test_samples,
                                                  train_samples)]
        report = replace(report, kinds=kinds)
        model = model.with_metadata(training=_plain(report.to_dict()))
    return model, report


def _plain(value: Any) -> Any:
    """JSON round trip: numpy scalars and tuples become plain python."""
    return json.loads(json.dumps(value, default=_json_default))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
