"""The weight model's file: one ``torch.save`` dict that ``torch.load(weights_only=True)``
reads without executing code (docs/network.md, "Model file").

:func:`save_model` writes it atomically; :func:`load_model` reads it and raises
:class:`planner.network.ModelError` (one line naming the file and the problem) for anything
it cannot use. Version 2 adds the ``head`` and ``layout`` entries; version 1 files (the
first pipeline's, linear head, flock layout) still load.
"""

from __future__ import annotations

import logging
import os
import pickle
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .files import atomic_write
from .network import LAYOUTS, MinMax, ModelError, WeightModel, versions

__all__ = ["FORMAT", "FORMAT_VERSION", "save_model", "load_model"]

log = logging.getLogger(__name__)

FORMAT = "flockbridge.weight_model"
"""Value of the ``"format"`` key of a model file."""
FORMAT_VERSION = 2
"""Value of the ``"format_version"`` key this code writes (it reads 1 and 2; version 1,
the first pipeline's, has no ``"head"`` entry and means the linear head)."""


def save_model(path: str | os.PathLike[str], model: WeightModel) -> Path:
    """Write ``model`` to ``path`` as one file, atomically (temp file + rename).

    Layout (a dict, read with ``torch.load(path, weights_only=True)``)::

        {"format": "flockbridge.weight_model", "format_version": 2,
         "k": int, "layer_sizes": [int, ...], "head": "linear" | "tanh",
         "layout": "flock" | "ego",
         "weights": [tensor (out, in) float64, ...], "biases": [tensor (out,), ...],
         "x_min", "x_max", "y_min", "y_max": tensor float64 (input / target ranges),
         "norm_range": [-1.0, 1.0],
         "metadata": {plain python: provenance, seed, versions, training, ...}}

    Metadata must be plain python (str, int, float, bool, None, list, tuple, dict with str
    keys); anything else raises :class:`ModelError` before the file is touched.
    """
    path = Path(path)
    meta = dict(model.metadata)
    meta.setdefault("versions", versions())
    meta = _to_plain(meta, "metadata", str(path))
    blob = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "k": model.k,
        "layer_sizes": list(model.sizes),
        "head": model.head,
        "layout": model.layout,
        "weights": [torch.from_numpy(w.copy()) for w, _ in model.layers],
        "biases": [torch.from_numpy(b.copy()) for _, b in model.layers],
        "x_min": torch.from_numpy(model.x_norm.xmin.copy()),
        "x_max": torch.from_numpy(model.x_norm.xmax.copy()),
        "y_min": torch.from_numpy(model.y_norm.xmin.copy()),
        "y_max": torch.from_numpy(model.y_norm.xmax.copy()),
        "norm_range": [model.x_norm.ymin, model.x_norm.ymax],
        "metadata": meta,
    }
    return atomic_write(path, lambda tmp: torch.save(blob, tmp))


def _to_plain(value: Any, where: str, source: str) -> Any:
    """``value`` as plain python (str/int/float subclasses converted, tuples to lists);
    anything that ``torch.load(weights_only=True)`` would refuse raises ModelError."""
    if value is None or type(value) in (bool, int, float, str):
        return value
    if isinstance(value, bool):
        return bool(value)
    if isinstance(value, str):
        return str(value)
    if isinstance(value, int) and not isinstance(value, np.generic):
        return int(value)
    if isinstance(value, float) and not isinstance(value, np.generic):
        return float(value)
    if isinstance(value, (list, tuple)):
        return [_to_plain(v, f"{where}[{i}]", source) for i, v in enumerate(value)]
    if isinstance(value, dict):
        out = {}
        for key, v in value.items():
            if not isinstance(key, str):
                raise ModelError(source, f"{where}: key {key!r} is not a string")
            out[str(key)] = _to_plain(v, f"{where}.{key}", source)
        return out
    raise ModelError(source, f"{where}: {type(value).__name__} is not plain data "
                             "(str, int, float, bool, None, list, dict)")


def load_model(path: str | os.PathLike[str]) -> WeightModel:
    """Read a model written by :func:`save_model`; never executes code from the file.

    Raises :class:`ModelError` (one line naming the file and the problem) when the file
    is missing, unreadable, truncated or corrupt, not a flockbridge model, of another
    format version, or internally inconsistent (k vs layer sizes, tensor shapes,
    normalisation lengths, non-finite values).
    """
    source = os.fspath(path)
    if not os.path.exists(source):
        raise ModelError(source, "no such file")
    if os.path.isdir(source):
        raise ModelError(source, "is a directory, not a model file")
    try:
        with warnings.catch_warnings(record=True) as caught:
            # torch warns on stderr about pickles it did not write (a protocol it does
            # not expect): a note for the log, not for the user's terminal
            warnings.simplefilter("always")
            blob = torch.load(source, map_location="cpu", weights_only=True)
    except Exception as exc:  # whatever torch raises: one line here, the rest in the log
        log.debug("torch.load(%r, weights_only=True) failed: %s", source, exc, exc_info=True)
        raise ModelError(source, f"not a flockbridge weight network (torch could not load "
                                 f"it: {_torch_refusal(source, exc)})") from exc
    finally:
        for w in caught:
            log.debug("torch.load(%r): %s", source, w.message)
    return _from_blob(blob, source)


def _torch_refusal(source: str, exc: BaseException) -> str:
    """Why ``torch.load`` refused ``source``, in a few words (torch's own text runs to a
    paragraph of advice on ``weights_only``; it goes to the log at DEBUG level)."""
    if isinstance(exc, EOFError):
        return "the file is empty or cut short"
    if isinstance(exc, OSError):
        return f"cannot read it: {exc.strerror or type(exc).__name__}"
    try:
        with open(source, "rb") as f:
            head = f.read(2)
    except OSError:
        head = b""
    zipped = head == b"PK"  # torch.save's archive
    pickled = head[:1] == b"\x80"  # a pickle (protocol 2 on), torch's legacy format
    if isinstance(exc, pickle.UnpicklingError) and (zipped or pickled):
        return "unpickling refused"
    if zipped:
        return "a damaged zip archive, or one that torch did not write"
    return "not a torch file"


def _from_blob(blob: Any, source: str) -> WeightModel:
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ModelError(source, f"not a flockbridge weight network (no format = {FORMAT!r})")
    version = blob.get("format_version")
    if version not in (1, FORMAT_VERSION) or isinstance(version, bool):
        raise ModelError(source, f"format_version {version!r} is not supported "
                                 f"(this code reads 1 and {FORMAT_VERSION})")
    head = blob.get("head", "linear") if version >= 2 else "linear"
    layout = blob.get("layout", "flock") if version >= 2 else "flock"
    for key in ("head", "layout"):
        if version >= 2 and key not in blob:
            raise ModelError(source, f"missing entry {key!r} (format_version 2)")
    if layout not in LAYOUTS:
        raise ModelError(source, f"layout {layout!r} is not one of {', '.join(LAYOUTS)}")
    for key in ("k", "layer_sizes", "weights", "biases", "x_min", "x_max", "y_min", "y_max",
                "norm_range", "metadata"):
        if key not in blob:
            raise ModelError(source, f"missing entry {key!r}")
    k = blob["k"]
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise ModelError(source, f"k = {k!r} is not an integer >= 1")
    n_out = k if layout == "ego" else k * k
    sizes = blob["layer_sizes"]
    if not (isinstance(sizes, (list, tuple)) and all(isinstance(s, int) for s in sizes)
            and len(sizes) >= 2):
        raise ModelError(source, "layer_sizes is not a list of at least two integers")
    if sizes[0] != 6 * k or sizes[-1] != n_out:
        raise ModelError(source, f"k = {k} but layer sizes {list(sizes)} (expected input "
                                 f"{6 * k} and output {n_out})")
    ws, bs = blob["weights"], blob["biases"]
    if not (isinstance(ws, (list, tuple)) and isinstance(bs, (list, tuple))
            and len(ws) == len(bs) == len(sizes) - 1):
        raise ModelError(source, f"expected {len(sizes) - 1} weight and bias tensors for "
                                 f"layer sizes {list(sizes)}")
    layers = []
    for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
        if not (isinstance(w, torch.Tensor) and isinstance(b, torch.Tensor)):
            raise ModelError(source, f"layer {i}: weights are not tensors")
        if not (w.dtype.is_floating_point and b.dtype.is_floating_point):
            raise ModelError(source, f"layer {i}: weights are not floating point")
        if tuple(w.shape) != (sizes[i + 1], sizes[i]) or tuple(b.shape) != (sizes[i + 1],):
            raise ModelError(source, f"layer {i}: weight {tuple(w.shape)} / bias "
                                     f"{tuple(b.shape)} do not match layer sizes {list(sizes)}")
        layers.append((w.to(torch.float64).numpy(), b.to(torch.float64).numpy()))
    rng = blob["norm_range"]
    if not (isinstance(rng, (list, tuple)) and len(rng) == 2
            and all(isinstance(v, (int, float)) for v in rng)):
        raise ModelError(source, "norm_range is not two numbers")
    norms = []
    for lo_key, hi_key, n in (("x_min", "x_max", 6 * k), ("y_min", "y_max", n_out)):
        lo, hi = blob[lo_key], blob[hi_key]
        if not (isinstance(lo, torch.Tensor) and isinstance(hi, torch.Tensor)):
            raise ModelError(source, f"{lo_key}/{hi_key} are not tensors")
        if tuple(lo.shape) != (n,) or tuple(hi.shape) != (n,):
            raise ModelError(source, f"{lo_key}/{hi_key} have shapes {tuple(lo.shape)}/"
                                     f"{tuple(hi.shape)}, expected ({n},) for k = {k}")
        try:
            norms.append(MinMax(lo.to(torch.float64).numpy(), hi.to(torch.float64).numpy(),
                                float(rng[0]), float(rng[1])))
        except ValueError as exc:
            raise ModelError(source, f"{lo_key}/{hi_key}: {exc}") from exc
    meta = blob["metadata"]
    if not isinstance(meta, dict):
        raise ModelError(source, "metadata is not a dict")
    return WeightModel(layers, norms[0], norms[1], meta, head=head, layout=layout,
                       source=source)
