"""UAV dynamics, paper eqs 1-2 as MODEL.md reads them.

State of one UAV: position P (m, North-East), horizontal airspeed V_xy (m/s) and yaw phi
(rad, from North toward East), with V = V_xy (cos phi, sin phi). Arrays carry any leading
batch shape ``B``: positions ``B + (2,)``, speed and yaw ``B``.

Continuous time, with control u = v* - V (eq 3, unit gain):

* dP/dt = V
* dV_xy/dt = u . t,            t = (cos phi, sin phi)
* dphi/dt  = (u . n) / V_xy,   n = (-sin phi, cos phi), clamped to +-n_max g / V_xy

V_xy is held in [V_min, V_max] (saturation: the derivative is zeroed at a bound it
pushes past, and the state is clipped after each sub-step). The target v* is held
constant over a sampling interval (zero-order hold) and the interval is integrated with
classic RK4 in ``cfg.substeps`` equal sub-steps; :func:`snap` applies eq 2's snapping.
"""

from __future__ import annotations

import numpy as np

from .config import FlockConfig

__all__ = ["derivative", "integrate", "snap", "wrap_angle", "velocity_of", "speed_yaw_of",
           "speed_and_yaw", "COURSE_MIN_SPEED", "step"]

COURSE_MIN_SPEED = 0.5
"""m/s: below this a measured velocity's direction is noise, so a vehicle's yaw phi is
its reported heading instead of its course (:func:`speed_and_yaw`)."""


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def velocity_of(speed: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """V = V_xy (cos phi, sin phi): shape ``B + (2,)``, m/s."""
    return np.stack([speed * np.cos(yaw), speed * np.sin(yaw)], axis=-1)


def speed_yaw_of(velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`velocity_of`: (V_xy, phi) of velocities ``B + (2,)``."""
    velocity = np.asarray(velocity, dtype=float)
    return np.hypot(velocity[..., 0], velocity[..., 1]), np.arctan2(velocity[..., 1],
                                                                    velocity[..., 0])


def speed_and_yaw(velocity: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(V_xy, phi) of measured velocities ``B + (2,)``: phi the course where V_xy >
    :data:`COURSE_MIN_SPEED`, else the vehicle's ``heading`` ``B`` (rad)."""
    speed, course = speed_yaw_of(velocity)
    return speed, np.where(speed > COURSE_MIN_SPEED, course, heading)


def derivative(speed: np.ndarray, yaw: np.ndarray, v_target: np.ndarray,
               cfg: FlockConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right-hand side of eq 1 for a held target ``v_target`` (``B + (2,)``, m/s).

    Returns (dP/dt ``B + (2,)`` m/s, dV_xy/dt ``B`` m/s^2, dphi/dt ``B`` rad/s).
    """
    v = np.clip(speed, cfg.v_min, cfg.v_max)
    c, s = np.cos(yaw), np.sin(yaw)
    ux = v_target[..., 0] - v * c
    uy = v_target[..., 1] - v * s
    dv = ux * c + uy * s
    dv = np.where(((speed >= cfg.v_max) & (dv > 0)) | ((speed <= cfg.v_min) & (dv < 0)), 0.0, dv)
    turn_max = cfg.lateral_accel_max / v
    dphi = np.clip((uy * c - ux * s) / v, -turn_max, turn_max)
    dpos = np.stack([v * c, v * s], axis=-1)
    return dpos, dv, dphi


def integrate(positions: np.ndarray, speed: np.ndarray, yaw: np.ndarray, v_target: np.ndarray,
              cfg: FlockConfig, duration: float | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate eq 1 over ``duration`` (default ``cfg.ts``) s with v* held constant.

    RK4 in ``cfg.substeps`` sub-steps; V_xy clipped to [V_min, V_max] after each one.
    Returns the new (positions, speed, yaw); yaw wrapped to [-pi, pi).
    """
    h = (cfg.ts if duration is None else duration) / cfg.substeps
    p = np.asarray(positions, dtype=float)
    v = np.asarray(speed, dtype=float)
    a = np.asarray(yaw, dtype=float)
    vt = np.asarray(v_target, dtype=float)
    for _ in range(cfg.substeps):
        p1, v1, a1 = derivative(v, a, vt, cfg)
        p2, v2, a2 = derivative(v + 0.5 * h * v1, a + 0.5 * h * a1, vt, cfg)
        p3, v3, a3 = derivative(v + 0.5 * h * v2, a + 0.5 * h * a2, vt, cfg)
        p4, v4, a4 = derivative(v + h * v3, a + h * a3, vt, cfg)
        p = p + (h / 6.0) * (p1 + 2.0 * p2 + 2.0 * p3 + p4)
        v = np.clip(v + (h / 6.0) * (v1 + 2.0 * v2 + 2.0 * v3 + v4), cfg.v_min, cfg.v_max)
        a = a + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return p, v, wrap_angle(a)


def snap(speed: np.ndarray, yaw: np.ndarray, desired_yaw: np.ndarray,
         cfg: FlockConfig) -> tuple[np.ndarray, np.ndarray]:
    """Eq 2's snapping after an interval.

    V_xy := V^e_xy where |V_xy - V^e_xy| < V^l; phi := delta where |wrap(phi - delta)| < phi^l.
    ``desired_yaw`` (delta, rad) broadcasts against ``yaw``.
    """
    speed = np.where(np.abs(speed - cfg.v_e_xy) < cfg.v_tol, cfg.v_e_xy, speed)
    desired = np.broadcast_to(desired_yaw, np.shape(yaw))
    yaw = np.where(np.abs(wrap_angle(yaw - desired)) < cfg.yaw_tol, wrap_angle(desired), yaw)
    return speed, yaw


def step(positions: np.ndarray, speed: np.ndarray, yaw: np.ndarray, v_target: np.ndarray,
         desired_yaw: np.ndarray, cfg: FlockConfig
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One sampling interval: :func:`integrate` over ts, then :func:`snap` (eqs 1-2)."""
    p, v, a = integrate(positions, speed, yaw, v_target, cfg)
    v, a = snap(v, a, desired_yaw, cfg)
    return p, v, a
