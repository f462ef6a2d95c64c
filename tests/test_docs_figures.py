"""The generated blocks of docs/gcs.md, docs/sim.md, docs/reliability.md and
docs/scaling.md cannot go stale (:mod:`planner.docblocks`).

Every block is checked to be there, stamped with the command that wrote it and the
commit, and laid out as its writer lays a table out today. A block a fast deterministic
command gives again (a lockstep flight is the same flight on any load and at any
speedup) is recomputed and compared figure for figure, to the block's rounding: the
equivalence flight (docs/gcs.md) and paper-5's clean level, which is also the residual
table's airborne `arducopter` flight (docs/reliability.md, docs/sim.md). The 49-vehicle
levels take minutes and are not flown here. Timing figures (the sweep of docs/scaling.md,
the overrun flights of docs/reliability.md) are one sample of whatever machine ran them:
only their presence and stamp are checked.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs.measure import bench, equivalence, overrun, reliability
from planner.docblocks import parse_table, read_block

DOCS = Path(__file__).resolve().parents[1] / "docs"

BLOCKS = [
    ("gcs.md", equivalence.BLOCK, "python -m gcs.measure.equivalence"),
    ("sim.md", reliability.RESIDUAL_BLOCK, "python -m gcs.measure.reliability --residual"),
    ("reliability.md", "reliability-paper-5", "python -m gcs.measure.reliability"),
    ("reliability.md", "reliability-paper-49", "python -m gcs.measure.reliability"),
    ("reliability.md", overrun.BLOCK, "python -m gcs.measure.overrun"),
    ("scaling.md", bench.SWEEP_BLOCK, "gcs bench --sweep"),
]
"""(doc, block, how its stamp's command starts)."""


def rows_of(doc: str, name: str) -> list[dict[str, str]]:
    return parse_table(read_block(DOCS / doc, name))


def headers(table_text: str) -> list[str]:
    """The column headers of a Markdown table as the code writes it."""
    return [c.strip() for c in table_text.splitlines()[0].strip().strip("|").split("|")]


@pytest.mark.parametrize(("doc", "name", "command"), BLOCKS, ids=[n for _, n, _ in BLOCKS])
def test_every_block_is_there_stamped_with_its_command_and_commit(doc, name, command) -> None:
    first = read_block(DOCS / doc, name).splitlines()[0]
    assert first.startswith(f"Written by `{command}"), first
    assert " at commit " in first and not first.endswith("at commit unknown."), first
    assert rows_of(doc, name), f"{doc}'s block {name} has an empty table"


@pytest.mark.parametrize(("doc", "name", "head"), [
    ("gcs.md", equivalence.BLOCK, equivalence.table([])),
    ("sim.md", reliability.RESIDUAL_BLOCK, reliability.residual_table([])),
    ("reliability.md", "reliability-paper-5", reliability.table([])),
    ("reliability.md", "reliability-paper-49", reliability.table([])),
    ("reliability.md", overrun.BLOCK, overrun.HEAD),
    ("scaling.md", bench.SWEEP_BLOCK, bench.sweep_table([])),
], ids=[name for _, name, _ in BLOCKS])
def test_every_block_has_the_columns_its_writer_writes_today(doc, name, head) -> None:
    assert list(rows_of(doc, name)[0]) == headers(head)


def test_the_level_blocks_have_every_standard_level_completed() -> None:
    for name in ("reliability-paper-5", "reliability-paper-49"):
        rows = rows_of("reliability.md", name)
        assert [r["link"] for r in rows] == [lv.label for lv in reliability.LEVELS]
        assert all(r["completed"] == "yes" for r in rows), name


def test_the_residual_block_has_both_starts_and_its_ratio() -> None:
    rows = rows_of("sim.md", reliability.RESIDUAL_BLOCK)
    assert [r["start"] for r in rows] == ["from the ground", "airborne"]
    for r in rows:
        a, i = (float(r[f"{k} p99 m"]) for k in reliability.AIRFRAMES)
        assert float(r["ratio"]) == pytest.approx(a / i, abs=0.006)


def close(documented: str, measured: float, digits: int) -> bool:
    """``measured`` rounds to the documented cell (one unit of its last digit of slack
    for a value on a rounding edge)."""
    return abs(float(documented) - measured) <= 1.01 * 10.0 ** -digits


@pytest.mark.slow
def test_the_equivalence_block_is_the_flight_the_code_flies() -> None:
    from planner.planners import default_model_path
    if not Path(default_model_path()).exists():
        pytest.skip("the shipped network is missing")
    (got,) = equivalence.measure(speedups=(10.0,))
    for row in rows_of("gcs.md", equivalence.BLOCK):  # every speedup: the same flight
        _, run, at, no_snap, at_0, missed = (row[c] for c in equivalence.COLUMNS)
        assert close(run, got["max_deviation_m"], 2), (row, got)
        assert close(no_snap, got["max_deviation_no_snap_m"], 2), (row, got)
        assert close(at_0, got["deviation_at_0s_m"], 2), (row, got)
        assert float(at) == got["at_t_s"] and missed == str(got["missed_ticks"])


@pytest.fixture(scope="module")
def paper5_clean() -> dict:
    """paper-5's clean level at speedup 10 (lockstep), flown once for the tests below."""
    return reliability.fly_level(reliability.Level(), "paper-5", 5, 10.0)


@pytest.mark.slow
def test_the_paper5_clean_level_is_the_flight_the_code_flies(paper5_clean) -> None:
    (want,) = [r for r in rows_of("reliability.md", "reliability-paper-5")
               if r["link"] == "clean"]
    got = parse_table(reliability.table([(reliability.Level(), paper5_clean)]))[0]
    assert got == want


@pytest.mark.slow
def test_the_residual_block_is_the_flight_the_code_flies(paper5_clean) -> None:
    (row,) = [r for r in rows_of("sim.md", reliability.RESIDUAL_BLOCK)
              if r["start"] == "airborne"]
    # the arducopter row names the default airframe: the same flight as the clean level's
    assert close(row["arducopter p99 m"], paper5_clean["prediction_residual_m_p99"], 4)
