"""Lossy ground starts: paper-5 from the ground over a link that drops 20 % of the
datagrams each way, in lockstep at speedup 10, on both autopilots, unsigned and signed.
Every vehicle flies and lands, none is left in the air, no pair comes within D_II, and the
same seed is the same flight, preparation included."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

KEY = bytes(range(32))
FIGURES = ("flew", "landed", "refused", "arm_attempts", "min_distance_m", "ctoha_s",
           "ctoya_s", "prediction_residual_m_p99")
"""Summary figures that are the flight's, not the machine's."""


def _fly(tmp_path, autopilot: str, signed: bool, seed: int = 0) -> dict:
    cmd = [sys.executable, "-m", "gcs", "--sitl", "5", "--scenario", "paper-5", "--speedup",
           "10", "--autopilot", autopilot, "--seed", str(seed), "--sim-arg=--loss=0.2",
           "--no-record", "--json", "--quiet"]
    if signed:
        key = tmp_path / "key"
        key.write_bytes(KEY)
        key.chmod(0o600)
        cmd += ["--signing-key", str(key)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize("autopilot, signed, seed", [
    ("ardupilot", False, 0), ("px4", False, 0), ("ardupilot", True, 0), ("px4", True, 0),
    # every NAV_TAKEOFF try of vehicle 4 or its ACK lost: asked once more, it flies
    ("ardupilot", True, 1)])
def test_every_vehicle_flies_and_lands_at_20_percent_loss(tmp_path, autopilot, signed, seed):
    s = _fly(tmp_path, autopilot, signed, seed)
    assert s["flew"] == [1, 2, 3, 4, 5], s["refused"]
    assert s["landed"] == [1, 2, 3, 4, 5] and s["refused"] == {}
    assert s["min_distance_m"] > 2.0 and s["sim"]["collisions"] == 0


@pytest.mark.slow
def test_a_lossy_ground_start_is_the_same_flight_twice(tmp_path):
    a = _fly(tmp_path, "ardupilot", False, seed=3)
    b = _fly(tmp_path, "ardupilot", False, seed=3)
    assert {k: a.get(k) for k in FIGURES} == {k: b.get(k) for k in FIGURES}
    assert a["sim"]["dropped_by_faults"] == b["sim"]["dropped_by_faults"] > 0
