"""python -m gcs.measure.lossy: its grid, its rows from summaries (hand-worked), its flags."""

from __future__ import annotations

import pytest

from gcs.measure import lossy
from gcs.measure.lossy import Config, grid, row, table


def _summary(flew=5, landed=5, refused=0, closest=2.6, contacts=0, ctoha=77.5, prep=12.0):
    return {"exit": 0, "flew": list(range(1, flew + 1)), "landed": list(range(1, landed + 1)),
            "refused": {str(i): "x" for i in range(refused)}, "ctoha_s": ctoha,
            "prepare_s": prep, "sim": {"min_distance_m": closest, "collisions": contacts}}


def test_the_grid_is_every_combination_and_the_slow_rows() -> None:
    g = grid([0.1, 0.2, 0.3], [1, 8], ["ardupilot", "px4"], [False, True])
    assert len(g) == 3 * 2 * 2 * 2 + 2 * 2  # 24, and 30 % with 200 ms per kind
    assert Config("px4", 0.3, 1.0, 200, True) in g
    assert len(grid([0.2], [1], ["px4"], [False], slow=False)) == 1


def test_args_name_the_faults_and_the_key(tmp_path) -> None:
    key = tmp_path / "k"
    a = Config("px4", 0.2, 8.0, 200, True).args(3, key)
    assert a == ["--autopilot", "px4", "--seed", "3", "--sim-arg=--loss=0.2",
                 "--sim-arg=--loss-burst=8", "--sim-arg=--latency=200", "--signing-key",
                 str(key)]
    assert "--sim-arg=--loss-burst=1" not in Config().args(0, key)


def test_a_row_hand_worked() -> None:
    runs = [_summary(), _summary(flew=4, landed=4, refused=1, closest=2.4, ctoha=None,
                                 prep=20.0), _summary(closest=3.0, ctoha=80.5, prep=14.0)]
    r = row(Config(), runs)
    assert (r["runs"], r["complete"], r["refused"], r["contacts"]) == (3, 2, 1, 0)
    assert r["closest_m"] == 2.4 and r["settled"] == 2
    assert r["ctoha_median_s"] == pytest.approx((77.5 + 80.5) / 2)
    assert r["prepare_median_s"] == 14.0 and r["prepare_max_s"] == 20.0
    assert r["goal"] is False  # one run left a vehicle out
    assert row(Config(), [_summary(), _summary(closest=2.1)])["goal"] is True
    assert row(Config(), [_summary(closest=1.9)])["goal"] is False  # under D_II
    assert row(Config(), [_summary(contacts=1)])["goal"] is False


def test_the_table_reads_as_its_columns() -> None:
    text = table([row(Config("px4", 0.2, 8.0, 0, True), [_summary()])])
    assert text.splitlines()[2] == ("| px4 | 20% | 8 | 0 | yes | 1 of 1 | 0 | 2.60 | 0 | "
                                    "77.5 (1 of 1) | 12.0 (12.0) | met |")


@pytest.mark.parametrize("flags, what", [(["--seeds", "0"], "--seeds 0"),
                                         (["--jobs", "9"], "--jobs 9"),
                                         (["--loss", "1.0"], "--loss"),
                                         (["--burst", "0.5"], "--burst")])
def test_bad_flags_are_one_line_and_exit_2(flags, what, capsys) -> None:
    assert lossy.main(flags) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and what in err[0]
