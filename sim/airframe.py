"""Airframe profiles: how a vehicle answers a velocity setpoint in GUIDED / OFFBOARD.

* ``ideal``: the paper's model (MODEL.md eqs 1-3, :func:`planner.dynamics.integrate`);
  :mod:`sim.physics` flies it exactly as before (the equivalence measurement and the
  paper reproduction use it).
* ``arducopter``: ArduCopter's GUIDED velocity control. The setpoint, its length capped at
  WPNAV_SPEED, is shaped into a jerk-limited, acceleration-limited desired velocity, as
  AC_PosControl does it (``shape_vel_accel_xy`` of AP_Math/control.cpp, read, not copied):
  the velocity error through a square-root controller of gain PSC_JERK_XY / WPNAV_ACCEL
  (linear near the target, sqrt(2 J e) far from it), the resulting acceleration vector
  limited in length to WPNAV_ACCEL (so the velocity vector slews in a straight line, as
  the reference measurement shows; ArduPilot master now gives braking priority, which fits
  that measurement worse: docs/sim.md), and the change of acceleration limited to
  PSC_JERK_XY per second. The airframe then follows that desired velocity with a
  first-order lag (the copter's velocity PID and attitude response), time constant
  :attr:`AirframeProfile.lag`.
* ``px4``: PX4's multicopter offboard velocity control with the same shaping at PX4's
  limits: MPC_XY_VEL_MAX, MPC_ACC_HOR and MPC_JERK_AUTO.

All functions are batched over the fleet: velocities and accelerations are (N, 2) arrays,
m/s and m/s^2 North/East; limits (N,) arrays in SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import SimConfigError
from .params import ParamStore

__all__ = ["AirframeProfile", "AIRFRAMES", "DEFAULT_AIRFRAME", "LIMIT_PARAMS",
           "airframe_named", "limits_si", "sqrt_controller", "shape_velocity"]


@dataclass(frozen=True)
class AirframeProfile:
    """One airframe's response to velocity setpoints."""

    name: str
    """``ideal``, ``arducopter`` or ``px4`` (the ``--airframe`` value)."""
    shaped: bool
    """True: jerk/acceleration-limited shaping (:func:`shape_velocity`) and a lag; False:
    the paper's ideal airframe."""
    autopilot: str | None
    """The autopilot whose parameters set the limits (None: any)."""
    lag: float
    """Time constant of the airframe following the shaped velocity, s (0: none)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lag) and 0.0 <= self.lag <= 5.0):
            raise SimConfigError("lag", self.lag, "0 to 5 s")
        if self.autopilot not in (None, "ardupilot", "px4"):
            raise SimConfigError("autopilot", self.autopilot, "ardupilot, px4 or None")


AIRFRAMES: dict[str, AirframeProfile] = {
    "ideal": AirframeProfile("ideal", False, None, 0.0),
    "arducopter": AirframeProfile("arducopter", True, "ardupilot", 0.2),
    "px4": AirframeProfile("px4", True, "px4", 0.2),
}
"""The profiles by ``--airframe`` name. The lag was fitted to
``shared/reference/arducopter-guided-velocity-steps.csv`` (docs/sim.md)."""

DEFAULT_AIRFRAME = {"ardupilot": "arducopter", "px4": "px4"}
"""The airframe each ``--autopilot`` flies unless ``--airframe`` says otherwise."""

LIMIT_PARAMS: dict[str, tuple[str, str, str]] = {
    "ardupilot": ("WPNAV_SPEED", "WPNAV_ACCEL", "PSC_JERK_XY"),
    "px4": ("MPC_XY_VEL_MAX", "MPC_ACC_HOR", "MPC_JERK_AUTO"),
}
"""(speed, acceleration, jerk) limit parameters of each autopilot, in that order."""


def airframe_named(name: str, autopilot: str) -> AirframeProfile:
    """The profile called ``name`` for ``autopilot``; raises :class:`SimConfigError` for an
    unknown name or one that belongs to the other autopilot."""
    profile = AIRFRAMES.get(name)
    if profile is None:
        raise SimConfigError("--airframe", name, "one of " + ", ".join(AIRFRAMES))
    if profile.autopilot is not None and profile.autopilot != autopilot:
        raise SimConfigError("--airframe", name,
                             f"an airframe of --autopilot {autopilot} (ideal or "
                             f"{DEFAULT_AIRFRAME[autopilot]})")
    return profile


def sqrt_controller(error: np.ndarray, p: np.ndarray, limit: np.ndarray, dt: float
                    ) -> np.ndarray:
    """Square-root controller on the length of ``error`` (N, 2): p |e| inside
    |e| <= limit / p^2, sqrt(2 limit (|e| - limit / (2 p^2))) beyond, never more than
    |e| / dt (no overshoot in one step); the direction of ``error`` is kept. ``p`` (N,)
    1/s, ``limit`` (N,) the second-order limit (per s^2 of the error's unit)."""
    e = np.hypot(error[:, 0], error[:, 1])
    linear = limit / (p * p)
    far = np.sqrt(2.0 * limit * np.maximum(e - 0.5 * linear, 0.0))
    c = np.where(e > linear, far, e * p)
    c = np.minimum(c, e / dt)
    return error * (c / np.maximum(e, 1e-12))[:, None]


def _limit_length(v: np.ndarray, lim: np.ndarray) -> np.ndarray:
    """Rows of ``v`` (N, 2) scaled down to length at most ``lim`` (N,)."""
    n = np.hypot(v[:, 0], v[:, 1])
    return v * np.minimum(1.0, lim / np.maximum(n, 1e-12))[:, None]


def shape_velocity(target: np.ndarray, vel: np.ndarray, accel: np.ndarray,
                   vel_max: np.ndarray, accel_max: np.ndarray, jerk_max: np.ndarray,
                   dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One step of the autopilot's velocity shaping.

    ``target`` (N, 2) the setpoint, m/s (its length capped at ``vel_max`` (N,) m/s);
    ``vel``, ``accel`` (N, 2) the shaped (desired) velocity and acceleration before the step;
    ``accel_max`` (N,) m/s^2, ``jerk_max`` (N,) m/s^3, ``dt`` s. Returns the shaped
    velocity and acceleration after the step; the velocity never longer than the larger of
    ``vel_max`` and its length before (so lowering the limit slows the vehicle down at
    ``accel_max``, not at once).
    """
    goal = _limit_length(target, vel_max)
    want = sqrt_controller(goal - vel, jerk_max / accel_max, jerk_max, dt)
    want = _limit_length(want, accel_max)
    accel = accel + _limit_length(want - accel, jerk_max * dt)
    new = vel + accel * dt
    cap = np.maximum(vel_max, np.hypot(vel[:, 0], vel[:, 1]))
    return _limit_length(new, cap), accel


def limits_si(store: ParamStore) -> tuple[float, float, float]:
    """(speed m/s, acceleration m/s^2, jerk m/s^3) limits from a vehicle's parameters
    (:data:`LIMIT_PARAMS` of its autopilot, scaled to SI)."""
    out = []
    for name in LIMIT_PARAMS[store.profile]:
        d = store.definition(name)
        assert d is not None
        out.append(store.values[name] * d.scale)
    return out[0], out[1], out[2]
