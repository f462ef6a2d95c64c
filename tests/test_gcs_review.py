"""Reviewing a flight: the recording's map (paths so far, the fitted view), colours,
series and names read back with ``rerun.chunk.RrdReader`` (hand-worked values), the Vulkan
driver check, ``gcs review`` on bad files, and a short recording opened in the real viewer
(headless) whose screenshot shows the six panels with data."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcs.errors import RecordingError
from gcs.record.blueprint import Frame, circle, flight_frame, frame, grid_lines, map_xy, uav_colors
from gcs.record.review import check_recording, vulkan_driver_present


# ---------------------------------------------------------------------- the map
def test_map_is_north_up() -> None:
    # (North 3, East 4) is drawn 4 right and 3 up (rerun's y points down)
    assert map_xy(np.array([3.0, 4.0])).tolist() == [4.0, -3.0]
    assert map_xy(np.array([[0.0, 0.0], [-10.0, 2.5]])).tolist() == [[0.0, 0.0], [2.5, 10.0]]


def test_circle_and_grid_hand_worked() -> None:
    c = circle((100.0, 40.0), 15.0, k=4)  # (N, E) = (100, 40), r = 15: E 55 at angle 0
    assert np.allclose(c[0], [40.0, -115.0]) and np.allclose(c[-1], c[0])
    assert np.allclose(np.hypot(c[:, 0] - 40.0, c[:, 1] + 100.0), 15.0, atol=1e-4)
    # x = East -30..250 m (280 m wide): the multiples of 100 inside are 0, 100, 200;
    # y = -North -120..10 m (130 m tall): y = -100 and y = 0, i.e. North 100 and North 0.
    # Labels sit 6 % of the width in from the left (-30 + 16.8 = -13.2) and 1 % of the
    # height up from the bottom (10 - 1.3 = 8.7).
    strips, at, labels = grid_lines(Frame((-30.0, 250.0), (-120.0, 10.0)))
    assert labels == ["E 0 m", "E 100 m", "E 200 m", "N 100 m", "N 0 m"]
    assert strips[1].tolist() == [[100.0, -120.0], [100.0, 10.0]]
    assert strips[4].tolist() == [[-30.0, 0.0], [250.0, 0.0]]
    assert at[3].tolist() == pytest.approx([-13.2, -100.0])  # inside the frame
    assert at[0].tolist() == pytest.approx([0.0, 8.7])
    # East -250..-50 m: E -200, E -100; North 0 (y = -0.0 from -y) is never "N -0 m"
    assert grid_lines(Frame((-250.0, -50.0), (-20.0, 20.0)))[2] == [
        "E -200 m", "E -100 m", "N 0 m"]


def test_frame_hand_worked() -> None:
    f = frame(np.array([[0.0, 85.0], [600.0, 145.0], [np.nan, np.nan]]))
    # x = East 85..145 (60 m: margin 4.8 < pad 30), y = -North -600..0 (margin 48)
    assert f.x == (55.0, 175.0) and f.y == (-648.0, 48.0)
    wide = frame(np.array([[0.0, 85.0], [600.0, 145.0]]), aspect=0.5)  # 696 m tall
    assert wide.x == (115.0 - 174.0, 115.0 + 174.0) and wide.y == f.y
    # 1000 m east: x -80..1080 (8 % margin), 1160 m wide at aspect 0.5 is 2320 m tall
    assert frame(np.array([[0.0, 0.0], [0.0, 1000.0]]), aspect=0.5).height == 2320.0


@given(st.lists(st.tuples(st.floats(-5e3, 5e3), st.floats(-5e3, 5e3)), min_size=1,
                max_size=30))
def test_frame_holds_every_point(points: list[tuple[float, float]]) -> None:
    f = frame(np.array(points))
    xy = map_xy(np.array(points))
    assert (xy[:, 0] >= f.x[0] + 29.9).all() and (xy[:, 0] <= f.x[1] - 29.9).all()
    assert (xy[:, 1] >= f.y[0] + 29.9).all() and (xy[:, 1] <= f.y[1] - 29.9).all()


def test_uav_colours_distinct_and_stable() -> None:
    c = uav_colors(49)
    assert c.shape == (49, 3) and len({tuple(x) for x in c}) == 49
    assert (uav_colors(49) == c).all() and (uav_colors(5) == c[:5]).all()
    assert (c.max(axis=1) == 255).all()  # bright on the viewer's dark background


# ---------------------------------------------------------------------- read back
def _read(path: Path) -> dict[str, list[dict]]:
    from rerun.chunk import RrdReader
    rows: dict[str, list[dict]] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        rb = chunk.to_record_batch()
        cols = [n for n in rb.schema.names if n != "log_time"]
        rows.setdefault(str(chunk.entity_path), []).extend(rb.select(cols).to_pylist())
    return rows


def _rgb(packed: int) -> tuple[int, int, int]:
    return (packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255


def test_recorder_hand_worked(tmp_path: Path) -> None:
    """Two UAVs for two ticks: positions north up, one colour per UAV in the map and the
    series, one desired line each, the desired yaw averaged across +-180 deg, tracks."""
    from gcs.record.flightlog import FlightLog, TickRecord
    from gcs.record.recording import Recorder
    scen = SimpleNamespace(name="hand", obstacles=[[100.0, 40.0, 5.0]], t_max=1.0, ts=0.5,
                           initial_positions=np.array([[0.0, 0.0], [0.0, 5.0]]),
                           initial_velocities=np.array([[10.0, 0.0]]))
    path = tmp_path / "hand.rrd"
    rec = Recorder(path)
    rec.setup(scen, [7, 9])
    rec.start(0.0)
    flock = SimpleNamespace(v_e_xy=10.0)
    log = FlightLog.empty([7, 9], 2, scen.obstacles, 0.5)
    for k, north in enumerate((0.0, 5.0, 10.0)):
        pos = np.array([[north, 0.0], [north + 3.0, 4.0]])  # 5 m apart
        log.positions[k] = pos
        rec.tick(0.5 * k, TickRecord(np.array([0, 1]), pos, np.array([9.0, 11.0]),
                                     np.radians([170.0, -170.0]),
                                     delta=np.radians([170.0, -170.0]), v_target=pos * 0 + 1,
                                     obj1=np.array([1.0, 2.0]), obj2=np.array([3.0, 4.0])),
                 flock)
    rec.close(log)
    rows = _read(path)
    uavs = [r for r in rows["/flock/uavs"] if r.get("Points2D:positions")]
    assert uavs[1]["Points2D:positions"] == [[0.0, -5.0], [4.0, -8.0]]
    assert uavs[1]["Points2D:labels"] == ["7", "9"]
    want = [tuple(int(v) for v in c) for c in uav_colors(2)]
    assert [_rgb(c) for c in uavs[1]["Points2D:colors"]] == want
    lines = next(r for r in rows["/airspeed/uav"] if r.get("SeriesLines:names"))
    assert lines["SeriesLines:names"] == ["7", "9"]
    assert [_rgb(c) for c in lines["SeriesLines:colors"]] == want
    desired = [r["Scalars:scalars"] for r in rows["/yaw/desired"] if r.get("Scalars:scalars")]
    assert len(desired[0]) == 1 and math.isclose(abs(desired[0][0]), 180.0, abs_tol=1e-6)
    speeds = [r["Scalars:scalars"] for r in rows["/airspeed/desired"] if r.get("Scalars:scalars")]
    assert speeds == [[10.0], [10.0], [10.0]]
    dist = [r["Scalars:scalars"] for r in rows["/min_distance"] if r.get("Scalars:scalars")]
    assert dist == [[5.0], [5.0], [5.0]]
    pieces = {r["mission_time"].total_seconds(): r["LineStrips2D:strips"]
              for r in rows["/flock/paths"] if r.get("LineStrips2D:strips") is not None}
    assert pieces[0.5] == [[[0.0, 0.0], [0.0, -5.0]], [[4.0, -3.0], [4.0, -8.0]]]
    body = next(r for r in rows["/flock/obstacles"] if r.get("Points2D:positions"))
    assert body["Points2D:positions"] == [[40.0, -100.0]]
    margin = next(r for r in rows["/flock/envelopes"] if r.get("LineStrips2D:strips"))
    assert body["Points2D:draw_order"][0] > margin["LineStrips2D:draw_order"][0]
    name = [r for r in rows["/__properties"] if r.get("RecordingInfo:name")]
    assert name[0]["RecordingInfo:name"][0].startswith("hand, 2 UAVs, 20")


def _paths_at(rows: list[dict], t: float) -> list[list[list[float]]]:
    """Each UAV's path at mission time ``t`` from the ``flock/paths`` pieces logged up to it
    (what the map shows over (-inf, t]): strip j of a tick is UAV j's [previous, now],
    [first] or nothing; each [previous, now] must start where the path ends."""
    pieces = sorted((r["mission_time"].total_seconds(), r["LineStrips2D:strips"]) for r in rows
                    if r.get("LineStrips2D:strips") is not None)
    paths: list[list[list[float]]] = [[] for _ in pieces[0][1]]
    for when, strips in pieces:
        if when > t:
            break
        for j, strip in enumerate(strips):
            if len(strip) == 2:
                assert paths[j] and strip[0] == paths[j][-1], (when, j)
            else:
                assert len(strip) == 0 or not paths[j], (when, j)
            paths[j].extend(strip[-1:])
    return paths


def _bounds(path: Path) -> tuple[list[float], list[float]]:
    """The last blueprint's map view: (x_range, y_range), map m."""
    from rerun.chunk import RrdReader
    reader = RrdReader(str(path))
    got = None
    for store in reader.blueprints():
        for chunk in reader.stream(store=store).to_chunks():
            rb = chunk.to_record_batch()
            if "VisualBounds2D:range" in rb.schema.names:
                got = rb.column("VisualBounds2D:range").to_pylist()[-1][0]
    assert got is not None
    return got["x_range"], got["y_range"]


def test_paths_so_far_and_fitted_view_hand_worked(tmp_path: Path) -> None:
    """Three UAVs for three ticks, UAV 3 left out of the middle one: the map's paths at each
    tick hold exactly the positions up to it (map coordinates (East, -North)), each in its
    UAV's colour, shown over (-inf, cursor]; the final view holds the paths and the
    obstacle's 10 m margin with 30 m to spare, widened to the panel's 0.6."""
    from gcs.record.flightlog import FlightLog, TickRecord
    from gcs.record.recording import Recorder
    scen = SimpleNamespace(name="paths", obstacles=[[100.0, 40.0, 5.0]], t_max=1.0, ts=0.5,
                           initial_positions=np.zeros((3, 2)),
                           initial_velocities=np.array([[10.0, 0.0]]))
    path = tmp_path / "paths.rrd"
    rec = Recorder(path)
    rec.setup(scen, [1, 2, 3])
    rec.start(0.0)
    ne = {0: [[0.0, 0.0], [0.0, 10.0], [20.0, 0.0]],   # (North, East) m per UAV
          1: [[5.0, 0.0], [5.0, 12.0]],                 # UAV 3 not fresh
          2: [[10.0, 0.0], [10.0, 14.0], [30.0, 0.0]]}
    log = FlightLog.empty([1, 2, 3], 2, scen.obstacles, 0.5)
    for k, pos in ne.items():
        pos = np.array(pos)
        cols = np.arange(len(pos))
        log.positions[k, cols] = pos
        rec.tick(0.5 * k, TickRecord(cols, pos, np.full(len(pos), 10.0), np.zeros(len(pos)),
                                     v_target=pos * 0, obj1=np.zeros(len(pos)),
                                     obj2=np.zeros(len(pos))), SimpleNamespace(v_e_xy=10.0))
    rec.close(log)
    rows = _read(path)["/flock/paths"]
    # (N, E) -> (E, -N): UAV 1 (0, 0) (5, 0) (10, 0); UAV 2 (0, 10) (5, 12) (10, 14);
    # UAV 3 (20, 0), -, (30, 0)
    assert _paths_at(rows, 0.0) == [[[0.0, 0.0]], [[10.0, 0.0]], [[0.0, -20.0]]]
    assert _paths_at(rows, 0.5) == [[[0.0, 0.0], [0.0, -5.0]], [[10.0, 0.0], [12.0, -5.0]],
                                    [[0.0, -20.0]]]
    assert _paths_at(rows, 1.0) == [[[0.0, 0.0], [0.0, -5.0], [0.0, -10.0]],
                                    [[10.0, 0.0], [12.0, -5.0], [14.0, -10.0]],
                                    [[0.0, -20.0], [0.0, -30.0]]]
    colours = [r["LineStrips2D:colors"] for r in rows if r.get("LineStrips2D:colors")]
    want = [tuple(int(v) for v in c) for c in uav_colors(3)]
    assert all([_rgb(c) for c in row] == want for row in colours) and len(colours) == 3
    # The view: paths North 0..30, East 0..14; the obstacle's margin (r 5 + 10 = 15 m around
    # N 100, E 40) North 85..115, East 25..55. Union North 0..115, East 0..55.
    # x = East 0..55 (55 m: 8 % = 4.4 < 30) -> -30..85, 115 m wide;
    # y = -North -115..0 (115 m: 8 % = 9.2 < 30) -> -145..30, 175 m tall;
    # width / height 0.6: 115 >= 0.6 * 175 = 105 keeps the width, the height grows to
    # 115 / 0.6 = 191.667 about y = -57.5: -153.333..38.333.
    x, y = _bounds(path)
    assert x == pytest.approx([-30.0, 85.0]) and y == pytest.approx([-153.3333, 38.3333])
    f = flight_frame(log.positions, scen.obstacles)
    assert (f.x, f.y) == (pytest.approx(tuple(x)), pytest.approx(tuple(y)))
    # and shown over (-inf, cursor] of mission time: start Infinite (None), end cursor + 0
    ranges = _time_ranges(path)
    assert ranges == [{"timeline": "mission_time", "range": {"start": None, "end": 0}}]


def _time_ranges(path: Path) -> list[dict]:
    """The last blueprint's visible time ranges of ``flock/paths`` in the map view."""
    from rerun.chunk import RrdReader
    reader = RrdReader(str(path))
    got = None
    for store in reader.blueprints():
        for chunk in reader.stream(store=store).to_chunks():
            rb = chunk.to_record_batch()
            if str(chunk.entity_path).endswith("/overrides/flock/paths/visualizers") and \
                    "VisibleTimeRanges:ranges" in rb.schema.names:
                got = rb.column("VisibleTimeRanges:ranges").to_pylist()[-1]
    assert got is not None
    return got


def test_path_memory_is_linear_in_time(tmp_path: Path) -> None:
    """Each tick adds at most 2 points per UAV to ``flock/paths`` (not the whole path)."""
    from gcs.record.flightlog import TickRecord
    from gcs.record.recording import Recorder
    scen = SimpleNamespace(name="long", obstacles=[], t_max=10.0, ts=0.1,
                           initial_positions=None, initial_velocities=None)
    path = tmp_path / "long.rrd"
    rec = Recorder(path)
    rec.setup(scen, [1, 2])
    rec.start(0.0)
    for k in range(100):
        pos = np.array([[k * 1.0, 0.0], [k * 1.0, 5.0]])
        rec.tick(0.1 * k, TickRecord(np.arange(2), pos, np.ones(2), np.zeros(2)),
                 SimpleNamespace(v_e_xy=10.0))
    rec.close()
    rows = _read(path)["/flock/paths"]
    points = sum(len(s) for r in rows for s in r.get("LineStrips2D:strips") or [])
    assert points == 2 * (1 + 2 * 99)  # first sample alone, then 2 points a tick
    assert [p[-1] for p in _paths_at(rows, 9.9)] == [[0.0, -99.0], [5.0, -99.0]]


def _short_flight(tmp_path: Path) -> Path:
    from flight_files import short_scenario
    scen = tmp_path / "short.toml"
    scen.write_text(short_scenario(20.0, 300.0))
    rec = tmp_path / "flight.rrd"
    res = subprocess.run([sys.executable, "-m", "gcs", "--sitl", "5", "--scenario", str(scen),
                          "--planner", "fixed", "--speedup", "10", "--alt", "5", "--json",
                          "--quiet", "--record", str(rec), "--sim-arg=--kill=3@12"],
                         capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-3000:]
    return rec


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Path:
    return _short_flight(tmp_path_factory.mktemp("review"))


def test_flight_recording_names_and_events(flight: Path) -> None:
    from rerun.chunk import RrdReader
    reader = RrdReader(str(flight))
    assert [r.application_id for r in reader.recordings()] == ["flockbridge"]
    assert len(reader.blueprints()) >= 1
    rows = _read(flight)
    name = [r for r in rows["/__properties"] if r.get("RecordingInfo:name")][-1]
    assert name["RecordingInfo:name"][0].startswith("short, 5 UAVs, 20")
    events = [(r["mission_time"].total_seconds(), r["TextLog:level"][0], r["TextLog:text"][0])
              for r in rows["/events"] if r.get("TextLog:text")]
    text = {e[2]: e for e in events}
    for phase in ("discovered 5 vehicles", "armed: 5 of 5", "airborne: 5 of 5",
                  "flocking 5 vehicles", "landing ", "landed: "):
        assert any(t.startswith(phase) for t in text), phase
    during = [e for e in events if 0 < e[0] < 20.0]
    assert any(lvl == "WARN" and "vehicle 3 lost" in t for _, lvl, t in during), during
    assert any(lvl == "WARN" and "vehicle 3 left out" in t for _, lvl, t in during), during
    assert all(round(t * 1e3) == pytest.approx(t * 1e3, abs=1e-3) for t, _, _ in events)


# ---------------------------------------------------------------------- bad input
def test_check_recording_refuses_bad_files(tmp_path: Path, flight: Path) -> None:
    with pytest.raises(RecordingError, match="no such file"):
        check_recording(tmp_path / "none.rrd")
    (tmp_path / "text.rrd").write_text("hello\n")
    with pytest.raises(RecordingError, match="not a rerun recording"):
        check_recording(tmp_path / "text.rrd")
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(flight.read_bytes()[: flight.stat().st_size // 2])
    with pytest.raises(RecordingError, match="truncated"):
        check_recording(cut)
    span = check_recording(flight)  # the map's samples: the 20 s flock phase (a tick with
    assert span is not None  # no fresh vehicle on a loaded machine records none)
    assert 0.0 <= span.start <= 1.0 and 19.0 <= span.end <= 20.0
    assert span.middle == 0.5 * (span.start + span.end)


@pytest.mark.parametrize("content", [None, b"hello\n", b"RRF2\x00\x00garbage"])
def test_review_bad_file_is_one_line_exit_2(tmp_path: Path, content: bytes | None) -> None:
    path = tmp_path / "bad.rrd"
    if content is not None:
        path.write_bytes(content)
    res = subprocess.run([sys.executable, "-m", "gcs", "review", str(path)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0], res.stderr


def test_review_without_display_says_how_to_get_a_picture(flight: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    res = subprocess.run([sys.executable, "-m", "gcs", "review", str(flight)], env=env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "no display" in lines[0] and "--screenshot" in lines[0]


# ---------------------------------------------------------------------- the real viewer
def test_vulkan_driver_check_both_ways(tmp_path: Path) -> None:
    empty, icd = tmp_path / "empty", tmp_path / "icd.d"
    empty.mkdir()
    icd.mkdir()
    (icd / "lvp_icd.x86_64.json").write_text("{}")
    (empty / "readme.txt").write_text("not a manifest")
    assert not vulkan_driver_present([empty], env={})
    assert not vulkan_driver_present([tmp_path / "missing"], env={})
    assert vulkan_driver_present([empty, icd], env={})
    manifest = str(icd / "lvp_icd.x86_64.json")
    for var in ("VK_ICD_FILENAMES", "VK_DRIVER_FILES"):  # the variable replaces the search
        assert vulkan_driver_present([empty], env={var: manifest})
        assert vulkan_driver_present([empty], env={var: str(icd)})
        assert not vulkan_driver_present([icd], env={var: str(tmp_path / "none.json")})
    assert vulkan_driver_present([empty], env={"VK_ADD_DRIVER_FILES": manifest})
    # the default search: the loader's directories under XDG_DATA_DIRS
    (tmp_path / "share" / "vulkan").mkdir(parents=True)
    (tmp_path / "share" / "vulkan" / "icd.d").symlink_to(icd)
    env = {"XDG_DATA_DIRS": str(tmp_path / "share"), "HOME": str(empty)}
    assert vulkan_driver_present(env=env)


PANELS = {  # (x0, x1, y0, y1) as fractions of the screenshot, inside each panel
    "(a) map": (0.03, 0.30, 0.10, 0.70),
    "(b) airspeed": (0.36, 0.64, 0.08, 0.26),
    "(c) yaw": (0.70, 0.98, 0.08, 0.26),
    "(d) min distance": (0.36, 0.53, 0.36, 0.52),
    "(e) obj1": (0.58, 0.75, 0.36, 0.52),
    "(f) obj2": (0.80, 0.97, 0.36, 0.52),
}


@pytest.mark.skipif(not vulkan_driver_present(), reason="no Vulkan driver (Debian: "
                    "mesa-vulkan-drivers; .ci/run installs it)")
def test_screenshot_shows_six_panels_with_data(tmp_path: Path, flight: Path) -> None:
    import matplotlib.image as mpimg
    png = tmp_path / "shot.png"
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}  # no display needed
    res = subprocess.run([sys.executable, "-m", "gcs", "review", str(flight), "--screenshot",
                          str(png), "--size", "1600x1000"], env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    img = mpimg.imread(str(png))[..., :3]
    h, w, _ = img.shape
    assert w >= 1600 and h >= 1000 and img.mean() > 0.02  # not a black frame
    coloured = (img.max(axis=2) - img.min(axis=2)) > 0.25  # series, UAVs, obstacles
    counts = {}
    for name, (x0, x1, y0, y1) in PANELS.items():
        counts[name] = int(coloured[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)].sum())
    assert all(c > 150 for c in counts.values()), counts
    x0, x1, y0, y1 = PANELS["(a) map"]  # the UAVs and tracks, not just the red obstacles
    map_px = img[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)]
    uav_px = coloured[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)] & (
        (map_px[..., 1] > map_px[..., 0]) | (map_px[..., 2] > map_px[..., 0]))
    assert uav_px.sum() > 150, int(uav_px.sum())
    assert str(png) in res.stdout


@pytest.mark.parametrize("manifest", ["none", "broken"])
def test_screenshot_viewer_that_cannot_start_is_one_line(tmp_path: Path, flight: Path,
                                                         manifest: str) -> None:
    """No Vulkan driver (the loader pointed at no manifest: said before any viewer starts)
    or one that cannot load (a manifest naming a missing library: the viewer's own error):
    one line saying so, exit 2."""
    icd = tmp_path / f"{manifest}.json"
    if manifest == "broken":
        icd.write_text('{"file_format_version": "1.0.0", "ICD": {"library_path": '
                       '"/nonexistent/libvulkan_none.so", "api_version": "1.3.0"}}')
    env = dict(os.environ, VK_ICD_FILENAMES=str(icd))
    res = subprocess.run([sys.executable, "-m", "gcs", "review", str(flight), "--screenshot",
                          str(tmp_path / "x.png")], env=env, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "rerun viewer" in lines[0] and "Vulkan" in lines[0], lines
    assert ("no Vulkan driver is installed" in lines[0]) == (manifest == "none"), lines
    assert not (tmp_path / "x.png").exists()
