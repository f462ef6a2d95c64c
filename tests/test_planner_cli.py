"""`flock-planner` as a user runs it: output, saved file, and one-line errors."""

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


def test_run_mopso_json_short(tmp_path):
    p = cli("run", "--scenario", "paper-5", "--planner", "mopso", "--duration", "3", "--json",
            "--quiet", "--generations", "5")
    assert p.returncode == 0, p.stderr
    assert '"ctoha"' in p.stdout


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
