"""Scenarios as data (paper section 5 and eq 16): TOML files, loaded by name or by path.

A scenario gives the initial flock (fixed positions, or random positions drawn by rules),
the obstacles (circles: north, east, radius in m), the mission length and the phases that
set the core heading dcore and C_delta by mission time. Packaged scenarios live in
``planner/scenarios/<name>.toml``. Every field is validated on load; a bad one raises
:class:`ScenarioError` naming the file, the field and what was expected.

A phase covers mission times ``start < t <= end`` (the first phase also covers t = 0):
``mode = "avoid"`` steers around obstacles by eq 10; ``mode = "track"`` follows a dcore
schedule: ``dcore = {kind = "constant", deg = X}`` or ``{kind = "sine", amplitude_deg = A,
period = T, t0 = T0}`` for A sin(2 pi (t - T0) / T). ``c_delta`` (m, or "inf") applies
without a current obstacle, ``c_delta_avoiding`` while one is avoided (eq 23).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import ScenarioError

__all__ = ["Phase", "RandomStart", "Scenario", "load_scenario", "scenario_names"]


@dataclass(frozen=True)
class Phase:
    """One part of the mission, ``start < t <= end`` s."""

    start: float
    """Phase start, s (exclusive, except t = 0 for the first phase)."""
    end: float
    """Phase end, s (inclusive); inf for the last phase."""
    mode: str
    """"avoid" (eq 10 obstacle avoidance) or "track" (scheduled dcore)."""
    dcore_kind: str = "constant"
    """"constant" or "sine" (track mode)."""
    dcore_deg: float = 0.0
    """Constant dcore, degrees."""
    amplitude_deg: float = 0.0
    """Sine amplitude, degrees."""
    period: float = 1.0
    """Sine period, s."""
    t0: float = 0.0
    """Sine phase origin, s."""
    c_delta: float = math.inf
    """C_delta without a current obstacle, m (inf: every UAV flies dcore)."""
    c_delta_avoiding: float = math.inf
    """C_delta while an obstacle is avoided, m (eq 23)."""

    def dcore(self, t: float) -> float:
        """Scheduled dcore (rad) at mission time ``t`` s (track mode)."""
        if self.dcore_kind == "sine":
            return math.radians(self.amplitude_deg) * math.sin(2 * math.pi * (t - self.t0)
                                                               / self.period)
        return math.radians(self.dcore_deg)


@dataclass(frozen=True)
class RandomStart:
    """Random initial positions (eq 16): uniform in a box, resampled until every pair is
    closer than ``max_pair`` and farther than ``min_pair``."""

    count: int
    """Number of UAVs."""
    x: tuple[float, float]
    """North range, m."""
    y: tuple[float, float]
    """East range, m."""
    min_pair: float
    """Every pair farther than this, m."""
    max_pair: float
    """Every pair closer than this, m."""


@dataclass(frozen=True)
class Scenario:
    """A loaded, validated scenario. Arrays: positions (N, 2) m, velocities (N, 2) m/s,
    obstacles (M, 3) (north m, east m, radius m)."""

    name: str
    source: str
    description: str
    t_max: float
    ts: float
    initial_positions: np.ndarray | None
    initial_velocities: np.ndarray
    obstacles: np.ndarray
    phases: tuple[Phase, ...]
    random_start: RandomStart | None = None

    @property
    def n(self) -> int:
        """Number of UAVs."""
        if self.initial_positions is not None:
            return int(self.initial_positions.shape[0])
        return self.random_start.count  # type: ignore[union-attr]

    @property
    def steps(self) -> int:
        """Planner ticks in the mission: t = 0, ts, ... while t < t_max."""
        return int(math.ceil(self.t_max / self.ts - 1e-9))

    def segments(self) -> tuple[tuple[str, float, float], ...]:
        """The mission's parts as the paper names them: maximal runs of consecutive phases
        of one mode, ``(mode, start, end)`` s (``"track"`` or ``"avoid"``; the last ends at
        t_max). paper-49: track 0-60, avoid 60-120, track 120-180."""
        out: list[list] = []
        start = 0.0
        for phase in self.phases:
            end = min(phase.end, self.t_max)
            if out and out[-1][0] == phase.mode:
                out[-1][2] = end
            elif end > start or not out:
                out.append([phase.mode, start, end])
            start = end
            if end >= self.t_max:
                break
        out[-1][2] = self.t_max
        return tuple((m, float(a), float(b)) for m, a, b in out)

    def phase_at(self, t: float) -> Phase:
        """The phase that covers mission time ``t`` s."""
        for phase in self.phases:
            if t <= phase.end + 1e-9:
                return phase
        return self.phases[-1]

    def initial_state(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(positions (N, 2), velocities (N, 2)); random starts draw from ``rng``."""
        if self.initial_positions is not None:
            return self.initial_positions.copy(), self.initial_velocities.copy()
        rs = self.random_start
        assert rs is not None
        lo = np.array([rs.x[0], rs.y[0]])
        span = np.array([rs.x[1] - rs.x[0], rs.y[1] - rs.y[0]])
        for _ in range(100_000):
            p = lo + span * rng.random((rs.count, 2))
            d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
            off = d[~np.eye(rs.count, dtype=bool)]
            if off.size == 0 or (off.min() > rs.min_pair and off.max() < rs.max_pair):
                return p, np.broadcast_to(self.initial_velocities[0], p.shape).copy()
        raise ScenarioError(self.source, "start", "a box in which the pair rules can be met")


def scenario_names() -> list[str]:
    """Names of the packaged scenarios."""
    root = resources.files("planner") / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a packaged scenario by name (``paper-5``) or a TOML file by path."""
    text, source = _read(str(name_or_path))
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, None, f"not valid TOML ({exc})") from None
    return _parse(data, source)


def _read(spec: str) -> tuple[str, str]:
    path = Path(spec)
    if path.suffix == ".toml" or path.exists() or "/" in spec:
        try:
            return path.read_text(encoding="utf-8"), str(path)
        except FileNotFoundError:
            raise ScenarioError(str(path), None, "no such file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(str(path), None, f"cannot be read ({exc})") from None
    names = scenario_names()
    if spec not in names:
        raise ScenarioError(spec, None, f"unknown scenario; known: {', '.join(names)}")
    return (resources.files("planner") / "scenarios" / f"{spec}.toml").read_text("utf-8"), spec


class _Fields:
    """Typed access to one TOML table, with errors naming the dotted field."""

    def __init__(self, data: object, source: str, prefix: str) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(source, prefix or None, "a table")
        self.data, self.source, self.prefix = data, source, prefix

    def name(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def fail(self, key: str, expected: str) -> ScenarioError:
        return ScenarioError(self.source, self.name(key), expected)

    def number(self, key: str, default: float | None = None, *, lo: float = -math.inf,
               positive: bool = False, allow_inf: bool = False) -> float:
        if key not in self.data:
            if default is None:
                raise self.fail(key, "a number (missing)")
            return default
        value = self.data[key]
        if allow_inf and value == "inf":
            return math.inf
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
                value) or value < lo or (positive and value <= 0):
            rule = "> 0" if positive else (f">= {lo}" if lo > -math.inf else "finite")
            extra = ' or "inf"' if allow_inf else ""
            raise self.fail(key, f"a number {rule}{extra}, got {value!r}")
        return float(value)

    def string(self, key: str, choices: tuple[str, ...] | None = None,
               default: str | None = None) -> str:
        value = self.data.get(key, default)
        if not isinstance(value, str) or (choices and value not in choices):
            want = f"one of {', '.join(repr(c) for c in choices)}" if choices else "a string"
            raise self.fail(key, f"{want}, got {value!r}")
        return value

    def array(self, key: str, width: int, *, required: bool = True) -> np.ndarray | None:
        if key not in self.data:
            if required:
                raise self.fail(key, f"a list of [{width} numbers] rows (missing)")
            return None
        rows = self.data[key]
        ok = isinstance(rows, list) and all(
            isinstance(r, list) and len(r) == width
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in r)
            for r in rows)
        arr = np.asarray(rows, dtype=float).reshape(-1, width) if ok else None
        if arr is None or not np.isfinite(arr).all():
            raise self.fail(key, f"a list of rows of {width} finite numbers")
        return arr

    def pair(self, key: str) -> tuple[float, float]:
        value = self.data.get(key)
        if not (isinstance(value, list) and len(value) == 2 and all(
                isinstance(x, (int, float)) and math.isfinite(x) for x in value)
                and value[0] < value[1]):
            raise self.fail(key, f"[lo, hi] with lo < hi, got {value!r}")
        return float(value[0]), float(value[1])

    def unknown(self, allowed: set[str]) -> None:
        extra = sorted(set(self.data) - allowed)
        if extra:
            raise self.fail(extra[0], f"not a known field (known: {', '.join(sorted(allowed))})")


def _parse(data: dict, source: str) -> Scenario:
    top = _Fields(data, source, "")
    top.unknown({"name", "description", "t_max", "ts", "start", "obstacles", "phases"})
    t_max = top.number("t_max", positive=True)
    ts = top.number("ts", 0.5, positive=True)
    start = _Fields(data.get("start"), source, "start")
    kind = start.string("kind", ("fixed", "random"), "fixed")
    velocity = start.array("velocities", 2)
    assert velocity is not None
    positions, random_start = None, None
    if kind == "fixed":
        start.unknown({"kind", "positions", "velocities"})
        positions = start.array("positions", 2)
        assert positions is not None
        if len(positions) == 0:
            raise start.fail("positions", "at least one UAV")
        if len(velocity) == 1:
            velocity = np.repeat(velocity, len(positions), axis=0)
        if len(velocity) != len(positions):
            raise start.fail("velocities", f"1 or {len(positions)} rows (one per UAV)")
    else:
        start.unknown({"kind", "count", "x", "y", "min_pair", "max_pair", "velocities"})
        count = start.number("count", positive=True)
        if count != int(count):
            raise start.fail("count", f"a whole number, got {count}")
        random_start = RandomStart(int(count), start.pair("x"), start.pair("y"),
                                   start.number("min_pair", 0.0, lo=0.0),
                                   start.number("max_pair", math.inf, positive=True,
                                                allow_inf=True))
        if len(velocity) != 1:
            raise start.fail("velocities", "one row, the velocity of every UAV")
    speeds = np.hypot(velocity[:, 0], velocity[:, 1])
    if (speeds <= 0).any():
        raise start.fail("velocities", "non-zero velocities (the model needs a heading)")

    obstacles = top.array("obstacles", 3, required=False)
    obstacles = np.zeros((0, 3)) if obstacles is None else obstacles
    if (obstacles[:, 2] <= 0).any():
        raise top.fail("obstacles", "radius (third column) > 0")

    raw_phases = data.get("phases")
    if not isinstance(raw_phases, list) or not raw_phases:
        raise top.fail("phases", "a non-empty array of tables [[phases]]")
    phases, prev_end = [], 0.0
    for k, raw in enumerate(raw_phases):
        f = _Fields(raw, source, f"phases[{k}]")
        f.unknown({"end", "mode", "dcore", "c_delta", "c_delta_avoiding"})
        end = f.number("end", math.inf, positive=True, allow_inf=True)
        if end <= prev_end:
            raise f.fail("end", f"a time after the previous phase's end {prev_end}")
        mode = f.string("mode", ("avoid", "track"))
        extra: dict[str, object] = {}
        if mode == "track":
            d = _Fields(raw.get("dcore", {"kind": "constant"}), source, f"phases[{k}].dcore")
            dk = d.string("kind", ("constant", "sine"), "constant")
            if dk == "sine":
                d.unknown({"kind", "amplitude_deg", "period", "t0"})
                extra = dict(dcore_kind="sine", amplitude_deg=d.number("amplitude_deg"),
                             period=d.number("period", positive=True), t0=d.number("t0", 0.0))
            else:
                d.unknown({"kind", "deg"})
                extra = dict(dcore_kind="constant", dcore_deg=d.number("deg", 0.0))
        elif "dcore" in raw:
            raise f.fail("dcore", 'no dcore in an "avoid" phase (eq 10 sets it)')
        phases.append(Phase(start=prev_end, end=end, mode=mode,
                            c_delta=f.number("c_delta", math.inf, positive=True, allow_inf=True),
                            c_delta_avoiding=f.number("c_delta_avoiding", math.inf,
                                                      positive=True, allow_inf=True),
                            **extra))  # type: ignore[arg-type]
        prev_end = end
    name = top.string("name", default=Path(source).stem)
    return Scenario(name=name, source=source, description=str(data.get("description", "")),
                    t_max=t_max, ts=ts, initial_positions=positions, initial_velocities=velocity,
                    obstacles=obstacles, phases=tuple(phases), random_start=random_start)
