"""Deliverable 8: the bridge + simulator (ideal airframe, airborne at paper-5's initial
state) follows the offline closed loop of the same scenario.

Bounds (docs/gcs.md, "Equivalence"):

* against the offline loop *without* eq 2's snapping - the dynamics the simulator's ideal
  airframe integrates - the deviation comes from the link alone: setpoints applied at the
  simulator's 50 Hz physics steps (<= 20 ms late) and ~3 ms wall (30 ms simulated at 10x)
  after the tick, positions quantised to 1e-7 deg (1.1 cm). Measured 0.70-1.07 m at 10x
  and 0.42-0.43 m at 1x over 100 s, up to 1.66 m at 10x with other test suites loading
  this 2-core machine; bound 3 m;
* against ``flock-planner run`` (with snapping) the simulator's missing snapping adds an
  along-track drift below V^l = 0.25 m/s per UAV, at most V^l T_max = 25 m over 100 s
  (measured 20.5-21.0 m at 10x, 20.7-20.8 m at 1x); bound 25 m.

The test flies at 4x, not 10x: a wall-clock stall of the bridge or the simulator (a busy
machine) is multiplied by the speedup in simulated time, and at 10x one CI run on a loaded
machine measured 5.2 m; at 4x the same stall costs 2.5 times less. The 1x and 10x figures
are measured by ``python -m gcs.measure.equivalence --speedup 1 10`` (docs/gcs.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.measure.equivalence import fly, max_deviation, offline


def test_equivalence_speedup_4(tmp_path: Path) -> None:
    from planner.planners import default_model_path
    if not Path(default_model_path()).exists():
        pytest.skip("the shipped network is missing")
    out = tmp_path / "bridge.npz"
    s = fly("paper-5", "nn", 4.0, out)
    assert s["flew"] == [1, 2, 3, 4, 5] and s["missed_ticks"] == 0
    from planner.metrics import load_run
    b = load_run(out)
    assert b["positions"].shape == (201, 5, 2) and np.isfinite(b["positions"]).all()
    dev_link, per = max_deviation(b, offline("paper-5", "nn", snapping=False))
    dev_run, _ = max_deviation(b, offline("paper-5", "nn"))
    assert per[0] < 0.5, per[0]  # t = 0: the snapshot is the scenario's initial state
    assert dev_link < 3.0, dev_link
    assert dev_run < 25.0, dev_run
