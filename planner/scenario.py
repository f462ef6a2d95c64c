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

``paper-N`` (N = 2..1000) is not a file: it is the paper-49 mission generated for
N UAVs by :func:`paper_scenario` (the rules are in its docstring). The packaged files win:
``paper-5`` is section 5.1's scenario and ``paper-49`` the file itself.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from .config import FlockConfig
from .errors import ScenarioError

__all__ = ["PAPER_N_MAX", "PAPER_N_MIN", "Phase", "RandomStart", "Scenario", "apply_guidance",
           "load_scenario", "paper_scenario", "scenario_names"]

PAPER_N_MIN, PAPER_N_MAX = 2, 1000
"""The N that ``paper-N`` accepts."""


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
    """Load a packaged scenario by name (``paper-5``), ``paper-N`` (the paper-49 mission for
    N UAVs, :func:`paper_scenario`) or a TOML file by path."""
    spec = str(name_or_path)
    n = _paper_n(spec)
    if n is not None:
        return paper_scenario(n)
    text, source = _read(spec)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, None, f"not valid TOML ({exc})") from None
    return _parse(data, source)


def _read(spec: str) -> tuple[str, str]:
    path = Path(spec)
    if _is_path(spec):
        try:
            return path.read_text(encoding="utf-8"), str(path)
        except FileNotFoundError:
            raise ScenarioError(str(path), None, "no such file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(str(path), None, f"cannot be read ({exc})") from None
    names = scenario_names()
    if spec not in names:
        raise ScenarioError(spec, None, f"unknown scenario; known: {', '.join(names)}, "
                            f"paper-N (N = {PAPER_N_MIN}..{PAPER_N_MAX})")
    return (resources.files("planner") / "scenarios" / f"{spec}.toml").read_text("utf-8"), spec


def _is_path(spec: str) -> bool:
    return Path(spec).suffix == ".toml" or Path(spec).exists() or "/" in spec


def _paper_n(spec: str) -> int | None:
    """N of a well-formed, in-range ``paper-N`` name that is not a packaged file or a path."""
    m = re.fullmatch(r"paper-([1-9][0-9]{0,3})", spec)
    if m is None or _is_path(spec) or spec in scenario_names():
        return None
    n = int(m.group(1))
    return n if PAPER_N_MIN <= n <= PAPER_N_MAX else None


# paper-49's layout (planner/scenarios/paper-49.toml, docs/model.md), the rules of paper-N
_D_D = 10.0           # grid spacing, m (D_d)
_CORE_EAST = 115.0    # east of the grid's centre line, m
_PITCH = 35.0         # Table 1's column pitch, m
_WEST_MARGIN = 45.0   # first obstacle column this far west of the flock's west column, m
_EAST_MARGIN = 70.0   # last column at least this far east of the flock's east column, m
_AHEAD = 560.0        # first obstacle row this far north of the flock's front row, m
_ROWS = (0.0, 65.0, 130.0, 195.0)  # Table 1's staggered rows: (0, 130) even, (65, 195) odd
_RADIUS = 5.0         # Table 1's obstacle radius, m
_PAPER_WIDTH = 60.0   # paper-49's flock width, m: wider flocks fly the lane field
_LANE_MARGIN = 5.0    # lane walls' surfaces this far outside the flock's flanks, m (D_l / 2)
_LANE_COLUMNS = 6     # columns of the lane field (paper-49's count), the lane between 2 and 3
_C_DELTA = 80.0       # eq 23's C_delta while avoiding for paper-49's width, m


def paper_scenario(n: int) -> Scenario:
    """The paper-49 mission (section 5.2: track, cross the obstacle field by eq 10, track)
    for ``n`` UAVs (2..1000), named ``paper-<n>``; ``load_scenario("paper-<n>")`` returns it
    for every n but 5 and 49, whose packaged files are loaded instead.

    Everything but the layout and C_delta is paper-49.toml's (t_max, ts, the initial
    velocity V^e for every UAV, the phases and their times). The rules:

    - the flock: a near-square grid at D_d = 10 m, ``cols = ceil(sqrt(n))`` east by
      ``rows = ceil(n / cols)`` north, filled row by row from north 0 (index k: row
      k // cols, column k % cols), centred on east 115 m; a short last (front) row is
      centred on the same line. Width W = 10 (cols - 1) m, front row at north
      F = 10 (rows - 1) m.
    - the obstacles, Table 1's staggered rows (radius 5 m; even columns at F + 560 and
      F + 690 m north, odd ones at F + 625 and F + 755 m), in one of two fields:

      - W <= 60 m (n <= 49, paper-49's width and narrower): Table 1's pitch, columns every
        35 m, as many as it takes to span the flock's width with paper-49's margins: the
        first column 45 m west of the flock's west column, the last at least 70 m east of
        its east column, i.e. ``ceil((W + 115) / 35) + 1`` columns (2 obstacles each).
      - W > 60 m (n >= 50): the lane field, 6 columns at pitch p = W + 20 m, east
        ``115 + p (k - 2.5)`` (k = 0..5), so that the flock's centre line runs down the
        middle of the lane between columns 2 and 3; the lane's surfaces lie 5 m (D_l / 2)
        outside the flock's flanks (walls at W / 2 + 10 m either side of the line): the
        flock fits with 5 m to spare on each side, and each wall obstacle, at lateral
        offset R_o + D_l / 2 + W / 2 from the core, is inside eq 10's envelope
        R_o + D_l + R_formation, so eq 10 still avoids it (a shift of D_l / 2).
    - C_delta while an obstacle is avoided (eq 23): 80 m for W <= 60 m, 80 W / 60 m wider
      (paper-49's 80 m for its 60 m width, scaled with the width).

    Why the lane field past paper-49's width (docs/scaling.md "250 vehicles"):
    eq 10 sees an obstacle only within 105 m ahead of the core, and a square flock's front
    row is F / 2 ahead of it: paper-49's (F / 2 = 30 m) sees its first obstacle 61 m ahead
    of the front row and steers 40 m sideways past it on a staircase through Table 1's
    35 m pitch, contracting (C_delta = 80) to fit its 60 m gaps; paper-250's (F / 2 = 75 m,
    W = 150 m) has 30 m left for the 80 m shift the staircase needs, and at n = 1000
    (F / 2 = 155 m) the front row has passed the obstacle before the core sees it. With
    C_delta = 80 a front row F / 2 = 75 m ahead of the core aims at most 5 m ahead of
    itself and converges on itself (paper-250 offline: a pair below D_II 1.5 s after eq 10
    engages, before any obstacle is touched); 80 W / 60 keeps paper-49's angles.

    The check: n = 49 gives cols = rows = 7, W = F = 60, the grid north 0..60, east
    85..145, six columns at east 40..215 and rows 620, 685, 750, 815 m north, C_delta 80:
    paper-49.toml's positions, velocities, obstacles (in its order), phases, t_max and ts
    exactly, and its name and source (``paper-49``); only the description differs
    (tests/test_scenario_n.py). n = 250: a 16 x 16 grid (W = F = 150, east 40..190), lane
    walls at east 30 (rows 710, 840) and 200 (rows 775, 905), C_delta 200 m. The
    front-row rule keeps the distance from the flock's leading row to the field as in
    paper-49, so a deep flock (32 rows at n = 1000) is not already inside the field when
    the avoid phase starts at t = 60 s.
    """
    name = f"paper-{n}"
    if isinstance(n, bool) or not isinstance(n, int) or not PAPER_N_MIN <= n <= PAPER_N_MAX:
        raise ScenarioError(name, None, f"N of paper-N a whole number "
                            f"{PAPER_N_MIN}..{PAPER_N_MAX}")
    cols = math.isqrt(n - 1) + 1  # ceil(sqrt(n))
    rows = -(-n // cols)
    positions = []
    for k in range(n):
        r, c = divmod(k, cols)
        in_row = min(cols, n - r * cols)
        east = _CORE_EAST + _D_D * (c - (in_row - 1) / 2)
        positions.append([_D_D * r, east])
    width, front = _D_D * (cols - 1), _D_D * (rows - 1)
    east_of, kind = _obstacle_columns(width)
    obstacles = [[front + _AHEAD + _ROWS[(k % 2) + j], e, _RADIUS]
                 for k, e in enumerate(east_of) for j in (0, 2)]
    data = tomllib.loads((resources.files("planner") / "scenarios" / "paper-49.toml")
                         .read_text("utf-8"))
    c_delta = _C_DELTA * max(1.0, width / _PAPER_WIDTH)
    for phase in data["phases"]:
        if "c_delta_avoiding" in phase:
            phase["c_delta_avoiding"] = c_delta
    data["name"] = name
    data["description"] = (
        f"The paper-49 mission (He & Wang section 5.2) for {n} UAVs, generated "
        f"(planner.scenario.paper_scenario): a {rows}-row x {cols}-column grid at D_d = 10 m "
        f"(north 0..{front:g}, east {_CORE_EAST - width / 2:g}..{_CORE_EAST + width / 2:g} m) "
        f"at V^e, {len(east_of)} columns of Table 1's obstacles ({kind}, east "
        f"{east_of[0]:g}..{east_of[-1]:g} m, first row {_AHEAD:g} m ahead of the front row), "
        f"paper-49's phases, C_delta {c_delta:g} m while avoiding.")
    data["obstacles"] = obstacles
    data["start"]["positions"] = positions
    return _parse(data, name)


def _obstacle_columns(width: float) -> tuple[list[float], str]:
    """East of each obstacle column (m, west to east) for a flock ``width`` m wide centred on
    east 115 m, and the field's kind: Table 1's pitch up to paper-49's width, else the lane
    field (:func:`paper_scenario`)."""
    if width <= _PAPER_WIDTH:
        columns = math.ceil((width + _WEST_MARGIN + _EAST_MARGIN) / _PITCH - 1e-9) + 1
        west = _CORE_EAST - width / 2 - _WEST_MARGIN
        return [west + _PITCH * k for k in range(columns)], "spanning the flock's width"
    pitch = width + 2 * (_RADIUS + _LANE_MARGIN)
    return ([_CORE_EAST + pitch * (k - (_LANE_COLUMNS - 1) / 2) for k in range(_LANE_COLUMNS)],
            f"a {pitch - 2 * _RADIUS:g} m lane down the flock's line")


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


def apply_guidance(scenario: Scenario, cfg: FlockConfig, heading: float, speed: float
                   ) -> tuple[Scenario, FlockConfig]:
    """The scenario and config flown under an operator's ``set_velocity``: V^e :=
    ``speed`` (m/s) * (cos, sin) ``heading`` (rad); every "track" phase flies the constant
    dcore = ``heading`` (keeping its C_delta); "avoid" phases still avoid obstacles, around
    the new V^e (eq 10 measures ahead and across along V^e). Raises the planner's
    ConfigError when ``speed`` is outside [V_min, V_max]."""
    cfg = cfg.replace(v_e=(speed * math.cos(heading), speed * math.sin(heading)))
    phases = tuple(p if p.mode == "avoid" else
                   replace(p, dcore_kind="constant", dcore_deg=math.degrees(heading))
                   for p in scenario.phases)
    return replace(scenario, phases=phases), cfg
