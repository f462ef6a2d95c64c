"""The bridge + simulator (ideal airframe, airborne at paper-5's initial state) follows the
offline closed loop of the same scenario.

The flight is in lockstep (``gcs --sitl``'s default), so it is one flight whatever the
speedup and the machine's load, and the test flies it at speedup 10, the speedup
docs/gcs.md ("Equivalence") states. Bounds, from what lockstep flights of this set-up
measured (``python -m gcs.measure.equivalence --speedup 10 --no-snap`` from a ``git
archive`` of each commit, 21 December 2026, docs/gcs.md):

* against the offline loop *without* eq 2's snapping - the dynamics the simulator's ideal
  airframe integrates - the deviation is the bridge between planner and airframe
  (setpoints on the simulator's 50 Hz steps, positions quantised to 1.1 cm, each tick
  planned from the bridge's prediction of the vehicles): 1.68-2.02 m over the commits
  since lockstep, 2.05 m with the predictor held to eq 1; a sensitive figure (the flock
  amplifies millimetres into tenths of metres by t = 70 s), so the bound is 3 m, about
  1.5 times the largest measured;
* against ``flock-planner run`` (with snapping) the simulator's missing snapping adds an
  along-track drift below V^l = 0.25 m/s per UAV, at most V^l T_max = 25 m over 100 s
  (measured 18.7-19.2 m); bound 25 m, the budget itself;
* at t = 0 the snapshot is the scenario's initial state: below 0.5 m.

``tests/test_docs_figures.py`` compares the same flight with docs/gcs.md's generated
block figure for figure.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.measure.equivalence import fly, max_deviation, offline


def test_equivalence_speedup_10(tmp_path: Path) -> None:
    from planner.planners import default_model_path
    if not Path(default_model_path()).exists():
        pytest.skip("the shipped network is missing")
    out = tmp_path / "bridge.npz"
    s = fly("paper-5", "nn", 10.0, out)
    assert s["flew"] == [1, 2, 3, 4, 5] and s["missed_ticks"] == 0
    from planner.metrics import load_run
    b = load_run(out)
    assert b["positions"].shape == (201, 5, 2) and np.isfinite(b["positions"]).all()
    dev_link, per = max_deviation(b, offline("paper-5", "nn", snapping=False))
    dev_run, _ = max_deviation(b, offline("paper-5", "nn"))
    assert per[0] < 0.5, per[0]  # t = 0: the snapshot is the scenario's initial state
    assert dev_link < 3.0, dev_link
    assert dev_run < 25.0, dev_run
