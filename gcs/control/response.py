"""Each vehicle's response to velocity setpoints, identified online, for the predictor.

The paper's airframe (eq 1, unit-gain velocity loop) is what :func:`gcs.control.predict.propagate`
flies. A multicopter autopilot answers otherwise: ArduCopter's GUIDED and PX4's offboard
velocity control slew the velocity at a limited acceleration (WPNAV_ACCEL 2.5 m/s^2, PX4
MPC_ACC_HOR 3 m/s^2) with a smooth start and end. Two numbers are enough to predict that
over a tick: a time constant ``tau`` and an acceleration limit ``accel_max``,

    dV/dt = (V* - V) / tau, its length limited to accel_max      (V, V* (2,) m/s)

with the speed at most the scenario's V_max. :class:`ResponseModels` keeps, per vehicle
(fleet slot), a score for each candidate (tau, accel_max) of a small grid: at every tick
each candidate flies the vehicle's previous sample to its new one through the setpoints
sent, and its velocity error is added to the score (older ticks fade by ``forget``). The
candidate with the lowest score predicts that vehicle. The start is the autopilot's prior
(ArduPilot: tau 0.7 s, 2.5 m/s^2; PX4: 0.7 s, 3 m/s^2; anything else: eq 1). The
candidate (1 s, unlimited) is eq 1 itself: a vehicle that picks it is flown by
:func:`gcs.control.predict.propagate` exactly as before (the ideal airframe keeps its predictor).

Pure numpy; arrays (K, 2) m and m/s North/East, (K,) per vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.config import FlockConfig
from planner.dynamics import speed_yaw_of, velocity_of, wrap_angle
from planner.kernels import HAVE_NUMBA

from ..mavlink.speedlimit import FLOCK_ACCEL, FLOCK_JERK
from .predict import MAX_WINDOW, propagate
from .response_flight import propagate_lag, propagate_shaped, warm_up

if HAVE_NUMBA:  # pragma: no cover - whichever the machine has
    pass

__all__ = ["Response", "EQ1", "SHAPED_PRIOR", "PRIORS", "CANDIDATES", "ResponseModels"]


@dataclass(frozen=True)
class Response:
    """One response model: the lag model (``jerk_max`` inf) or the shaped one."""

    tau: float
    """Velocity time constant, s (> 0): the lag model's, or the shaped model's airframe lag
    behind its shaped velocity."""
    accel_max: float
    """Acceleration limit, m/s^2 (> 0; inf: none)."""
    jerk_max: float = math.inf
    """Jerk limit, m/s^3 (> 0); finite: the shaped model (:func:`propagate_shaped`)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tau) and self.tau > 0):
            raise ValueError(f"tau must be a number > 0 s, not {self.tau!r}")
        if not (self.accel_max > 0):
            raise ValueError(f"accel_max must be > 0 m/s^2, not {self.accel_max!r}")
        if not (self.jerk_max > 0):
            raise ValueError(f"jerk_max must be > 0 m/s^3, not {self.jerk_max!r}")
        if math.isfinite(self.jerk_max) and not math.isfinite(self.accel_max):
            raise ValueError("a shaped model needs a finite accel_max")

    @property
    def is_eq1(self) -> bool:
        """The paper's airframe (tau 1 s, no acceleration limit)."""
        return self.tau == 1.0 and math.isinf(self.accel_max)

    @property
    def shaped(self) -> bool:
        """The jerk-limited shaped model (:func:`propagate_shaped`)."""
        return math.isfinite(self.jerk_max)


EQ1 = Response(1.0, math.inf)
SHAPED_PRIOR = Response(0.2, FLOCK_ACCEL, FLOCK_JERK)
"""The limits :mod:`gcs.mavlink.speedlimit` raises every vehicle to, behind a 0.2 s lag."""
PRIORS: dict[str, Response] = {"ardupilot": SHAPED_PRIOR, "px4": SHAPED_PRIOR}
"""Starting model by autopilot (the shaped response at the limits the bridge sets); others:
eq 1."""
CANDIDATES: tuple[Response, ...] = (EQ1,) + tuple(
    Response(0.2, a, j) for a in (2.5, 3.0, 4.0, 5.0) for j in (5.0, 10.0, 20.0)) + tuple(
    Response(t, a, j) for t in (0.1, 0.35) for a, j in ((2.5, 5.0), (5.0, 20.0)))
"""The grid identified over (eq 1 first: it wins a tie, e.g. a flight that never reaches
an acceleration limit): the autopilots' defaults (ArduCopter WPNAV_ACCEL 2.5 m/s^2,
PSC_JERK_XY 5 m/s^3; PX4 MPC_ACC_HOR 3, MPC_JERK_AUTO 4) up to the bridge's raised limits
(5, 20), the lag 0.1-0.35 s."""


class ResponseModels:
    """The response model of each vehicle (by fleet slot), identified online, and the
    shaped model's hidden state (the desired velocity and acceleration of the autopilot's
    shaping, which no sample carries) estimated from each vehicle's samples.

    The hidden state is kept at each vehicle's two newest samples. At a new sample the
    state at the one before is flown through the setpoints sent to the new one's instant
    and corrected by what the vehicle did: the velocity's error is added to the desired
    velocity, and ``accel_gain`` / interval times it to the desired acceleration (an
    observer; exact on a vehicle that flies the model). Identification scores every
    candidate from that state over the interval, every ``every`` new samples."""

    def __init__(self, forget: float = 0.9, prior_weight: float = 0.5, every: int = 1,
                 accel_gain: float = 0.0, step: float = 0.05, position_weight: float = 10.0
                 ) -> None:
        if not 0.0 < forget < 1.0:
            raise ValueError(f"forget must be in (0, 1), not {forget!r}")
        if not (isinstance(every, int) and every >= 1):
            raise ValueError(f"every must be an integer >= 1, not {every!r}")
        if not (math.isfinite(step) and 0.001 <= step <= 0.2):
            raise ValueError(f"step must be 0.001 to 0.2 s, not {step!r}")
        self.forget = float(forget)
        """Each identification's score is multiplied by this before the new error is added."""
        self.prior_weight = float(prior_weight)
        """(m/s)^2 of head start the prior gets over the other candidates."""
        self.every = every
        """Identify at every ``every``-th :meth:`observe` (the tick's cost: docs/sim.md)."""
        self.accel_gain = float(accel_gain)
        self.position_weight = float(position_weight)
        """Weight of the position's error (per s of the interval) beside the velocity's in
        a candidate's score."""
        self.step = float(step)
        """s: the propagations' step."""
        self._tau = np.array([c.tau for c in CANDIDATES])
        self._acc = np.array([c.accel_max for c in CANDIDATES])
        self._jerk = np.array([c.jerk_max for c in CANDIDATES])
        self._is_shaped = np.array([c.shaped for c in CANDIDATES])
        self._scores = np.zeros((0, len(CANDIDATES)))
        self._autopilot: list[str] = []
        # hidden state by slot at its two newest samples ([:, 0] the newest): bridge time,
        # velocity, desired velocity, desired acceleration
        self._ht = np.zeros((0, 2))
        self._hp = np.zeros((0, 2, 2))
        self._hv = np.zeros((0, 2, 2))
        self._hvd = np.zeros((0, 2, 2))
        self._had = np.zeros((0, 2, 2))
        self._flown = np.zeros((0, 4))
        """By slot: the newest sample's position and velocity as flown from the one before
        (NaN: not flown): the residual's flight, done once."""
        self._choice = np.zeros(0, dtype=np.intp)
        self._ct = np.zeros(0)
        self._cvd = np.zeros((0, len(CANDIDATES), 2))
        self._cad = np.zeros((0, len(CANDIDATES), 2))
        """By slot: each candidate's own hidden state at the sample ``_ct`` (identification)."""
        """By slot: the index of the candidate that predicts it."""
        self._observed = 0
        self._cfg: FlockConfig | None = None
        warm_up()  # compile the shaped flight now, not at the first tick

    def _grow(self, slots: np.ndarray, autopilots: list[str]) -> None:
        size = int(slots.max()) + 1 if len(slots) else 0
        if size > len(self._scores):
            more = size - len(self._scores)
            self._scores = np.concatenate(
                [self._scores, np.full((more, len(CANDIDATES)), np.nan)])
            self._autopilot += [""] * more
            self._ht = np.concatenate([self._ht, np.full((more, 2), np.nan)])
            self._hp, self._hv, self._hvd, self._had = (
                np.concatenate([x, np.zeros((more, 2, 2))])
                for x in (self._hp, self._hv, self._hvd, self._had))
            self._flown = np.concatenate([self._flown, np.full((more, 4), np.nan)])
            self._choice = np.concatenate([self._choice, np.zeros(more, dtype=np.intp)])
            self._ct = np.concatenate([self._ct, np.full(more, np.nan)])
            self._cvd, self._cad = (np.concatenate([x, np.zeros((more, len(CANDIDATES), 2))])
                                    for x in (self._cvd, self._cad))
        new = np.flatnonzero(np.isnan(self._scores[slots, 0]))
        for s, ap in ((slots[j], autopilots[j]) for j in new):
            if np.isnan(self._scores[s, 0]):
                prior = PRIORS.get(ap, EQ1)
                self._scores[s] = self.prior_weight
                self._scores[s, CANDIDATES.index(prior)] = 0.0
                self._autopilot[s] = ap
                self._choice[s] = CANDIDATES.index(prior)

    def corner(self, slots) -> np.ndarray:
        """(K,) bool: the vehicles in ``slots`` an ArduPilot autopilot shapes (its corner
        rule: :func:`gcs.control.response_flight.propagate_shaped_numpy` ``corner``)."""
        return np.fromiter((self._autopilot[s] == "ardupilot" for s in slots), dtype=bool,
                           count=len(slots))

    def forget_state(self) -> None:
        """Drop every vehicle's kept hidden state (an operator's hold: the vehicles fly their
        hold mode, not the setpoints the state would be flown through); the next sample
        starts each afresh from its velocity. The identified models and scores stay."""
        self._ht[:] = np.nan
        self._flown[:] = np.nan
        self._ct[:] = np.nan

    def shaped(self, slots) -> np.ndarray:
        """(K,) bool: True where vehicle ``slots[k]`` is predicted with a lag or shaped
        model (an autopilot's limited response), False where with eq 1."""
        return self._best(slots) != 0

    def _best(self, slots) -> np.ndarray:
        """(K,) the candidate index of each slot (eq 1 for one never seen)."""
        slots = np.asarray(slots, dtype=np.intp).reshape(-1)
        out = np.zeros(len(slots), dtype=np.intp)
        known = slots < len(self._choice)
        out[known] = self._choice[slots[known]]
        return out

    def model(self, slot: int) -> Response:
        """The model vehicle ``slot`` is predicted with."""
        return CANDIDATES[int(self._best([slot])[0])]

    def since(self, slots, start: np.ndarray) -> float:
        """The earliest clock s the setpoints for :meth:`propagate` of these vehicles must
        go back to: their samples' ``start`` and the newest sample whose hidden state is
        kept (flown from there to ``start``)."""
        slots = np.asarray(slots, dtype=np.intp)
        t = float(np.min(start, initial=math.inf))
        known = slots[slots < len(self._ht)]
        old = self._ht[known, 0]
        old = old[np.isfinite(old) & (old >= t - MAX_WINDOW)]
        return float(min(t, np.min(old, initial=math.inf)))

    def hidden(self, slots: np.ndarray, pos: np.ndarray, vel: np.ndarray, start: np.ndarray,
               times: np.ndarray, targets: np.ndarray, v_max: float
               ) -> tuple[np.ndarray, np.ndarray]:
        """(desired velocity, desired acceleration) (K, 2) of the shaping at each vehicle's
        sample (position ``pos``, velocity ``vel`` (K, 2) at ``start`` (K,)): the kept state
        where that is this sample, else the newest kept one flown here through the
        setpoints and corrected (kept as the newest), else (``vel``, 0)."""
        slots = np.asarray(slots, dtype=np.intp)
        pos = np.asarray(pos, dtype=float).reshape(-1, 2)
        vel = np.asarray(vel, dtype=float).reshape(-1, 2)
        start = np.asarray(start, dtype=float).reshape(-1)
        vd, ad = vel.copy(), np.zeros_like(vel)
        if not len(slots):
            return vd, ad
        ht = self._ht[slots]
        for j in (0, 1):
            same = ht[:, j] == start
            vd[same], ad[same] = self._hvd[slots[same], j], self._had[slots[same], j]
        known = (ht == start[:, None]).any(axis=1)
        newer = ~known & ~(ht[:, 0] >= start)  # NaN: no state kept yet
        fly = newer & (start - ht[:, 0] <= MAX_WINDOW)
        flown = np.full((len(slots), 4), np.nan)
        if fly.any():
            s = slots[fly]
            models = self._best(s)
            pp, vp, vdp, adp = propagate_shaped(
                self._hp[s, 0], self._hv[s, 0], self._hvd[s, 0], self._had[s, 0],
                self._ht[s, 0], times, targets[:, fly], start[fly], self._tau[models],
                np.where(self._is_shaped[models], self._acc[models], FLOCK_ACCEL),
                np.where(self._is_shaped[models], self._jerk[models], FLOCK_JERK), v_max,
                self.step, self.corner(s))
            err = vel[fly] - vp
            dt = np.maximum(start[fly] - self._ht[s, 0], 1e-3)
            vd[fly] = vdp + err
            ad[fly] = adp + self.accel_gain * err / dt[:, None]
            flown[fly] = np.concatenate([pp, vp], axis=1)
        if newer.any():  # kept as the newest; the newest so far becomes the one before
            s = slots[newer]
            for x in (self._ht, self._hp, self._hv, self._hvd, self._had):
                x[s, 1] = x[s, 0]
            self._ht[s, 0], self._hp[s, 0], self._hv[s, 0] = start[newer], pos[newer], \
                vel[newer]
            self._hvd[s, 0], self._had[s, 0] = vd[newer], ad[newer]
            self._flown[s] = flown[newer]
        return vd, ad

    def _cached(self, slots: np.ndarray, pos: np.ndarray, start: np.ndarray,
                end: np.ndarray) -> np.ndarray:
        """(K,) bool: rows whose flight from ``start`` to ``end`` is the one :meth:`hidden`
        flew (from the sample before the newest, at its position, to the newest)."""
        ht = self._ht[slots]
        return (ht[:, 1] == start) & (ht[:, 0] == end) & np.isfinite(
            self._flown[slots, 0]) & (self._hp[slots, 1] == pos).all(axis=1)

    def propagate(self, slots: np.ndarray, autopilots: list[str], positions: np.ndarray,
                  speed: np.ndarray, yaw: np.ndarray, start: np.ndarray, times: np.ndarray,
                  targets: np.ndarray, end: float | np.ndarray, cfg: FlockConfig
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:func:`gcs.control.predict.propagate` for the vehicles in ``slots`` (K,), each with its
        model: eq 1 where that is the model, :func:`propagate_lag` or
        :func:`propagate_shaped` (from the hidden state, :meth:`hidden`) elsewhere. Same
        arguments and result (positions (K, 2), speed (K,), yaw (K,))."""
        slots = np.asarray(slots, dtype=np.intp)
        self._grow(slots, autopilots)
        best = self._best(slots)
        eq1 = best == 0
        if eq1.all():
            return propagate(positions, speed, yaw, start, times, targets, end, cfg)
        p = np.array(positions, dtype=float).reshape(-1, 2)
        s, a = np.array(speed, dtype=float), np.array(yaw, dtype=float)
        start = np.asarray(start, dtype=float)
        endk = np.broadcast_to(np.asarray(end, dtype=float), s.shape)
        if eq1.any():
            q = propagate(p[eq1], s[eq1], a[eq1], start[eq1], times, targets[:, eq1],
                          endk[eq1], cfg)
            p[eq1], s[eq1], a[eq1] = q
        vel = velocity_of(s, a)
        sh = self._is_shaped[best]
        lag = ~eq1 & ~sh
        if lag.any():
            m = best[lag]
            pl, vl = propagate_lag(p[lag], vel[lag], start[lag], times, targets[:, lag],
                                   endk[lag], self._tau[m], self._acc[m], cfg.v_max)
            self._put(p, s, a, lag, pl, vl)
        if sh.any():
            hit = np.zeros(len(slots), dtype=bool)
            hit[sh] = self._cached(slots[sh], p[sh], start[sh], endk[sh])
            if hit.any():  # the residual's flight: flown already
                f = self._flown[slots[hit]]
                self._put(p, s, a, hit, f[:, :2], f[:, 2:])
            sh &= ~hit
        if sh.any():
            m = best[sh]
            vd, ad = self.hidden(slots[sh], p[sh], vel[sh], start[sh], times,
                                 targets[:, sh], cfg.v_max)
            ps, vs, _, _ = propagate_shaped(p[sh], vel[sh], vd, ad, start[sh], times,
                                            targets[:, sh], endk[sh], self._tau[m],
                                            self._acc[m], self._jerk[m], cfg.v_max,
                                            self.step, self.corner(slots[sh]))
            self._put(p, s, a, sh, ps, vs)
        return p, s, wrap_angle(a)

    @staticmethod
    def _put(p, s, a, rows, pos, vel) -> None:
        sp, yw = speed_yaw_of(vel)
        p[rows], s[rows], a[rows] = pos, sp, np.where(sp > 1e-3, yw, a[rows])

    def observe(self, slots: np.ndarray, autopilots: list[str], p0: np.ndarray,
                v0: np.ndarray, s0: np.ndarray, v1: np.ndarray, s1: np.ndarray,
                times: np.ndarray, targets: np.ndarray, v_max: float,
                cfg: FlockConfig | None = None) -> None:
        """Score every candidate on each vehicle's last interval (every :attr:`every`-th
        call): its sample (``p0``, velocity ``v0`` (K, 2), bridge time ``s0`` (K,)) flown
        to the next sample's time ``s1`` through the setpoints (``times``, ``targets``
        (M, K, 2)), the shaped candidates from the hidden state at ``s0``; the error is
        the distance to the new velocity ``v1`` (K, 2), (m/s)^2."""
        slots = np.asarray(slots, dtype=np.intp)
        if not len(slots):
            return
        self._grow(slots, autopilots)
        self._observed += 1
        if (self._observed - 1) % self.every:
            return
        k, c = len(slots), len(CANDIDATES)
        if cfg is None:
            if self._cfg is None or self._cfg.v_max != v_max:
                self._cfg = FlockConfig(v_max=v_max)
            cfg = self._cfg
        v0 = np.asarray(v0, dtype=float).reshape(-1, 2)
        v1 = np.asarray(v1, dtype=float).reshape(-1, 2)
        s0 = np.asarray(s0, dtype=float).reshape(-1)
        vd0, ad0 = self.hidden(slots, p0, v0, s0, times, targets, v_max)
        # the new sample's position, where its state is kept (the tick's plan flew from it)
        s1 = np.asarray(s1, dtype=float).reshape(-1)
        kept = self._ht[slots, 0] == s1
        p1 = np.where(kept[:, None], self._hp[slots, 0], 0.0)
        pw = np.where(kept, self.position_weight, 0.0)
        err = np.empty((k, c))
        for shaped in (False, True):
            cand = np.flatnonzero(self._is_shaped == shaped)
            rep = np.repeat(np.arange(k), len(cand))  # rows vehicle-major
            tau, acc = np.tile(self._tau[cand], k), np.tile(self._acc[cand], k)
            if shaped:
                # each candidate its own observer: its state kept at the sample before
                # (else the predicting model's), flown here and corrected
                own = (self._ct[slots] == s0)[:, None]
                cvd = np.where(own[:, :, None], self._cvd[slots][:, cand], vd0[:, None])
                cad = np.where(own[:, :, None], self._cad[slots][:, cand], ad0[:, None])
                q, v, vd, ad = propagate_shaped(p0[rep], v0[rep], cvd.reshape(-1, 2),
                                                cad.reshape(-1, 2), s0[rep], times,
                                                targets[:, rep], s1[rep], tau, acc,
                                                np.tile(self._jerk[cand], k), v_max,
                                                self.step, self.corner(slots)[rep])
                sc = slots[:, None], cand[None, :]
                self._cvd[sc] = (vd + v1[rep] - v).reshape(k, len(cand), 2)
                self._cad[sc] = ad.reshape(k, len(cand), 2)
                self._ct[slots] = s1
            elif len(cand) == 1 and cand[0] == 0:  # eq 1 alone: its own (compiled) flight
                sp, yw = speed_yaw_of(v0)
                q, sp, yw = propagate(p0, sp, yw, s0, times, targets, s1, cfg)
                v = velocity_of(sp, yw)
            else:  # eq 1 within its speed band is the unit-gain lag: the same error
                q, v = propagate_lag(p0[rep], v0[rep], s0[rep], times, targets[:, rep],
                                     s1[rep], tau, acc, v_max)
            # the velocity's error and the position's per second of the interval
            dt = np.maximum(s1[rep] - s0[rep], 0.05)[:, None]
            e2 = np.sum((v - v1[rep]) ** 2 + pw[rep, None] * ((q - p1[rep]) / dt) ** 2,
                        axis=1)
            err[:, cand] = e2.reshape(k, len(cand))
        # below V_min eq 1 does not hold (gcs.control.predict flies such a sample straight): an
        # interval that starts or ends there tells nothing of the airframe
        slow = np.minimum(np.hypot(*v0.T), np.hypot(*np.asarray(v1, dtype=float).T)) < \
            cfg.v_min
        err[slow] = 0.0
        self._scores[slots] = self._scores[slots] * np.where(slow, 1.0, self.forget)[:, None] \
            + err
        self._choice[slots] = np.argmin(self._scores[slots], axis=1)
