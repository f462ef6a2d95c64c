"""Weight planners: what picks the influence weights W (N, N) at each tick.

* :class:`FixedWeights`: constant weights (all 1 by default), the baseline;
* :class:`MopsoWeights`: MOPSO over (obj1, obj2) per UAV (paper section 4.1);
* the neural network (paper section 4.2) lives in :mod:`planner.nn`.

A planner is any object with ``weights(snapshot, cfg, rng) -> (N, N)``, row i = W^i.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .config import FlockConfig, MopsoConfig
from .errors import ConfigError
from .mopso import optimise_flock
from .objectives import Snapshot

__all__ = ["WeightPlanner", "FixedWeights", "MopsoWeights"]


class WeightPlanner(Protocol):
    """Chooses W (N, N) for a snapshot."""

    name: str

    def weights(self, snapshot: Snapshot, cfg: FlockConfig,
                rng: np.random.Generator) -> np.ndarray: ...


@dataclass(frozen=True)
class FixedWeights:
    """Constant weights: W^i_i = ``self_weight``, W^i_j = ``other_weight``."""

    self_weight: float = 1.0
    """Self (flocking-velocity) weight, in [1, 1.1] for the paper's bounds."""
    other_weight: float = 1.0
    """Weight of every other UAV, in [0, 1]."""
    name: str = "fixed"

    def __post_init__(self) -> None:
        for key in ("self_weight", "other_weight"):
            value = getattr(self, key)
            if not np.isfinite(value) or value < 0:
                raise ConfigError(key, value, "a finite number >= 0")

    def weights(self, snapshot: Snapshot, cfg: FlockConfig,
                rng: np.random.Generator) -> np.ndarray:
        w = np.full((snapshot.n, snapshot.n), self.other_weight)
        np.fill_diagonal(w, self.self_weight)
        return w


@dataclass(frozen=True)
class MopsoWeights:
    """MOPSO per UAV, all swarms batched (see :mod:`planner.mopso`)."""

    config: MopsoConfig = field(default_factory=MopsoConfig)
    """Particles, generations, inertia and weight bounds."""
    repeats: int = 1
    """Independent MOPSO runs per tick (successive draws of ``rng``), their answers
    averaged: an estimate of MOPSO's mean answer for the state (training labels with less
    noise, docs/network.md); 1 is the paper's single run."""
    name: str = "mopso"

    def __post_init__(self) -> None:
        if not isinstance(self.repeats, int) or isinstance(self.repeats, bool) \
                or self.repeats < 1:
            raise ConfigError("repeats", self.repeats, "an integer >= 1")

    def weights(self, snapshot: Snapshot, cfg: FlockConfig,
                rng: np.random.Generator) -> np.ndarray:
        runs = [optimise_flock(snapshot, cfg, self.config, rng).weights
                for _ in range(self.repeats)]
        return runs[0] if self.repeats == 1 else np.mean(runs, axis=0)
