"""The default network's pipeline: unsnapped, averaged MOPSO labels; the ego network with the
tanh head; per-kind scores; per-phase settling; the old model files still loading."""

import math

import numpy as np
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from planner.config import FlockConfig, MopsoConfig
from planner.dynamics import speed_yaw_of
from planner.ego import ego_dataset, ego_encode, ego_order
from planner.errors import ConfigError, PlannerError
from planner.evaluation import kind_scores, kinds_of
from planner.metrics import phase_settling
from planner.model_file import load_model, save_model
from planner.network import MinMax, ModelError, WeightModel
from planner.nn import LITERAL_MODEL, ClipCount, NNWeights, predict_weights
from planner.objectives import Snapshot, objectives, objectives_numpy, tracking_flags
from planner.scenario import load_scenario
from planner.training import train, weight_bounds_targets
from planner.weights import MopsoWeights

CFG = FlockConfig(c_s=0.0)


def _pair_snapshot(v_i: float = 10.0) -> Snapshot:
    """Two UAVs 10 m apart abreast, both flying V^e; UAV 0 at speed ``v_i``."""
    pos = np.array([[0.0, 0.0], [0.0, 10.0]])
    vel = np.array([[v_i, 0.0], [10.0, 0.0]])
    speed, yaw = speed_yaw_of(vel)
    efv = np.array([[10.0, 0.0], [10.0, 0.0]])
    return Snapshot(pos, vel, speed, yaw, np.zeros(2), efv, tracking_flags(efv, False, CFG))


def test_unsnapped_objectives_see_the_self_weight():
    """At V = V^e with efv = V^e, a self weight of 1.04 gives v* = 10.4 m/s; after ts = 0.5 s
    of the unit-gain loop V' = 10 + 0.4 (1 - e^-0.5) = 10.157 m/s, inside V^l = 0.25: the
    snapped prediction scores it like W_ii = 1 (obj1 = 0), the unsnapped one does not
    (obj1 = |10 - 10.157| = 0.157)."""
    snap_ = _pair_snapshot()
    vt = np.array([[[10.0, 0.0], [10.4, 0.0]], [[10.0, 0.0], [10.0, 0.0]]])  # (N, C, 2)
    o1_snap, _ = objectives(snap_, vt, CFG)
    o1_free, o2_free = objectives(snap_, vt, CFG, snapping=False)
    assert o1_snap[0] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert o1_free[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert o1_free[0, 1] == pytest.approx(0.4 * (1 - math.exp(-0.5)), rel=1e-4)
    # obj2's velocity gap to the neighbour (flying 10 m/s) grows by the same 0.157 m/s
    assert o2_free[0, 1] - o2_free[0, 0] == pytest.approx(0.157, abs=0.01)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31), st.booleans())
def test_compiled_objectives_match_numpy_either_way(seed, snapping):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    pos = rng.uniform(0, 40, (n, 2))
    vel = rng.uniform(-12, 12, (n, 2))
    speed, yaw = speed_yaw_of(vel)
    speed = np.clip(speed, CFG.v_min, CFG.v_max)
    delta = rng.uniform(-1, 1, n)
    efv = 10 * np.stack([np.cos(delta), np.sin(delta)], -1)
    snap_ = Snapshot(pos, vel, speed, yaw, delta, efv, tracking_flags(efv, False, CFG))
    vt = rng.uniform(-15, 15, (n, 3, 2))
    fast = objectives(snap_, vt, CFG, snapping)
    slow = objectives_numpy(snap_, vt, CFG, snapping)
    assert np.allclose(fast[0], slow[0], atol=1e-9) and np.allclose(fast[1], slow[1], atol=1e-9)


def test_repeated_mopso_averages_successive_runs():
    snap_ = _pair_snapshot(9.0)
    tiny = MopsoConfig(particles=4, generations=3, snap_prediction=False)
    one = MopsoWeights(tiny)
    rng = np.random.default_rng(7)
    runs = [one.weights(snap_, CFG, rng) for _ in range(3)]
    mean = MopsoWeights(tiny, repeats=3).weights(snap_, CFG, np.random.default_rng(7))
    assert np.allclose(mean, np.mean(runs, axis=0))
    with pytest.raises(ConfigError):
        MopsoWeights(tiny, repeats=0)
    with pytest.raises(ConfigError):
        MopsoConfig(snap_prediction="no")


def test_ego_order_and_rows_by_hand():
    """Three UAVs on a line at x = 0, 1, 3: UAV 0 sees 1 then 2; UAV 1 sees 0 (1 m) then 2
    (2 m); UAV 2 sees 1 (2 m) then 0 (3 m)."""
    p = np.array([[[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]]])
    assert ego_order(p)[0].tolist() == [[0, 1, 2], [1, 0, 2], [2, 1, 0]]
    x = np.zeros((1, 18))
    x[0, 0::6], x[0, 2::6] = [0.0, 1.0, 3.0], [10.0, 11.0, 12.0]  # P_x and V_x per slot
    y = np.arange(9.0).reshape(1, 9)  # W^i_j = 3 i + j
    xe, ye = ego_dataset(x, y)
    assert xe.shape == (3, 18) and ye.shape == (3, 3)
    # UAV 2's row: itself at (0, 0), UAV 1 at -2 m, UAV 0 at -3 m; velocities follow
    assert xe[2, 0::6].tolist() == [0.0, -2.0, -3.0] and xe[2, 2::6].tolist() == [12, 11, 10]
    assert ye.tolist() == [[0, 1, 2], [4, 3, 5], [8, 7, 6]]
    assert kinds_of(x)[0].tolist() == [[0, 1, 2], [1, 0, 2], [2, 1, 0]]
    assert np.allclose(ego_encode(p, p, p)[0, 0::6], [0, 1, 3])


def _ego_model(seed: int = 0) -> WeightModel:
    x_norm = MinMax(np.full(30, -40.0), np.full(30, 40.0))
    return WeightModel.initialise(x_norm, weight_bounds_targets(5, layout="ego"), seed,
                                  head="tanh", layout="ego")


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 30), st.integers(0, 2**31), st.floats(1e-3, 1e6))
@example(1, 0, 36.0)  # found by a CI run: two virtual UAVs equally far (a padding tie)
def test_ego_weights_are_bounded_translation_and_order_free(n, seed, scale):
    rng = np.random.default_rng(seed)
    model = _ego_model(seed % 5)
    p = rng.normal(size=(n, 2)) * scale
    v = rng.normal(size=(n, 2)) * 5
    e = np.tile([10.0, 0.0], (n, 1))
    clips = ClipCount()
    w = predict_weights(model, p, v, e, clips=clips)
    assert w.shape == (n, n) and np.all(np.isfinite(w))
    diag = np.eye(n, dtype=bool)
    assert np.all(w[diag] >= 1.0) and np.all(w[diag] <= 1.1)
    assert np.all(w[~diag] >= 0.0) and np.all(w[~diag] <= 1.0)
    assert clips.clipped == 0 and clips.outputs == n * min(n, 5)  # the tanh head never clips
    shifted = predict_weights(model, p + 1234.5, v, e)
    assert np.allclose(shifted, w, atol=1e-9 * max(1.0, scale))
    perm = rng.permutation(n)
    w2 = predict_weights(model, p[perm], v[perm], e[perm])
    assert np.allclose(w2, w[np.ix_(perm, perm)], atol=1e-12)


def test_tanh_head_numpy_path_matches_torch_and_round_trips(tmp_path):
    model = _ego_model(3)
    x = np.random.default_rng(0).normal(size=(6, 30)) * 30
    assert np.allclose(model.forward(x), model.forward_torch(x), atol=1e-12)
    back = load_model(save_model(tmp_path / "m.pt", model))
    assert back.head == "tanh" and back.layout == "ego" and back.sizes[-1] == 5
    assert np.array_equal(back.forward(x), model.forward(x))


def test_old_model_files_load_and_a_v2_file_without_a_head_is_refused(tmp_path):
    old = load_model(LITERAL_MODEL)  # written by the first pipeline, format_version 1
    assert old.head == "linear" and old.layout == "flock" and old.sizes[-1] == 25
    blob = torch.load(save_model(tmp_path / "m.pt", _ego_model()), weights_only=True)
    del blob["head"]
    torch.save(blob, tmp_path / "nohead.pt")
    with pytest.raises(ModelError, match="head"):
        load_model(tmp_path / "nohead.pt")


def test_linear_head_outside_the_bounds_is_clipped_and_counted():
    x_norm = MinMax(np.full(30, -40.0), np.full(30, 40.0))
    y_norm = MinMax(np.zeros(25), np.ones(25))
    layers = [(np.zeros((30, 30)), np.zeros(30))] * 4 + [(np.zeros((25, 30)), np.full(25, 3.0))]
    model = WeightModel(layers, x_norm, y_norm)  # every raw output 2 (normalised 3)
    clips = ClipCount()
    w = NNWeights(model, clips=clips).weights(_pair_snapshot(), CFG, np.random.default_rng(0))
    assert np.allclose(np.diag(w), 1.1) and np.allclose(w[0, 1], 1.0)
    assert clips.outputs == 4 and clips.clipped == 4 and clips.largest == pytest.approx(1.0)


def test_kind_scores_by_hand():
    """A network that outputs 0.5 everywhere (zero last layer, target range [-0.5, 1.5]):
    the self weight, clipped to 1.0, misses labels of 1.05 by 0.05 (MSE 0.0025); on
    neighbour labels it scores the squared error about 0.5, against the training mean's."""
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 30, (40, 30))
    y = rng.uniform(0, 1, (40, 25))
    y[:, ::6] = 1.05  # the diagonal of each 5 x 5 label
    layers = [(np.eye(30), np.zeros(30))] * 4 + [(np.zeros((25, 30)), np.zeros(25))]
    model = WeightModel(layers, MinMax(x.min(0), x.max(0)),
                        MinMax(np.full(25, -0.5), np.full(25, 1.5)))
    test, train_ = np.arange(20, 40), np.arange(20)
    scores = kind_scores(model, x, y, test, train_)
    assert [s.kind for s in scores] == ["self"] + [f"neighbour {r}" for r in range(1, 5)]
    assert scores[0].mse == pytest.approx(0.0025) and scores[0].mse_mean == pytest.approx(0)
    assert math.isnan(scores[0].r2)  # constant labels: R^2 undefined
    kinds = kinds_of(x)
    y3 = y.reshape(-1, 5, 5)
    for r in range(1, 5):
        truth = y3[test][kinds[test] == r]
        base = y3[train_][kinds[train_] == r].mean()
        assert scores[r].count == 20 * 5
        assert scores[r].mse == pytest.approx(((truth - 0.5) ** 2).mean())
        assert scores[r].mse_mean == pytest.approx(((truth - base) ** 2).mean())
        sst = ((truth - truth.mean()) ** 2).sum()
        assert scores[r].r2 == pytest.approx(1 - ((truth - 0.5) ** 2).sum() / sst)


def test_train_ego_tanh_on_a_small_set_reports_kinds():
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 30, (60, 30))
    y = np.where(np.eye(5, dtype=bool).reshape(-1), 1.05, 0.5) + 0 * x[:, :25]
    y[:, 1] = 0.2 + 0.02 * x[:, 0]  # UAV 0's weight over slot 1 depends on the input
    model, report = train(x, y, seed=0, head="tanh", layout="ego", max_epochs=20)
    assert model.layout == "ego" and model.head == "tanh" and report.layout == "ego"
    assert [d["kind"] for d in report.kinds][0] == "self" and len(report.kinds) == 5
    assert "R^2" in report.summary()
    with pytest.raises(ValueError):
        train(x, y, seed=0, layout="ego", augment=2, max_epochs=1)


def test_phase_settling_by_hand():
    """Samples every 10 s over two parts, track 0-20 (t = 0, 10, 20) and avoid 20-40
    (t = 30, 40): speed settles at 10 s in the first part and never in the second (11 m/s at
    its last sample); yaw never in the first (0.3 rad at its end), at 30 s in the second."""
    t = np.array([0.0, 10, 20, 30, 40])
    speed = np.array([[9.0], [10.0], [10.0], [10.1], [11.0]])
    yaw = np.array([[0.5], [0.0], [0.3], [0.05], [0.0]])
    delta = np.zeros((5, 1))
    out = phase_settling(t, speed, yaw, delta, (("track", 0.0, 20.0), ("avoid", 20.0, 40.0)),
                         CFG)
    assert out[0].speed_s == 10.0 and math.isinf(out[0].yaw_s)  # yaw 0.3 rad at t = 20
    assert math.isinf(out[1].speed_s) and out[1].yaw_s == 30.0
    assert out[1].as_dict()["yaw_after"] == 10.0 and out[0].speed_after == 10.0


def test_packaged_scenarios_name_their_parts():
    assert load_scenario("paper-49").segments() == (("track", 0.0, 60.0), ("avoid", 60.0, 120.0),
                                                    ("track", 120.0, 180.0))
    assert load_scenario("paper-5").segments() == (("avoid", 0.0, 50.0), ("track", 50.0, 100.0))
    assert load_scenario("train").segments() == (("track", 0.0, 50.0),)


def test_shipped_default_model_says_how_it_was_made():
    from planner.nn import DEFAULT_MODEL

    model = load_model(DEFAULT_MODEL)
    assert model.layout == "ego" and model.head == "tanh"
    made = model.metadata["made_by"]
    assert made["command"].startswith("flock-planner train ")
    assert "--layout ego" in made["command"] and "--head tanh" in made["command"]
    assert "--seed 2" in made["command"] and model.metadata["seed"] == 2
    assert made["datagen_command"] == ("flock-planner datagen --runs 100 --seed 0 --labels "
                                       "unsnapped --repeats 4 --particles 20 --generations 58")
    prov = made["data_provenance"]
    assert prov["scenario"] == "train" and prov["snap_prediction"] is False
    assert prov["repeats"] == 4 and prov["samples"] == 10_000
    assert made["epochs"] >= made["best_epoch"] > 0
    kinds = {d["kind"]: d for d in model.metadata["training"]["kinds"]}
    # it learns something: every kind scores better than predicting its mean
    assert all(d["mse"] < d["mse_mean"] and d["r2"] > 0.3 for d in kinds.values())


def test_train_joins_data_sets_in_order(tmp_path):
    from planner.pipeline_cli import _load_datasets
    from planner.training import save_dataset

    rng = np.random.default_rng(4)
    a = save_dataset(tmp_path / "a.npz", rng.random((3, 30)), rng.random((3, 25)), {"seed": 0})
    b = save_dataset(tmp_path / "b.npz", rng.random((2, 30)), rng.random((2, 25)), {"seed": 1})
    x, y, prov = _load_datasets([str(a), str(b)])
    assert x.shape == (5, 30) and y.shape == (5, 25) and prov["samples"] == 5
    assert [p["seed"] for p in prov["parts"]] == [0, 1]
    c = save_dataset(tmp_path / "c.npz", rng.random((2, 18)), rng.random((2, 9)), {})
    with pytest.raises(PlannerError, match="different k"):
        _load_datasets([str(a), str(c)])


def test_evaluate_command_prints_every_kind(tmp_path):
    import subprocess
    import sys

    from planner.training import save_dataset

    rng = np.random.default_rng(3)
    x = rng.uniform(0, 30, (40, 30))
    y = np.where(np.eye(5, dtype=bool).reshape(-1), 1.05, 0.5) + 0 * x[:, :25]
    save_dataset(tmp_path / "d.npz", x, y, {"seed": 0})
    model = save_model(tmp_path / "m.pt", _ego_model())
    p = subprocess.run([sys.executable, "-m", "planner.cli", "evaluate", str(model),
                        str(tmp_path / "d.npz")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "6 test states" in p.stdout
    for kind in ["self"] + [f"neighbour {r}" for r in range(1, 5)]:
        assert kind in p.stdout
