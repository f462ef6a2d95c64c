"""Training data for the network (paper eq 16-18): MOPSO flights of the ``train`` scenario.

Run r (of ``runs``) draws its start from ``SeedSequence(seed).spawn(runs)[r]`` and flies
T_max / ts ticks with MOPSO; every tick gives one sample: the input of eq 17 (P, V, efv of
the k UAVs, slots in UAV order) and the label of eq 18 (MOPSO's k x k weights, row-major).
Runs are independent, so they go to a process pool over the machine's cores; each finished
run is written at once to ``<out>.parts/run-NNNNN.npz`` so an interrupted generation loses
only the runs in flight, and ``resume=True`` skips the runs already there. The parts are
then joined into ``out`` (inputs (S, 6k), labels (S, k*k), provenance JSON).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from . import __version__
from .config import FlockConfig, MopsoConfig
from .errors import PlannerError
from .files import atomic_write
from .nn import encode_inputs
from .runner import run
from .scenario import load_scenario
from .training import save_dataset
from .weights import MopsoWeights

__all__ = ["generate_run", "generate", "parts_dir"]


def generate_run(scenario: str, seed: int, runs: int, index: int,
                 mopso: MopsoConfig, repeats: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Samples of run ``index``: inputs (T, 6k) and labels (T, k*k).

    ``mopso.snap_prediction`` False and ``repeats`` > 1 make the default network's labels
    (docs/network.md, "Labels"); the run flies the labels it records."""
    scen = load_scenario(scenario)
    child = np.random.SeedSequence(seed).spawn(runs)[index]
    rng = np.random.default_rng(child)
    # the labels are the paper's: MOPSO weights of MODEL.md's literal law (no separation
    # term), so the shipped network stays what these commands regenerate
    cfg = FlockConfig(ts=scen.ts, c_s=0.0)
    result = run(scen, MopsoWeights(mopso, repeats=repeats), cfg, rng)
    k = result.positions.shape[1]
    pos, vel = result.positions[:-1], result.velocities[:-1]
    efv = cfg.v_e_xy * np.stack([np.cos(result.delta[:-1]), np.sin(result.delta[:-1])], -1)
    return encode_inputs(pos, vel, efv), result.weights.reshape(len(pos), k * k)


def parts_dir(out: str | os.PathLike[str]) -> Path:
    """Where the finished runs of ``out`` are kept until they are joined."""
    out = Path(out)
    return out.with_name(out.name + ".parts")


def _work(args: tuple) -> tuple[int, str]:
    scenario, seed, runs, index, mopso, repeats, folder = args
    x, y = generate_run(scenario, seed, runs, index, mopso, repeats)
    path = atomic_write(Path(folder) / f"run-{index:05d}.npz",
                        lambda tmp: np.savez(tmp, inputs=x, labels=y), ".tmp.npz")
    return index, str(path)


def generate(out: str | os.PathLike[str], *, runs: int = 100, seed: int = 0,
             scenario: str = "train", mopso: MopsoConfig | None = None, repeats: int = 1,
             workers: int | None = None, resume: bool = False,
             progress: Callable[[int, int], None] | None = None) -> dict:
    """Generate ``runs`` MOPSO runs into ``out``; returns the provenance written."""
    mopso = mopso or MopsoConfig()
    folder = parts_dir(out)
    meta_path = folder / "provenance.json"
    provenance = {"scenario": scenario, "seed": seed, "runs": runs, "planner": "mopso",
                  "particles": mopso.particles, "generations": mopso.generations,
                  "snap_prediction": mopso.snap_prediction, "repeats": repeats,
                  "package": "flockbridge", "version": __version__,
                  "input": "eq 17: (P_x, P_y, V_x, V_y, efv_x, efv_y) per UAV, UAV order",
                  "label": "eq 18: MOPSO weights, row i = W^i, row-major"
                  + ("" if repeats == 1 else f", mean of {repeats} MOPSO runs per state")
                  + ("" if mopso.snap_prediction else ", objectives on the unsnapped state")}
    if folder.exists() and not resume:
        raise PlannerError(f"{folder} exists (an earlier, unfinished generation): "
                           "pass --resume to continue it or remove it")
    folder.mkdir(parents=True, exist_ok=True)
    if meta_path.exists():
        earlier = json.loads(meta_path.read_text())
        if earlier != provenance:
            raise PlannerError(f"{folder} holds runs of other settings ({earlier}); "
                               "remove it or use the same settings")
    else:
        meta_path.write_text(json.dumps(provenance, sort_keys=True))
    done = {int(p.stem.split("-")[1]) for p in folder.glob("run-*.npz")
            if not p.name.endswith(".tmp.npz")}
    todo = [i for i in range(runs) if i not in done]
    finished = len(done)
    if progress:
        progress(finished, runs)
    jobs = [(scenario, seed, runs, i, mopso, repeats, str(folder)) for i in todo]
    if jobs:
        with ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
            futures = [pool.submit(_work, j) for j in jobs]
            try:
                for fut in as_completed(futures):
                    fut.result()
                    finished += 1
                    if progress:
                        progress(finished, runs)
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
    xs, ys = [], []
    for i in range(runs):
        with np.load(folder / f"run-{i:05d}.npz") as part:
            xs.append(part["inputs"])
            ys.append(part["labels"])
    provenance["samples"] = int(sum(len(x) for x in xs))
    save_dataset(out, np.concatenate(xs), np.concatenate(ys), provenance)
    for p in folder.iterdir():
        p.unlink()
    folder.rmdir()
    return provenance
