"""Network, normalisation, model file and training (planner.network, planner.training)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.errors import PlannerError
from planner.model_file import FORMAT, load_model, save_model
from planner.network import (
    MinMax,
    ModelError,
    WeightModel,
    init_layers,
    layer_sizes_for,
)
from planner.training import DatasetError, load_dataset, save_dataset, split_indices, train

K = 5


def _model(seed: int = 0, k: int = K) -> WeightModel:
    lo = np.tile([0.0, 60.0, 5.0, -10.0, -10.0, -10.0], k)
    hi = np.tile([530.0, 200.0, 15.0, 10.0, 10.0, 10.0], k)
    eye = np.eye(k).ravel()
    return WeightModel.initialise(MinMax(lo, hi), MinMax(eye, 1.0 + 0.1 * eye), seed,
                                  metadata={"note": "test", "seed": seed})


def _synthetic(n: int, k: int = K, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Inputs like eq 17, labels a smooth function of them within the weight bounds."""
    rng = np.random.default_rng(seed)
    scale = np.tile([300.0, 100.0, 10.0, 10.0, 10.0, 10.0], k)
    x = rng.uniform(0.0, 1.0, (n, 6 * k)) * scale
    a = rng.normal(size=(6 * k, k * k)) / np.sqrt(6 * k)
    y = 0.5 + 0.5 * np.tanh((x / scale - 0.5) @ a)
    eye = np.eye(k, dtype=bool).ravel()
    y[:, eye] = 1.0 + 0.1 * y[:, eye]
    return x, y


# --------------------------------------------------------------------------- normalisation


def test_mapminmax_hand_values() -> None:
    norm = MinMax.fit(np.array([[0.0, 3.0, -2.0], [5.0, 3.0, 2.0], [10.0, 3.0, 0.0]]))
    out = norm.apply(np.array([[0.0, 3.0, -2.0], [5.0, 3.0, 0.0], [10.0, 7.0, 2.0]]))
    # column 1 is constant: MATLAB passes it through (gain 1, offset ymin)
    assert np.array_equal(out, [[-1.0, 3.0, -1.0], [0.0, 3.0, 0.0], [1.0, 7.0, 1.0]])
    assert np.array_equal(norm.gain, [0.2, 1.0, 0.5])


@settings(max_examples=40, deadline=None)
@given(
    data=arrays(np.float64, st.tuples(st.integers(1, 20), st.integers(1, 8)),
                elements=st.floats(-1e6, 1e6, allow_nan=False)),
    const_col=st.integers(0, 7),
)
def test_normalisation_round_trip(data: np.ndarray, const_col: int) -> None:
    data = data.copy()
    if const_col < data.shape[1]:
        data[:, const_col] = data[0, const_col]
    norm = MinMax.fit(data)
    y = norm.apply(data)
    assert np.all(np.isfinite(y))
    span = np.maximum(np.abs(data).max(axis=0), 1.0)
    assert np.all(np.abs(norm.reverse(y) - data) <= 1e-9 * span)
    ranged = (norm.xmax - norm.xmin) > 0
    wide = ranged & (norm.gain < 1e14) & (norm.gain != 1.0)
    # non-constant columns land in [-1, 1] with min -> -1 and max -> 1
    assert np.all(y[:, wide] >= -1 - 1e-9) and np.all(y[:, wide] <= 1 + 1e-9)
    if np.any(wide):
        assert np.allclose(y[:, wide].min(axis=0), -1.0)
        assert np.allclose(y[:, wide].max(axis=0), 1.0)
    # constant columns pass through unchanged (up to the rounding of (x + 1) - 1)
    assert np.allclose(y[:, ~ranged], data[:, ~ranged], rtol=1e-15, atol=1e-15)


def test_minmax_rejects_bad_ranges() -> None:
    with pytest.raises(ValueError):
        MinMax(np.array([1.0]), np.array([0.0]))
    with pytest.raises(ValueError):
        MinMax(np.array([np.nan]), np.array([0.0]))
    with pytest.raises(ValueError):
        MinMax(np.zeros(2), np.ones(3))


# --------------------------------------------------------------------------- architecture


def test_architecture() -> None:
    assert layer_sizes_for(5) == (30, 30, 30, 30, 30, 25)
    model = _model()
    assert model.k == K and model.sizes == (30, 30, 30, 30, 30, 25)
    assert model.n_params == 4 * (30 * 30 + 30) + 30 * 25 + 25
    module = model.to_module()
    assert [type(m).__name__ for m in module] == ["Linear", "Tanh"] * 4 + ["Linear"]
    assert all(p.dtype == torch.float64 for p in module.parameters())
    # Nguyen-Widrow rows of a hidden layer: length 2 * 0.7 * S^(1/R)
    w, b = init_layers((30, 30, 25), np.random.default_rng(0))[0]
    assert np.allclose(np.linalg.norm(w, axis=1), 1.4 * 30 ** (1 / 30))
    assert np.allclose(np.abs(b), 1.4 * 30 ** (1 / 30) * np.abs(np.linspace(-1, 1, 30)))


def test_numpy_forward_matches_torch_oracle() -> None:
    model = _model(3)
    x = np.random.default_rng(1).uniform(-50, 600, (49, 30))
    a, b = model.forward(x), model.forward_torch(x)
    assert a.shape == (49, 25)
    assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.abs(b).max())
    xn = model.x_norm.apply(x)
    assert np.allclose(model.y_norm.reverse(model.forward_normalised(xn)), b, atol=1e-12)


# --------------------------------------------------------------------------- model file


def test_save_load_round_trip(tmp_path: Path) -> None:
    model = _model(7).with_metadata(provenance={"runs": 3, "scenario": "train"},
                                    training={"val_mse": 0.25, "epochs": 12})
    path = save_model(tmp_path / "model.pt", model)
    loaded = load_model(path)
    x = np.random.default_rng(2).uniform(0, 500, (17, 30))
    assert np.array_equal(loaded.forward(x), model.forward(x))  # bit for bit
    assert np.array_equal(loaded.forward_torch(x), model.forward_torch(x))
    for (w1, b1), (w2, b2) in zip(loaded.layers, model.layers, strict=True):
        assert np.array_equal(w1, w2) and np.array_equal(b1, b2)
    for name in ("x_norm", "y_norm"):
        assert np.array_equal(getattr(loaded, name).xmin, getattr(model, name).xmin)
        assert np.array_equal(getattr(loaded, name).xmax, getattr(model, name).xmax)
    assert loaded.metadata["provenance"] == {"runs": 3, "scenario": "train"}
    assert loaded.metadata["training"]["epochs"] == 12
    assert set(loaded.metadata["versions"]) >= {"torch", "numpy", "flockbridge"}
    # plain data only: the file loads with weights_only=True
    blob = torch.load(path, weights_only=True)
    assert blob["format"] == FORMAT and blob["k"] == K
    assert not list(tmp_path.glob("*.tmp"))


def _assert_one_line(err: ModelError, path: Path) -> None:
    msg = str(err)
    assert "\n" not in msg and msg.startswith(str(path))
    assert err.path == str(path) and err.reason and isinstance(err, PlannerError)
    assert isinstance(err, ValueError)


def test_missing_and_garbage_files(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="no such file") as info:
        load_model(tmp_path / "absent.pt")
    _assert_one_line(info.value, tmp_path / "absent.pt")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"this is not a model\n" * 10)
    with pytest.raises(ModelError) as info:
        load_model(garbage)
    _assert_one_line(info.value, garbage)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(ModelError) as info:
        load_model(empty)
    _assert_one_line(info.value, empty)
    with pytest.raises(ModelError, match="directory"):
        load_model(tmp_path)


@pytest.mark.parametrize("cut", [0.1, 0.5, 0.9, 0.99])
def test_truncated_file(tmp_path: Path, cut: float) -> None:
    good = save_model(tmp_path / "m.pt", _model())
    data = good.read_bytes()
    bad = tmp_path / "cut.pt"
    bad.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(ModelError) as info:
        load_model(bad)
    _assert_one_line(info.value, bad)


def _structure_offsets(path: Path) -> dict[str, int]:
    """Byte offsets of the parts of a torch.save archive that every load reads: the
    local header of the pickle record, the pickle's first opcode (PROTO) and the end of
    central directory record (read from the zip's own directory, not from our code)."""
    import zipfile

    data = path.read_bytes()
    with zipfile.ZipFile(path) as z:
        pkl = next(i for i in z.infolist() if i.filename.endswith("data.pkl"))
    name_len = int.from_bytes(data[pkl.header_offset + 26:pkl.header_offset + 28], "little")
    extra_len = int.from_bytes(data[pkl.header_offset + 28:pkl.header_offset + 30], "little")
    return {"local header": pkl.header_offset,
            "pickle opcode": pkl.header_offset + 30 + name_len + extra_len,
            "end of central directory": data.rindex(b"PK\x05\x06")}


@pytest.mark.parametrize("part", ["local header", "pickle opcode", "end of central directory"])
def test_flipped_bytes(tmp_path: Path, part: str) -> None:
    good = save_model(tmp_path / "m.pt", _model())
    data = bytearray(good.read_bytes())
    at = _structure_offsets(good)[part]
    assert data[at] in (ord("P"), 0x80)  # the offsets found the signature / PROTO opcode
    for i in range(at, at + 4):  # the 4 bytes from there, each inverted
        data[i] ^= 0xFF
    bad = tmp_path / "flipped.pt"
    bad.write_bytes(bytes(data))
    with pytest.raises(ModelError, match="not a flockbridge weight network") as info:
        load_model(bad)
    _assert_one_line(info.value, bad)
    assert "Weights only" not in str(info.value)


class _Evil:
    def __reduce__(self):  # pragma: no cover - must never run
        return (exec, ("raise SystemExit('executed code from a model file')",))


def test_code_is_never_executed(tmp_path: Path) -> None:
    path = tmp_path / "evil.pt"
    torch.save({"format": FORMAT, "payload": _Evil()}, path)
    with pytest.raises(ModelError, match="unpickling refused") as info:
        load_model(path)
    _assert_one_line(info.value, path)
    pkl = tmp_path / "evil.pkl"
    pkl.write_bytes(pickle.dumps(_Evil()))
    with pytest.raises(ModelError):
        load_model(pkl)


class _Stranger:
    """A class of no library: torch's weights_only unpickler refuses to build it."""

    def __init__(self) -> None:
        self.x = 1


def _foreign_files(tmp: Path) -> dict[str, tuple[Path, str]]:
    """Files that are not ours, each with the words its error must say."""
    files = {
        "text": (b"this is a text file, not a model\n" * 5, "not a torch file"),
        "random bytes": (np.random.default_rng(4).bytes(2000).replace(b"PK", b"pk")
                         .replace(b"\x80", b"\x7f"), "not a torch file"),
        "empty": (b"", "empty or cut short"),
        "plain pickle": (pickle.dumps(_Stranger(), protocol=4), "unpickling refused"),
    }
    out = {}
    for name, (data, words) in files.items():
        path = tmp / f"{name.replace(' ', '_')}.pt"
        path.write_bytes(data)
        out[name] = (path, words)
    torch.save(_Stranger(), tmp / "object.pt")  # a torch file of a pickled object
    out["torch object"] = (tmp / "object.pt", "unpickling refused")
    torch.save(torch.nn.Linear(3, 2), tmp / "module.pt")  # a whole module: refused too
    out["torch module"] = (tmp / "module.pt", "unpickling refused")
    torch.save(torch.nn.Linear(3, 2).state_dict(), tmp / "state.pt")  # another shape
    out["state dict"] = (tmp / "state.pt", f"no format = {FORMAT!r}")
    torch.save(torch.zeros(4, 4), tmp / "tensor.pt")
    out["tensor"] = (tmp / "tensor.pt", f"no format = {FORMAT!r}")
    return out


@pytest.mark.parametrize("kind", ["text", "random bytes", "empty", "plain pickle",
                                  "torch object", "torch module", "state dict", "tensor"])
def test_a_file_that_is_not_ours_is_one_line(tmp_path: Path, kind: str, caplog,
                                             recwarn) -> None:
    import logging

    path, words = _foreign_files(tmp_path)[kind]
    with caplog.at_level(logging.DEBUG, logger="planner.model_file"):
        with pytest.raises(ModelError) as info:
            load_model(path)
    err = info.value
    _assert_one_line(err, path)
    assert str(err) == f"{path}: {err.reason}"
    assert err.reason.startswith("not a flockbridge weight network (") and words in err.reason
    assert "Weights only" not in str(err) and "weights_only" not in str(err)
    if "torch could not load it" in err.reason:
        # torch's own exception: chained, and its whole text in the DEBUG log
        assert err.__cause__ is not None
        logged = "\n".join(r.getMessage() for r in caplog.records
                           if r.levelno == logging.DEBUG and r.name == "planner.model_file")
        assert str(path) in logged and " ".join(str(err.__cause__).split())[:60] in \
            " ".join(logged.split())
    assert not [w for w in recwarn.list if "torch" in str(w.filename)]  # nothing on stderr


def _blob(tmp_path: Path) -> dict:
    path = save_model(tmp_path / "base.pt", _model())
    return torch.load(path, weights_only=True)


@pytest.mark.parametrize(
    "edit, pattern",
    [
        (lambda b: b.update(format="something.else"), "not a flockbridge"),
        (lambda b: b.update(format_version=99), "format_version"),
        (lambda b: b.pop("weights"), "missing entry 'weights'"),
        (lambda b: b.update(k=4), "k = 4 but layer sizes"),
        (lambda b: b.update(layer_sizes=[30, 30, 25]), "expected 2 weight"),
        (lambda b: b["weights"].__setitem__(2, torch.zeros(30, 29, dtype=torch.float64)),
         "layer 2"),
        (lambda b: b["biases"].__setitem__(0, torch.zeros(31, dtype=torch.float64)), "layer 0"),
        (lambda b: b["weights"][1].__setitem__((0, 0), float("nan")), "non-finite"),
        (lambda b: b.update(x_min=torch.zeros(24, dtype=torch.float64)), "x_min/x_max"),
        (lambda b: b.update(y_max=b["y_min"] - 1.0), "xmax < xmin"),
        (lambda b: b.update(metadata=[1, 2]), "metadata"),
        (lambda b: b.update(norm_range="wide"), "norm_range"),
    ],
)
def test_mismatched_contents(tmp_path: Path, edit, pattern: str) -> None:
    blob = _blob(tmp_path)
    edit(blob)
    path = tmp_path / "edited.pt"
    torch.save(blob, path)
    with pytest.raises(ModelError, match=pattern) as info:
        load_model(path)
    _assert_one_line(info.value, path)


def test_not_a_dict_and_non_plain_metadata(tmp_path: Path) -> None:
    path = tmp_path / "tensor.pt"
    torch.save(torch.zeros(3), path)
    with pytest.raises(ModelError, match="not a flockbridge"):
        load_model(path)
    bad = _model().with_metadata(when=np.float32(1.0))
    with pytest.raises(ModelError, match="not plain data"):
        save_model(tmp_path / "x.pt", bad)
    assert not (tmp_path / "x.pt").exists()


def test_model_error_attributes() -> None:
    err = ModelError("some/file.pt", "line one\nline two")
    assert str(err) == "some/file.pt: line one line two"
    assert err.path == "some/file.pt" and err.reason == "line one line two"


# --------------------------------------------------------------------------- data set


def test_dataset_round_trip_and_errors(tmp_path: Path) -> None:
    x, y = _synthetic(12)
    path = save_dataset(tmp_path / "d.npz", x, y, {"seed": 0, "runs": 1})
    x2, y2, prov = load_dataset(path)
    assert np.array_equal(x, x2) and np.array_equal(y, y2) and prov == {"seed": 0, "runs": 1}

    def expect(p: Path, pattern: str) -> None:
        with pytest.raises(DatasetError, match=pattern) as info:
            load_dataset(p)
        assert "\n" not in str(info.value) and str(info.value).startswith(str(p))

    expect(tmp_path / "none.npz", "no such file")
    (tmp_path / "junk.npz").write_bytes(b"junk" * 50)
    expect(tmp_path / "junk.npz", "not a readable")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(path.read_bytes()[:300])
    expect(cut, "not a readable|missing")
    prov = np.array(json.dumps({"a": 1}))
    np.savez(tmp_path / "shape.npz", inputs=x[:, :29], labels=y, provenance=prov)
    expect(tmp_path / "shape.npz", "inputs have shape")
    np.savez(tmp_path / "lab.npz", inputs=x, labels=y[:, :24], provenance=prov)
    expect(tmp_path / "lab.npz", "labels have shape")
    np.savez(tmp_path / "nolab.npz", inputs=x, provenance=prov)
    expect(tmp_path / "nolab.npz", "missing array")
    np.savez(tmp_path / "prov.npz", inputs=x, labels=y, provenance=np.array("{not json"))
    expect(tmp_path / "prov.npz", "not JSON")
    np.savez(tmp_path / "prov2.npz", inputs=x, labels=y, provenance=np.array([1, 2]))
    expect(tmp_path / "prov2.npz", "0-d str")
    x_nan = x.copy()
    x_nan[0, 0] = np.nan
    np.savez(tmp_path / "nan.npz", inputs=x_nan, labels=y, provenance=prov)
    expect(tmp_path / "nan.npz", "NaN")
    np.savez(tmp_path / "obj.npz", inputs=x.astype(object), labels=y, provenance=prov)
    expect(tmp_path / "obj.npz", "not a readable|dtype")


def test_split_sizes() -> None:
    rng = np.random.default_rng(0)
    tr, va, te = split_indices(10_000, (0.7, 0.15, 0.15), rng)
    assert (len(tr), len(va), len(te)) == (7000, 1500, 1500)
    assert np.array_equal(np.sort(np.concatenate([tr, va, te])), np.arange(10_000))
    with pytest.raises(ValueError):
        split_indices(2, (0.0, 0.5, 0.5), rng)


# --------------------------------------------------------------------------- training


def test_tiny_training_run(tmp_path: Path) -> None:
    x, y = _synthetic(300)
    seen = []
    model, report = train(x, y, seed=1, max_epochs=40, progress=seen.append,
                          provenance={"runs": 3})
    assert (report.n_train, report.n_val, report.n_test) == (210, 45, 45)
    assert 1 <= report.epochs <= 40 and len(seen) == report.epochs
    assert seen[-1].epoch == report.epochs and seen[0].max_epochs == 40
    assert report.history[0][0] == 0 and len(report.history) == report.epochs + 1
    assert report.val_mse < report.history[0][2]  # it learned something
    assert report.scg["successes"] + report.scg["failures"] == report.epochs
    assert report.optimizer == "scg" and report.n_params == model.n_params
    # the kept weights are the best-validation ones, and the report says so
    best = min(h[2] for h in report.history)
    assert report.val_mse == pytest.approx(best, rel=1e-12)
    assert report.history[report.best_epoch][2] == pytest.approx(best, rel=1e-12)
    # weight-unit MSE recomputed from the model
    rng = np.random.default_rng(1)
    _, va, _ = split_indices(300, (0.7, 0.15, 0.15), rng)
    err = np.mean((model.forward(x[va]) - y[va]) ** 2)
    assert report.val_mse_weight == pytest.approx(err, rel=1e-9)
    meta = model.metadata
    assert meta["k"] == K and meta["layer_sizes"] == [30, 30, 30, 30, 30, 25]
    assert meta["provenance"] == {"runs": 3} and meta["seed"] == 1
    assert meta["training"]["epochs"] == report.epochs
    # model round-trips with its training metadata
    loaded = load_model(save_model(tmp_path / "m.pt", model))
    assert np.array_equal(loaded.forward(x[:5]), model.forward(x[:5]))
    assert loaded.metadata["training"]["val_mse"] == report.val_mse
    assert torch.get_num_threads() >= 1


def test_float32_training_keeps_float64_weights_and_figures() -> None:
    x, y = _synthetic(300)
    m32, r32 = train(x, y, seed=1, max_epochs=40, precision="float32")
    _, r64 = train(x, y, seed=1, max_epochs=40)
    assert r32.precision == "float32" and r64.precision == "float64"
    assert all(w.dtype == np.float64 and b.dtype == np.float64 for w, b in m32.layers)
    assert r32.val_mse < r32.history[0][2]  # it learned something
    # the same division and start: the epoch-0 losses agree to float32 rounding
    assert r32.history[0][2] == pytest.approx(r64.history[0][2], rel=1e-5)
    # the reported figures are the float64 model's
    _, va, _ = split_indices(300, (0.7, 0.15, 0.15), np.random.default_rng(1))
    err = np.mean((m32.forward(x[va]) - y[va]) ** 2)
    assert r32.val_mse_weight == pytest.approx(err, rel=1e-9)
    assert m32.metadata["training"]["precision"] == "float32"
    with pytest.raises(ValueError, match="precision"):
        train(x, y, seed=0, precision="float16")  # type: ignore[arg-type]


def test_training_is_reproducible_and_seed_dependent() -> None:
    x, y = _synthetic(200, seed=3)
    m1, r1 = train(x, y, seed=5, max_epochs=8)
    m2, r2 = train(x, y, seed=5, max_epochs=8)
    m3, _ = train(x, y, seed=6, max_epochs=8)
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(m1.layers, m2.layers, strict=True))
    assert r1.history == r2.history
    assert not np.array_equal(m1.layers[0][0], m3.layers[0][0])


def test_validation_stop_and_fitting() -> None:
    """Enough epochs on a learnable set: validation error falls well below the start."""
    x, y = _synthetic(400, k=2, seed=4)
    model, report = train(x, y, seed=0, max_epochs=300, max_fail=6)
    assert model.k == 2
    assert report.stop_reason in {"validation stop", "maximum epoch reached",
                                  "minimum gradient reached"}
    assert report.val_mse < 0.2 * report.history[0][2]
    assert report.test_mse < 0.2 * report.history[0][2]


def test_adam_option_and_weight_loss_space() -> None:
    x, y = _synthetic(200)
    _, rep = train(x, y, seed=0, optimizer="adam", max_epochs=5, adam_batch=64)
    assert rep.optimizer == "adam" and rep.epochs >= 1 and rep.scg == {}
    _, rep_w = train(x, y, seed=0, max_epochs=5, loss_space="weight")
    assert rep_w.loss_space == "weight" and np.isfinite(rep_w.val_mse)


def test_train_rejects_bad_arrays() -> None:
    x, y = _synthetic(20)
    with pytest.raises(DatasetError, match="labels have shape"):
        train(x, y[:, :24], seed=0)
    with pytest.raises(DatasetError, match=r"inputs have shape"):
        train(x[:, :29], y, seed=0)
    with pytest.raises(ValueError):
        train(x, y, seed=0, optimizer="sgd")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        train(x, y, seed=0, max_fail=0)
