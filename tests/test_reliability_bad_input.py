"""Bad input everywhere: every flag of ``gcs``, ``flock-sim`` and
``flock-planner`` that takes a value is given wrong values (enumerated from the parsers,
so a new flag without a bad value here fails the test), plus bad scenario files, model
files and URLs: one line on stderr naming the flag or the value, exit status 2."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import pytest

BAD_TOML = "name = [unclosed\n"
WRONG_TOML = 'name = "x"\nt_max = -5\nts = 0.5\n'


def _files(tmp: Path) -> dict[str, str]:
    (tmp / "bad.toml").write_text(BAD_TOML)
    (tmp / "wrong.toml").write_text(WRONG_TOML)
    (tmp / "model.pt").write_bytes(b"\x00not a model\xff" * 10)
    (tmp / "key").write_bytes(bytes(32))
    os.chmod(tmp / "key", 0o644)
    (tmp / "short_key").write_bytes(bytes(5))
    os.chmod(tmp / "short_key", 0o600)
    (tmp / "adir").mkdir(exist_ok=True)
    return {"bad_toml": str(tmp / "bad.toml"), "wrong_toml": str(tmp / "wrong.toml"),
            "model": str(tmp / "model.pt"), "key": str(tmp / "key"),
            "short_key": str(tmp / "short_key"), "dir": str(tmp / "adir"),
            "missing": str(tmp / "missing" / "nothing.toml")}


# values for flags that take free text: {flag: [value templates]} ({dir}, {model}, ...)
GCS_TEXT = {
    "--connect": ["abc", "udp:127.0.0.1:99999", "tcp:127.0.0.1:1", "serial:/dev/nope"],
    "--origin": ["abc", "95,10"],
    "--scenario": ["nope", "{bad_toml}", "{wrong_toml}", "{missing}"],
    "--model": ["{model}", "{missing}"],
    "--record": ["{dir}", "{model}/x.rrd"],
    "--save-run": ["{dir}", "{model}/x.npz", "run.txt"],
    "--signing-key": ["{key}", "{short_key}", "{missing}"],
    "--sim-arg": [],  # needs --sitl: test_sim_arg_reaches_the_simulator_...
    "--fleet": ["a/b*", ""],
    "--zenoh-connect": ["abc", "tcp/127.0.0.1:99999"],
    "--zenoh-listen": ["abc"],
    "--zenoh-config": ["{missing}", "{bad_toml}"],
}
ZENOH = ("--fleet", "--zenoh-connect", "--zenoh-listen", "--zenoh-config")
SIM_TEXT = {
    "--scenario": ["nope", "{bad_toml}", "{wrong_toml}", "{missing}"],
    "--home": ["abc", "1,2", "95,0,0"],
    "--param": ["abc", "NOPE=1", "GUID_TIMEOUT=99", "GUID_TIMEOUT=x"],
    "--gcs": ["abc", "udp:127.0.0.1:0"],
    "--bind": ["abc"],
    "--kill": ["abc", "3@x", "3@5:2", "300@1"],
    "--signing-key": ["{key}", "{short_key}", "{missing}"],
    "--airframe": ["bogus", "px4"],  # px4: not an airframe of the default ardupilot
    "--slice": ["3:1", "x"],  # without --scenario: one line naming it either way
}
PLANNER_TEXT = {
    "--scenario": ["nope", "{bad_toml}", "{wrong_toml}"],
    "--model": ["{model}"],
    "--perm-model": ["{model}"],
    "--paper-model": ["{model}"],
    "--out": ["{dir}"],
}
# what an empty value gets ("" is in every message, so it alone names nothing):
# {(tool, flag): the one line}
EMPTY = {
    ("gcs", "--fleet"): "gcs: error: zenoh: fleet name '': expected 1-64 of A-Za-z0-9_-",
}
# flock-planner flags that do not (yet) refuse a bad value (none left)
PLANNER_KNOWN: set[tuple[str, str]] = set()


def _flags(parser: argparse.ArgumentParser, prefix: tuple = ()):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _flags(sub, prefix + (name,))
        elif a.option_strings and a.nargs != 0 and not isinstance(a, argparse._HelpAction):
            yield prefix, a


def _cases(parser, text: dict, tool: str):
    out = []
    for prefix, a in _flags(parser):
        flag = a.option_strings[-1]
        if flag in text:
            values = text[flag]
        elif a.choices:
            values = ["bogus"]
        elif a.type is not None:
            values = ["abc", "-1e12"]
        else:
            raise AssertionError(f"{tool} {' '.join(prefix)} {flag}: no bad value in this test")
        out += [(tool, prefix, flag, v) for v in values]
    return out


def _all_cases():
    from gcs.flight.options import build_parser as gcs_parser
    from planner.cli import build_parser as planner_parser
    from sim.cli import build_parser as sim_parser
    return (_cases(gcs_parser(), GCS_TEXT, "gcs") + _cases(sim_parser(), SIM_TEXT, "sim")
            + _cases(planner_parser(), PLANNER_TEXT, "planner"))


CASES = _all_cases()


def _run(tool: str, argv: list[str]) -> int:
    if tool == "gcs":
        from gcs.cli import main
    elif tool == "sim":
        from sim.cli import main
    else:
        from gcs.planner_entry import main
    try:
        main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


@pytest.mark.parametrize("tool,prefix,flag,value", CASES,
                         ids=[f"{t}-{'-'.join(p)}{f}={v}" for t, p, f, v in CASES])
def test_a_wrong_value_gets_one_line_naming_it_and_status_2(tool, prefix, flag, value,
                                                              tmp_path, capsys, monkeypatch):
    if tool == "planner" and (prefix[0], flag) in PLANNER_KNOWN:
        pytest.xfail(f"flock-planner {prefix[0]} {flag} does not check its value (planner/)")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("FLOCKBRIDGE_STATE_DIR", str(tmp_path))
    value = value.format(**_files(tmp_path))
    if tool == "gcs":
        base = ["--connect", "udpin:127.0.0.1:0", "--expect-timeout", "0.1", "--no-record",
                "--quiet"]
        if flag in ("--record", "--save-run"):
            base.remove("--no-record")
        if flag == "--model":
            base += ["--planner", "nn"]
        if flag == "--connect":
            base = base[2:]
        if flag in ZENOH:
            base.append("--zenoh")
    elif tool == "sim":
        base = ["--count", "1", "--gcs", "none", "--duration", "0.01"]
        if flag == "--scenario":
            base = base[2:]
        if flag == "--gcs":
            base = ["--count", "1", "--duration", "0.01"]
    else:
        base = list(prefix)
        if prefix[0] == "train":
            base.append(str(tmp_path / "adir"))
        if flag == "--model" and prefix[0] == "run":
            base += ["--planner", "nn"]
    code = _run(tool, base + [f"{flag}={value}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, (code, err)
    assert len(err) == 1, err
    if value == "":
        assert err[0] == EMPTY[(tool, flag)], err[0]
    named = flag in err[0] or flag.lstrip("-") in err[0] or (value and value in err[0])
    assert named, err[0]
    assert "Traceback" not in err[0]


def test_sim_arg_reaches_the_simulator_and_its_error_comes_back(tmp_path, capsys):
    code = _run("gcs", ["--sitl", "1", "--no-record", "--quiet", "--sim-arg=--bogus"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--bogus" in err[0], err


def test_every_flag_is_enumerated():
    flags = {(t, f) for t, _, f, _ in CASES}
    assert ("gcs", "--signing-key") in flags and ("sim", "--kill") in flags
    assert {(t, f) for t, _, f, v in CASES if v == ""} == set(EMPTY)
    assert len(CASES) > 100
