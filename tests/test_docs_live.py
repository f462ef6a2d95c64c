"""docs/results.md's generated blocks cannot go stale: the ``live`` block's 5-vehicle row is
re-flown and compared figure for figure (lockstep makes the flight deterministic), its
parser and cells are checked fast, and ``flock-planner reproduce`` writes its ``offline``
block in place."""

from __future__ import annotations

from pathlib import Path

import pytest
from flight_files import short_scenario

from gcs.measure import live
from planner.docblocks import parse_table, read_block, stamp
from planner.reproduce import TITLE, write_report

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results.md"
COMPARED = [c for c in live.COLUMNS if c not in ("command", "wall s")]
"""Every column but the command (the key) and the wall time (the machine's)."""


def documented(key: str) -> dict[str, str]:
    """Row ``key`` of the ``live`` block of docs/results.md."""
    rows = parse_table(read_block(RESULTS, live.BLOCK))
    want = live.ROWS[key].command()
    found = [r for r in rows if r["command"] == want]
    assert len(found) == 1, f"docs/results.md's live block has no single row {want}"
    return found[0]


def test_the_live_block_has_every_row_under_the_columns() -> None:
    body = read_block(RESULTS, live.BLOCK)
    assert body.splitlines()[0].startswith("Written by `python -m gcs.measure.live")
    assert " at commit " in body.splitlines()[0]
    rows = parse_table(body)
    assert [r["command"] for r in rows] == [r.command() for r in live.ROWS.values()]
    row = documented("paper-5")
    assert set(row) == set(live.COLUMNS)
    bridge, sim = row["closest pair m (bridge / simulator)"].split(" / ")
    assert float(bridge) > 2.0 and float(sim) > 2.0
    assert row["flew / landed"] == "5 / 5"


def test_the_straight_scenario_is_the_live_convergence_tests() -> None:
    assert live.STRAIGHT_TOML == short_scenario(20.0, 400.0, sine=False)


def _summary(ctoha, ctoya, bridge, sim, flew=5, landed=5) -> dict:
    return {"ctoha_s": ctoha, "ctoya_s": ctoya, "min_distance_m": bridge, "collisions": 0,
            "flew": list(range(flew)), "landed": list(range(landed)), "wall_s": 10.0,
            "sim": {"min_distance_m": sim, "collisions": 0}}


def test_cells_of_one_flight_and_of_several() -> None:
    one = live.cells([_summary(77.5, 80.5, 2.6249, 2.627)])
    assert one == {"CTOHA s": "77.5", "CTOYA s": "80.5",
                   "closest pair m (bridge / simulator)": "2.62 / 2.63",
                   "collisions (bridge / simulator)": "0 / 0", "flew / landed": "5 / 5",
                   "wall s": "10"}
    many = live.cells([_summary(41.0, 40.5, 2.5, 2.4), _summary(None, 40.5, 2.3, 2.6, 5, 4),
                       _summary(42.5, 40.5, 2.9, 2.8)])
    assert many["CTOHA s"] == "41.0-42.5 (2 of 3 settle)"
    assert many["CTOYA s"] == "40.5 (3 of 3 settle)"
    assert many["closest pair m (bridge / simulator)"] == "worst 2.30 / 2.40"
    assert many["flew / landed"] == "15 / 14" and many["wall s"] == "30"
    with pytest.raises(live.LiveError, match="no live row"):
        live.measure("nope")


def test_the_same_flight_note_names_what_differs() -> None:
    a = {"command": "x", **live.cells([_summary(175.5, 160.5, 3.85, 3.82)])}
    b = dict(a, **{"wall s": "250"})
    assert "the same figures" in live.same_flight_note({"paper-49": a, "paper-49-real": b})
    c = dict(b, **{"CTOHA s": "176.0"})
    assert "differ in CTOHA s" in live.same_flight_note({"paper-49": a, "paper-49-real": c})
    assert live.same_flight_note({"paper-49": a}) is None


def test_reproduce_replaces_its_block_in_place_with_the_commit(tmp_path) -> None:
    doc = tmp_path / "results.md"
    doc.write_text(RESULTS.read_text(encoding="utf-8"), encoding="utf-8")
    before = doc.read_text(encoding="utf-8")
    write_report(doc, "| a |\n|---|\n| 1 |", "flock-planner reproduce", commit="abc1234")
    after = doc.read_text(encoding="utf-8")
    body = read_block(doc, "offline")
    assert body.splitlines()[0] == stamp("flock-planner reproduce", "abc1234")
    assert parse_table(body) == [{"a": "1"}]
    head, tail = before.split("<!-- begin generated: offline -->")
    assert after.startswith(head) and after.endswith(tail.split("<!-- end generated: "
                                                                 "offline -->")[1])
    assert read_block(doc, live.BLOCK) == read_block(RESULTS, live.BLOCK)  # the live block kept
    new = tmp_path / "new" / "results.md"
    write_report(new, "body", "flock-planner reproduce", commit="abc1234")
    assert new.read_text(encoding="utf-8").startswith(TITLE + "\n\n<!-- begin generated: ")


@pytest.mark.slow
def test_the_documented_5_vehicle_flight_is_what_the_code_flies() -> None:
    """``gcs --sitl 5 --scenario paper-5 --speedup 10`` in lockstep (about 30-70 s wall):
    every figure of its documented row, to the printed decimal. The samples themselves can
    differ by centimetres from run to run (docs/results.md, "Live": a command exchange of
    the ground phase can end a lockstep stretch apart), which has moved none of these
    figures in eight flights, busy or not."""
    flown = live.measure("paper-5")
    doc = documented("paper-5")
    stale = {c: (doc[c], flown[c]) for c in COMPARED if doc[c] != flown[c]}
    assert not stale, (f"docs/results.md's live row differs from the flight "
                       f"(documented, flown): {stale}; rerun python -m gcs.measure.live "
                       "--write docs/results.md")
