"""The weight planners by name, and the networks shipped with the package.

What ``flock-planner``, the bridge (``gcs``), its planner nodes and the simulator's closed loop
call to get a planner: :func:`make_planner` ("fixed", "mopso" or "nn") and
:func:`load_weights_planner` (a network file, or the shipped default). Not a CLI: nothing here
parses arguments or exits.
"""

from __future__ import annotations

from pathlib import Path

from .config import MopsoConfig
from .errors import PlannerError
from .nn import DEFAULT_MODEL as _DEFAULT_PATH
from .nn import LITERAL_MODEL as _LITERAL_PATH
from .weights import FixedWeights, MopsoWeights, WeightPlanner

__all__ = ["DEFAULT_MODEL", "LITERAL_MODEL", "PLANNERS", "default_model_path",
           "load_weights_planner", "make_planner"]

DEFAULT_MODEL = _DEFAULT_PATH.name
"""File name of the shipped default network (k = 5) in ``planner/models`` (docs/network.md)."""
LITERAL_MODEL = _LITERAL_PATH.name
"""File name of the network of the paper's pipeline as printed, in ``planner/models``."""

PLANNERS = ("fixed", "mopso", "nn")
"""The names :func:`make_planner` knows."""


def default_model_path(name: str = DEFAULT_MODEL) -> Path:
    """Path of a network shipped in the package (``planner/models/NAME``)."""
    return _DEFAULT_PATH.parent / name


def load_weights_planner(model: str | Path | None = None):
    """The network planner (:class:`planner.nn.NNWeights`) of the model file ``model``, or
    of the shipped default network when None; raises :class:`PlannerError` when the shipped
    one is missing and :class:`planner.network.ModelError` for a file that cannot be used."""
    from .model_file import load_model
    from .nn import NNWeights

    path = Path(model) if model else default_model_path()
    if not model and not path.exists():
        raise PlannerError(f"{path}: the shipped network is missing; train one with "
                           "flock-planner datagen + train, or pass --model")
    return NNWeights(load_model(path))


def make_planner(name: str, *, model: str | Path | None = None, self_weight: float = 1.0,
                 other_weight: float = 1.0, particles: int = 20,
                 generations: int = 58) -> WeightPlanner:
    """The weight planner called ``name``: "fixed" (``self_weight``, ``other_weight``),
    "mopso" (``particles``, ``generations``: N_P and M_G) or "nn" (``model``, see
    :func:`load_weights_planner`)."""
    if name == "fixed":
        return FixedWeights(self_weight, other_weight)
    if name == "mopso":
        return MopsoWeights(MopsoConfig(particles=particles, generations=generations))
    if name == "nn":
        return load_weights_planner(model)
    raise PlannerError(f"unknown planner {name!r}: expected fixed, mopso or nn")
