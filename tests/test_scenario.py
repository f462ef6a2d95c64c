"""Scenarios as data: packaged files load, bad files are refused with one line."""

import math

import numpy as np
import pytest

from planner.errors import ScenarioError
from planner.scenario import load_scenario, scenario_names


def test_packaged_scenarios():
    assert {"paper-5", "paper-49", "train"} <= set(scenario_names())
    p5 = load_scenario("paper-5")
    assert p5.n == 5 and p5.obstacles.shape == (12, 3) and p5.steps == 200
    assert np.allclose(p5.initial_positions[0], [22.0222, 107.9526])
    assert p5.phase_at(0).mode == "avoid" and p5.phase_at(50).mode == "avoid"
    assert math.isclose(p5.phase_at(57.5).dcore(57.5), -math.pi / 3 * math.sin(math.pi / 2))
    assert p5.phase_at(90).dcore(90) == 0.0
    p49 = load_scenario("paper-49")
    assert p49.n == 49 and p49.steps == 360
    d = np.hypot(*(p49.initial_positions[:, None] - p49.initial_positions[None]).T)
    assert np.isclose(np.sort(d, axis=0)[1].min(), 10.0)  # grid at D_d
    assert math.isclose(p49.phase_at(10).dcore(10), math.pi / 3)
    assert p49.phase_at(50).dcore(50) == 0.0 and p49.phase_at(100).mode == "avoid"
    assert p49.phase_at(100).c_delta_avoiding == 80 and math.isinf(p49.phase_at(100).c_delta)
    assert math.isclose(p49.phase_at(130).dcore(130), -math.pi / 3)


def test_train_random_start_rules():
    tr = load_scenario("train")
    for seed in range(20):
        pos, vel = tr.initial_state(np.random.default_rng(seed))
        assert pos.shape == (5, 2) and np.all(vel == [10, 0])
        assert np.all((pos[:, 0] >= 0) & (pos[:, 0] <= 30) & (pos[:, 1] >= 75)
                      & (pos[:, 1] <= 150))
        d = np.hypot(*(pos[:, None] - pos[None]).T)[~np.eye(5, dtype=bool)]
        assert d.min() > 2 and d.max() < 20
    assert math.isclose(tr.phase_at(10).dcore(10), math.pi / 3)
    assert tr.phase_at(45).dcore(45) == 0.0


def test_load_by_path(tmp_path):
    f = tmp_path / "one.toml"
    f.write_text('t_max = 5\n[start]\npositions = [[0, 0]]\nvelocities = [[10, 0]]\n'
                 '[[phases]]\nmode = "track"\n')
    s = load_scenario(str(f))
    assert s.n == 1 and s.name == "one" and s.steps == 10


BAD = {
    "t_max = -5\n": "t_max",
    "t_max = 5\n[start]\npositions = [[0, 0]]\nvelocities = [[10, 0]]\n": "phases",
    't_max = 5\n[start]\npositions = [[0, "x"]]\nvelocities = [[10, 0]]\n[[phases]]\n'
    'mode = "track"\n': "start.positions",
    't_max = 5\n[start]\npositions = [[0, 0]]\nvelocities = [[10, 0]]\n[[phases]]\n'
    'mode = "fly"\n': "phases[0].mode",
    't_max = 5\nbogus = 1\n[start]\npositions = [[0, 0]]\nvelocities = [[10, 0]]\n'
    '[[phases]]\nmode = "track"\n': "bogus",
    't_max = 5\n[start]\npositions = [[0, 0]]\nvelocities = [[10, 0]]\n[[phases]]\n'
    'mode = "track"\ndcore = { kind = "sine", amplitude_deg = 1, period = 0 }\n':
        "phases[0].dcore.period",
    "t_max = [\n": "not valid TOML",
}


@pytest.mark.parametrize("text,field", list(BAD.items()))
def test_bad_files_name_file_and_field(tmp_path, text, field):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(str(f))
    msg = str(err.value)
    assert "\n" not in msg and str(f) in msg and field in msg


def test_unknown_name_and_missing_file():
    with pytest.raises(ScenarioError, match="unknown scenario"):
        load_scenario("paper-six")  # paper-6 is paper-N (tests/test_scenario_n.py)
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario("/nonexistent/x.toml")
