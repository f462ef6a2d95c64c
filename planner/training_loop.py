"""The training loop of :func:`planner.training.train`: losses, optimiser epochs, stopping.

:class:`Losses` gives the (optionally per-output weighted) mean squared error on each part
of the division; :func:`scg_epochs` (full-batch :class:`planner.scg.SCG`) and
:func:`adam_epochs` (mini-batch Adam) make one epoch a call; :func:`run_epochs` runs them
under MATLAB's stopping rules (:func:`stop_reason`), keeping the best-validation weights
(:class:`BestWeights`) and reporting each epoch as an :class:`EpochStats`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from .scg import SCG
from .training_data import PreparedData

__all__ = [
    "EpochStats",
    "Losses",
    "EpochStep",
    "scg_epochs",
    "adam_epochs",
    "BestWeights",
    "stop_reason",
    "EpochRun",
    "run_epochs",
]


@dataclass(frozen=True)
class EpochStats:
    """What :func:`planner.training.train` hands its ``progress`` callable after every
    epoch."""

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
class Losses:
    """The training loss on each part of the division, and the parts themselves.

    ``exact[name]`` / ``parts[name]`` (name ``"train"``, ``"val"``, ``"test"``): normalised
    inputs ``(n, D)`` and targets ``(n, T)``, float64 / in the training dtype. ``scale``
    ``(T,)``: per-output loss weights, 1 (normalised) or ``(1/gain)^2`` (weight units).
    Calling it with a name gives the mean over rows and outputs of the scaled squared
    error (a 0-d tensor in the training dtype, NaN for an empty part).
    """

    module: torch.nn.Module
    exact: dict[str, tuple[torch.Tensor, torch.Tensor]]
    parts: dict[str, tuple[torch.Tensor, torch.Tensor]]
    scale: torch.Tensor
    dtype: torch.dtype

    @classmethod
    def build(cls, module: torch.nn.Module, data: PreparedData, loss_space: str,
              dtype: torch.dtype) -> Losses:
        """The parts of ``data`` normalised, and the scale for ``loss_space``."""
        xn = torch.as_tensor(data.x_norm.apply(data.x))
        yn = torch.as_tensor(data.y_norm.apply(data.y))
        scale = torch.ones(data.y_norm.size, dtype=torch.float64)
        if loss_space == "weight":
            scale = torch.as_tensor(1.0 / data.y_norm.gain) ** 2
        index = (("train", torch.as_tensor(data.train)), ("val", torch.as_tensor(data.val)),
                 ("test", torch.as_tensor(data.test)))
        exact = {name: (xn[idx], yn[idx]) for name, idx in index}  # float64: the report
        parts = {name: (xs.to(dtype), ys.to(dtype)) for name, (xs, ys) in exact.items()}
        return cls(module, exact, parts, scale.to(dtype), dtype)

    def on(self, xs: torch.Tensor, ys: torch.Tensor) -> torch.Tensor:
        """Loss on rows ``xs (n, D)`` against ``ys (n, T)`` (``n >= 1``)."""
        return torch.mean(((self.module(xs) - ys) ** 2) * self.scale)

    def __call__(self, name: str) -> torch.Tensor:
        xs, ys = self.parts[name]
        if xs.shape[0] == 0:
            return torch.tensor(float("nan"), dtype=self.dtype)
        return self.on(xs, ys)


EpochStep = Callable[[], tuple[float, float]]
"""One epoch of an optimiser: returns the training loss after it and the gradient norm
(infinite where the optimiser does not report one)."""


def scg_epochs(params: list[torch.nn.Parameter], loss: Losses) -> tuple[SCG, EpochStep]:
    """Full-batch :class:`planner.scg.SCG` on the training loss: one epoch, one iteration.
    The training loss returned is SCG's at its new weights; the norm is SCG's."""
    opt = SCG(params)

    def closure() -> torch.Tensor:
        opt.zero_grad(set_to_none=False)
        value = loss("train")
        value.backward()
        return value

    def epoch() -> tuple[float, float]:
        tr_loss = float(opt.step(closure))
        return tr_loss, opt.info["grad_norm"]

    return opt, epoch


def adam_epochs(params: list[torch.nn.Parameter], loss: Losses, rng: np.random.Generator,
                lr: float, batch: int) -> tuple[torch.optim.Adam, EpochStep]:
    """Mini-batch Adam (learning rate ``lr``, ``batch`` rows a step): one epoch, one pass
    over the training rows in an order drawn from a torch generator seeded by one draw of
    ``rng``; the training loss returned is over all training rows after the pass."""
    opt = torch.optim.Adam(params, lr=lr)
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    xs, ys = loss.parts["train"]

    def epoch() -> tuple[float, float]:
        order = torch.randperm(xs.shape[0], generator=gen)
        for b0 in range(0, xs.shape[0], batch):
            idx = order[b0:b0 + batch]
            opt.zero_grad()
            loss.on(xs[idx], ys[idx]).backward()
            opt.step()
        with torch.no_grad():
            return float(loss("train")), float("inf")

    return opt, epoch


def _snapshot(params: list[torch.nn.Parameter]) -> list[torch.Tensor]:
    return [p.detach().clone() for p in params]


@dataclass
class BestWeights:
    """The kept weights: those of the best validation loss, or with no validation set of
    the best training loss. ``fail``: epochs since the last validation improvement in which
    the validation loss rose (an unchanged value does not count)."""

    state: list[torch.Tensor]
    val: float
    train: float
    has_val: bool
    epoch: int = 0
    fail: int = 0

    def record(self, epoch: int, tr_loss: float, va_loss: float,
               params: list[torch.nn.Parameter]) -> None:
        """Take epoch ``epoch``'s losses, keeping a copy of ``params`` if they are best."""
        if self.has_val:
            if va_loss < self.val:
                self.val, self.train, self.epoch, self.fail = va_loss, tr_loss, epoch, 0
                self.state = _snapshot(params)
            elif va_loss > self.val:
                self.fail += 1
        elif tr_loss < self.train:
            self.train, self.epoch = tr_loss, epoch
            self.state = _snapshot(params)


def stop_reason(tr_loss: float, grad_norm: float, min_grad: float, best: BestWeights,
                max_fail: int) -> str | None:
    """Why training stops after this epoch (MATLAB's wording), or None to go on."""
    if not math.isfinite(tr_loss):
        return "training loss is not finite"
    if tr_loss <= 0.0:
        return "performance goal met"
    if grad_norm <= min_grad:
        return "minimum gradient reached"
    if best.has_val and best.fail >= max_fail:
        return "validation stop"
    return None


@dataclass(frozen=True)
class EpochRun:
    """What :func:`run_epochs` did: ``history`` (epoch, train loss, validation loss) from
    epoch 0, the kept weights and their epoch, why it stopped, epochs run."""

    history: list[tuple[int, float, float]]
    best_state: list[torch.Tensor]
    best_epoch: int
    stop: str
    epochs: int


def run_epochs(epoch_step: EpochStep, loss: Losses, params: list[torch.nn.Parameter], *,
               max_epochs: int, max_fail: int, min_grad: float,
               progress: Callable[[EpochStats], None] | None) -> EpochRun:
    """Up to ``max_epochs`` epochs of ``epoch_step`` under the stopping rules, tracking the
    best weights (:class:`BestWeights`). Losses in the units of ``loss``. A
    ``KeyboardInterrupt`` stops it with the best weights so far (stop reason
    ``"interrupted"``)."""
    with torch.no_grad():
        tr_loss, va_loss = float(loss("train")), float(loss("val"))
    history = [(0, tr_loss, va_loss)]
    has_val = loss.parts["val"][0].shape[0] > 0
    best = BestWeights(_snapshot(params), va_loss, tr_loss, has_val=has_val)
    stop, epoch = "maximum epoch reached", 0
    try:
        for epoch in range(1, max_epochs + 1):
            tr_loss, grad_norm = epoch_step()
            with torch.no_grad():
                va_loss = float(loss("val"))
            history.append((epoch, tr_loss, va_loss))
            best.record(epoch, tr_loss, va_loss, params)
            if progress is not None:
                progress(EpochStats(epoch, max_epochs, tr_loss, va_loss, best.val, best.fail))
            reason = stop_reason(tr_loss, grad_norm, min_grad, best, max_fail)
            if reason is not None:
                stop = reason
                break
    except KeyboardInterrupt:  # keep what was learnt: the best weights so far
        stop = "interrupted"
    return EpochRun(history, best.state, best.epoch, stop, epoch)
