"""Flight recordings with rerun: the paper's Fig. 3 panels on the mission-time timeline.

Entities (the map is north up: a (North, East) m point is drawn at (East, -North), since
rerun's 2D y axis points down; :mod:`gcs.record.blueprint`; each UAV has one colour everywhere):

* ``flock/obstacles`` (static) - Points2D, radius = obstacle radius, drawn above
  ``flock/envelopes``, the radius + D_l margin as outlines;
* ``flock/grid`` (static) - 100 m grid lines with their labels, ``flock/scale`` a 100 m
  scale bar and a north arrow;
* ``flock/uavs`` - Points2D of every vehicle now, labelled by sysid, one batch per tick;
* ``flock/paths`` - LineStrips2D, one batch of N strips per tick (strip j is participant
  j's): its segment from its previous sample to this one (its first sample alone; empty
  when it is not fresh). The map view shows this entity over (-inf, cursor], so each
  vehicle's path so far grows with the cursor; 2 points per vehicle per tick, O(T);
* ``flock/setpoints`` - Arrows2D, v* as sent (m/s drawn as m: where it heads in 1 s);
* ``flock/trajectories`` - LineStrips2D of the whole flight, logged at its end;
* ``airspeed/uav`` - Scalars, one series per vehicle (|V|); ``airspeed/desired`` one
  series, V^e_xy;
* ``yaw/uav`` - Scalars per vehicle, degrees (course phi); ``yaw/desired`` one series, the
  median over the vehicles of delta (eq 8);
* ``min_distance`` - smallest inter-UAV distance, m;
* ``objectives/obj1``, ``objectives/obj2`` - sum over vehicles of obj1 and obj2;
* ``setpoints/speed`` - |v*| per vehicle, m/s;
* ``prediction/residual`` - per vehicle, m: its new sample's distance from the prediction
  of it (``gcs.control.loop.FlockController._residual``; with the prediction on);
* ``events`` - TextLog (INFO, WARN, ERROR): the phases, discovery, modes, arming, the
  first of each refusal, vehicles lost and back, stale vehicles left out, planner guard
  substitutions, pairs closer than D_II, operator commands, STATUSTEXT.

Time: ``rec.set_time("mission_time", duration=t)``; events before the flock phase are held
and logged at negative mission times once t = 0 is known. One batched call per entity
per tick.
The default blueprint lays out the paper's six panels (Fig. 3 a-f) plus the event log;
at the end of the flight it is sent again, framed on the paths and the obstacles' margins
(:func:`gcs.record.blueprint.flight_frame`) and with the flight's duration.
The recording's application id is ``flockbridge``, its name the scenario and the date.
"""

from __future__ import annotations

import datetime as _dt
import math
from pathlib import Path
from typing import Any

import numpy as np

from .blueprint import (
    DESIRED_COLOR,
    DRAW,
    ENVELOPE_M,
    blueprint,
    circle,
    flight_frame,
    frame_of_scenario,
    grid_lines,
    map_xy,
    uav_colors,
)
from .flightlog import TickRecord
from .progress import pair_distances

__all__ = ["Recorder", "default_path", "blueprint", "ENTITIES"]

ENTITIES = ("flock/obstacles", "flock/envelopes", "flock/grid", "flock/scale", "flock/uavs",
            "flock/paths", "flock/setpoints", "flock/trajectories",
            "airspeed/uav", "airspeed/desired", "yaw/uav", "yaw/desired", "min_distance",
            "objectives/obj1", "objectives/obj2", "setpoints/speed", "events")
"""Every entity path a flight recording holds."""


def default_path(root: str | Path = "flights") -> Path:
    """``flights/<UTC date-time>.rrd``."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H-%M-%S")
    return Path(root) / f"{stamp}.rrd"


class Recorder:
    """Writes one flight to ``path`` (and/or streams to a viewer with ``view``)."""

    def __init__(self, path: str | Path | None, view: bool = False,
                 app_id: str = "flockbridge") -> None:
        import rerun as rr
        self.rr = rr
        self.path = Path(path) if path is not None else None
        self.view = view
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S%f")
        self.rec = rr.RecordingStream(app_id, recording_id=f"flight-{stamp}")
        bp = blueprint()
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if view:
                self.rec.spawn(connect=False)
                self.rec.set_sinks(rr.FileSink(str(self.path)), rr.GrpcSink())
                self.rec.send_blueprint(bp)
            else:
                self.rec.save(str(self.path), default_blueprint=bp)
        elif view:
            self.rec.spawn(default_blueprint=bp)
        self.sysids: list[int] = []
        self.ticks = 0
        self.t0: float | None = None
        """Clock time of mission t = 0 (None until the flock phase starts)."""
        self._pending: list[tuple[float, Any]] = []
        self._last = np.full((0, 2), np.nan, dtype=np.float32)
        """(N, 2) map m: each participant's last sample (NaN before its first)."""

    def setup(self, scenario: Any, sysids: list[int]) -> None:
        """Static content: obstacles, the map's grid, series names and colours; the
        recording's name (scenario and date)."""
        rr, rec = self.rr, self.rec
        self.sysids = list(sysids)
        self._index = {s: i for i, s in enumerate(self.sysids)}
        self.colors = uav_colors(len(sysids))
        self._last = np.full((len(sysids), 2), np.nan, dtype=np.float32)
        names = [str(s) for s in sysids]
        date = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
        rec.send_recording_name(f"{scenario.name}, {len(sysids)} UAVs, {date}")
        obst = np.asarray(scenario.obstacles, dtype=float).reshape(-1, 3)
        if len(obst):
            rec.log("flock/obstacles", rr.Points2D(map_xy(obst[:, :2]), radii=obst[:, 2],
                                                   colors=[235, 70, 60],
                                                   draw_order=DRAW["obstacles"]), static=True)
            rec.log("flock/envelopes", rr.LineStrips2D(
                [circle((o[0], o[1]), o[2] + ENVELOPE_M) for o in obst],
                colors=[235, 70, 60, 150], radii=rr.Radius.ui_points(1.0),
                draw_order=DRAW["envelopes"]), static=True)
        self._map_furniture(frame_of_scenario(scenario))
        rec.send_blueprint(blueprint(self.frame, float(scenario.t_max)))
        for path in ("airspeed/uav", "yaw/uav", "setpoints/speed", "prediction/residual"):
            rec.log(path, rr.SeriesLines(names=names, colors=self.colors, widths=1.0),
                    static=True)
        for path, name in (("airspeed/desired", "desired V^e_xy"),
                           ("yaw/desired", "desired delta (median)")):
            rec.log(path, rr.SeriesLines(names=[name], colors=[DESIRED_COLOR], widths=2.5),
                    static=True)
        for path, name, color in (("min_distance", "min distance", (255, 170, 60)),
                                  ("objectives/obj1", "sum obj1", (90, 200, 255)),
                                  ("objectives/obj2", "sum obj2", (120, 230, 120))):
            rec.log(path, rr.SeriesLines(names=[name], colors=[color], widths=1.5),
                    static=True)
        from types import SimpleNamespace
        first = self._pending[0][0] if self._pending else 0.0
        self.event(first, SimpleNamespace(text=f"scenario {scenario.name}: {len(sysids)} "
                                          "vehicles", level="info"))

    def _color(self, sysid: int) -> np.ndarray:
        return self.colors[self._index[sysid]] if sysid in self._index else \
            np.array([200, 200, 200], dtype=np.uint8)

    def _map_furniture(self, f: Any) -> None:
        """Static grid (100 m, labelled), a 100 m scale bar and a north arrow in the
        bottom-left corner of the frame ``f``; the frame for the blueprint."""
        rr, rec = self.rr, self.rec
        self.frame = f
        strips, at, labels = grid_lines(f)
        grey = [110, 110, 110, 110]
        rec.log("flock/grid", rr.LineStrips2D(strips, colors=grey,
                                              radii=rr.Radius.ui_points(0.5),
                                              draw_order=DRAW["grid"]), static=True)
        rec.log("flock/grid/labels", rr.Points2D(at, labels=labels, colors=grey,
                                                 radii=rr.Radius.ui_points(0.5),
                                                 show_labels=True, draw_order=DRAW["grid"]),
                static=True)
        x0, y0 = f.x[0] + 0.05 * f.width, f.y[1] - 0.04 * f.height
        white = [240, 240, 240]
        rec.log("flock/scale", rr.LineStrips2D([[[x0, y0], [x0 + 100.0, y0]]], colors=white,
                                               radii=rr.Radius.ui_points(2.0),
                                               labels=["100 m"], show_labels=True,
                                               draw_order=DRAW["scale"]), static=True)
        rec.log("flock/scale/north", rr.Arrows2D(origins=[[x0, y0 - 0.03 * f.height]],
                                                 vectors=[[0.0, -0.08 * f.height]],
                                                 colors=white, labels=["N"], show_labels=True,
                                                 radii=rr.Radius.ui_points(2.0),
                                                 draw_order=DRAW["scale"]), static=True)

    def start(self, t0: float) -> None:
        """Mission t = 0 is clock time ``t0``: log the set-up events held so far, at
        negative mission times."""
        self.t0 = t0
        pending, self._pending = self._pending, []
        for clock_t, ev in pending:
            self._log_event(clock_t - t0, ev)

    def event(self, clock_t: float, ev: Any) -> None:
        """One event at clock time ``clock_t`` (held until :meth:`start`)."""
        if self.t0 is None:
            self._pending.append((clock_t, ev))
        else:
            self._log_event(clock_t - self.t0, ev)

    def _log_event(self, t: float, ev: Any) -> None:
        rr = self.rr
        self.rec.set_time("mission_time", duration=round(float(t), 3))  # ms: a short column
        level = {"info": "INFO", "warning": "WARN", "error": "ERROR"}.get(ev.level, "INFO")
        self.rec.log("events", rr.TextLog(ev.text, level=level))

    def tick(self, t: float, data: TickRecord, flock: Any) -> None:
        """One tick: the fresh vehicles' state, plan and setpoints (batched)."""
        rr, rec = self.rr, self.rec
        ids = data.sysids if data.fresh else [self.sysids[c] for c in data.cols]
        cols = np.fromiter((self._index[s] for s in ids), dtype=np.intp, count=len(ids))
        n = len(self.sysids)
        pos = data.positions
        xy = map_xy(pos)
        rec.set_time("mission_time", duration=float(t))
        colors = self.colors[cols]
        rec.log("flock/uavs", rr.Points2D(xy, radii=rr.Radius.ui_points(4.0), colors=colors,
                                          labels=[str(s) for s in ids],
                                          show_labels=True, draw_order=DRAW["uavs"]))
        rec.log("flock/paths", rr.LineStrips2D(self._segments(cols, xy), colors=self.colors,
                                               radii=rr.Radius.ui_points(1.0),
                                               draw_order=DRAW["paths"]))

        def full(values: np.ndarray) -> np.ndarray:  # one value per participant, NaN gaps
            out = np.full(n, np.nan)
            out[cols] = values
            return out
        rec.log("airspeed/uav", rr.Scalars(full(data.speed)))
        rec.log("airspeed/desired", rr.Scalars(float(flock.v_e_xy)))
        rec.log("yaw/uav", rr.Scalars(full(np.degrees(data.yaw))))
        if data.delta is not None and len(data.delta):
            d = np.asarray(data.delta, dtype=float)
            rec.log("yaw/desired", rr.Scalars(float(np.degrees(
                math.atan2(np.sin(d).mean(), np.cos(d).mean())))))
        if len(pos) > 1:
            m = data.min_distance
            rec.log("min_distance", rr.Scalars(float(pair_distances(pos).min()
                                                     if m is None else m)))
        if data.residual is not None:
            rec.log("prediction/residual", rr.Scalars(full(data.residual)))
        if not data.final and data.v_target is not None:
            v = data.v_target
            rec.log("flock/setpoints", rr.Arrows2D(origins=xy, vectors=map_xy(v), colors=colors,
                                                   radii=rr.Radius.ui_points(1.0),
                                                   draw_order=DRAW["setpoints"]))
            rec.log("setpoints/speed", rr.Scalars(full(np.hypot(v[:, 0], v[:, 1]))))
            rec.log("objectives/obj1", rr.Scalars(float(np.sum(data.obj1))))
            rec.log("objectives/obj2", rr.Scalars(float(np.sum(data.obj2))))
        self.ticks += 1

    def _segments(self, cols: np.ndarray, xy: np.ndarray) -> list[np.ndarray]:
        """This tick's piece of every path: N strips, strip j participant j's: (2, 2) map m
        from its last sample to ``xy`` (its row in ``cols``), (1, 2) at its first sample,
        (0, 2) when it is not among the (K,) ``cols``; ``xy`` (K, 2) map m."""
        out = [np.zeros((0, 2), dtype=np.float32) for _ in range(len(self._last))]
        for c, p in zip(cols, np.asarray(xy, dtype=np.float32), strict=True):
            last = self._last[c]
            out[c] = np.stack([last, p]) if np.isfinite(last).all() else p[None]
            self._last[c] = p
        return out

    def close(self, log: Any = None) -> None:
        """Trajectories of the whole flight, then flush and close the file."""
        rr, rec = self.rr, self.rec
        if self.t0 is None and self._pending:  # never flocked: the last event is t = 0
            self.start(self._pending[-1][0])
        if log is not None and len(log.t):
            strips, colors = [], []
            for j, sysid in enumerate(log.sysids):
                p = log.positions[:, j]
                p = p[np.isfinite(p).all(axis=1)]
                if len(p) > 1:
                    strips.append(map_xy(p))
                    colors.append(self._color(sysid))
            if strips:
                rec.set_time("mission_time", duration=float(log.t[-1]))
                rec.log("flock/trajectories", rr.LineStrips2D(
                    strips, colors=colors, radii=rr.Radius.ui_points(0.75),
                    draw_order=DRAW["trajectories"]))
                self._map_furniture(flight_frame(log.positions, log.obstacles, ENVELOPE_M))
                rec.send_blueprint(blueprint(self.frame, float(log.t[-1])))
        # a viewer that never came up (--view without a display) must not hang the exit
        try:
            rec.flush(timeout_sec=10.0 if self.view else 1e38)
        except RuntimeError as exc:  # flush timed out: the file sink has what it got
            import logging
            logging.getLogger("gcs").warning("recording: %s (viewer not reachable?)", exc)
        rec.disconnect()


