"""How much a weight network learns, per weight kind (docs/network.md, "What it learns").

A label row ``W^i`` (k values) holds one self weight and k-1 neighbour weights. The
neighbours are ranked by their distance from UAV i in that input (rank 1 the nearest), so
"neighbour 1" means the same thing in every sample whatever the slot order. For each kind
:func:`kind_scores` gives, over the held-out samples:

* ``mse``: the network's squared error (its outputs clipped to the weight bounds, as flown),
  weight units;
* ``mse_mean``: the squared error of always predicting the training labels' mean of that
  kind (what a network that learnt nothing would score);
* ``r2 = 1 - SSE / SST`` about the held-out labels' own mean.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .ego import ego_dataset, ego_order
from .network import WeightModel

__all__ = ["KindScore", "kinds_of", "kind_scores"]


@dataclass(frozen=True)
class KindScore:
    """Scores of one weight kind over the held-out samples."""

    kind: str
    """``"self"`` or ``"neighbour r"`` (r = distance rank, 1 = nearest)."""
    count: int
    """Labels of this kind scored."""
    mse: float
    """The network's mean squared error, weight units^2."""
    mse_mean: float
    """The mean squared error of predicting the training mean of this kind."""
    r2: float
    """Coefficient of determination (1 perfect, 0 no better than the held-out mean)."""


def kinds_of(inputs: np.ndarray) -> np.ndarray:
    """Kind code of every label entry: (S, k, k) ints, 0 = self, r = neighbour of rank r.

    ``inputs`` (S, 6k) laid out as eq 17 (slot j: P_x, P_y at columns 6j, 6j + 1); ties in
    distance are ranked by slot index.
    """
    x = np.asarray(inputs, dtype=float)
    s, k = x.shape[0], x.shape[1] // 6
    order = ego_order(x.reshape(s, k, 6)[:, :, :2])  # row i: i, then by distance
    return np.argsort(order, axis=-1)  # the inverse permutation: each slot's rank


def kind_scores(model: WeightModel, inputs: np.ndarray, labels: np.ndarray,
                test: np.ndarray, train: np.ndarray,
                bounds: tuple[tuple[float, float], tuple[float, float]] = ((1.0, 1.1),
                                                                          (0.0, 1.0)),
                ) -> list[KindScore]:
    """Per-kind scores of ``model`` on samples ``test`` (indices into ``inputs (S, 6k)`` /
    ``labels (S, k*k)``), the baseline mean taken over samples ``train``. ``bounds``:
    (self, neighbour) weight bounds the outputs are clipped to."""
    x, y = np.asarray(inputs, float), np.asarray(labels, float)
    k = model.k
    kinds = kinds_of(x)
    y3 = y.reshape(-1, k, k)
    diag = np.eye(k, dtype=bool)
    if model.layout == "ego":  # each state's k ego rows, put back as its k x k matrix
        xe, _ = ego_dataset(x[test], y[test])
        rows = model.forward(xe).reshape(-1, k, k)
        order = ego_order(x[test].reshape(-1, k, 6)[:, :, :2])
        out = np.empty_like(rows)
        np.put_along_axis(out, order, rows, axis=2)
    else:
        out = model.forward(x[test]).reshape(-1, k, k)
    (s_lo, s_hi), (o_lo, o_hi) = bounds
    pred = np.where(diag, np.clip(out, s_lo, s_hi), np.clip(out, o_lo, o_hi))
    scores = []
    for r in range(k):
        name = "self" if r == 0 else f"neighbour {r}"
        truth = y3[test][kinds[test] == r]
        guess = pred[kinds[test] == r]
        base = float(y3[train][kinds[train] == r].mean())
        sst = float(((truth - truth.mean()) ** 2).sum())
        sse = float(((truth - guess) ** 2).sum())
        scores.append(KindScore(name, int(truth.size), sse / truth.size,
                                float(((truth - base) ** 2).mean()),
                                1.0 - sse / sst if sst > 0 else float("nan")))
    return scores
