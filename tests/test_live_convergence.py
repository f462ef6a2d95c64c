"""The default network live: the bridge and the simulator as processes on 127.0.0.1; the
default network settles the flock on V^e in the bridge's own summary, where the paper's
network does not."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

from flight_files import short_scenario

from planner.nn import LITERAL_MODEL


def _fly(tmp_path: Path, *extra: str) -> dict:
    """20 s of straight tracking by paper-5's five UAVs, airborne from the start, speedup 4;
    returns the bridge's JSON summary."""
    scen = tmp_path / "straight.toml"
    scen.write_text(short_scenario(20.0, 400.0, sine=False))
    res = subprocess.run([sys.executable, "-m", "gcs", "--sitl", "5", "--scenario", str(scen),
                          "--speedup", "4", "--airborne", "--no-record", "--json", "--quiet",
                          *extra], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    return json.loads(lines[-1])


def test_default_network_settles_live_and_reports_its_phase(tmp_path):
    s = _fly(tmp_path)
    assert s["ctoha_s"] is not None and math.isfinite(s["ctoha_s"]) and s["ctoha_s"] < 20.0
    assert s["ctoya_s"] is not None and s["ctoya_s"] < 20.0
    [phase] = s["phases"]
    assert phase["mode"] == "track" and phase["speed_s"] == s["ctoha_s"]
    assert s["network_clips"]["clipped"] == 0 and s["network_clips"]["outputs"] > 0
    assert s["min_distance_m"] > 2.0 and s["collisions"] == 0


def test_paper_network_holds_the_flock_above_the_speed_band_live(tmp_path):
    """The contrast: the paper's network (self weight ~1.057) never settles in speed, so the
    summary says never (None in JSON) while yaw settles."""
    s = _fly(tmp_path, "--model", str(LITERAL_MODEL))
    assert s["ctoha_s"] is None and s["phases"][0]["speed_s"] is None
    assert s["ctoya_s"] is not None


def test_a_held_out_random_start_flies_live_from_the_offline_start(tmp_path):
    """``gcs --sitl 5 --scenario train --seed S`` starts the simulator from the train
    scenario's random start drawn from S, as ``flock-planner run --seed S`` does (the
    held-out starts of docs/results.md are seeds 1000-1009), and the flock settles."""
    import numpy as np

    from planner.scenario import load_scenario

    run_file = tmp_path / "held.npz"
    res = subprocess.run([sys.executable, "-m", "gcs", "--sitl", "5", "--scenario", "train",
                          "--seed", "1003", "--speedup", "10", "--airborne", "--no-record",
                          "--json", "--quiet", "--save-run", str(run_file)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    s = json.loads([ln for ln in res.stdout.splitlines() if ln.startswith("{")][-1])
    assert s["ctoha_s"] is not None and s["ctoha_s"] < 50.0
    assert s["min_distance_m"] > 2.0 and s["collisions"] == 0
    start, _ = load_scenario("train").initial_state(np.random.default_rng(1003))
    flown = np.load(run_file)["positions"]
    first = next(p for p in flown if np.isfinite(p).all())  # the first tick with samples
    # the same five UAVs in the same geometry (the flock has moved on by a tick or two)
    assert np.abs((first - first.mean(0)) - (start - start.mean(0))).max() < 1.5
