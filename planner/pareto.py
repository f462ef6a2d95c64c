"""Pareto dominance and batched non-dominated filtering (minimisation).

Batched over a leading axis B (one repository per UAV): objective arrays ``(B, M, K)``
with a validity mask ``(B, M)``; padding rows are invalid.
"""

from __future__ import annotations

import numpy as np

__all__ = ["dominates", "nondominated", "nondominated_pairwise", "compact"]


def dominates(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a dominates b (all a <= b and some a < b), over the last axis; broadcasts."""
    return np.all(a <= b, axis=-1) & np.any(a < b, axis=-1)


def nondominated(objs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(B, M) bool: valid rows of ``objs`` (B, M, K) that no other valid row dominates.

    Two objectives (K = 2) take a sort-and-sweep in O(M log M): sorted by (obj1, obj2), a
    row is dominated exactly when an earlier row of smaller obj1 has obj2 <= its own, or an
    earlier row of equal obj1 has a smaller obj2. Other K use
    :func:`nondominated_pairwise`, the O(M^2) definition (and this one's test oracle).
    """
    if objs.shape[-1] != 2:
        return nondominated_pairwise(objs, valid)
    b, m = valid.shape
    f1 = np.where(valid, objs[..., 0], np.inf)
    f2 = np.where(valid, objs[..., 1], np.inf)
    order = np.lexsort((f2, f1), axis=1)
    s1 = np.take_along_axis(f1, order, axis=1)
    s2 = np.take_along_axis(f2, order, axis=1)
    idx = np.broadcast_to(np.arange(m), (b, m))
    new_group = np.ones((b, m), bool)
    new_group[:, 1:] = s1[:, 1:] != s1[:, :-1]
    group_start = np.maximum.accumulate(np.where(new_group, idx, 0), axis=1)
    before = np.full((b, m + 1), np.inf)  # before[:, k] = min obj2 of sorted rows < k
    before[:, 1:] = np.minimum.accumulate(s2, axis=1)
    rows = np.arange(b)[:, None]
    dominated = (before[rows, group_start] <= s2) | (s2[rows, group_start] < s2)
    keep = np.empty((b, m), bool)
    keep[rows, order] = ~dominated
    return keep & valid


def nondominated_pairwise(objs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(B, M) bool, by the definition: no valid row dominates it (O(M^2))."""
    dom = dominates(objs[:, :, None, :], objs[:, None, :, :])  # [b, x, y]: x dominates y
    dom &= valid[:, :, None]
    return valid & ~dom.any(axis=1)


def compact(keep: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Move the kept rows of each array (B, M, ...) to the front in their order, trim the
    padding to the largest count, and return (mask (B, R), *arrays trimmed to R)."""
    width = max(int(keep.sum(axis=1).max()), 1)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :width]
    rows = np.arange(keep.shape[0])[:, None]
    return (keep[rows, order],) + tuple(arr[rows, order] for arr in arrays)
