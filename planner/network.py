"""The weight-predicting network of paper section 4.2: MLP, min-max normalisation, model file.

The network maps one flock state of ``k`` UAVs to the ``k x k`` flocking-controller
weights (MODEL.md, "Neural network"):

- input (eq 17): ``6k`` values, per UAV slot ``(P_x, P_y, V_x, V_y, efv_x, efv_y)``
  (metres, m/s, m/s), slots row-major;
- 4 hidden layers of ``6k`` tanh ("tansig") units, linear ("purelin") output of ``k*k``
  values, row-major: row ``i`` is ``W^i``. ``head="tanh"`` (the default network's, a
  departure) puts a tanh on the output in normalised units, with the targets' range set to
  the weight bounds, so no output can leave the bounds.
- ``layout="ego"`` (the default network's, a departure; :mod:`planner.ego`): the input is
  one UAV's neighbourhood, itself in slot 1 and its k-1 nearest neighbours by distance,
  positions relative to it; the output is its own row only (``k`` values: self weight, then
  the neighbours by rank). ``"flock"`` is the paper's (``k*k`` outputs, all rows).

Inputs and targets are each mapped to ``[-1, 1]`` column by column with MATLAB's
``mapminmax`` semantics (:class:`MinMax`), and the ranges are stored with the model.

Arithmetic is float64 throughout (torch ``float64`` for training, numpy ``float64`` for
inference). The reasons: the scaled-conjugate-gradient optimiser takes a finite-difference
Hessian-vector product with a step of ``sigma / |p| = 5e-5 / |p|``; in float32 the
gradient difference would keep only ~2-3 significant digits. MATLAB trains in double as
well. At this size (3,700 parameters, batch 49) float64 costs nothing measurable.

:class:`WeightModel` bundles the layer arrays, both normalisations and plain-python
metadata; :func:`save_model` / :func:`load_model` write and read it as one file that
``torch.load(weights_only=True)`` reads without executing code (a dict of tensors and
plain values; :mod:`planner.model_file`). Any unreadable or inconsistent file raises
:class:`ModelError`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .errors import PlannerError

__all__ = [
    "ModelError",
    "MinMax",
    "WeightModel",
    "layer_sizes_for",
    "build_module",
    "init_layers",
    "versions",
]

HEADS = ("linear", "tanh")
"""Output heads: the paper's linear ("purelin") one, or tanh in normalised units."""
LAYOUTS = ("flock", "ego")
"""Input/output layouts: the paper's whole flock (k*k outputs), or one UAV's own row."""

HIDDEN_LAYERS = 4
"""Number of hidden tanh layers (paper section 4.2)."""


class ModelError(PlannerError, ValueError):
    """A model file (or in-memory model) cannot be used.

    Attributes: ``path`` (the file, or ``"<memory>"``) and ``reason`` (one line saying
    what is wrong). ``str(err)`` is ``"{path}: {reason}"``, a single line.
    """

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.path = os.fspath(path)
        self.reason = " ".join(str(reason).split())
        super().__init__(f"{self.path}: {self.reason}")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    if len(text) > 160:
        text = text[:157] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


# --------------------------------------------------------------------------- normalisation


@dataclass(frozen=True, eq=False)
class MinMax:
    """Column-wise min-max map to ``[ymin, ymax]``, exactly MATLAB's ``mapminmax``.

    ``xmin``, ``xmax``: ``(D,)`` float64, the data range per column (data units).
    Forward: ``y = (x - xoffset) * gain + ymin`` with ``gain = (ymax - ymin) / (xmax - xmin)``
    and ``xoffset = xmin``. A constant column (``xmax == xmin``) or one with
    ``gain > 1e14`` gets ``gain = 1`` and ``xoffset = ymin``, i.e. it passes through
    unchanged (MATLAB's rule), so nothing is ever divided by zero.
    """

    xmin: np.ndarray
    xmax: np.ndarray
    ymin: float = -1.0
    ymax: float = 1.0
    gain: np.ndarray = field(init=False, repr=False)
    xoffset: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        xmin = np.array(self.xmin, dtype=np.float64).reshape(-1)
        xmax = np.array(self.xmax, dtype=np.float64).reshape(-1)
        if xmin.shape != xmax.shape:
            raise ValueError(f"xmin {xmin.shape} and xmax {xmax.shape} differ in shape")
        if not (np.all(np.isfinite(xmin)) and np.all(np.isfinite(xmax))):
            raise ValueError("normalisation ranges must be finite")
        if np.any(xmax < xmin):
            raise ValueError("normalisation range with xmax < xmin")
        ymin, ymax = float(self.ymin), float(self.ymax)
        if not (math.isfinite(ymin) and math.isfinite(ymax) and ymin < ymax):
            raise ValueError("need finite ymin < ymax")
        xrange = xmax - xmin
        with np.errstate(divide="ignore", invalid="ignore"):
            gain = (ymax - ymin) / xrange
        fix = ~np.isfinite(gain) | (np.abs(gain) > 1e14) | (xrange == 0)
        gain = np.where(fix, 1.0, gain)
        xoffset = np.where(fix, ymin, xmin)
        for name, arr in (("xmin", xmin), ("xmax", xmax), ("gain", gain), ("xoffset", xoffset)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "ymin", ymin)
        object.__setattr__(self, "ymax", ymax)

    @classmethod
    def fit(cls, data: np.ndarray, ymin: float = -1.0, ymax: float = 1.0) -> MinMax:
        """Settings from ``data`` ``(S, D)``: per-column min and max over the S rows."""
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2 or data.shape[0] < 1:
            raise ValueError(f"need a (S, D) array with S >= 1, got shape {data.shape}")
        return cls(data.min(axis=0), data.max(axis=0), ymin, ymax)

    @property
    def size(self) -> int:
        """D, the number of columns."""
        return int(self.xmin.shape[0])

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Data units -> normalised units; ``x`` ``(..., D)``, float64 out."""
        return (np.asarray(x, dtype=np.float64) - self.xoffset) * self.gain + self.ymin

    def reverse(self, y: np.ndarray) -> np.ndarray:
        """Normalised units -> data units; ``y`` ``(..., D)``, float64 out."""
        return (np.asarray(y, dtype=np.float64) - self.ymin) / self.gain + self.xoffset

    def to_plain(self) -> dict[str, Any]:
        """Plain-python form (lists of floats) for metadata."""
        return {"xmin": self.xmin.tolist(), "xmax": self.xmax.tolist(),
                "ymin": self.ymin, "ymax": self.ymax}


# --------------------------------------------------------------------------- architecture


def layer_sizes_for(k: int, hidden_layers: int = HIDDEN_LAYERS,
                    layout: str = "flock") -> tuple[int, ...]:
    """Layer widths ``(6k, 6k x hidden_layers, k*k)`` (``layout="ego"``: ``k`` outputs);
    k = 5 gives 30-30-30-30-30-25 (ego: 30-30-30-30-30-5)."""
    if not isinstance(k, int) or k < 1:
        raise ValueError(f"k must be an integer >= 1, got {k!r}")
    return (6 * k, *([6 * k] * hidden_layers), k if layout == "ego" else k * k)


def init_layers(
    sizes: Sequence[int], rng: np.random.Generator
) -> list[tuple[np.ndarray, np.ndarray]]:
    """MATLAB's default initialisation of a tansig/purelin stack (``initnw``), float64.

    Hidden (tanh) layers, Nguyen-Widrow for inputs already in ``[-1, 1]``: rows of
    uniform ``[-1, 1]`` values scaled to length ``2 * 0.7 * S^(1/R)`` (S units, R inputs;
    the factor 2 maps onto tansig's active input range ``[-2, 2]``), biases evenly spaced
    over ``[-1, 1]`` times the same magnitude and the sign of the row's first weight.
    The linear output layer: uniform ``[-1, 1]`` weights and biases (what ``initnw`` does
    for a transfer function with an unbounded active range).
    Returns ``[(W (out, in), b (out,)), ...]``.
    """
    layers = []
    n = len(sizes) - 1
    for i in range(n):
        r, s = int(sizes[i]), int(sizes[i + 1])
        if i < n - 1:
            w = rng.uniform(-1.0, 1.0, size=(s, r))
            norms = np.linalg.norm(w, axis=1, keepdims=True)
            w = w / np.where(norms == 0, 1.0, norms)
            mag = 0.7 * s ** (1.0 / r)
            b = mag * np.linspace(-1.0, 1.0, s) * np.sign(w[:, 0]) if s > 1 else np.zeros(1)
            w, b = 2.0 * mag * w, 2.0 * b
        else:
            w = rng.uniform(-1.0, 1.0, size=(s, r))
            b = rng.uniform(-1.0, 1.0, size=s)
        layers.append((w, b))
    return layers


def build_module(layers: Sequence[tuple[np.ndarray, np.ndarray]],
                 head: str = "linear") -> torch.nn.Sequential:
    """A float64 ``torch.nn.Sequential`` (Linear, Tanh, ..., Linear[, Tanh]) holding
    ``layers``; ``head="tanh"`` ends it with a Tanh."""
    mods: list[torch.nn.Module] = []
    for i, (w, b) in enumerate(layers):
        lin = torch.nn.Linear(w.shape[1], w.shape[0], dtype=torch.float64)
        with torch.no_grad():
            lin.weight.copy_(torch.from_numpy(np.array(w, dtype=np.float64)))
            lin.bias.copy_(torch.from_numpy(np.array(b, dtype=np.float64)))
        mods.append(lin)
        if i < len(layers) - 1 or head == "tanh":
            mods.append(torch.nn.Tanh())
    return torch.nn.Sequential(*mods)


def layers_from_module(module: torch.nn.Module) -> list[tuple[np.ndarray, np.ndarray]]:
    """The ``(W, b)`` float64 numpy copies of every ``Linear`` of ``module``, in order."""
    out = []
    for m in module.modules():
        if isinstance(m, torch.nn.Linear):
            out.append((m.weight.detach().to(torch.float64).cpu().numpy().copy(),
                        m.bias.detach().to(torch.float64).cpu().numpy().copy()))
    return out


# --------------------------------------------------------------------------- model


class WeightModel:
    """A trained (or freshly initialised) weight predictor: layers + normalisation + metadata.

    - ``k``: UAVs per input; ``sizes``: layer widths ``(6k, ..., k*k)``.
    - ``layers``: ``[(W (out, in), b (out,)), ...]`` float64, read-only.
    - ``x_norm``: :class:`MinMax` of the ``6k`` inputs; ``y_norm``: of the ``k*k`` targets.
    - ``head``: ``"linear"`` (the paper's) or ``"tanh"`` (outputs within ``y_norm``'s range).
    - ``metadata``: plain python (str/int/float/bool/None, lists, dicts): ``provenance``
      (the data set's), ``seed``, ``versions``, ``training`` (a :class:`TrainReport` as
      a dict), anything else the producer adds.

    :meth:`forward` is the numpy inference path (float64); :meth:`forward_torch` is the
    torch oracle it is tested against. Both take raw inputs and return raw (denormalised,
    unclipped) weights.
    """

    def __init__(
        self,
        layers: Sequence[tuple[np.ndarray, np.ndarray]],
        x_norm: MinMax,
        y_norm: MinMax,
        metadata: Mapping[str, Any] | None = None,
        *,
        head: str = "linear",
        layout: str = "flock",
        source: str = "<memory>",
    ) -> None:
        if head not in HEADS:
            raise ModelError(source, f"head {head!r} is not one of {', '.join(HEADS)}")
        if layout not in LAYOUTS:
            raise ModelError(source, f"layout {layout!r} is not one of {', '.join(LAYOUTS)}")
        self.head, self.layout = head, layout
        frozen = []
        for w, b in layers:
            w = np.array(w, dtype=np.float64)
            b = np.array(b, dtype=np.float64)
            w.setflags(write=False)
            b.setflags(write=False)
            frozen.append((w, b))
        self.layers: tuple[tuple[np.ndarray, np.ndarray], ...] = tuple(frozen)
        self.x_norm = x_norm
        self.y_norm = y_norm
        self.metadata: dict[str, Any] = dict(metadata or {})
        self.sizes = _check_structure(self.layers, x_norm, y_norm, source)
        self.k = _k_from_sizes(self.sizes, source, layout)
        # Pre-folded first and last layers for the numpy path: normalisation is affine,
        # so fold x -> (x - xoffset) * gain + ymin into W1, b1 (and likewise reverse).
        w1, b1 = self.layers[0]
        xg, xo, xy = x_norm.gain, x_norm.xoffset, x_norm.ymin
        self._w1t = np.ascontiguousarray((w1 * xg).T)
        self._b1 = b1 + w1 @ (xy - xo * xg)
        self._mid = tuple((np.ascontiguousarray(w.T), b) for w, b in self.layers[1:-1])
        wl, bl = self.layers[-1]
        self._wl_raw = (np.ascontiguousarray(wl.T), bl)
        inv = 1.0 / y_norm.gain
        self._wlt = np.ascontiguousarray((wl * inv[:, None]).T)
        self._bl = (bl - y_norm.ymin) * inv + y_norm.xoffset

    @classmethod
    def initialise(
        cls,
        x_norm: MinMax,
        y_norm: MinMax,
        seed: int | np.random.Generator,
        metadata: Mapping[str, Any] | None = None,
        head: str = "linear",
        layout: str = "flock",
    ) -> WeightModel:
        """A new model with MATLAB-default initial weights (:func:`init_layers`)."""
        k = x_norm.size // 6
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        return cls(init_layers(layer_sizes_for(k, layout=layout), rng), x_norm, y_norm,
                   metadata, head=head, layout=layout)

    @property
    def n_params(self) -> int:
        """Number of weights and biases."""
        return int(sum(w.size + b.size for w, b in self.layers))

    def with_metadata(self, **changes: Any) -> WeightModel:
        """A copy whose metadata has ``changes`` merged in."""
        meta = dict(self.metadata)
        meta.update(changes)
        return WeightModel(self.layers, self.x_norm, self.y_norm, meta, head=self.head,
                           layout=self.layout)

    def to_module(self) -> torch.nn.Sequential:
        """A fresh float64 torch module holding these weights (normalised units in and out)."""
        return build_module(self.layers, self.head)

    def forward(self, inputs: np.ndarray) -> np.ndarray:
        """Raw weights ``(B, k*k)`` float64 for raw inputs ``(B, 6k)`` (numpy path).

        Normalisation is folded into the first and last layer; the result equals
        :meth:`forward_torch` to rounding (~1e-15 relative).
        """
        x = np.asarray(inputs, dtype=np.float64)
        h = np.tanh(x @ self._w1t + self._b1)
        for wt, b in self._mid:
            h = np.tanh(h @ wt + b)
        if self.head == "tanh":
            wt, b = self._wl_raw
            return self.y_norm.reverse(np.tanh(h @ wt + b))
        return h @ self._wlt + self._bl

    def forward_normalised(self, xn: np.ndarray) -> np.ndarray:
        """Normalised outputs ``(B, k*k)`` for normalised inputs ``(B, 6k)`` (numpy)."""
        h = np.asarray(xn, dtype=np.float64)
        for i, (w, b) in enumerate(self.layers):
            h = h @ w.T + b
            if i < len(self.layers) - 1 or self.head == "tanh":
                h = np.tanh(h)
        return h

    def forward_torch(self, inputs: np.ndarray) -> np.ndarray:
        """The torch oracle of :meth:`forward`: normalise, torch module, denormalise.

        Runs single-threaded under ``inference_mode`` (restoring the thread count after).
        """
        xn = self.x_norm.apply(inputs)
        module = self.to_module()
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            with torch.inference_mode():
                yn = module(torch.as_tensor(xn, dtype=torch.float64)).numpy()
        finally:
            torch.set_num_threads(threads)
        return self.y_norm.reverse(yn)


def _k_from_sizes(sizes: Sequence[int], source: str, layout: str = "flock") -> int:
    n_out = sizes[-1]
    k = n_out if layout == "ego" else int(round(math.sqrt(n_out)))
    if k < 1 or (layout != "ego" and k * k != n_out):
        raise ModelError(source, f"output width {n_out} is not k*k for an integer k")
    if sizes[0] != 6 * k:
        raise ModelError(source, f"input width {sizes[0]} does not match k = {k} "
                                 f"(expected {6 * k})")
    return k


def _check_structure(
    layers: Sequence[tuple[np.ndarray, np.ndarray]], x_norm: MinMax, y_norm: MinMax, source: str
) -> tuple[int, ...]:
    if len(layers) < 1:
        raise ModelError(source, "no layers")
    sizes = [int(layers[0][0].shape[1])] if layers[0][0].ndim == 2 else []
    for i, (w, b) in enumerate(layers):
        if w.ndim != 2 or b.ndim != 1:
            raise ModelError(source, f"layer {i}: weight must be 2-D and bias 1-D")
        if w.shape[1] != sizes[-1]:
            raise ModelError(source, f"layer {i}: takes {w.shape[1]} inputs, previous layer "
                                     f"gives {sizes[-1]}")
        if b.shape[0] != w.shape[0]:
            raise ModelError(source, f"layer {i}: bias length {b.shape[0]} != {w.shape[0]} units")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise ModelError(source, f"layer {i}: non-finite weights")
        sizes.append(int(w.shape[0]))
    if x_norm.size != sizes[0]:
        raise ModelError(source, f"input normalisation has {x_norm.size} columns, network "
                                 f"takes {sizes[0]}")
    if y_norm.size != sizes[-1]:
        raise ModelError(source, f"target normalisation has {y_norm.size} columns, network "
                                 f"gives {sizes[-1]}")
    return tuple(sizes)


def versions() -> dict[str, str]:
    """Versions of python, torch, numpy and flockbridge, for model metadata."""
    import platform

    from . import __version__

    return {"python": platform.python_version(), "torch": str(torch.__version__),
            "numpy": str(np.__version__), "flockbridge": str(__version__)}
