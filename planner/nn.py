"""Run-time weight prediction with the trained network (paper sections 4.2-4.3).

:func:`predict_weights` turns a flock snapshot (positions, velocities, flocking-velocity
vectors of N UAVs) into the ``(N, N)`` weight matrix ``W`` (row ``i`` = ``W^i``, UAV i's
weights over all N UAVs) that the control law (eqs 3-7) uses in place of MOPSO's.

How the ``k``-UAV network is applied to N UAVs (``mode="auto"``, the default):

- **N == k** (the paper's case): one input, slots in UAV order (``"fixed"``); row i of the
  ``k x k`` output is ``W^i``.
- **N > k** (section 4.3, "distributed computing"): UAV i builds its own input from itself
  in slot 1 and its k-1 nearest neighbours by distance, ascending, ties by index
  (``"neighbourhood"``). All N neighbourhoods go through ONE batched forward pass; UAV i
  uses row 1 of its output as its weights over its neighbourhood (entry 1 is its self
  weight); weights of UAVs outside the neighbourhood are 0. Because slots are chosen by
  distance, the result is equivariant under reordering the UAVs (up to exact ties).
- **N < k**: the flock is padded to k UAVs with *virtual* UAVs that cannot influence the
  control law: they fly the flock's mean velocity and mean efv and sit on the flock's
  lateral axis (perpendicular to the mean velocity), alternating sides, at distance
  ``R + D_c + D_d/2 + m D_d/2`` from the flock centre (R = largest distance of a real UAV
  from the centre, m = 0, 1, 2, ...), so every virtual UAV is farther than D_c from every
  real one (no u_f, u_av or u_c term), virtual UAVs stay D_d apart on each side (no
  coincident inputs) and no two are equally far from the centre (a tie would leave their
  slot order, and so the weights, to rounding). The padded flock is then treated as
  N == k (real UAVs in slots 1..N, in order) and ``W`` is the real-by-real block. N == 1
  gives ``W = [[w]]`` with w the predicted self weight.

``mode="neighbourhood"`` can also be asked for when N <= k (each UAV then sees the whole,
possibly padded, flock ordered by distance from itself); ``mode="fixed"`` needs N <= k.

Position range (section 4.3): the network only knows positions inside the per-column
range of its training inputs. With ``translate="outside"`` (default) a neighbourhood
whose positions do not all fit in that range is moved by one rigid translation ``t``
(per axis; relative positions unchanged): along each axis, with ``[t_lo, t_hi]`` the
set of shifts that put every slot's coordinate inside that slot's training range, t = 0
if 0 is in it (nothing to do), else the midpoint ``(t_lo + t_hi) / 2`` (the neighbourhood
centred in the range; when it is wider than the range, the best compromise).
``"always"`` centres every neighbourhood; ``"never"`` leaves positions alone.

Robustness: after translation, every normalised input is clipped to
``[-INPUT_CLIP, INPUT_CLIP]`` (10, i.e. 4.5 training ranges beyond either end; tanh
saturates long before), so the forward pass cannot overflow; outputs are clipped to the
weight bounds (``MopsoConfig.self_weight`` on the diagonal, ``other_weight`` elsewhere).
For any finite input the result is finite and within the bounds.

Isolated UAVs (:class:`NNWeights`, ``isolated="auto"``): for the default (ego) network, a
UAV with no other UAV within D_c gets its self weight from MOPSO's one-dimensional problem
solved exactly (:mod:`planner.isolated`) instead of from the network, which never saw such
a UAV in training; the paper's layout keeps the network's answer.

The forward pass is the numpy float64 path :meth:`WeightModel.forward` (no torch in the
hot path, so no thread settings are touched); :meth:`WeightModel.forward_torch` is its
test oracle.
"""

from __future__ import annotations

import os
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from .config import FlockConfig, MopsoConfig
from .ego import ego_encode
from .isolated import isolated_rows, isolated_self_weights
from .model_file import load_model
from .network import WeightModel

if TYPE_CHECKING:
    from .objectives import Snapshot

__all__ = [
    "INPUT_CLIP",
    "predict_weights",
    "encode_inputs",
    "neighbourhood_indices",
    "translation_into_range",
    "pad_virtual",
    "prepare_inputs",
    "NNWeights",
    "ClipCount",
    "DEFAULT_MODEL",
    "LITERAL_MODEL",
]

DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "flock-k5.pt"
"""The shipped default k = 5 network (docs/network.md), used when no path is given."""
LITERAL_MODEL = Path(__file__).resolve().parent / "models" / "paper-k5.pt"
"""The network of the paper's pipeline as printed (MODEL.md's labels, linear head)."""

INPUT_CLIP = 10.0
"""Normalised inputs are clipped to [-INPUT_CLIP, INPUT_CLIP] before the forward pass."""

_DEFAULT_FLOCK = FlockConfig()
_DEFAULT_MOPSO = MopsoConfig()

Mode = Literal["auto", "fixed", "neighbourhood"]
Translate = Literal["outside", "always", "never"]


def encode_inputs(positions: np.ndarray, velocities: np.ndarray, efv: np.ndarray) -> np.ndarray:
    """Eq 17 layout: ``(..., n, 2)`` x3 -> ``(..., 6n)``, per slot (P_x, P_y, V_x, V_y,
    efv_x, efv_y), slots row-major. Also what the data generator should store."""
    p = np.asarray(positions, dtype=np.float64)
    v = np.asarray(velocities, dtype=np.float64)
    e = np.asarray(efv, dtype=np.float64)
    stacked = np.concatenate([p, v, e], axis=-1)  # (..., n, 6)
    return stacked.reshape(*stacked.shape[:-2], stacked.shape[-2] * 6)


def neighbourhood_indices(positions: np.ndarray, k: int) -> np.ndarray:
    """``(N, k)`` int: row i = i, then its k-1 nearest other UAVs, ascending distance,
    ties by index. ``positions`` ``(N, 2)`` metres, ``N >= k``.

    ``argpartition`` picks the k+1 closest per row and a small sort orders them; when any
    two of those k+1 distances tie exactly, the rows fall back to a full stable sort so
    the tie-by-index rule holds.
    """
    p = np.asarray(positions, dtype=np.float64)
    n = p.shape[0]
    if not 1 <= k <= n:
        raise ValueError(f"need 1 <= k <= N, got k = {k}, N = {n}")
    if n > 128 and np.isfinite(p).all():  # the same rows by a k-d tree (dense is O(N^2))
        from .sparse import nearest_k
        return nearest_k(p, k)
    with np.errstate(over="ignore", invalid="ignore"):
        dx = p[:, 0, None] - p[None, :, 0]
        dy = p[:, 1, None] - p[None, :, 1]
        d2 = dx * dx + dy * dy
    d2[np.arange(n), np.arange(n)] = -1.0  # self first (every other distance is >= 0)
    if k < n:
        cand = np.argpartition(d2, k, axis=1)[:, :k + 1]
        dist = np.take_along_axis(d2, cand, axis=1)
        order = np.argsort(dist, axis=1)
        dist = np.take_along_axis(dist, order, axis=1)
        if not np.any(dist[:, 1:] == dist[:, :-1]):
            return np.take_along_axis(cand, order, axis=1)[:, :k]
    return np.argsort(d2, axis=1, kind="stable")[:, :k]


def translation_into_range(
    positions: np.ndarray, lo: np.ndarray, hi: np.ndarray, translate: Translate = "outside"
) -> np.ndarray:
    """Rigid shift ``(B, 2)`` for neighbourhoods ``positions`` ``(B, k, 2)`` into the
    per-slot box ``lo``, ``hi`` ``(k, 2)`` (see the module docstring for the rule)."""
    p = np.asarray(positions, dtype=np.float64)
    if translate == "never":
        return np.zeros((p.shape[0], 2))
    with np.errstate(over="ignore", invalid="ignore"):
        t_lo = np.maximum.reduce(lo[None] - p, axis=1)  # (B, 2)
        t_hi = np.minimum.reduce(hi[None] - p, axis=1)
        mid = 0.5 * t_lo + 0.5 * t_hi
    if translate == "always":
        t = mid
    elif translate == "outside":
        fits = (t_lo <= 0.0) & (t_hi >= 0.0)
        t = np.where(fits, 0.0, mid)
    else:
        raise ValueError(f"translate must be 'outside', 'always' or 'never', got {translate!r}")
    return np.where(np.isfinite(t), t, 0.0)


def pad_virtual(
    positions: np.ndarray,
    velocities: np.ndarray,
    efv: np.ndarray,
    k: int,
    flock: FlockConfig = _DEFAULT_FLOCK,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pad an ``N < k`` flock to ``k`` UAVs with virtual UAVs (module docstring); real
    UAVs keep rows ``0..N-1``. Returns ``(k, 2)`` positions, velocities, efv."""
    p = np.asarray(positions, dtype=np.float64)
    v = np.asarray(velocities, dtype=np.float64)
    e = np.asarray(efv, dtype=np.float64)
    n = p.shape[0]
    if n >= k:
        return p, v, e
    with np.errstate(over="ignore", invalid="ignore"):  # only for inputs near 1e308
        centre = p.mean(axis=0)
        radius = float(np.max(np.hypot(*(p - centre).T)))
        v_mean = v.mean(axis=0)
        speed = float(np.hypot(*v_mean))
        lateral = (np.array([-v_mean[1], v_mean[0]]) / speed
                   if 0 < speed < np.inf else np.array([0.0, 1.0]))
        m = np.arange(k - n)
        side = np.where(m % 2 == 0, 1.0, -1.0)
        dist = radius + flock.d_c + 0.5 * flock.d_d + m * (0.5 * flock.d_d)
        pv = centre + (side * dist)[:, None] * lateral
        vv = np.broadcast_to(v_mean, (k - n, 2))
        ev = np.broadcast_to(e.mean(axis=0), (k - n, 2))
    return np.vstack([p, pv]), np.vstack([v, vv]), np.vstack([e, ev])


def _position_box(model: WeightModel) -> tuple[np.ndarray, np.ndarray]:
    k = model.k
    lo = model.x_norm.xmin.reshape(k, 6)[:, :2]
    hi = model.x_norm.xmax.reshape(k, 6)[:, :2]
    return lo, hi


_CLIP_BOUNDS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""model -> its raw-input clip box, computed once per model."""


def _input_clip_bounds(model: WeightModel) -> tuple[np.ndarray, np.ndarray]:
    cached = _CLIP_BOUNDS.get(model)
    if cached is None:
        a = model.x_norm.reverse(np.full(model.x_norm.size, -INPUT_CLIP))
        b = model.x_norm.reverse(np.full(model.x_norm.size, INPUT_CLIP))
        cached = _CLIP_BOUNDS[model] = (np.minimum(a, b), np.maximum(a, b))
    return cached


def _clip_inputs(model: WeightModel, x: np.ndarray) -> np.ndarray:
    """Raw inputs clipped to the model's [-INPUT_CLIP, INPUT_CLIP] normalised box. Inputs
    near the float64 limit can overflow (inf - inf) on the way; such a NaN becomes 0 before
    the clip (maximum/minimum would propagate it)."""
    clip_lo, clip_hi = _input_clip_bounds(model)
    return np.minimum(np.maximum(np.where(np.isnan(x), 0.0, x), clip_lo), clip_hi)


def prepare_inputs(
    model: WeightModel,
    positions: np.ndarray,
    velocities: np.ndarray,
    efv: np.ndarray,
    *,
    mode: Mode = "auto",
    translate: Translate = "outside",
    flock: FlockConfig = _DEFAULT_FLOCK,
) -> tuple[np.ndarray, np.ndarray | None, int]:
    """The network inputs :func:`predict_weights` uses, for inspection and tests.

    Returns ``(inputs, index, n_real)``: ``inputs`` ``(B, 6k)`` raw units (translated and
    clipped); ``index`` ``(B, k)`` the UAV in each slot (``None`` in fixed mode, B = 1,
    slots = padded flock order); ``n_real`` = N.
    """
    p = np.asarray(positions, dtype=np.float64)
    v = np.asarray(velocities, dtype=np.float64)
    e = np.asarray(efv, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1 or v.shape != p.shape \
            or e.shape != p.shape:
        raise ValueError(f"positions, velocities, efv must all be (N, 2) with N >= 1, got "
                         f"{p.shape}, {v.shape}, {e.shape}")
    k, n = model.k, p.shape[0]
    if mode == "auto":
        mode = "neighbourhood" if n > k else "fixed"
    if mode == "fixed" and n > k:
        raise ValueError(f"mode 'fixed' needs N <= k = {k}, got N = {n}")
    if mode not in ("fixed", "neighbourhood"):
        raise ValueError(f"mode must be 'auto', 'fixed' or 'neighbourhood', got {mode!r}")
    if n < k:
        p, v, e = pad_virtual(p, v, e, k, flock)
    if model.layout == "ego":  # every UAV its own neighbourhood, relative positions
        index = neighbourhood_indices(p, k)[:n]
        return _clip_inputs(model, ego_encode(p[index], v[index], e[index])), index, n
    if mode == "fixed":
        index = None
        pos = p[None]  # (1, k, 2)
        vel, ef = v[None], e[None]
    else:
        index = neighbourhood_indices(p, k)  # (M, k)
        pos, vel, ef = p[index], v[index], e[index]
    lo, hi = _position_box(model)
    shift = translation_into_range(pos, lo, hi, translate)
    with np.errstate(over="ignore", invalid="ignore"):
        pos = pos + shift[:, None, :]
    return _clip_inputs(model, encode_inputs(pos, vel, ef)), index, n


def predict_weights(
    model: WeightModel,
    positions: np.ndarray,
    velocities: np.ndarray,
    efv: np.ndarray,
    *,
    mode: Mode = "auto",
    translate: Translate = "outside",
    flock: FlockConfig = _DEFAULT_FLOCK,
    mopso: MopsoConfig = _DEFAULT_MOPSO,
    clips: ClipCount | None = None,
) -> np.ndarray:
    """Weights ``W`` ``(N, N)`` float64 for a flock of N >= 1 UAVs.

    ``positions`` ``(N, 2)`` m, ``velocities`` ``(N, 2)`` m/s, ``efv`` ``(N, 2)`` m/s (eq 7's
    flocking-velocity vectors), all in the planner's (North, East) frame. Row i is UAV i's
    weights over all N UAVs: ``W[i, i]`` in ``mopso.self_weight``, ``W[i, j]`` in
    ``mopso.other_weight`` for j in i's neighbourhood, 0 outside it (N > k). See the
    module docstring for the N vs k handling, the translation rule and the clipping.
    ``clips``, when given, counts the outputs used and those clipped to the bounds.
    """
    x, index, n = prepare_inputs(model, positions, velocities, efv, mode=mode,
                                 translate=translate, flock=flock)
    k = model.k
    out = None if model.layout == "ego" else model.forward(x).reshape(-1, k, k)
    s_lo, s_hi = mopso.self_weight
    o_lo, o_hi = mopso.other_weight
    if index is None:
        raw = out[0]
        diag = np.eye(k, dtype=bool)
        w = np.where(diag, np.clip(raw, s_lo, s_hi), np.clip(raw, o_lo, o_hi))
        if clips is not None:
            clips.add(w[:n, :n], raw[:n, :n])
        return np.ascontiguousarray(w[:n, :n])
    m = index.shape[0]
    # (M, k): UAV i's weights over its slots (an ego model gives only that row)
    raw = model.forward(x) if model.layout == "ego" else out[:, 0, :]
    row = np.clip(raw, o_lo, o_hi)
    row[:, 0] = np.clip(raw[:, 0], s_lo, s_hi)
    if clips is not None:  # the outputs over real UAVs (not a padded flock's virtual ones)
        real = index[:n] < n
        clips.add(row[:n][real], raw[:n][real])
    size = max(m, int(index.max()) + 1)  # an ego model of a padded flock: m = N rows
    w = np.zeros((size, size))
    w[np.arange(m)[:, None], index] = row
    return w[:n, :n]


@dataclass
class ClipCount:
    """Network outputs used, and how many of them lay outside the weight bounds (and were
    clipped to them before use). The tanh head keeps ``clipped`` at 0."""

    outputs: int = 0
    """Weights taken from the network so far."""
    clipped: int = 0
    """Of those, the ones that had to be clipped."""
    largest: float = 0.0
    """Largest distance of a clipped output from its bound, weight units."""
    exact: int = 0
    """Self weights of UAVs with no neighbour within D_c solved exactly instead
    (:mod:`planner.isolated`); their network output is still counted above."""

    def add(self, used: np.ndarray, raw: np.ndarray) -> None:
        """Count ``raw`` outputs against the ``used`` (clipped) ones, same shape."""
        gap = np.abs(np.asarray(raw) - np.asarray(used))
        self.outputs += int(gap.size)
        self.clipped += int(np.count_nonzero(gap > 0))
        if gap.size:
            self.largest = max(self.largest, float(gap.max()))

    def as_dict(self) -> dict:
        """Plain dict (JSON)."""
        return {"outputs": self.outputs, "clipped": self.clipped, "largest": self.largest,
                "isolated_exact": self.exact}


@dataclass(frozen=True, eq=False)
class NNWeights:
    """The network as a weight planner (``planner.weights.WeightPlanner`` protocol)."""

    model: WeightModel
    mode: Mode = "auto"
    translate: Translate = "outside"
    config: MopsoConfig = field(default_factory=MopsoConfig)
    """Only its weight bounds are used."""
    name: str = "nn"
    clips: ClipCount = field(default_factory=ClipCount)
    """Outputs used and clipped so far (reported in run metadata and the bridge summary)."""
    isolated: Literal["auto", "exact", "network"] = "auto"
    """Self weight of a UAV with no neighbour within D_c: ``"exact"`` solves MOPSO's
    one-dimensional problem (:mod:`planner.isolated`), ``"network"`` asks the network,
    ``"auto"`` is exact for the default (ego) network and the network for the paper's
    layout, which stays as printed."""

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None, **options: object) -> NNWeights:
        """A planner around the model file ``path`` (default :data:`DEFAULT_MODEL`);
        raises :class:`planner.network.ModelError` when it cannot be used."""
        return cls(load_model(DEFAULT_MODEL if path is None else path), **options)  # type: ignore[arg-type]

    def weights(self, snapshot: Snapshot, cfg: FlockConfig,
                rng: np.random.Generator) -> np.ndarray:
        """``(N, N)`` weights for ``snapshot``; deterministic, ``rng`` is not used."""
        w = predict_weights(self.model, snapshot.positions, snapshot.velocities,
                            snapshot.efv, mode=self.mode, translate=self.translate,
                            flock=cfg, mopso=self.config, clips=self.clips)
        exact = self.isolated == "exact" or (self.isolated == "auto"
                                             and self.model.layout == "ego")
        if exact:
            rows = isolated_rows(snapshot.positions, cfg)
            if rows.size:
                w[rows, rows] = isolated_self_weights(snapshot, rows, cfg,
                                                      self.config.self_weight)
                self.clips.exact += int(rows.size)
        return w
