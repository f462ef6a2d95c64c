"""paper-N: the paper-49 mission generated for N UAVs, the obstacle field sized
to the flock's width; paper-N at N = 49 is paper-49.toml."""

import json
import math
import subprocess
import sys
from dataclasses import fields, replace

import numpy as np
import pytest

from planner.errors import ScenarioError
from planner.scenario import load_scenario, paper_scenario


def _nearest(p):
    d = np.hypot(*(p[:, None] - p[None]).T)
    d[np.eye(len(p), dtype=bool)] = np.inf
    return d.min(axis=0)


def test_paper_n_at_49_is_paper_49():
    gen, toml = paper_scenario(49), load_scenario("paper-49")
    for f in fields(toml):
        a, b = getattr(gen, f.name), getattr(toml, f.name)
        if f.name == "description":
            assert a != b and "49 UAVs" in a  # the one documented difference
        elif isinstance(b, np.ndarray):
            assert a.shape == b.shape and np.array_equal(a, b), f.name  # exactly, in order
        else:
            assert a == b, f.name


def test_packaged_files_win():
    assert load_scenario("paper-49").source == "paper-49"
    assert load_scenario("paper-5").n == 5  # section 5.1's scenario, not paper-N
    assert paper_scenario(5).n == 5 and paper_scenario(5).t_max == 180.0


@pytest.mark.parametrize("n,cols,rows", [(2, 2, 1), (50, 8, 7), (250, 16, 16),
                                         (1000, 32, 32)])
def test_grid_count_and_spacing(n, cols, rows):
    s = load_scenario(f"paper-{n}")
    p49 = load_scenario("paper-49")
    assert s.name == s.source == f"paper-{n}" and s.n == n
    p = s.initial_positions
    assert p.shape == (n, 2) and len({tuple(x) for x in p}) == n
    assert np.allclose(_nearest(p), 10.0)  # every UAV at D_d from its nearest neighbour
    assert np.allclose(np.unique(p[:, 0]), 10.0 * np.arange(rows))
    assert len(np.unique(p[:, 1])) >= cols and np.ptp(p[:, 1]) == 10.0 * (cols - 1)
    assert math.isclose((p[:, 1].min() + p[:, 1].max()) / 2, 115.0)  # paper-49's centre line
    assert np.array_equal(s.initial_velocities, np.tile([10.0, 0.0], (n, 1)))
    # paper-49's phases but for eq 23's C_delta while avoiding, 80 m scaled with the width
    c_delta = 80.0 * max(1.0, 10.0 * (cols - 1) / 60.0)
    assert s.phases == tuple(replace(ph, c_delta_avoiding=c_delta) if ph.mode == "avoid"
                             else ph for ph in p49.phases)
    assert s.t_max == p49.t_max and s.ts == p49.ts and s.segments() == p49.segments()


@pytest.mark.parametrize("n", [2, 25, 48, 49])
def test_obstacle_field_spans_the_flock(n):
    s = paper_scenario(n)
    p, ob = s.initial_positions, s.obstacles
    west, east, front = p[:, 1].min(), p[:, 1].max(), p[:, 0].max()
    columns = np.unique(ob[:, 1])
    assert np.allclose(np.diff(columns), 35.0) and (ob[:, 2] == 5.0).all()
    assert len(ob) == 2 * len(columns)
    assert math.isclose(columns[0], west - 45.0)  # paper-49: 40 = 85 - 45
    assert east + 70.0 <= columns[-1] < east + 70.0 + 35.0  # paper-49: 215 = 145 + 70
    assert sorted(np.unique(ob[:, 0]) - front) == [560.0, 625.0, 690.0, 755.0]
    for k, c in enumerate(columns):  # Table 1's stagger
        rows = sorted(ob[ob[:, 1] == c, 0] - front)
        assert rows == ([560.0, 690.0] if k % 2 == 0 else [625.0, 755.0])


def _lane_field(n):
    """(flock west, east, front, obstacle columns' east, scenario) of paper-n."""
    s = paper_scenario(n)
    p = s.initial_positions
    return p[:, 1].min(), p[:, 1].max(), p[:, 0].max(), np.unique(s.obstacles[:, 1]), s


def test_lane_field_at_250_by_hand():
    # 16 x 16 grid: W = F = 150, east 40..190; pitch W + 20 = 170, columns 115 + 170 (k - 2.5)
    west, east, front, columns, s = _lane_field(250)
    assert (west, east, front) == (40.0, 190.0, 150.0)
    assert columns.tolist() == [-310.0, -140.0, 30.0, 200.0, 370.0, 540.0]
    ob = {tuple(o) for o in s.obstacles.tolist()}
    assert {(710.0, 30.0, 5.0), (840.0, 30.0, 5.0), (775.0, 200.0, 5.0), (905.0, 200.0, 5.0)} <= ob
    # the lane's walls: the columns either side of the flock's line 115, at 30 and 200
    line = (west + east) / 2
    lane_w, lane_e = columns[columns < line].max(), columns[columns > line].min()
    radius = {float(r) for r in s.obstacles[:, 2]}
    assert (line, lane_w, lane_e, radius) == (115.0, 30.0, 200.0, {5.0})
    # their surfaces at 35 and 195: 5 m outside the flanks 40 and 190
    assert (lane_w + 5.0, lane_e - 5.0) == (35.0, 195.0)
    assert (west - (lane_w + 5.0), (lane_e - 5.0) - east) == (5.0, 5.0)
    # each wall 85 m off the line, inside eq 10's envelope R_o + D_l + R_formation
    # = 5 + 10 + 75 = 90 m: eq 10 avoids it
    from planner.config import FlockConfig
    offsets = (line - lane_w, lane_e - line)
    envelope = 5.0 + FlockConfig().d_l + (east - west) / 2
    assert offsets == (85.0, 85.0) and envelope == 90.0 and max(offsets) < envelope
    assert [ph.c_delta_avoiding for ph in s.phases if ph.mode == "avoid"] == [200.0]


@pytest.mark.parametrize("n", [50, 100, 250, 500, 1000])
def test_lane_field_fits_the_flock(n):
    """Past paper-49's width the flock flies down a lane between two columns, its surfaces
    D_l / 2 = 5 m outside the flanks and inside eq 10's envelope (docs/scaling.md)."""
    west, east, front, columns, s = _lane_field(n)
    width, line = east - west, (west + east) / 2
    assert width > 60.0 and line == 115.0 and len(columns) == 6 and len(s.obstacles) == 12
    assert np.allclose(np.diff(columns), width + 20.0) and (s.obstacles[:, 2] == 5.0).all()
    lateral = s.obstacles[:, 1] - line
    nearest = np.abs(lateral).min()
    assert math.isclose(nearest - 5.0, width / 2 + 5.0)  # no surface within 5 m of a flank
    assert nearest < 5.0 + 10.0 + width / 2  # inside the envelope: eq 10 avoids it
    walls = s.obstacles[np.isclose(np.abs(lateral), nearest)]
    assert sorted((walls[:, 1] > line).tolist()) == [False, False, True, True]
    assert sorted(walls[walls[:, 1] < line, 0] - front) == [560.0, 690.0]  # even: west wall
    assert sorted(walls[walls[:, 1] > line, 0] - front) == [625.0, 755.0]  # odd: east wall
    for k, c in enumerate(columns):  # Table 1's stagger
        rows = sorted(s.obstacles[s.obstacles[:, 1] == c, 0] - front)
        assert rows == ([560.0, 690.0] if k % 2 == 0 else [625.0, 755.0])


def test_field_grows_with_width():
    widths = {n: np.ptp(paper_scenario(n).obstacles[:, 1]) for n in (2, 49, 250, 1000)}
    assert widths[49] == 175.0 and widths[2] < widths[49] < widths[250] < widths[1000]


@pytest.mark.parametrize("name", ["paper-0", "paper-1", "paper-x", "paper-1001", "paper-049",
                                  "paper--3", "paper-2.5", "paper-", "paper-10000"])
def test_bad_names_one_line(name):
    with pytest.raises(ScenarioError) as exc:
        load_scenario(name)
    msg = str(exc.value)
    assert msg.startswith(f"{name}: unknown scenario; known: ") and "paper-N (N = 2..1000)" in msg
    assert "\n" not in msg


@pytest.mark.parametrize("n", [0, 1, 1001, 2.0, True, "7"])
def test_paper_scenario_validates(n):
    with pytest.raises(ScenarioError):
        paper_scenario(n)


def test_gcs_default_scenario():
    from gcs.flight.assemble import default_scenario as _default_scenario
    assert [_default_scenario(n) for n in (None, 1, 3, 5, 49)] == \
        ["paper-5", "paper-5", "paper-5", "paper-5", "paper-49"]
    assert [_default_scenario(n) for n in (6, 48, 50, 100, 250)] == \
        ["paper-6", "paper-48", "paper-50", "paper-100", "paper-250"]


def test_flock_sim_takes_paper_n():
    from sim.cli import build_parser, config_from_args
    cfg = config_from_args(build_parser().parse_args(["--scenario", "paper-100"]))
    assert cfg.count == 100 and len(cfg.positions) == 100
    assert len(cfg.obstacles) == len(paper_scenario(100).obstacles)


def test_planner_run_paper_100_flies():
    p = subprocess.run([sys.executable, "-m", "planner.cli", "run", "--scenario", "paper-100",
                        "--planner", "fixed", "--duration", "2", "--json", "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert (out["scenario"], out["planner"]) == ("paper-100", "fixed")
    # paper-49's first phase is "track" to t = 60 s: 2 s of it were flown
    assert [(ph["mode"], ph["start"], ph["end"]) for ph in out["phases"]] == \
        [("track", 0.0, 2.0)]
    # a 10 x 10 grid at D_d = 10 m: its closest pair starts 10 m apart and stays above
    # D_II = 2 m (no collision) over 2 s
    assert 2.0 < out["min_distance"] <= 10.0, out["min_distance"]
    # the lane field (W = F = 90 m): the nearest obstacle is the west wall's first one,
    # east 115 - 55 = 60 m, north F + 560 = 650 m, radius 5; the closest UAV starts at
    # north 90, east 70: hypot(560, 10) - 5 = 555.09 m away, and 2 s at no more than
    # V_max = 15 m/s bring it at most 30 m nearer
    assert 560.0 - 30.0 - 5.0 < out["min_clearance"] <= math.hypot(560.0, 10.0) - 5.0 + 1e-6, \
        out["min_clearance"]
