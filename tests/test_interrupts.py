"""Ctrl-C keeps what was finished: datagen's completed runs, training's best weights."""

import signal
import subprocess
import sys
import time

import numpy as np

from planner.datagen import parts_dir
from planner.training import save_dataset


def _default_sigint() -> None:  # in the child: a shell's background job ignores SIGINT,
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # and an ignored SIGINT stays ignored


def start(*args):
    return subprocess.Popen([sys.executable, "-m", "planner.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)


def test_training_interrupted_keeps_best_weights(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (3000, 30))
    y = np.sin(2 * x[:, :25] + x[:, 5:30]) * 0.5 + 0.5  # learnable for many epochs
    save_dataset(tmp_path / "d.npz", x, y, {"synthetic": True})
    model = tmp_path / "m.pt"
    p = start("train", str(tmp_path / "d.npz"), "--out", str(model), "--max-epochs",
              "100000", "--quiet", "--log-epochs")
    # Interrupt only once training has begun (imports alone take seconds on a loaded machine).
    lines = []
    for line in p.stdout:
        lines.append(line)
        if line.startswith("epoch 3 "):
            break
    assert lines and lines[-1].startswith("epoch 3 "), (lines, p.stderr.read())
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert "interrupted" in out and model.exists()


def test_datagen_interrupted_then_resumed(tmp_path):
    out = tmp_path / "d.npz"
    args = ("datagen", "--runs", "40", "--particles", "4", "--generations", "3", "--workers",
            "1", "--quiet", "--out", str(out))
    p = start(*args)
    parts = parts_dir(out)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(parts.glob("run-*.npz"))) < 2:
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=60)
    assert p.returncode != 0 and not out.exists()
    kept = {f.name for f in parts.glob("run-*.npz")}
    assert len(kept) >= 2
    p = start(*args, "--resume")
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    with np.load(out) as data:
        assert data["inputs"].shape == (4000, 30)
