"""flockbridge planner: the He & Wang velocity-controllable flocking model, pure and batched.

Arrays, a frozen config and an explicit ``numpy.random.Generator`` in, arrays out; no
sockets, clocks or global state. ``planner`` imports neither ``gcs`` nor ``sim``.
"""

from .config import FlockConfig, MopsoConfig
from .errors import ConfigError, PlannerError, ScenarioError

__all__ = ["FlockConfig", "MopsoConfig", "PlannerError", "ConfigError", "ScenarioError"]
__version__ = "0.1.0"
