"""Metrics of a run (MODEL.md "Metrics", the paper's Tables 2-3 and Fig. 3).

All functions take the arrays of a run (a :class:`planner.runner.RunResult` or a saved
``.npz`` loaded with :func:`load_run`): t (K+1,) s, positions (K+1, N, 2) m, speed and
yaw (K+1, N), delta (K+1, N), obstacles (M, 3).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .config import FlockConfig
from .dynamics import wrap_angle
from .errors import PlannerError

__all__ = ["PAPER", "Metrics", "PhaseSettling", "PART_NAMES", "convergence_time", "ctoha", "ctoya",
           "phase_settling", "settling_text", "min_pair_distance",
           "min_obstacle_clearance", "pair_distance_series", "summarise", "save_run",
           "load_run"]

PAPER = {  # the paper's Tables 2-3: (CTOHA s, CTOYA s, TST s)
    ("paper-5", "mopso"): (86.0, 66.0, 785.4),
    ("paper-5", "nn"): (69.5, 7.0, 3.8),
    ("paper-49", "mopso"): (162.5, 161.0, 25847.2),
    ("paper-49", "nn"): (147.5, 161.0, 317.99),
}
"""The paper's published figures per (scenario, planner): CTOHA s, CTOYA s, TST s."""


def convergence_time(t: np.ndarray, ok: np.ndarray) -> float:
    """Earliest t[k] such that ``ok`` (K+1, N) holds for every UAV at every sample from k
    to the end; inf if the last sample fails."""
    good = np.asarray(ok).all(axis=1)
    if not good[-1]:
        return float("inf")
    bad = np.flatnonzero(~good)
    return float(t[0] if bad.size == 0 else t[bad[-1] + 1])


def ctoha(t: np.ndarray, speed: np.ndarray, cfg: FlockConfig) -> float:
    """CTOHA, s: every |V_xy - V^e_xy| < V^l from then to the end."""
    return convergence_time(t, np.abs(speed - cfg.v_e_xy) < cfg.v_tol)


def ctoya(t: np.ndarray, yaw: np.ndarray, delta: np.ndarray, cfg: FlockConfig) -> float:
    """CTOYA, s: every |wrap(phi_i - delta_i)| < phi^l from then to the end."""
    return convergence_time(t, np.abs(wrap_angle(yaw - delta)) < cfg.yaw_tol)


@dataclass(frozen=True)
class PhaseSettling:
    """When speed and yaw settle within one part of the mission."""

    mode: str
    """``"track"`` (velocity tracking) or ``"avoid"`` (obstacle crossing)."""
    start: float
    """Part start, s (samples with start < t <= end count; the first part includes t = 0)."""
    end: float
    """Part end, s."""
    speed_s: float
    """Earliest mission time from which every |V_xy - V^e_xy| < V^l until the part's end,
    s; inf if the part's last sample fails (no sample: nan)."""
    yaw_s: float
    """The same for |wrap(phi_i - delta_i)| < phi^l, s."""

    @property
    def speed_after(self) -> float:
        """speed_s measured from the part's start, s."""
        return self.speed_s - self.start

    @property
    def yaw_after(self) -> float:
        """yaw_s measured from the part's start, s."""
        return self.yaw_s - self.start

    def as_dict(self) -> dict:
        """Plain dict with the times from the part's start as well."""
        return dict(asdict(self), speed_after=self.speed_after, yaw_after=self.yaw_after)


def phase_settling(t: np.ndarray, speed: np.ndarray, yaw: np.ndarray, delta: np.ndarray,
                   segments, cfg: FlockConfig) -> list[PhaseSettling]:
    """:class:`PhaseSettling` of each ``(mode, start, end)`` in ``segments`` (from
    :meth:`planner.scenario.Scenario.segments`): :func:`convergence_time` over the samples
    of that part alone. t (K+1,) s; speed, yaw, delta (K+1, N)."""
    t = np.asarray(t, dtype=float)
    ok_v = np.abs(np.asarray(speed) - cfg.v_e_xy) < cfg.v_tol
    ok_a = np.abs(wrap_angle(np.asarray(yaw) - np.asarray(delta))) < cfg.yaw_tol
    out = []
    for i, (mode, start, end) in enumerate(segments):
        sel = (t <= end + 1e-9) & ((t > start + 1e-9) | (i == 0))
        if not sel.any():
            out.append(PhaseSettling(mode, start, end, float("nan"), float("nan")))
            continue
        out.append(PhaseSettling(mode, float(start), float(end),
                                 convergence_time(t[sel], ok_v[sel]),
                                 convergence_time(t[sel], ok_a[sel])))
    return out


PART_NAMES = {"track": "tracking", "avoid": "obstacle crossing"}
"""What each part's mode is called in reports."""


def settling_text(at: float | None, start: float) -> str:
    """A settling time for a report: "67.5 s (+17.5)" (from the part's start), "never" (inf)
    or "-" (no sample: nan, or None)."""
    if at is None or math.isnan(at):
        return "-"
    if math.isinf(at):
        return "never"
    return f"{at:.1f} s (+{at - start:.1f})"


def _segment_min(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest norm over s in [0, 1] of a + s (b - a); a, b (..., 2)."""
    d = b - a
    dd = (d * d).sum(-1)
    s = np.clip(-(a * d).sum(-1) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    closest = a + s[..., None] * d
    return np.hypot(closest[..., 0], closest[..., 1])


def pair_distance_series(positions: np.ndarray) -> np.ndarray:
    """(K+1, N, N) inter-UAV distances at each sample, m (inf on the diagonal)."""
    rel = positions[:, None, :, :] - positions[:, :, None, :]
    d = np.hypot(rel[..., 0], rel[..., 1])
    n = positions.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return d


def min_pair_distance(positions: np.ndarray) -> float:
    """Smallest distance between any two UAVs, m, along straight segments between samples."""
    if positions.shape[1] < 2:
        return float("inf")
    iu = np.triu_indices(positions.shape[1], 1)
    rel = positions[:, iu[1], :] - positions[:, iu[0], :]  # (K+1, pairs, 2)
    if len(rel) == 1:
        return float(np.hypot(rel[..., 0], rel[..., 1]).min())
    return float(_segment_min(rel[:-1], rel[1:]).min())


def min_obstacle_clearance(positions: np.ndarray, obstacles: np.ndarray) -> float:
    """Smallest distance from any UAV to any obstacle's surface, m (negative: inside),
    along straight segments between samples; inf without obstacles."""
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    if len(obstacles) == 0:
        return float("inf")
    rel = positions[:, :, None, :] - obstacles[None, None, :, :2]  # (K+1, N, M, 2)
    d = _segment_min(rel[:-1], rel[1:]) if len(rel) > 1 else np.hypot(rel[..., 0], rel[..., 1])
    return float((d - obstacles[:, 2]).min())


@dataclass(frozen=True)
class Metrics:
    """The figures of one run (Tables 2-3 plus safety)."""

    ctoha: float
    """Convergence time of horizontal airspeed, s."""
    ctoya: float
    """Convergence time of yaw, s."""
    tst: float
    """Total simulation (wall-clock) time, s."""
    min_distance: float
    """Smallest inter-UAV distance, m (must stay > D_II)."""
    min_clearance: float
    """Smallest UAV-obstacle surface distance, m (must stay > 0)."""

    def as_dict(self) -> dict:
        """Plain dict (JSON-friendly)."""
        return asdict(self)


def summarise(run, cfg: FlockConfig) -> Metrics:
    """:class:`Metrics` of a run (RunResult or the dict of :func:`load_run`)."""
    get = run.__getitem__ if isinstance(run, dict) else lambda k: getattr(run, k)
    wall = get("wall_time")
    return Metrics(ctoha=ctoha(get("t"), get("speed"), cfg),
                   ctoya=ctoya(get("t"), get("yaw"), get("delta"), cfg),
                   tst=float(wall), min_distance=min_pair_distance(get("positions")),
                   min_clearance=min_obstacle_clearance(get("positions"), get("obstacles")))


_ARRAYS = ("t", "positions", "velocities", "speed", "yaw", "delta", "dcore", "v_target",
           "weights", "obj1", "obj2", "obstacle", "obstacles")


def save_run(path: str | Path, run, metrics: Metrics | None = None) -> None:
    """Write a run's full time series and metadata (JSON) to ``path`` (.npz)."""
    meta = dict(run.meta, wall_time=run.wall_time)
    if metrics is not None:
        meta["metrics"] = metrics.as_dict()
    np.savez_compressed(path, meta=np.array(json.dumps(meta)),
                        **{k: getattr(run, k) for k in _ARRAYS})


def load_run(path: str | Path) -> dict:
    """Read a run written by :func:`save_run` into a dict of arrays plus ``meta``."""
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in _ARRAYS}
            meta = json.loads(str(data["meta"]))
    except (OSError, KeyError, ValueError) as exc:
        raise PlannerError(f"{path}: not a flockbridge run file ({exc})") from None
    out["meta"] = meta
    out["wall_time"] = meta.get("wall_time", float("nan"))
    return out
