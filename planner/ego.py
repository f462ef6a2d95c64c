"""The default network's layout, "ego" (a departure from eq 17-18; docs/network.md).

The paper's network sees the whole k-UAV flock, in absolute positions and UAV order, and
gives all k rows of W at once. The ego network sees one UAV's neighbourhood and gives that
UAV's own row:

* input ``(6k,)``: slot 1 is the UAV itself, slots 2..k its k-1 nearest neighbours by
  distance (ascending, ties by index, as :func:`planner.nn.neighbourhood_indices`), each
  ``(P_x, P_y, V_x, V_y, efv_x, efv_y)`` with positions **relative to the UAV** (slot 1 is
  always at (0, 0)); m, m/s;
* output ``(k,)``: its self weight, then its weights over slots 2..k.

So the answer cannot depend on where the flock is (no translation rule) or on the order the
UAVs are numbered in (no permutation augmentation): the two invariances the paper's layout
has to learn or be given. A k x k MOPSO label of the paper's data set gives k training rows,
one per UAV (:func:`ego_dataset`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["ego_order", "ego_encode", "ego_dataset"]


def ego_order(positions: np.ndarray) -> np.ndarray:
    """``(S, k, k)`` int: row i of sample s = i, then the other UAVs by ascending distance
    from i, ties by index. ``positions`` ``(S, k, 2)`` m."""
    p = np.asarray(positions, dtype=np.float64)
    k = p.shape[1]
    d2 = ((p[:, :, None, :] - p[:, None, :, :]) ** 2).sum(-1)
    d2[:, np.arange(k), np.arange(k)] = -1.0
    return np.argsort(d2, axis=-1, kind="stable")


def ego_encode(positions: np.ndarray, velocities: np.ndarray, efv: np.ndarray) -> np.ndarray:
    """Ego inputs ``(B, 6k)`` of neighbourhoods already in slot order (slot 0 the UAV):
    ``positions``, ``velocities``, ``efv`` ``(B, k, 2)``; positions made relative to slot 0."""
    p = np.asarray(positions, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        rel = p - p[:, :1, :]
    stacked = np.concatenate([rel, np.asarray(velocities, dtype=np.float64),
                              np.asarray(efv, dtype=np.float64)], axis=-1)
    return stacked.reshape(stacked.shape[0], -1)


def ego_dataset(inputs: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's samples (inputs ``(S, 6k)``, labels ``(S, k*k)``) as ego rows: inputs
    ``(S*k, 6k)`` and labels ``(S*k, k)``, sample s's UAV i at row ``s*k + i``."""
    x = np.asarray(inputs, dtype=np.float64)
    s, k = x.shape[0], x.shape[1] // 6
    slots = x.reshape(s, k, 6)
    order = ego_order(slots[:, :, :2])  # (S, k, k)
    hood = slots[np.arange(s)[:, None, None], order]  # (S, k, k, 6)
    hood = hood.reshape(s * k, k, 6)
    xe = ego_encode(hood[..., :2], hood[..., 2:4], hood[..., 4:])
    y = np.asarray(labels, dtype=np.float64).reshape(s, k, k)
    ye = np.take_along_axis(y, order, axis=2).reshape(s * k, k)
    return xe, ye
