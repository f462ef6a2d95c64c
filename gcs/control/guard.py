"""The planner guard: a planner fault never reaches a vehicle.

:func:`plan_guarded` wraps :func:`planner.runner.plan_tick` (computed over neighbour pairs,
:func:`planner.sparse.plan_tick_sparse`: the same tick, linear in N) for one control tick. A row
of v* is a *planner fault* when it is not finite, or when the UAV's row of weights is not
finite or outside [0, ``GuardConfig.max_weight``] (default 10, ten times the paper's
bound of 1.1: the way a broken planner makes v* huge); so is a planner that raises. A
huge but finite v* from sane weights is *not* a fault: it is the collision term u_c
(C_c = 1e5) pushing two UAVs apart, and keeping its direction matters (a first version
that held those rows took that push away from 58-541 setpoints per paper-49 flight).
Faulty rows are replaced, in this order of preference, by:

1. ``"fixed"`` - the fixed-weight law (:class:`planner.weights.FixedWeights`, the
   paper's control law with every weight at its nominal value) on the same snapshot,
   if its row is finite;
2. ``"hold"`` - the vehicle's measured velocity (it keeps flying as it flies; 0 if that
   is not finite either).

Then :func:`guard_setpoints` (the existing guard, not duplicated here) makes
every row finite with a speed in [0, v_max]: longer rows are scaled down keeping their
direction, as before. Each substitution is counted per kind in
:class:`GuardStats` and reported once per kind and vehicle as an event by the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.sparse import plan_tick_sparse as plan_tick
from planner.weights import FixedWeights

from ..errors import GcsConfigError

__all__ = ["GuardConfig", "GuardStats", "GuardedTick", "plan_guarded", "faulty_rows",
           "report_substitutions", "report_cleared", "predicted_holds", "keep_clear",
           "keep_clear_dense", "SETPOINT_TIMEOUT",
           "BRAKE_DECEL", "OverrunStats", "ON_TIME", "CAUTION", "HOLD", "sample_ages",
           "overrun_level", "held_vehicles", "degrade_setpoints", "flock_stalled",
           "guard_setpoints"]


@dataclass(frozen=True)
class GuardConfig:
    """Settings of the planner guard."""

    max_weight: float = 10.0
    """A weight above this (or below 0, or not finite) is a planner fault."""

    def __post_init__(self) -> None:
        if not (isinstance(self.max_weight, (int, float)) and math.isfinite(self.max_weight)
                and self.max_weight > 0):
            raise GcsConfigError("max_weight", self.max_weight, "a number > 0")


@dataclass
class GuardStats:
    """Counters of the planner guard over a flight."""

    fixed: int = 0
    """Setpoints replaced by the fixed-weight law."""
    hold: int = 0
    """Setpoints replaced by the vehicle's measured velocity (hold)."""
    raised: int = 0
    """Ticks in which the planner raised an exception."""
    cleared: int = 0
    """Setpoints turned away from a silent vehicle's predicted position."""
    braked: int = 0
    """Setpoints the braking guard changed (:func:`planner.braking.brake_guard`): a pair
    closing faster than it could still stop."""
    last_error: str = ""
    """The last exception's type and message (one line)."""
    reported: set = field(default_factory=set)
    """(sysid, kind) already reported as an event."""


@dataclass(frozen=True)
class GuardedTick:
    """One guarded tick."""

    tick: Any
    """The planner's :class:`planner.runner.Tick` (or the fixed law's, if the
    planner raised)."""
    v_target: np.ndarray
    """(N, 2) m/s: v* with faulty rows substituted (before the speed clamp)."""
    source: np.ndarray
    """(N,) str: "planner", "fixed" or "hold" per row."""


def faulty_rows(v: np.ndarray, weights: np.ndarray | None = None,
                max_weight: float = 10.0) -> np.ndarray:
    """(N,) bool: rows of ``v`` (N, 2) that are not finite, or whose row of ``weights``
    (N, N) is not finite or outside [0, ``max_weight``]."""
    v = np.asarray(v, dtype=float).reshape(-1, 2)
    bad = ~np.isfinite(v).all(axis=1)
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        if w.shape == (len(v), len(v)):
            with np.errstate(invalid="ignore"):
                bad |= ~((w >= 0.0) & (w <= max_weight)).all(axis=1)
        else:
            bad[:] = True
    return bad


def guard_setpoints(v: np.ndarray, fallback: np.ndarray | None, v_max: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Make velocity setpoints safe to send.

    ``v`` (N, 2) m/s from the planner (anything: NaN, inf, huge); ``fallback`` (N, 2) m/s
    used for a row that is not finite (e.g. the vehicle's measured velocity; rows of it
    that are not finite themselves become 0). Every row of the result is finite with a
    norm in [0, ``v_max``] (longer rows are scaled down, keeping their direction).
    Returns (safe (N, 2), changed (N,) bool: rows replaced or scaled).
    """
    v = np.array(v, dtype=float, copy=True).reshape(-1, 2)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        fb = np.zeros_like(v) if fallback is None else \
            np.array(fallback, dtype=float).reshape(-1, 2)
        fb = np.where(np.isfinite(fb).all(axis=1)[:, None], fb, 0.0)
        v[bad] = fb[bad]
    with np.errstate(over="ignore", invalid="ignore"):
        norm = np.hypot(v[:, 0], v[:, 1])
    norm = np.where(np.isfinite(norm), norm, np.inf)  # rows too large to square
    over = norm > v_max
    if over.any():
        big = np.abs(v[over]).max(axis=1, keepdims=True)
        unit = v[over] / big
        unit /= np.hypot(unit[:, 0], unit[:, 1])[:, None]
        v[over] = unit * (v_max * (1.0 - 1e-12))
    # rounding can leave a norm a hair above v_max: scale once more if so
    norm = np.hypot(v[:, 0], v[:, 1])
    v = np.where((norm > v_max)[:, None], v * (v_max / np.maximum(norm, 1e-300))[:, None], v)
    return v, bad | over


def plan_guarded(scenario: Any, t: float, pos: np.ndarray, vel: np.ndarray, obstacle: int,
                 planner: Any, flock: Any, rng: np.random.Generator,
                 speed: np.ndarray | None = None, yaw: np.ndarray | None = None,
                 cfg: GuardConfig | None = None, stats: GuardStats | None = None,
                 ) -> GuardedTick:
    """:func:`planner.runner.plan_tick` with planner faults substituted (module
    docstring). Never raises for a planner fault."""
    cfg = cfg or GuardConfig()
    n = len(pos)
    fixed_tick = None

    def fixed() -> Any:
        nonlocal fixed_tick
        if fixed_tick is None:
            try:
                with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
                    fixed_tick = plan_tick(scenario, t, pos, vel, obstacle, FixedWeights(),
                                           flock, rng, speed, yaw)
            except Exception:  # a snapshot even the fixed law cannot plan: hold
                fixed_tick = False
        return fixed_tick

    try:
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            tick = plan_tick(scenario, t, pos, vel, obstacle, planner, flock, rng, speed, yaw)
        v = np.array(tick.v_target, dtype=float).reshape(-1, 2)
        if v.shape != (n, 2):
            raise ValueError(f"v* of shape {v.shape} for {n} vehicles")
    except Exception as exc:
        if stats is not None:
            stats.raised += 1
            stats.last_error = f"{type(exc).__name__}: {exc}".splitlines()[0][:200]
        tick = fixed() or None
        v = np.full((n, 2), np.nan)
    source = np.full(n, "planner", dtype=object)
    bad = faulty_rows(v, tick.weights if tick is not None else None,
                      cfg.max_weight)
    if bad.any():
        ft = fixed()
        if ft:
            fv = np.array(ft.v_target, dtype=float).reshape(-1, 2)
            ok = bad & ~faulty_rows(fv)
            v[ok] = fv[ok]
            source[ok] = "fixed"
        rest = bad & (source == "planner")
        if rest.any():
            hold = np.array(vel, dtype=float).reshape(-1, 2)
            hold = np.where(np.isfinite(hold).all(axis=1)[:, None], hold, 0.0)
            v[rest] = hold[rest]
            source[rest] = "hold"
        if stats is not None:
            stats.fixed += int((source == "fixed").sum())
            stats.hold += int((source == "hold").sum())
    if tick is None:  # neither the planner nor the fixed law gave a tick
        tick = _HoldTick(n)
    return GuardedTick(tick, v, source)


class _HoldTick:
    """A stand-in tick result (NaN diagnostics) when no law could plan."""

    def __init__(self, n: int) -> None:
        nan = np.full(n, np.nan)
        self.v_target = np.zeros((n, 2))
        self.delta = nan
        self.dcore = math.nan
        self.obstacle = -1
        self.obj1 = nan
        self.obj2 = nan
        self.weights = np.full((n, n), np.nan)
        self.efv = np.full((n, 2), np.nan)
        self.c_delta = math.inf


def report_substitutions(fleet: Any, vehicles: list, source: np.ndarray, t: float,
                         stats: GuardStats) -> None:
    """One warning event (log and recording) the first time each vehicle gets each kind
    of substitute setpoint; the counts are in ``stats``."""
    for v, src in zip(vehicles, source, strict=True):
        if src == "planner" or (v.sysid, src) in stats.reported:
            continue
        stats.reported.add((v.sysid, src))
        why = f" ({stats.last_error})" if stats.last_error else ""
        law = "the fixed-weight law" if src == "fixed" else "hold (its measured velocity)"
        fleet.event("planner-guard", v.sysid, f"vehicle {v.sysid}: planner output not "
                    f"finite or out of range at t = {t:.1f} s{why}; sending {law}", "warning")


def report_cleared(fleet: Any, vehicles: list, cleared: np.ndarray, t: float,
                   stats: GuardStats) -> None:
    """One warning event the first time each vehicle's setpoint is turned away from a
    silent vehicle's predicted stop (:func:`keep_clear`); the count is ``stats.cleared``."""
    for v, c in zip(vehicles, cleared, strict=True):
        if c and (v.sysid, "clear") not in stats.reported:
            stats.reported.add((v.sysid, "clear"))
            fleet.event("planner-guard", v.sysid, f"vehicle {v.sysid}: setpoint turned away "
                        f"from a silent vehicle's predicted stop at t = {t:.1f} s", "warning")


# ---------------------------------------------------------------------- silent vehicles
SETPOINT_TIMEOUT = {"ardupilot": 3.0, "px4": 1.0}
"""Default setpoint timeouts (GUID_TIMEOUT, COM_OF_LOSS_T), s: a silent vehicle flies its
last setpoint that long, then brakes and holds."""
BRAKE_DECEL = 5.0
"""Assumed braking deceleration of a vehicle that stops to hold, m/s^2."""


def predicted_holds(fleet: Any, stale: list, now: float) -> np.ndarray:
    """(K, 2) m: where the stale vehicles (with a position) are now, if they do what an
    autopilot does without setpoints: the last velocity until the setpoint timeout after
    the last position heard, then a straight stop at ``BRAKE_DECEL``."""
    out = []
    for v in stale:
        if not v.has_position:
            continue
        s = v.slot
        p, vel = fleet.pos[s], fleet.vel[s]
        if not (np.isfinite(p).all() and np.isfinite(vel).all()):
            continue
        age = max(0.0, now - float(fleet.t_pos[s]))
        timeout = SETPOINT_TIMEOUT.get(v.autopilot, 3.0)
        speed = float(np.hypot(vel[0], vel[1]))
        if age <= timeout:
            out.append(p + vel * age)
            continue
        t_b = min(age - timeout, speed / BRAKE_DECEL)  # braking time so far
        travelled = speed * timeout + speed * t_b - 0.5 * BRAKE_DECEL * t_b ** 2
        out.append(p + (vel / speed * travelled if speed > 1e-6 else 0.0))
    return np.asarray(out, dtype=float).reshape(-1, 2)


def keep_clear(v: np.ndarray, pos: np.ndarray, others: np.ndarray, radius: float = 5.0,
               horizon: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """Turn setpoints away from points the planner does not see (silent vehicles).

    For each vehicle i (``pos`` (N, 2) m, setpoint ``v`` (N, 2) m/s) and each point g of
    ``others`` (K, 2) m closer than ``horizon`` m: if v*_i points into the cone of
    half-angle asin(``radius`` / d) around the direction to g (it would pass closer than
    ``radius``), it is rotated, speed kept, to the cone's edge on the side away from the
    rest of the flock's centre (a velocity obstacle for a point that holds still; not
    into the neighbours); inside ``radius`` it points straight away.
    Returns (v (N, 2), changed (N,) bool).

    The points within ``horizon`` of each vehicle come from a k-d tree, so a fleet of
    1000 with many silent vehicles costs its close pairs, not N x K (a loaded
    1000-vehicle bridge saw dozens of vehicles fall silent at once, and the N x K loop
    took a second a tick); :func:`keep_clear_dense` is the same over every pair, its
    test oracle."""
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    pos = np.asarray(pos, dtype=float).reshape(-1, 2)
    if not len(others) or not len(pos):
        return _keep_clear_pairs(v, pos, others, [], radius, horizon)
    from scipy.spatial import cKDTree
    near = cKDTree(others).query_ball_point(pos, horizon)
    return _keep_clear_pairs(v, pos, others, [sorted(js) for js in near], radius, horizon)


def keep_clear_dense(v: np.ndarray, pos: np.ndarray, others: np.ndarray,
                     radius: float = 5.0, horizon: float = 20.0
                     ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`keep_clear` over every (vehicle, point) pair: the straightforward version."""
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    pos = np.asarray(pos, dtype=float).reshape(-1, 2)
    return _keep_clear_pairs(v, pos, others, [range(len(others))] * len(pos), radius,
                             horizon)


def _keep_clear_pairs(v: np.ndarray, pos: np.ndarray, others: np.ndarray,
                      near: list, radius: float, horizon: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`keep_clear` over the points ``near[i]`` (indices into ``others``, ascending)
    of each vehicle i; a point beyond ``horizon`` is skipped as before."""
    v = np.array(v, dtype=float, copy=True).reshape(-1, 2)
    changed = np.zeros(len(v), dtype=bool)
    if not len(others) or not len(v):
        return v, changed
    total = pos.sum(axis=0)
    for i, js in enumerate(near):
        for j in js:
            r = others[j] - pos[i]
            d = float(np.hypot(r[0], r[1]))
            speed = float(np.hypot(v[i, 0], v[i, 1]))
            if d >= horizon or speed < 1e-9:
                continue
            if d <= radius:
                v[i] = -r / d * speed if d > 1e-9 else v[i]
                changed[i] = True
                continue
            u = r / d
            cos_a = float(v[i] @ u) / speed
            half = math.asin(radius / d)
            if cos_a <= math.cos(half):
                continue  # passes clear (or moves away)
            # the cone edge that leads away from the rest of the flock (not into it)
            away = pos[i] - (total - pos[i]) / max(len(pos) - 1, 1)
            best = None
            for side in (1.0, -1.0):
                c, s = math.cos(half * side), math.sin(half * side)
                cand = speed * np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])
                score = float(cand @ away) if len(pos) > 1 else float(cand @ v[i])
                if best is None or score > best[0]:
                    best = (score, cand)
            v[i] = best[1]
            changed[i] = True
    return v, changed


# ---------------------------------------------------------------------- overruns
ON_TIME, CAUTION, HOLD = 0, 1, 2
"""Overrun levels of a tick (:func:`overrun_level`, ``ControlConfig.late_caution`` ...):
fly the plan; fly it with a wider separation margin and slower setpoints; hold (zero
velocity) instead of flying it."""


@dataclass
class OverrunStats:
    """Counters of the bridge's lateness over a flight (real time, no lockstep)."""

    caution_ticks: int = 0
    """Ticks flown at :data:`CAUTION` (wider margin, slower setpoints)."""
    hold_ticks: int = 0
    """Ticks whose plan was not flown: every vehicle sent zero velocity (the sends
    later than ``late_hold``)."""
    held_vehicles: int = 0
    """Vehicle-ticks sent zero velocity because that vehicle's sample was older than
    ``age_hold`` (its row of the plan not flown)."""
    late_max_s: float = 0.0
    """Largest lateness of a tick's sends past its instant, vehicle s."""
    age_max_s: float = 0.0
    """Largest sample age at a tick's instant, vehicle s."""
    episodes: int = 0
    """Times the level rose from :data:`ON_TIME` (one event each)."""

    @property
    def degradations(self) -> int:
        """Every degradation counted: caution ticks, hold ticks and held vehicle-ticks."""
        return self.caution_ticks + self.hold_ticks + self.held_vehicles

    def as_dict(self) -> dict:
        return {"caution_ticks": self.caution_ticks, "hold_ticks": self.hold_ticks,
                "held_vehicles": self.held_vehicles, "episodes": self.episodes,
                "degradations": self.degradations, "late_max_s": self.late_max_s,
                "age_max_s": self.age_max_s}


def sample_ages(at: float, start: np.ndarray, rtt: float | None) -> np.ndarray:
    """(K,) vehicle s: how old each vehicle's last sample is at the tick's instant ``at``
    (bridge clock s). ``start`` (K,) is when setpoints sent act on the sample
    (:meth:`gcs.mavlink.fleet.Fleet.sample_start`: its vehicle time less phi, which holds the
    downlink), so ``at - start`` is the prediction window; the downlink (half the round
    trip ``rtt``, as :meth:`gcs.control.loop.FlockController._nowcast` takes it) is not the
    sample's age and is taken off. Never negative."""
    down = 0.5 * rtt if rtt is not None and math.isfinite(rtt) else 0.0
    return np.clip(at - np.asarray(start, dtype=float) - down, 0.0, None)


def overrun_level(late: float, ages: np.ndarray, cfg: Any) -> int:
    """The level of one tick from its lateness ``late`` (vehicle s its sends are past
    the tick's instant) and its vehicles' sample ages (K,) vehicle s, with the bounds of
    ``cfg`` (a :class:`gcs.control.loop.ControlConfig`): :data:`HOLD` past ``late_hold``;
    :data:`CAUTION` past ``late_caution`` or with the median age past ``age_caution``;
    else :data:`ON_TIME`. A single vehicle's old sample does not slow the flock (a
    per-vehicle slow-down is a relative velocity): :func:`held_vehicles` holds it."""
    if not math.isfinite(late) or late > cfg.late_hold:
        return HOLD
    ages = np.asarray(ages, dtype=float)
    if late > cfg.late_caution or (ages.size and float(np.median(ages)) > cfg.age_caution):
        return CAUTION
    return ON_TIME


def held_vehicles(ages: np.ndarray, cfg: Any) -> np.ndarray:
    """(K,) bool: vehicles whose sample is older than ``cfg.age_hold`` (or not finite):
    the plan's row for them is made from a state known to be stale."""
    ages = np.asarray(ages, dtype=float)
    return ~np.isfinite(ages) | (ages > cfg.age_hold)


def degrade_setpoints(v: np.ndarray, level: int, held: np.ndarray, cfg: Any) -> np.ndarray:
    """The setpoints (N, 2) m/s actually sent at ``level``: unchanged at :data:`ON_TIME`;
    at :data:`CAUTION` the flock's common velocity (the mean of the rows not held) times
    ``cfg.caution_speed``, every row's difference from it kept (the pushes apart keep
    their strength); every row zero at :data:`HOLD`; and, at any level, zero for the
    ``held`` (N,) rows. The caller clamps to v_max again."""
    out = np.array(v, dtype=float, copy=True).reshape(-1, 2)
    held = np.asarray(held, dtype=bool)
    if level >= HOLD:
        return np.zeros_like(out)
    if level == CAUTION and (~held).any():
        out -= (1.0 - cfg.caution_speed) * out[~held].mean(axis=0)
    out[held] = 0.0
    return out


def flock_stalled(silent: int, participants: int) -> bool:
    """True when more than half of the ``participants`` are ``silent`` (no position within
    ``stale_after``, yet not lost) at once: one link failing leaves one vehicle out, but a
    flock going quiet together is the bridge starved (its datagrams unread) or the clock it
    shares with the vehicles stalled. The tick is then a :data:`HOLD` (every vehicle heard
    sent zero velocity), not a plan over the few left, nor the old setpoints flown on."""
    return participants > 0 and 2 * silent > participants
