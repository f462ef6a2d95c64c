"""Airframe profiles: how a vehicle answers a velocity setpoint in GUIDED / OFFBOARD.

* ``ideal``: the paper's model (MODEL.md eqs 1-3, :func:`planner.dynamics.integrate`);
  :mod:`sim.physics` flies it exactly as before (the equivalence measurement and the
  paper reproduction use it).
* ``arducopter``: ArduCopter's GUIDED velocity control (ModeGuided::velaccel_control_run
  hands the setpoint, uncapped, to AC_PosControl::input_vel_accel_xy, which shapes the
  desired velocity with ``shape_vel_accel_xy`` of AP_Math/control.cpp; read, not copied,
  in ArduPilot 4.5's form): the velocity error through a square-root controller of gain
  PSC_JERK_XY / WPNAV_ACCEL (linear near the target, sqrt(2 J e) far from it); that
  acceleration limited to WPNAV_ACCEL *relative to the setpoint's direction*: a plain
  length limit while the component across the setpoint is at least the one along it (a
  straight-line slew, the 90-degree turns), otherwise the across component capped at
  WPNAV_ACCEL / sqrt(2) and the along one given the rest (so a turn of more than 90 degrees
  first brakes, as the reference's 114-degree turn does); the change of acceleration
  limited to PSC_JERK_XY per second. The desired velocity is held at WPNAV_SPEED (where
  ArduCopter's position controller stops moving it on once its output is limited,
  ``_limit_vector``), while the shaped acceleration keeps pushing toward the uncapped
  setpoint: so a vehicle held at the limit by a faster setpoint first unwinds that
  acceleration (about WPNAV_ACCEL / PSC_JERK_XY = 0.5 s) before it slows for a slower one,
  as the reference does. The airframe then follows that desired velocity with a
  first-order lag (the copter's velocity PID and attitude response), time constant
  :attr:`AirframeProfile.lag`.
* ``px4``: PX4's multicopter offboard velocity control at PX4's limits (MPC_XY_VEL_MAX,
  MPC_ACC_HOR, MPC_JERK_AUTO): the setpoint capped at MPC_XY_VEL_MAX, then the same
  square-root and jerk shaping with the acceleration vector's length limited to
  MPC_ACC_HOR (a straight-line slew; ArduCopter's setpoint-relative corner rule is
  ArduCopter's own, not PX4's).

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
    corner: bool = False
    """True: ArduCopter's shaping (:func:`shape_velocity` ``corner``): the setpoint uncapped,
    the acceleration limited relative to its direction, the velocity held at the limit."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lag) and 0.0 <= self.lag <= 5.0):
            raise SimConfigError("lag", self.lag, "0 to 5 s")
        if self.autopilot not in (None, "ardupilot", "px4"):
            raise SimConfigError("autopilot", self.autopilot, "ardupilot, px4 or None")


AIRFRAMES: dict[str, AirframeProfile] = {
    "ideal": AirframeProfile("ideal", False, None, 0.0),
    "arducopter": AirframeProfile("arducopter", True, "ardupilot", 0.2, corner=True),
    "px4": AirframeProfile("px4", True, "px4", 0.2),
}
"""The profiles by ``--airframe`` name. The lag, the one figure ArduCopter leaves to the
airframe, was fitted to ``shared/reference/arducopter-guided-velocity-steps.csv``
(docs/sim.md: 0.15-0.25 s all give 0.32 m/s RMS with ArduCopter's shaping)."""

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


_CORNER_RATIO = 1.0 / math.sqrt(2.0)
"""ArduPilot's CORNER_ACCELERATION_RATIO: the share of the acceleration limit kept for the
component across the setpoint."""


def _limit_corner(setpoint: np.ndarray, accel: np.ndarray, accel_max: np.ndarray
                  ) -> np.ndarray:
    """``accel`` (N, 2) limited to ``accel_max`` (N,) relative to the direction of
    ``setpoint`` (N, 2), as ArduCopter 4.5's ``shape_vel_accel_xy`` does: a length limit
    where the component across the setpoint is at least the one along it (or the setpoint
    is zero); else the across component capped at accel_max / sqrt(2) and the along one
    at what is left of accel_max."""
    n = np.hypot(setpoint[:, 0], setpoint[:, 1])
    unit = setpoint / np.maximum(n, 1e-12)[:, None]
    along = np.sum(unit * accel, axis=1)
    across = accel - unit * along[:, None]
    across2 = np.sum(across * across, axis=1)
    across = _limit_length(across, accel_max * _CORNER_RATIO)
    rest = np.sqrt(np.maximum(accel_max * accel_max - np.sum(across * across, axis=1), 0.0))
    cornered = across + unit * np.clip(along, -rest, rest)[:, None]
    plain = (n <= 0.0) | (along * along <= across2)
    return np.where(plain[:, None], _limit_length(accel, accel_max), cornered)


def shape_velocity(target: np.ndarray, vel: np.ndarray, accel: np.ndarray,
                   vel_max: np.ndarray, accel_max: np.ndarray, jerk_max: np.ndarray,
                   dt: float, corner: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """One step of the autopilot's velocity shaping.

    ``target`` (N, 2) the setpoint, m/s; ``vel``, ``accel`` (N, 2) the shaped (desired)
    velocity and acceleration before the step; ``vel_max`` (N,) m/s, ``accel_max`` (N,)
    m/s^2, ``jerk_max`` (N,) m/s^3, ``dt`` s. ``corner`` (N,) bool, default none: rows
    shaped as ArduCopter does (the setpoint uncapped, the acceleration limited relative
    to its direction by :func:`_limit_corner`); the other rows cap the setpoint's length at
    ``vel_max`` and limit the acceleration vector's length. Returns the shaped velocity and
    acceleration after the step; the velocity never longer than the larger of ``vel_max``
    and its length before (so lowering the limit slows the vehicle down at ``accel_max``,
    not at once; and on a ``corner`` row a faster setpoint keeps the acceleration pushing
    while the velocity is held at the limit).
    """
    goal = _limit_length(target, vel_max)
    want = sqrt_controller(goal - vel, jerk_max / accel_max, jerk_max, dt)
    want = _limit_length(want, accel_max)
    if corner is not None and corner.any():
        c_want = sqrt_controller(target - vel, jerk_max / accel_max, jerk_max, dt)
        c_want = _limit_corner(target, c_want, accel_max)
        want = np.where(corner[:, None], c_want, want)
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
