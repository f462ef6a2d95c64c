"""Reviewing a flight (issue 16): the recording's map, colours, series and names read back
with ``rerun.chunk.RrdReader`` (hand-worked values), ``gcs review`` on bad files, and a
short recording opened in the real viewer (headless) whose screenshot shows the six
panels with data."""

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
from gcs.record.blueprint import Frame, circle, frame, grid_lines, map_xy, uav_colors
from gcs.record.review import check_recording


# ---------------------------------------------------------------------- the map
def test_map_is_north_up() -> None:
    # (North 3, East 4) is drawn 4 right and 3 up (rerun's y points down)
    assert map_xy(np.array([3.0, 4.0])).tolist() == [4.0, -3.0]
    assert map_xy(np.array([[0.0, 0.0], [-10.0, 2.5]])).tolist() == [[0.0, 0.0], [2.5, 10.0]]


def test_circle_and_grid_hand_worked() -> None:
    c = circle((100.0, 40.0), 15.0, k=4)  # (N, E) = (100, 40), r = 15: E 55 at angle 0
    assert np.allclose(c[0], [40.0, -115.0]) and np.allclose(c[-1], c[0])
    assert np.allclose(np.hypot(c[:, 0] - 40.0, c[:, 1] + 100.0), 15.0, atol=1e-4)
    strips, at, labels = grid_lines(Frame((-30.0, 250.0), (-120.0, 10.0)))
    assert labels == ["E 0 m", "E 100 m", "E 200 m", "N 100 m", "N -0 m"]
    assert strips[1].tolist() == [[100.0, -120.0], [100.0, 10.0]]
    assert at[3].tolist() == pytest.approx([-30.0 + 0.06 * 280.0, -100.0])  # inside the frame
    assert at[0].tolist() == pytest.approx([0.0, 10.0 - 0.01 * 130.0])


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
    tracks = {r["mission_time"].total_seconds(): r["LineStrips2D:strips"]
              for r in rows["/flock/tracks"] if r.get("LineStrips2D:strips") is not None}
    assert not tracks.get(0.0) and not tracks.get(0.5)  # every other tick: 1 sample yet
    assert tracks[1.0] == [[[0.0, 0.0], [0.0, -10.0]], [[4.0, -3.0], [4.0, -13.0]]]
    body = next(r for r in rows["/flock/obstacles"] if r.get("Points2D:positions"))
    assert body["Points2D:positions"] == [[40.0, -100.0]]
    margin = next(r for r in rows["/flock/envelopes"] if r.get("LineStrips2D:strips"))
    assert body["Points2D:draw_order"][0] > margin["LineStrips2D:draw_order"][0]
    name = [r for r in rows["/__properties"] if r.get("RecordingInfo:name")]
    assert name[0]["RecordingInfo:name"][0].startswith("hand, 2 UAVs, 20")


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
def _vulkan() -> bool:
    return any(Path(d).glob("*.json") for d in ("/usr/share/vulkan/icd.d",
                                                "/etc/vulkan/icd.d"))


PANELS = {  # (x0, x1, y0, y1) as fractions of the screenshot, inside each panel
    "(a) map": (0.03, 0.30, 0.10, 0.70),
    "(b) airspeed": (0.36, 0.64, 0.08, 0.26),
    "(c) yaw": (0.70, 0.98, 0.08, 0.26),
    "(d) min distance": (0.36, 0.53, 0.36, 0.52),
    "(e) obj1": (0.58, 0.75, 0.36, 0.52),
    "(f) obj2": (0.80, 0.97, 0.36, 0.52),
}


@pytest.mark.skipif(not _vulkan(), reason="no Vulkan driver (Debian: mesa-vulkan-drivers; "
                    ".ci/run installs it)")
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


def test_screenshot_viewer_that_cannot_start_is_one_line(tmp_path: Path, flight: Path) -> None:
    """No usable Vulkan driver (the loader pointed at none): one line saying so, exit 2."""
    env = dict(os.environ, VK_ICD_FILENAMES=str(tmp_path / "none.json"))
    res = subprocess.run([sys.executable, "-m", "gcs", "review", str(flight), "--screenshot",
                          str(tmp_path / "x.png")], env=env, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "rerun viewer" in lines[0] and "Vulkan" in lines[0], lines
    assert not (tmp_path / "x.png").exists()
