"""Batched flight physics of the whole fleet on one simulated clock.

State over N vehicles (numpy arrays, index = vehicle slot):

* ``pos`` (N, 2) m North/East of the fleet origin; ``speed`` (N,) horizontal speed m/s;
  ``yaw`` (N,) rad from North toward East (course = heading, as in MODEL.md);
* ``alt`` (N,) m above the vehicle's home, ``vz`` (N,) m/s, positive *up*.

Each vehicle is in one *motion* (set by its autopilot, :mod:`sim.vehicle`):

* ``GROUND``  - on the ground, nothing moves;
* ``VEL``     - flies the velocity setpoint ``v_cmd`` (N, 2): the *ideal airframe* follows
  :func:`planner.dynamics.integrate` exactly (zero-order hold of the last setpoint over
  each physics step, RK4), so V_xy stays in [V_min, V_max]. Below V_min (from a hover)
  the simple model below tracks the setpoint like a multirotor; once the speed reaches
  V_min (0.99 V_min) the ideal airframe takes over and keeps it;
* ``HOLD``    - brakes to zero horizontal velocity and holds;
* ``POS``     - flies to ``pos_cmd`` (N, 2) at up to ``speed_cmd`` (N,) m/s;
* ``TAKEOFF`` / ``LAND`` - vertical only, horizontal braking.

The simple model (HOLD, POS, transitions) is a first-order velocity response, time
constant ``tau`` s, with the acceleration limited to ``accel_max`` m/s^2. Vertically
every airborne motion tracks an altitude target ``alt_cmd`` (P gain ``alt_gain`` 1/s);
with ``vz_mode`` True a climb rate ``vz_cmd`` moves that target (feed-forward), so a zero
climb rate holds the altitude; vertical speed limited to [-descent, climb] m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.config import FlockConfig
from planner.dynamics import derivative, integrate, speed_yaw_of, velocity_of, wrap_angle

from .airframe import AirframeProfile, shape_velocity
from .errors import SimConfigError

__all__ = ["GROUND", "HOLD", "VEL", "POS", "TAKEOFF", "LAND", "MOTION_NAMES",
           "AirframeConfig", "Fleet", "contacts"]

GROUND, HOLD, VEL, POS, TAKEOFF, LAND = range(6)
MOTION_NAMES = ("GROUND", "HOLD", "VEL", "POS", "TAKEOFF", "LAND")
GRAVITY = 9.80665
_ENGAGE = 0.99
"""The ideal airframe engages at this fraction of V_min (then clips to V_min)."""


@dataclass(frozen=True)
class AirframeConfig:
    """Physics settings shared by every vehicle."""

    flock: FlockConfig = field(default_factory=FlockConfig)
    """The paper's model constants (V_min, V_max, n_max g)."""
    rate: float = 50.0
    """Physics steps per simulated second."""
    rk4_substeps: int = 1
    """RK4 sub-steps per physics step for the ideal airframe (h = 1 / (rate * this))."""
    accel_max: float = 5.0
    """Horizontal acceleration limit of the simple model, m/s^2."""
    vertical_accel_max: float = 5.0
    """Vertical acceleration limit, m/s^2."""
    tau: float = 0.5
    """Time constant of the simple model's velocity response, s."""
    alt_gain: float = 1.0
    """Altitude-hold gain, 1/s."""
    vertical_tau: float = 0.25
    """Time constant of the vertical velocity response, s (with ``alt_gain`` = 1/s the
    altitude loop is critically damped)."""
    velocity_tau: float = 1.0
    """Time constant of the ideal airframe's velocity loop, s: u = (v* - V) / tau; 1 s is
    the paper's eq 3 and uses :func:`planner.dynamics.integrate` itself."""
    body_radius: float = 1.0
    """Collision radius of a vehicle, m (two vehicles collide closer than twice this)."""

    def __post_init__(self) -> None:
        for name in ("rate", "accel_max", "vertical_accel_max", "tau", "alt_gain", "vertical_tau",
                     "body_radius", "velocity_tau"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise SimConfigError(name, value, "a finite number > 0")
        if not 1.0 <= self.rate <= 1000.0:
            raise SimConfigError("rate", self.rate, "1 to 1000 Hz")
        if not isinstance(self.rk4_substeps, int) or self.rk4_substeps < 1:
            raise SimConfigError("rk4_substeps", self.rk4_substeps, "an integer >= 1")

    @property
    def dt(self) -> float:
        """Physics step, s."""
        return 1.0 / self.rate


class Fleet:
    """State arrays of N vehicles and the vectorised physics step."""

    def __init__(self, home_ne: np.ndarray, airframe: AirframeConfig | None = None) -> None:
        self.airframe = airframe or AirframeConfig()
        self._cfg = self.airframe.flock.replace(substeps=self.airframe.rk4_substeps)
        home_ne = np.asarray(home_ne, dtype=float).reshape(-1, 2)
        n = home_ne.shape[0]
        self.n = n
        self.home = home_ne.copy()
        """(N, 2) home of each vehicle, m from the fleet origin (its EKF origin too)."""
        self.pos = home_ne.copy()
        self.speed = np.zeros(n)
        self.yaw = np.zeros(n)
        self.alt = np.zeros(n)
        self.vz = np.zeros(n)
        self.motion = np.full(n, GROUND, dtype=np.int8)
        self.v_cmd = np.zeros((n, 2))
        self.pos_cmd = home_ne.copy()
        self.speed_cmd = np.full(n, 5.0)
        self.alt_cmd = np.zeros(n)
        self.vz_cmd = np.zeros(n)
        self.vz_mode = np.zeros(n, dtype=bool)
        self.climb = np.full(n, 2.5)
        self.descent = np.full(n, 1.5)
        self.yaw_rate = np.zeros(n)
        """(N,) rad/s over the last step (for ATTITUDE)."""
        self.accel = np.zeros(n)
        """(N,) forward acceleration over the last step, m/s^2."""
        self.nonfinite_steps = 0
        """Steps in which a non-finite value was computed and discarded."""
        # Airframe profile per vehicle (sim/airframe.py); all ideal until set.
        self.shaped = np.zeros(n, dtype=bool)
        """(N,) True where the vehicle flies a shaped (autopilot-like) airframe."""
        self.lag = np.zeros(n)
        """(N,) s, the shaped airframe's lag behind its desired velocity."""
        self.corner = np.zeros(n, dtype=bool)
        """(N,) True where the shaping is ArduCopter's (:attr:`AirframeProfile.corner`)."""
        self.vel_lim = np.full(n, 10.0)
        """(N,) m/s, horizontal speed limit of velocity setpoints (shaped airframes)."""
        self.acc_lim = np.full(n, 2.5)
        """(N,) m/s^2, horizontal acceleration limit (shaped airframes)."""
        self.jerk_lim = np.full(n, 5.0)
        """(N,) m/s^3, horizontal jerk limit (shaped airframes)."""
        self.shape_vel = np.zeros((n, 2))
        """(N, 2) m/s, the shaped (desired) velocity of the autopilot's velocity shaping."""
        self.shape_acc = np.zeros((n, 2))
        """(N, 2) m/s^2, its acceleration."""

    def set_airframe(self, profile: AirframeProfile, rows: np.ndarray | slice = slice(None)
                     ) -> None:
        """Fly ``rows`` (default all) on ``profile`` (limits are set by the autopilot)."""
        self.shaped[rows] = profile.shaped
        self.lag[rows] = profile.lag
        self.corner[rows] = profile.corner

    @property
    def velocity(self) -> np.ndarray:
        """(N, 2) horizontal velocity North/East, m/s."""
        return velocity_of(self.speed, self.yaw)

    def place(self, i: int, ne: np.ndarray, alt: float, velocity: np.ndarray) -> None:
        """Put vehicle ``i`` at ``ne`` (m), ``alt`` (m) with horizontal ``velocity`` (m/s)."""
        self.pos[i] = ne
        self.alt[i] = alt
        self.vz[i] = 0.0
        s, y = speed_yaw_of(np.asarray(velocity, dtype=float))
        self.speed[i] = float(s)
        self.yaw[i] = float(y) if float(s) > 0 else self.yaw[i]
        self.shape_vel[i] = velocity_of(self.speed[i:i + 1], self.yaw[i:i + 1])[0]
        self.shape_acc[i] = 0.0

    def step(self) -> None:
        """Advance every vehicle by one physics step (``airframe.dt`` s): horizontally
        (:meth:`_horizontal`), vertically (:meth:`_vertical`), and no non-finite value
        into the state (:meth:`_keep_finite`)."""
        dt = self.airframe.dt
        speed, yaw = self.speed, self.yaw
        ground = self.motion == GROUND
        new_pos, new_speed, new_yaw = self._horizontal(ground)
        alt_new, vz_new = self._vertical(ground)
        self._keep_finite(new_pos, new_speed, new_yaw, alt_new, vz_new)
        self.yaw_rate = wrap_angle(new_yaw - yaw) / dt
        self.accel = (new_speed - speed) / dt
        self.pos, self.speed, self.yaw = new_pos, new_speed, new_yaw
        self.alt, self.vz = alt_new, vz_new

    def _horizontal(self, ground: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each row's horizontal step by its airframe and motion (``ground`` (N,) bool):
        the ideal airframe in VEL from V_min up, the shaped airframes in VEL
        (:meth:`_shaped`), the simple model otherwise; nothing moves below 0.3 m.
        Returns (pos (N, 2), speed (N,), yaw (N,)); updates the shaping state."""
        motion, speed, yaw, pos = self.motion, self.speed, self.yaw, self.pos
        airborne = (self.alt > 0.3) & ~ground
        shaped = self.shaped & (motion == VEL) & airborne
        p_id, s_id, y_id = self._ideal()
        vel, p_simple, s_simple, y_simple = self._simple()

        ideal = (motion == VEL) & (speed >= _ENGAGE * self._cfg.v_min) & airborne \
            & ~self.shaped
        frozen = ~airborne
        new_pos = np.where(ideal[:, None], p_id, p_simple)
        new_speed = np.where(ideal, s_id, s_simple)
        new_yaw = np.where(ideal, y_id, y_simple)
        if shaped.any():
            new_pos, new_speed, new_yaw = self._shaped(shaped, vel, new_pos, new_speed, new_yaw)
        else:
            self.shape_vel = velocity_of(new_speed, new_yaw)
            self.shape_acc = np.zeros((self.n, 2))
        # On the ground (or below 0.3 m) nothing moves horizontally.
        new_pos = np.where(frozen[:, None], pos, new_pos)
        new_speed = np.where(frozen, 0.0, new_speed)
        new_yaw = np.where(frozen, yaw, new_yaw)
        return new_pos, new_speed, new_yaw

    def _ideal(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ideal airframe: the paper's model, v* held over the step (every row; the
        unchanged state when every vehicle is shaped). Returns (pos, speed, yaw)."""
        af = self.airframe
        if self.shaped.all():
            return self.pos, self.speed, self.yaw
        if af.velocity_tau == 1.0:
            return integrate(self.pos, self.speed, self.yaw, self.v_cmd, self._cfg,
                             duration=af.dt)
        return _integrate_tau(self.pos, self.speed, self.yaw, self.v_cmd, self._cfg, af.dt,
                              af.velocity_tau)

    def _simple(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Simple model: a first-order, acceleration-limited velocity response toward
        ``pos_cmd`` (POS), ``v_cmd`` (VEL, as a multirotor below V_min) or zero (every
        row). Returns (velocity before (N, 2), pos (N, 2), speed (N,), yaw (N,))."""
        af, cfg = self.airframe, self._cfg
        dt = af.dt
        motion, speed, yaw, pos = self.motion, self.speed, self.yaw, self.pos
        vel = velocity_of(speed, yaw)
        vd = np.zeros_like(vel)
        is_pos = motion == POS
        if is_pos.any():
            d = self.pos_cmd - pos
            dist = np.hypot(d[:, 0], d[:, 1])
            sp = np.minimum(self.speed_cmd, np.sqrt(2.0 * af.accel_max * 0.5 * dist))
            sp = np.minimum(sp, dist / af.tau)
            unit = d / np.maximum(dist, 1e-9)[:, None]
            vd = np.where(is_pos[:, None], unit * sp[:, None], vd)
        is_vel = motion == VEL
        if is_vel.any():  # below V_min: track the setpoint as a multirotor would
            cs, cy = speed_yaw_of(self.v_cmd)
            vcmd = velocity_of(np.minimum(cs, cfg.v_max), cy)
            vd = np.where(is_vel[:, None], vcmd, vd)
        dv = (vd - vel) * min(1.0, dt / af.tau)
        dvn = np.hypot(dv[:, 0], dv[:, 1])
        lim = af.accel_max * dt
        dv = dv * np.minimum(1.0, lim / np.maximum(dvn, 1e-12))[:, None]
        vel_new = vel + dv
        p_simple = pos + 0.5 * (vel + vel_new) * dt
        s_simple, y_simple = speed_yaw_of(vel_new)
        y_simple = np.where(s_simple > 1e-3, y_simple, yaw)
        return vel, p_simple, s_simple, y_simple

    def _vertical(self, ground: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each row's vertical step (``ground`` (N,) bool): a climb-rate command moves the
        altitude target (so vz = 0 holds the altitude, as an autopilot's position
        controller does); the target is tracked with a P gain. Returns (alt (N,) m,
        vz (N,) m/s); updates ``alt_cmd``."""
        af = self.airframe
        dt = af.dt
        alt, vz = self.alt, self.vz
        vz_ff = np.where(self.vz_mode, np.clip(self.vz_cmd, -self.descent, self.climb), 0.0)
        self.alt_cmd = np.maximum(self.alt_cmd + vz_ff * dt, -1.0)
        vzd = vz_ff + af.alt_gain * (self.alt_cmd - alt)
        vzd = np.clip(vzd, -self.descent, self.climb)
        vzd = np.where(ground, 0.0, vzd)
        dvz = np.clip((vzd - vz) * min(1.0, dt / af.vertical_tau), -af.vertical_accel_max * dt,
                      af.vertical_accel_max * dt)
        vz_new = vz + dvz
        alt_new = alt + 0.5 * (vz + vz_new) * dt
        below = alt_new <= 0.0
        alt_new = np.where(below, 0.0, alt_new)
        vz_new = np.where(below & (vz_new < 0), 0.0, vz_new)
        vz_new = np.where(ground, 0.0, vz_new)
        return alt_new, vz_new

    def _keep_finite(self, new_pos: np.ndarray, new_speed: np.ndarray, new_yaw: np.ndarray,
                     alt_new: np.ndarray, vz_new: np.ndarray) -> None:
        """Never let a non-finite value into the state: a row with one keeps its position,
        yaw and altitude, stops, and restarts its shaping (``new_*`` changed in place;
        counted in ``nonfinite_steps``)."""
        speed, yaw, pos, alt = self.speed, self.yaw, self.pos, self.alt
        ok = (np.isfinite(new_pos).all(axis=1) & np.isfinite(new_speed) & np.isfinite(new_yaw)
              & np.isfinite(alt_new) & np.isfinite(vz_new)
              & np.isfinite(self.shape_vel).all(axis=1) & np.isfinite(self.shape_acc).all(axis=1))
        if not ok.all():
            self.nonfinite_steps += 1
            self.shape_vel[~ok] = velocity_of(speed, yaw)[~ok]
            self.shape_acc[~ok] = 0.0
            new_pos[~ok] = pos[~ok]
            new_speed[~ok] = 0.0
            new_yaw[~ok] = yaw[~ok]
            alt_new[~ok] = alt[~ok]
            vz_new[~ok] = 0.0

    def _shaped(self, rows: np.ndarray, vel: np.ndarray, new_pos: np.ndarray,
                new_speed: np.ndarray, new_yaw: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The shaped airframes' step for ``rows`` (N,) bool; ``vel`` (N, 2) m/s before the
        step; the other rows keep ``new_*`` and their shaping state restarts from their new
        velocity. Returns (pos (N, 2), speed (N,), yaw (N,))."""
        dt = self.airframe.dt
        sv, sa = shape_velocity(self.v_cmd, self.shape_vel, self.shape_acc, self.vel_lim,
                                self.acc_lim, self.jerk_lim, dt, self.corner)
        k = np.minimum(1.0, dt / np.maximum(self.lag, 1e-9))
        v = vel + (sv - vel) * k[:, None]
        p = self.pos + 0.5 * (vel + v) * dt
        s, y = speed_yaw_of(v)
        y = np.where(s > 1e-3, y, self.yaw)
        new_pos = np.where(rows[:, None], p, new_pos)
        new_speed = np.where(rows, s, new_speed)
        new_yaw = np.where(rows, y, new_yaw)
        self.shape_vel = np.where(rows[:, None], sv, velocity_of(new_speed, new_yaw))
        self.shape_acc = np.where(rows[:, None], sa, 0.0)
        return new_pos, new_speed, new_yaw


def _integrate_tau(pos: np.ndarray, speed: np.ndarray, yaw: np.ndarray, v_target: np.ndarray,
                   cfg: FlockConfig, duration: float, tau: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`planner.dynamics.integrate` with the velocity loop u = (v* - V) / tau: each
    RK4 stage hands the model the target V + (v* - V) / tau (the model's u is unit-gain)."""
    h = duration / cfg.substeps
    p, v, a = pos, speed, yaw
    k = 1.0 / tau

    def f(v_: np.ndarray, a_: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        vel = velocity_of(np.clip(v_, cfg.v_min, cfg.v_max), a_)
        return derivative(v_, a_, vel + k * (v_target - vel), cfg)

    for _ in range(cfg.substeps):
        p1, v1, a1 = f(v, a)
        p2, v2, a2 = f(v + 0.5 * h * v1, a + 0.5 * h * a1)
        p3, v3, a3 = f(v + 0.5 * h * v2, a + 0.5 * h * a2)
        p4, v4, a4 = f(v + h * v3, a + h * a3)
        p = p + (h / 6.0) * (p1 + 2.0 * p2 + 2.0 * p3 + p4)
        v = np.clip(v + (h / 6.0) * (v1 + 2.0 * v2 + 2.0 * v3 + v4), cfg.v_min, cfg.v_max)
        a = a + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return p, v, wrap_angle(a)


def contacts(pos: np.ndarray, alt: np.ndarray, airborne: np.ndarray, radius: float,
             obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Collision matrix of the fleet.

    ``pos`` (N, 2) m, ``alt`` (N,) m, ``airborne`` (N,) bool, ``obstacles`` (M, 3) (north,
    east, radius m; infinitely tall cylinders). Returns (pairs (N, N) bool, symmetric, true
    where two airborne vehicles are closer than 2 ``radius`` in 3-D; obstacle (N, M) bool,
    true where an airborne vehicle's body overlaps an obstacle; the smallest 3-D distance
    between two airborne vehicles, m, inf with fewer than two).
    """
    d = pos[:, None, :] - pos[None, :, :]
    dz = alt[:, None] - alt[None, :]
    dist2 = d[..., 0] ** 2 + d[..., 1] ** 2 + dz ** 2
    both = airborne[:, None] & airborne[None, :]
    np.fill_diagonal(both, False)
    pairs = both & (dist2 < (2.0 * radius) ** 2)
    closest = float(np.sqrt(dist2[both].min())) if both.any() else math.inf
    if len(obstacles):
        o = np.asarray(obstacles, dtype=float)
        od = np.hypot(pos[:, None, 0] - o[None, :, 0], pos[:, None, 1] - o[None, :, 1])
        obst = airborne[:, None] & (od < o[None, :, 2] + radius)
    else:
        obst = np.zeros((len(pos), 0), dtype=bool)
    return pairs, obst, closest
