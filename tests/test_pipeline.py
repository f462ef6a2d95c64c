"""The network pipeline end to end: datagen (resumable), train, the shipped model flying."""

import json
import subprocess
import sys

import numpy as np
import pytest

from planner.config import FlockConfig, MopsoConfig
from planner.datagen import generate, generate_run, parts_dir
from planner.errors import PlannerError
from planner.metrics import load_run, summarise
from planner.planners import default_model_path, load_weights_planner
from planner.runner import run
from planner.scenario import load_scenario
from planner.training import augment_permutations

TINY = MopsoConfig(particles=4, generations=3)


def cli(*args):
    return subprocess.run([sys.executable, "-m", "planner.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_run_samples_follow_eqs_17_18():
    x, y = generate_run("train", 0, 3, 1, TINY)
    assert x.shape == (100, 30) and y.shape == (100, 25)
    w = y.reshape(-1, 5, 5)
    diag = w[:, np.arange(5), np.arange(5)]
    assert np.all((diag >= 1) & (diag <= 1.1))
    off = w[:, ~np.eye(5, dtype=bool)]
    assert np.all((off >= 0) & (off <= 1))
    # the first sample is the start: velocities V^e, positions in the training box
    s = x[0].reshape(5, 6)
    assert np.allclose(s[:, 2:4], [10, 0]) and np.all((s[:, 0] >= 0) & (s[:, 0] <= 30))


def test_datagen_resume_keeps_finished_runs(tmp_path):
    out = tmp_path / "d.npz"
    parts = parts_dir(out)
    parts.mkdir()
    # an interrupted generation: run 1 finished, the provenance written, run 0 in flight
    generate(tmp_path / "ref.npz", runs=2, seed=5, mopso=TINY, workers=1)
    x1, y1 = generate_run("train", 5, 2, 1, TINY)
    np.savez(parts / "run-00001.npz", inputs=x1 + 0.0, labels=y1)
    with pytest.raises(PlannerError, match="--resume"):
        generate(out, runs=2, seed=5, mopso=TINY, workers=1)
    prov = generate(out, runs=2, seed=5, mopso=TINY, workers=1, resume=True)
    assert prov["samples"] == 200 and not parts.exists()
    a, b = np.load(out), np.load(tmp_path / "ref.npz")
    assert np.array_equal(a["inputs"], b["inputs"]) and np.array_equal(a["labels"], b["labels"])


def test_cli_datagen_train_end_to_end(tmp_path):
    data, model = tmp_path / "d.npz", tmp_path / "m.pt"
    p = cli("datagen", "--runs", "2", "--particles", "4", "--generations", "3", "--out",
            str(data), "--quiet")
    assert p.returncode == 0, p.stderr
    p = cli("train", str(data), "--out", str(model), "--max-epochs", "5", "--quiet")
    assert p.returncode == 0, p.stderr
    assert "MSE" in p.stdout
    run_file = tmp_path / "run.npz"
    p = cli("run", "--scenario", "paper-5", "--planner", "nn", "--model", str(model),
            "--duration", "5", "--quiet", "--json", "--out", str(run_file))
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout, parse_constant=_refuse)  # strict JSON: no Infinity / NaN
    assert got["planner"] == "nn" and got["scenario"] == "paper-5"
    # what it printed is what the saved time series gives (planner.metrics on the file)
    saved = load_run(run_file)
    want = summarise(saved, FlockConfig(ts=0.5)).as_dict()
    for key in ("ctoha", "ctoya", "min_distance", "min_clearance"):
        w = want[key] if np.isfinite(want[key]) else None  # "never" is null
        assert got[key] == w, key
    assert saved["t"][-1] == 5.0 and saved["positions"].shape[1:] == (5, 2)
    # the trained network's weights keep eq 18's bounds (diagonal [1, 1.1], others [0, 1])
    eye = np.eye(5, dtype=bool)[None]
    w = saved["weights"]
    assert np.all(np.where(eye, w >= 1.0, w >= 0.0)) and np.all(np.where(eye, w <= 1.1,
                                                                         w <= 1.0))
    assert got["network_clips"]["outputs"] > 0


def _refuse(name):
    raise ValueError(f"not JSON: {name}")


def _not_ours(tmp):
    """Files that are not a flockbridge network: text, random bytes, a pickle that torch's
    weights_only load refuses, a torch file of another shape."""
    import pickle

    import torch

    files = {"text.pt": b"not a model",
             "random.pt": np.random.default_rng(1).bytes(3000),
             "pickle.pt": pickle.dumps(pickle.PickleError("x"), protocol=4)}
    for name, data in files.items():
        (tmp / name).write_bytes(data)
    torch.save({"layer.weight": torch.zeros(2, 3)}, tmp / "state.pt")
    return [tmp / name for name in (*files, "state.pt")]


def test_broken_model_file_one_line(tmp_path):
    bads = _not_ours(tmp_path)
    procs = [subprocess.Popen([sys.executable, "-m", "planner.cli", "run", "--planner", "nn",
                               "--model", str(bad), "--duration", "1"], text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for bad in bads]  # side by side: each is mostly the start of python and torch
    for bad, proc in zip(bads, procs, strict=True):
        _, err = proc.communicate(timeout=300)
        lines = err.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, (bad, err)
        assert str(bad) in lines[0] and "not a flockbridge weight network" in lines[0]
        assert "Traceback" not in err and "Weights only" not in err


def test_permutation_augmentation_permutes_slots_rows_and_columns():
    rng = np.random.default_rng(0)
    x = rng.random((3, 30))
    y = rng.random((3, 25))
    xa, ya = augment_permutations(x, y, 2, np.random.default_rng(1))
    assert xa.shape == (9, 30) and ya.shape == (9, 25)
    for s in range(3, 9):
        src = s % 3
        xs, xo = xa[s].reshape(5, 6), x[src].reshape(5, 6)
        perm = [int(np.flatnonzero((xo == row).all(axis=1))[0]) for row in xs]
        assert sorted(perm) == list(range(5))
        assert np.array_equal(ya[s].reshape(5, 5), y[src].reshape(5, 5)[np.ix_(perm, perm)])


def test_shipped_model_flies_paper5_safely():
    assert default_model_path().exists()
    planner = load_weights_planner(None)
    r = run(load_scenario("paper-5"), planner, FlockConfig(), np.random.default_rng(0))
    m = summarise(r, FlockConfig())
    assert m.min_distance > 2.0 and m.min_clearance > 0
    lo = np.where(np.eye(5, dtype=bool)[None], 1.0, 0.0)
    hi = np.where(np.eye(5, dtype=bool)[None], 1.1, 1.0)
    assert np.all((r.weights >= lo) & (r.weights <= hi))
