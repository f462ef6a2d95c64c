"""The weight predictor's data set: reading and writing it, and preparing it for training.

:func:`load_dataset` / :func:`save_dataset` read and write the ``.npz`` data set
(``inputs`` ``(S, 6k)``, ``labels`` ``(S, k*k)``, ``provenance`` a 0-d str array of JSON).
:func:`prepare_data` does what :func:`planner.training.train` does to it before the first
epoch: the seeded 70/15/15 division (:func:`split_indices`), reordered copies of the
training samples (:func:`augment_permutations`), the ego rows (:mod:`planner.ego`) and the
min-max maps onto ``[-1, 1]`` (fitted on the whole data set, as MATLAB configures its
processing functions before dividing; the tanh head's targets by their weight bounds,
:func:`weight_bounds_targets`).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .ego import ego_dataset
from .errors import PlannerError
from .files import atomic_write
from .network import MinMax

__all__ = [
    "DatasetError",
    "PreparedData",
    "check_arrays",
    "load_dataset",
    "save_dataset",
    "split_indices",
    "held_out_split",
    "augment_permutations",
    "weight_bounds_targets",
    "prepare_data",
]


class DatasetError(PlannerError, ValueError):
    """A training data set (file or arrays) cannot be used.

    Attributes: ``path`` (the file, or ``"<arrays>"``) and ``reason`` (one line).
    """

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.path = os.fspath(path)
        self.reason = " ".join(str(reason).split())
        super().__init__(f"{self.path}: {self.reason}")


def check_arrays(inputs: Any, labels: Any, source: str) -> tuple[np.ndarray, np.ndarray, int]:
    """``inputs (S, 6k)`` and ``labels (S, k*k)`` as float64 arrays, and ``k``; raises
    :class:`DatasetError` naming ``source`` for wrong shapes, no samples or non-finite
    values."""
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
    x, y, _ = check_arrays(x, y, source)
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
    x, y, _ = check_arrays(inputs, labels, os.fspath(path))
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
    """(training + validation, test) sample indices of the division that
    :func:`planner.training.train` makes for ``n`` samples and ``seed`` (its first draws),
    for scoring a trained network afterwards."""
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


@dataclass(frozen=True)
class PreparedData:
    """The rows training sees, from :func:`prepare_data`.

    ``x`` ``(N, D)`` and ``y`` ``(N, T)`` float64 in data and weight units: the samples
    (``D = 6k``, ``T = k*k``), with the augmented copies appended (``N`` grows by
    ``augment`` times the training set), or for ``layout="ego"`` their ego rows (``N = S*k``,
    ``T = k``, sample s's UAV i at row ``s*k + i``). ``train``/``val``/``test``: row indices
    into ``x`` (int64). ``test_samples``: the test set as indices of the original samples.
    ``x_norm``, ``y_norm``: the maps of inputs and targets onto ``[-1, 1]``.
    """

    x: np.ndarray
    y: np.ndarray
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    test_samples: np.ndarray
    x_norm: MinMax
    y_norm: MinMax


def prepare_data(x: np.ndarray, y: np.ndarray, split: tuple[float, float, float],
                 rng: np.random.Generator, *, augment: int = 0, head: str = "linear",
                 layout: str = "flock") -> PreparedData:
    """Divide, augment, turn into ego rows and fit the maps (see :class:`PreparedData`).

    ``x`` ``(S, 6k)``, ``y`` ``(S, k*k)`` as :func:`check_arrays` returns them. Draws from
    ``rng``: the division, then the augmentation's orders (the caller's next draws, the
    initial weights, follow). The input map is fitted on all rows (augmented copies and
    ego rows included); the targets' on all rows too for ``head="linear"``, by the weight
    bounds for ``"tanh"``.
    """
    k = x.shape[1] // 6
    i_tr, i_va, i_te = split_indices(x.shape[0], split, rng)
    test_samples = i_te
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
    return PreparedData(x, y, i_tr, i_va, i_te, test_samples, x_norm, y_norm)
