"""How a flight recording looks in the rerun viewer: layout, map, colours.

The map (panel (a)) is drawn north up: rerun's 2D y axis points down, so a point
(North n, East e) m is drawn at (x, y) = (e, -n) (:func:`map_xy`). Every UAV keeps one
colour (:func:`uav_colors`) in the map, its path and every time series. Each UAV's path
so far is the ``flock/paths`` segments logged up to the cursor: the map view shows that
entity over the time range (-inf, cursor] (:data:`PATHS`), every other entity at the
cursor. Obstacle bodies are drawn above their margins (outlines), a 100 m grid, a scale
bar and a north arrow give the scale, and the view is framed on the paths and the
obstacles' margins (:func:`flight_frame`).

The time series show the whole flock phase (their time axis is set to it, not a window
following the cursor), the time panel selects the flock phase, and the events table
shows its time, level and text only.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Frame", "DRAW", "MAP_ASPECT", "ENVELOPE_M", "PATHS", "map_xy", "uav_colors",
           "frame", "flight_frame", "frame_of_scenario", "circle", "grid_lines", "blueprint"]

DRAW = {"grid": 0.0, "envelopes": 1.0, "trajectories": 2.0, "paths": 3.0,
        "setpoints": 4.0, "obstacles": 10.0, "uavs": 20.0, "scale": 30.0}
"""Draw order per map entity: higher is drawn on top."""

ENVELOPE_M = 10.0
"""The obstacle margin drawn around each body, m (D_l)."""

PATHS = "/flock/paths"
"""The entity of the paths' segments, shown over (-inf, cursor] of mission time."""

DESIRED_COLOR = (255, 255, 255)
"""The desired value's line in (b) and (c)."""


@dataclass(frozen=True)
class Frame:
    """The map's view: a box in map coordinates (x = East m, y = -North m)."""

    x: tuple[float, float]
    """East range, m."""
    y: tuple[float, float]
    """-North range, m (top to bottom)."""

    @property
    def width(self) -> float:
        return self.x[1] - self.x[0]

    @property
    def height(self) -> float:
        return self.y[1] - self.y[0]


def map_xy(ne: np.ndarray) -> np.ndarray:
    """(..., 2) (North, East) m to map coordinates (East, -North): north up."""
    ne = np.asarray(ne, dtype=np.float32)
    return np.stack([ne[..., 1], -ne[..., 0]], axis=-1)


def uav_colors(n: int) -> np.ndarray:
    """(n, 3) uint8: UAV i's colour, hues spread by the golden ratio (neighbours in sysid
    order differ), bright enough on the viewer's dark background."""
    out = np.empty((n, 3), dtype=np.uint8)
    for i in range(n):
        h = (i * 0.618033988749895) % 1.0
        s = (0.55, 0.8, 0.68)[i % 3]
        r, g, b = colorsys.hsv_to_rgb(h, s, 1.0)
        out[i] = (round(r * 255), round(g * 255), round(b * 255))
    return out


MAP_ASPECT = 0.6
"""Width / height of panel (a) in the default layout (the viewer fits a frame's width
and crops its height, so a frame is widened to this before it is sent)."""


def frame(ne: np.ndarray, margin: float = 0.08, pad: float = 30.0,
          aspect: float | None = None) -> Frame:
    """The box around the finite (North, East) points ``ne`` (any shape (..., 2)), with
    ``margin`` of its size and at least ``pad`` m on every side; widened (or heightened)
    about its centre to ``aspect`` = width / height if given."""
    p = np.asarray(ne, dtype=float).reshape(-1, 2)
    p = p[np.isfinite(p).all(axis=1)]
    if not len(p):
        p = np.zeros((1, 2))
    xy = map_xy(p).astype(float)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    grow = np.maximum(pad, margin * (hi - lo))
    lo, hi = lo - grow, hi + grow
    if aspect is not None:
        size = hi - lo
        want = np.array([max(size[0], aspect * size[1]), max(size[1], size[0] / aspect)])
        mid = 0.5 * (lo + hi)
        lo, hi = mid - want / 2, mid + want / 2
    return Frame((float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1])))


def _discs(obstacles: Any, envelope: float) -> np.ndarray:
    """(4 M, 2) (North, East) m: the north, south, east and west extremes of each of the M
    obstacles' (North, East, radius) margins, radius + ``envelope`` m."""
    obst = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    r = obst[:, 2] + envelope
    n, e = obst[:, 0], obst[:, 1]
    return np.concatenate([np.stack([n + r, e], axis=1), np.stack([n - r, e], axis=1),
                           np.stack([n, e + r], axis=1), np.stack([n, e - r], axis=1)])


def flight_frame(positions: np.ndarray, obstacles: Any, envelope: float = ENVELOPE_M,
                 aspect: float | None = MAP_ASPECT) -> Frame:
    """The map's view of a flight: :func:`frame` (8 % of the size, at least 30 m, on every
    side; then ``aspect``) of the union of the finite (North, East) m ``positions`` (any
    shape (..., 2): every UAV's path) and the obstacles' margins (``obstacles`` (M, 3):
    North, East, radius m; each disc grown by ``envelope`` m)."""
    pts = np.asarray(positions, dtype=float).reshape(-1, 2)
    return frame(np.concatenate([pts, _discs(obstacles, envelope)]), aspect=aspect)


def frame_of_scenario(scenario: Any) -> Frame:
    """Before the flight: the start, the obstacles' margins and the start flown straight
    for the scenario's t_max (where the flock would be without turning)."""
    pts = [_discs(scenario.obstacles, ENVELOPE_M)]
    start = scenario.initial_positions
    if start is not None:
        start = np.asarray(start, dtype=float).reshape(-1, 2)
        vel = scenario.initial_velocities
        vel = np.zeros((1, 2)) if vel is None else np.asarray(vel, dtype=float).reshape(-1, 2)
        pts += [start, start + vel.mean(axis=0) * float(scenario.t_max)]
    return frame(np.concatenate(pts), aspect=MAP_ASPECT)


def circle(center: tuple[float, float], r: float, k: int = 48) -> np.ndarray:
    """(k + 1, 2) map coordinates of a closed circle of radius ``r`` m around the
    (North, East) point ``center``."""
    a = np.linspace(0.0, 2.0 * math.pi, k + 1)
    return map_xy(np.stack([center[0] + r * np.cos(a), center[1] + r * np.sin(a)], axis=1))


def grid_lines(f: Frame, step: float = 100.0) -> tuple[list[np.ndarray], list[np.ndarray],
                                                       list[str]]:
    """Grid lines every ``step`` m across ``f`` (map coordinates): (strips: (2, 2) each,
    label positions: (2,) each, labels "N 600 m" / "E 100 m"; zero is "N 0 m", never
    "N -0 m")."""
    strips, at, labels = [], [], []
    for e in np.arange(math.ceil(f.x[0] / step) * step, f.x[1] + 1e-9, step):
        strips.append(np.array([[e, f.y[0]], [e, f.y[1]]], dtype=np.float32))
        at.append(np.array([e, f.y[1] - 0.01 * f.height], dtype=np.float32))  # inside
        labels.append(f"E {_metres(e)} m")
    for y in np.arange(math.ceil(f.y[0] / step) * step, f.y[1] + 1e-9, step):
        strips.append(np.array([[f.x[0], y], [f.x[1], y]], dtype=np.float32))
        at.append(np.array([f.x[0] + 0.06 * f.width, y], dtype=np.float32))
        labels.append(f"N {_metres(-y)} m")
    return strips, at, labels


def _metres(v: float) -> str:
    """A grid coordinate, m, as text: ``-0.0`` (the north label of y = 0) prints as "0"."""
    return f"{float(v) + 0.0:g}"  # -0.0 + 0.0 is +0.0


def blueprint(f: Frame | None = None, duration: float | None = None) -> Any:
    """The layout: (a) the map, tall, on the left; (b) airspeed and (c) yaw, (d) minimum
    distance, (e) sum obj1 and (f) sum obj2 on the right above the events. ``f`` frames
    the map, ``duration`` (the flock phase, s) sets the time series' time axis and the
    time panel's selection; without them the viewer's defaults apply. The map shows
    :data:`PATHS` over (-inf, cursor] of mission time (every path so far), the rest of
    its entities at the cursor."""
    import rerun.blueprint as rrb
    from rerun.blueprint.components import AbsoluteTimeRange
    from rerun.blueprint.encodings import TextLogColumn, TimelineColumn

    axis = None
    panel = rrb.TimePanel(timeline="mission_time", state="collapsed")
    if duration is not None:
        axis = rrb.TimeAxis(view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
            end=rrb.TimeRangeBoundary.absolute(seconds=float(duration))))
        panel = rrb.TimePanel(timeline="mission_time", state="collapsed", loop_mode="selection",
                              time_selection=AbsoluteTimeRange(0, int(duration * 1e9)))
    hidden = rrb.PlotLegend(visible=False)
    corner = rrb.PlotLegend(corner="RightBottom")

    def series(origin: str, name: str, legend: Any) -> Any:
        return rrb.TimeSeriesView(origin=origin, name=name, axis_x=axis, plot_legend=legend)

    bounds = None if f is None else rrb.VisualBounds2D(x_range=f.x, y_range=f.y)
    so_far = rrb.VisibleTimeRange("mission_time", start=rrb.TimeRangeBoundary.infinite(),
                                  end=rrb.TimeRangeBoundary.cursor_relative())
    events = rrb.TextLogView(
        origin="/events", name="events",
        columns=rrb.TextLogColumns(
            timeline_columns=[TimelineColumn("mission_time"),
                              TimelineColumn("log_time", visible=False),
                              TimelineColumn("log_tick", visible=False)],
            text_log_columns=[TextLogColumn("LogLevel"), TextLogColumn("Body"),
                              TextLogColumn("EntityPath", visible=False)]))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/flock", name="(a) trajectories, north up (grid 100 m)",
                              visual_bounds=bounds, overrides={PATHS: so_far}),
            rrb.Vertical(
                rrb.Horizontal(
                    series("/airspeed", "(b) airspeed m/s (white: desired)", hidden),
                    series("/yaw", "(c) yaw deg (white: desired)", hidden)),
                rrb.Horizontal(
                    series("/min_distance", "(d) min relative distance m", corner),
                    series("/objectives/obj1", "(e) sum obj1", corner),
                    series("/objectives/obj2", "(f) sum obj2", corner)),
                events, row_shares=[3, 3, 3]),
            column_shares=[1, 2]),
        panel, collapse_panels=True)
