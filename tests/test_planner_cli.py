"""`flock-planner` as a user runs it: output, saved file, and one-line errors."""

import json
import subprocess
import sys

import numpy as np
import pytest


def cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "planner.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_run_fixed_writes_time_series(tmp_path):
    out = tmp_path / "run.npz"
    p = cli("run", "--scenario", "paper-5", "--planner", "fixed", "--quiet", "--out", str(out))
    assert p.returncode == 0, p.stderr
    for word in ("CTOHA", "CTOYA", "TST", "min distance", "min clearance"):
        assert word in p.stdout
    with np.load(out) as data:
        for key in ("positions", "velocities", "yaw", "delta", "v_target", "weights", "obj1",
                    "obj2"):
            assert key in data
        assert data["positions"].shape == (201, 5, 2)


def _refuse(name):
    raise ValueError(f"not JSON: {name}")


def _settled_from(t, ok):
    """The rule written out: the first sample from which ``ok`` holds for every UAV at
    every later sample; None (JSON null) when the last sample fails."""
    first = None
    for k in range(len(t) - 1, -1, -1):
        if not ok[k].all():
            break
        first = float(t[k])
    return first


def test_run_mopso_json_short(tmp_path):
    out = tmp_path / "run.npz"
    p = cli("run", "--scenario", "paper-5", "--planner", "mopso", "--duration", "3", "--json",
            "--quiet", "--generations", "5", "--out", str(out))
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout, parse_constant=_refuse)  # strict: no Infinity, no NaN
    assert got["scenario"] == "paper-5" and got["planner"] == "mopso"
    with np.load(out) as data:
        t, speed, yaw, delta = data["t"], data["speed"], data["yaw"], data["delta"]
        pos, obstacles = data["positions"], data["obstacles"]
    # the printed metrics against the saved series, recomputed here from their definitions
    # (|V - 10 m/s| < 0.25 m/s, |yaw - delta| < 0.1 rad wrapped; docs/model.md)
    assert t[-1] == pytest.approx(3.0) and pos.shape[1] == 5
    assert got["ctoha"] == _settled_from(t, np.abs(speed - 10.0) < 0.25)
    wrapped = (yaw - delta + np.pi) % (2 * np.pi) - np.pi
    assert got["ctoya"] == _settled_from(t, np.abs(wrapped) < 0.1)
    # the minima run along the segments between samples: never above the sampled ones
    d = np.hypot(*(pos[:, :, None] - pos[:, None]).transpose(3, 0, 1, 2))
    sampled = d[:, ~np.eye(5, dtype=bool)].min()
    assert 0.0 < got["min_distance"] <= sampled + 1e-9
    # between samples two UAVs close by at most ts 2 V_max (0.5 s, 15 m/s), so the
    # segment's minimum is within half that of the nearer end's
    assert sampled - got["min_distance"] <= 0.5 * 15.0 + 1e-9
    clear = np.hypot(*(pos[:, :, None] - obstacles[None, None, :, :2]).transpose(3, 0, 1, 2))
    assert got["min_clearance"] <= (clear - obstacles[:, 2]).min() + 1e-9


def test_run_json_writes_null_for_a_time_that_never_came(tmp_path):
    out = tmp_path / "run.npz"
    p = cli("run", "--scenario", "paper-5", "--planner", "fixed", "--duration", "5", "--json",
            "--quiet", "--out", str(out))
    assert p.returncode == 0, p.stderr
    with np.load(out) as data:
        last = np.abs(data["speed"][-1] - 10.0)
    # the run's premise, read from its saved series: at its last sample a UAV is still
    # outside the 0.25 m/s band, so its speed never settled (CTOHA inf in the code)
    assert last.max() >= 0.25
    assert "Infinity" not in p.stdout and "NaN" not in p.stdout
    got = json.loads(p.stdout, parse_constant=_refuse)
    assert got["ctoha"] is None
    assert [ph["speed_s"] for ph in got["phases"]] == [None]  # one part (0-5 s), unsettled


def test_json_safe_turns_non_finite_floats_into_null():
    from planner.jsonline import dumps, json_safe

    value = {"a": float("inf"), "b": [float("-inf"), np.float64("nan"), 1.5],
             "c": (np.int64(3), np.float32(0.5)), 4: np.array([1.0, np.inf]),
             "d": np.bool_(True), "e": "x"}
    assert json_safe(value) == {"a": None, "b": [None, None, 1.5], "c": [3, 0.5],
                                "4": [1.0, None], "d": True, "e": "x"}
    text = dumps(value)
    assert json.loads(text, parse_constant=_refuse)["b"] == [None, None, 1.5]
    with pytest.raises(TypeError):
        dumps({"x": object()})


@pytest.mark.parametrize("args,needle", [
    (("run", "--scenario", "nope"), "unknown scenario"),
    (("run", "--duration", "-1"), "--duration"),
    (("run", "--ts", "0"), "--ts"),
    (("run", "--particles", "0"), "--particles"),
    (("run", "--planner", "magic"), "--planner"),
    (("run", "--scenario", "/no/such/file.toml"), "no such file"),
])
def test_bad_input_one_line_exit_2(args, needle):
    p = cli(*args)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr


def test_broken_scenario_file(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text("t_max = 10\n[start]\npositions = [[0, 0]]\nvelocities = [[0, 0]]\n"
                 '[[phases]]\nmode = "track"\n')
    p = cli("run", "--scenario", str(f))
    assert p.returncode == 2 and "start.velocities" in p.stderr and str(f) in p.stderr


def test_scenarios_listed():
    p = cli("scenarios")
    assert p.returncode == 0 and "paper-49" in p.stdout and "49 UAVs" in p.stdout
