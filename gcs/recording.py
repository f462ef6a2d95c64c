"""Flight recordings with rerun: the paper's Fig. 3 panels on the mission-time timeline.

Entities (2D coordinates are (North, East) m; rerun draws y downward, so East is down):

* ``flock/obstacles`` (static) - Points2D, radius = obstacle radius, and
  ``flock/envelopes`` the radius + D_l margin;
* ``flock/uavs`` - Points2D of every vehicle, labelled by sysid, one batch per tick;
* ``flock/setpoints`` - Arrows2D, v* as sent (m/s drawn as m: where it heads in 1 s);
* ``flock/trajectories`` - LineStrips2D of the whole flight, logged at its end;
* ``airspeed/uav`` and ``airspeed/desired`` - Scalars, one series per vehicle (|V|, V^e_xy);
* ``yaw/uav`` and ``yaw/desired`` - Scalars per vehicle, degrees (course phi, delta);
* ``min_distance`` - smallest inter-UAV distance, m;
* ``objectives/obj1``, ``objectives/obj2`` - sum over vehicles of obj1 and obj2;
* ``setpoints/speed`` - |v*| per vehicle, m/s;
* ``prediction/residual`` - per vehicle, m: its new sample's distance from the prediction
  of it (``gcs.control.FlockController._residual``; with the prediction on);
* ``events`` - TextLog: discovery, modes, arming, refusals, link losses, STATUSTEXT.

Time: ``rec.set_time("mission_time", duration=t)``; events before the flock phase are held
and logged at negative mission times once t = 0 is known. One batched call per entity
per tick.
The default blueprint lays out the paper's six panels (Fig. 3 a-f) plus the event log.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Recorder", "default_path", "blueprint", "ENTITIES"]

ENTITIES = ("flock/obstacles", "flock/uavs", "flock/setpoints", "flock/trajectories",
            "airspeed/uav", "airspeed/desired", "yaw/uav", "yaw/desired", "min_distance",
            "objectives/obj1", "objectives/obj2", "setpoints/speed", "events")
"""Every entity path a flight recording holds."""


def default_path(root: str | Path = "flights") -> Path:
    """``flights/<UTC date-time>.rrd``."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H-%M-%S")
    return Path(root) / f"{stamp}.rrd"


def blueprint() -> Any:
    """The six panels of the paper's Fig. 3 and the event log."""
    import rerun.blueprint as rrb
    trail = rrb.VisibleTimeRange("mission_time", start=rrb.TimeRangeBoundary.infinite(),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
    return rrb.Blueprint(rrb.Vertical(
        rrb.Grid(
            rrb.Spatial2DView(origin="/flock", name="(a) trajectories", time_ranges=trail),
            rrb.TimeSeriesView(origin="/airspeed", name="(b) airspeed m/s"),
            rrb.TimeSeriesView(origin="/yaw", name="(c) yaw deg"),
            rrb.TimeSeriesView(origin="/min_distance", name="(d) min relative distance m"),
            rrb.TimeSeriesView(origin="/objectives/obj1", name="(e) sum obj1"),
            rrb.TimeSeriesView(origin="/objectives/obj2", name="(f) sum obj2"),
            grid_columns=3),
        rrb.TextLogView(origin="/events", name="events"),
        row_shares=[4, 1]), collapse_panels=True)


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
        self._track: list[tuple[float, np.ndarray, np.ndarray]] = []

    def setup(self, scenario: Any, sysids: list[int]) -> None:
        """Static content: obstacles, series names."""
        rr, rec = self.rr, self.rec
        self.sysids = list(sysids)
        names = [str(s) for s in sysids]
        obst = np.asarray(scenario.obstacles, dtype=float).reshape(-1, 3)
        if len(obst):
            rec.log("flock/obstacles", rr.Points2D(obst[:, :2], radii=obst[:, 2],
                                                   colors=[200, 60, 60]), static=True)
            rec.log("flock/envelopes", rr.Points2D(obst[:, :2], radii=obst[:, 2] + 10.0,
                                                   colors=[200, 60, 60, 40]), static=True)
        for path, suffix in (("airspeed/uav", ""), ("yaw/uav", ""), ("setpoints/speed", "")):
            rec.log(path, rr.SeriesLines(names=[n + suffix for n in names]), static=True)
        for path in ("airspeed/desired", "yaw/desired"):
            rec.log(path, rr.SeriesLines(names=[f"{n} desired" for n in names], widths=0.5),
                    static=True)
        rec.log("min_distance", rr.SeriesLines(names=["min distance"]), static=True)
        rec.log("objectives/obj1", rr.SeriesLines(names=["sum obj1"]), static=True)
        rec.log("objectives/obj2", rr.SeriesLines(names=["sum obj2"]), static=True)
        from types import SimpleNamespace
        first = self._pending[0][0] if self._pending else 0.0
        self.event(first, SimpleNamespace(text=f"scenario {scenario.name}: {len(sysids)} "
                                          "vehicles", level="info"))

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
        self.rec.set_time("mission_time", duration=float(t))
        level = {"info": "INFO", "warning": "WARN", "error": "ERROR"}.get(ev.level, "INFO")
        self.rec.log("events", rr.TextLog(ev.text, level=level))

    def tick(self, t: float, data: dict, flock: Any) -> None:
        """One tick: the fresh vehicles' state, plan and setpoints (batched)."""
        rr, rec = self.rr, self.rec
        cols = data["cols"]
        n = len(self.sysids)
        pos = data["positions"]
        rec.set_time("mission_time", duration=float(t))
        labels = [str(self.sysids[c]) for c in cols]
        rec.log("flock/uavs", rr.Points2D(pos, radii=1.0, labels=labels,
                                          show_labels=n <= 10))

        def full(values: np.ndarray) -> np.ndarray:  # one value per participant, NaN gaps
            out = np.full(n, np.nan)
            out[cols] = values
            return out
        rec.log("airspeed/uav", rr.Scalars(full(data["speed"])))
        rec.log("airspeed/desired", rr.Scalars(np.full(n, flock.v_e_xy)))
        rec.log("yaw/uav", rr.Scalars(full(np.degrees(data["yaw"]))))
        if "delta" in data:
            rec.log("yaw/desired", rr.Scalars(full(np.degrees(data["delta"]))))
        if len(pos) > 1:
            d = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
            d[np.arange(len(pos)), np.arange(len(pos))] = np.inf
            rec.log("min_distance", rr.Scalars(float(d.min())))
        if data.get("residual") is not None:
            rec.log("prediction/residual", rr.Scalars(full(data["residual"])))
        if not data.get("final"):
            v = data["v_target"]
            rec.log("flock/setpoints", rr.Arrows2D(origins=pos, vectors=v))
            rec.log("setpoints/speed", rr.Scalars(full(np.hypot(v[:, 0], v[:, 1]))))
            rec.log("objectives/obj1", rr.Scalars(float(np.sum(data["obj1"]))))
            rec.log("objectives/obj2", rr.Scalars(float(np.sum(data["obj2"]))))
        self.ticks += 1

    def close(self, log: Any = None) -> None:
        """Trajectories of the whole flight, then flush and close the file."""
        rr, rec = self.rr, self.rec
        if self.t0 is None and self._pending:  # never flocked: the last event is t = 0
            self.start(self._pending[-1][0])
        if log is not None and len(log.t):
            strips = []
            for j in range(log.positions.shape[1]):
                p = log.positions[:, j]
                p = p[np.isfinite(p).all(axis=1)]
                if len(p) > 1:
                    strips.append(p)
            if strips:
                rec.set_time("mission_time", duration=float(log.t[-1]))
                rec.log("flock/trajectories", rr.LineStrips2D(strips, radii=0.3))
        # a viewer that never came up (--view without a display) must not hang the exit
        try:
            rec.flush(timeout_sec=10.0 if self.view else 1e38)
        except RuntimeError as exc:  # flush timed out: the file sink has what it got
            import logging
            logging.getLogger("gcs").warning("recording: %s (viewer not reachable?)", exc)
        rec.disconnect()


