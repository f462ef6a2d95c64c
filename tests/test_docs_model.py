"""docs/model.md's measured MOPSO and fixed-weight rows are what `flock-planner run` gives
today (every figure but TST, a wall time): a figure the code no longer gives fails here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from planner.docblocks import parse_table

MODEL_MD = Path(__file__).resolve().parents[1] / "docs" / "model.md"


def _row(run: str) -> dict[str, str]:
    text = MODEL_MD.read_text(encoding="utf-8")
    table = text[text.index("## Measured results (MOPSO, seed 0)"):]
    rows = [r for r in parse_table(table) if r["run"] == run]
    assert len(rows) == 1, f"docs/model.md has no single row {run!r}"
    return rows[0]


def _fmt(x: float | None, digits: int) -> str:
    return "never" if x is None else f"{x:.{digits}f}"


@pytest.mark.slow
@pytest.mark.parametrize("planner, run", [("mopso", "paper-5, MOPSO"),
                                          ("fixed", "paper-5, fixed (all 1)")])
def test_documented_paper_5_rows_are_today_s(planner: str, run: str) -> None:
    res = subprocess.run([sys.executable, "-m", "gcs.planner_entry", "run", "--scenario",
                          "paper-5", "--planner", planner, "--seed", "0", "--json"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    got = json.loads(res.stdout.strip().splitlines()[-1])
    row = _row(run)
    assert row["CTOHA s"] == _fmt(got["ctoha"], 1)
    assert row["CTOYA s"] == _fmt(got["ctoya"], 1)
    assert row["min distance m"] == _fmt(got["min_distance"], 2)
    assert row["min clearance m"] == _fmt(got["min_clearance"], 2)


def test_the_rows_are_found() -> None:
    assert _row("paper-49, MOPSO")["CTOHA s"] == "never"
    assert float(_row("paper-5, MOPSO")["min distance m"]) > 2.0
