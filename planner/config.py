"""Frozen configuration of the flocking model and of MOPSO (paper section 2 and 4.1).

Every field is validated on construction; a bad value raises :class:`ConfigError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from .errors import ConfigError

__all__ = ["FlockConfig", "MopsoConfig"]


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ConfigError(name, value, "a finite number > 0")


@dataclass(frozen=True)
class FlockConfig:
    """Constants of the flocking model (MODEL.md, "Constants")."""

    c_f: float = 0.1
    """C_f, flocking-geometry gain (eq 4), 1/s."""
    c_av: float = 0.1
    """C_av, velocity-alignment gain (eq 5), dimensionless."""
    c_vf: float = 1.0
    """C_vf, flocking-velocity gain (eq 7), dimensionless."""
    c_c: float = 1e5
    """C_c, collision-avoidance gain (eq 6), m^3/s."""
    d_c: float = 20.0
    """D_c, neighbour (communication) radius, m."""
    d_d: float = 10.0
    """D_d, desired inter-UAV distance, m."""
    d_ii: float = 2.0
    """D_II, collision distance inside which repulsion acts, m."""
    d_l: float = 10.0
    """D_l, obstacle envelope margin, m."""
    c_s: float = 1.0
    """Separation gain, 1/s (beyond the paper, :func:`planner.control.separation_term`):
    eq 6 acts only inside D_II, so it cannot keep pairs farther than D_II between samples;
    0 gives MODEL.md's literal control law."""
    d_s: float = 6.0
    """Separation radius, m: pairs closer than this are pushed apart at c_s (d_s - d)."""
    v_min: float = 5.0
    """Lower horizontal airspeed limit, m/s."""
    v_max: float = 15.0
    """Upper horizontal airspeed limit, m/s."""
    v_e: tuple[float, float] = (10.0, 0.0)
    """V^e, desired velocity (North, East), m/s; its norm is V^e_xy."""
    v_tol: float = 0.25
    """V^l, airspeed snapping and convergence tolerance, m/s."""
    yaw_tol: float = 0.1
    """phi^l, yaw snapping and convergence tolerance, rad."""
    lateral_accel_max: float = 100.0
    """n_max g, largest lateral acceleration, m/s^2 (turn rate <= this / V_xy)."""
    perception: float = 105.0
    """How far ahead of the core obstacles are seen, m."""
    ts: float = 0.5
    """Planner sampling time, s (the zero-order-hold interval)."""
    substeps: int = 10
    """RK4 sub-steps per sampling interval."""

    def __post_init__(self) -> None:
        _positive(self, "c_f", "c_av", "c_vf", "c_c", "d_c", "d_d", "d_ii", "v_min", "v_max",
                  "v_tol", "yaw_tol", "lateral_accel_max", "perception", "ts")
        if not (isinstance(self.d_l, (int, float)) and math.isfinite(self.d_l) and self.d_l >= 0):
            raise ConfigError("d_l", self.d_l, "a finite number >= 0")
        for name in ("c_s", "d_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(name, value, "a finite number >= 0")
        if self.d_s > self.d_d:
            raise ConfigError("d_s", self.d_s, f"at most D_d = {self.d_d} m")
        if self.v_min >= self.v_max:
            raise ConfigError("v_min", self.v_min, f"below v_max = {self.v_max}")
        if len(self.v_e) != 2 or not all(math.isfinite(x) for x in self.v_e):
            raise ConfigError("v_e", self.v_e, "two finite numbers (North, East) in m/s")
        speed = math.hypot(*self.v_e)
        if not self.v_min <= speed <= self.v_max:
            raise ConfigError("v_e", self.v_e, f"a speed within [{self.v_min}, {self.v_max}] m/s")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ConfigError("substeps", self.substeps, "an integer >= 1")

    @property
    def v_e_xy(self) -> float:
        """V^e_xy, the desired horizontal airspeed, m/s."""
        return math.hypot(*self.v_e)

    @property
    def v_e_yaw(self) -> float:
        """atan2(V^e_y, V^e_x), the yaw of the desired velocity, rad."""
        return math.atan2(self.v_e[1], self.v_e[0])

    def replace(self, **changes: object) -> FlockConfig:
        """A copy with ``changes`` applied (validated again)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return FlockConfig(**values)  # type: ignore[arg-type]


@dataclass(frozen=True)
class MopsoConfig:
    """MOPSO settings (paper section 4.1)."""

    particles: int = 20
    """N_P, particles per UAV swarm."""
    generations: int = 58
    """M_G, evaluated generations, the initial one included."""
    inertia: float = 0.4
    """a, inertia weight of the particle velocity update (eq 14)."""
    self_weight: tuple[float, float] = (1.0, 1.1)
    """Bounds of W^i_i, the self (flocking-velocity) weight."""
    other_weight: tuple[float, float] = field(default=(0.0, 1.0))
    """Bounds of W^i_j, j != i, the neighbour weights."""
    snap_prediction: bool = True
    """Apply eq 2's snapping to the predicted next state the objectives score (MODEL.md's
    reading). False scores the unsnapped state, as an airframe that does not snap flies it
    (a departure, used for the default network's labels: docs/network.md, "Labels")."""

    def __post_init__(self) -> None:
        for name in ("particles", "generations"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(name, value, "an integer >= 1")
        if not (math.isfinite(self.inertia) and 0 <= self.inertia < 1):
            raise ConfigError("inertia", self.inertia, "a number in [0, 1)")
        for name in ("self_weight", "other_weight"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ConfigError(name, (lo, hi), "two finite numbers lo < hi")
        if not isinstance(self.snap_prediction, bool):
            raise ConfigError("snap_prediction", self.snap_prediction, "True or False")
