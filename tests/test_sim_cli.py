"""``flock-sim``'s command line: the ``--gcs`` address checked before anything starts, and
its JSON summary (``--stats``) strict JSON."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from sim.config import parse_udp_address
from sim.errors import LinkError


@pytest.mark.parametrize("spec, want", [
    ("udp:127.0.0.1:14550", ("127.0.0.1", 14550)),
    ("10.1.2.3:1", ("10.1.2.3", 1)),
    ("udp:192.168.1.255:65535", ("192.168.1.255", 65535)),  # a unicast host to us
    ("udp:localhost:14550", ("localhost", 14550)),
    ("udp:gcs-1.example.org:5760", ("gcs-1.example.org", 5760)),
    ("udp:[::1]:14550", ("::1", 14550)),
    ("none", None),
    ("NONE", None),
])
def test_good_addresses(spec, want):
    assert parse_udp_address(spec) == want


@pytest.mark.parametrize("spec, words", [
    ("udp:999.1.1.1:5", "'999.1.1.1' is not an IPv4 address"),
    ("udp:1.2.3:5", "'1.2.3' is not an IPv4 address"),
    ("udp:not a host:5", "'not a host' is not a valid host name"),
    ("udp:-bad-.org:5", "not a valid host name"),
    ("udp:a..b:5", "not a valid host name"),
    ("udp:" + "a" * 64 + ".org:5", "not a valid host name"),  # a label of 64
    ("udp:224.0.0.1:5", "224.0.0.1 is multicast"),
    ("udp:239.255.255.250:1900", "is multicast"),
    ("udp:255.255.255.255:5", "255.255.255.255 is broadcast"),
    ("udp:0.0.0.0:5", "0.0.0.0 is unspecified"),
    ("udp:240.0.0.1:5", "240.0.0.1 is reserved"),
    ("udp:[ff02::1]:5", "ff02::1 is multicast"),
    ("udp:::1:5", "in brackets"),
    ("udp:127.0.0.1:0", "a port 1..65535"),
    ("udp:127.0.0.1:65536", "a port 1..65535"),
    ("udp:127.0.0.1:x", "udp:HOST:PORT"),
    ("udp::5", "udp:HOST:PORT"),
    ("abc", "udp:HOST:PORT"),
])
def test_bad_addresses_say_what_is_wrong(spec, words):
    with pytest.raises(LinkError) as info:
        parse_udp_address(spec)
    msg = str(info.value)
    assert words in msg and repr(spec) in msg and "\n" not in msg
    assert info.value.spec == spec


def _sim(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("spec", ["udp:999.1.1.1:5", "udp:not a host:5", "udp:224.1.2.3:5",
                                  "udp:255.255.255.255:5", "udp:127.0.0.1:70000"])
def test_the_cli_refuses_a_bad_gcs_before_it_starts(spec):
    # --duration 30: a simulator that started would run for 30 simulated s and print
    # its start line; refused, it exits at once with one line
    p = _sim("--count", "5", "--gcs", spec, "--duration", "30")
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1 and lines[0].startswith("flock-sim: error: ")
    assert "--gcs" in lines[0] and spec in lines[0] and "Traceback" not in p.stderr
    assert "vehicles" not in p.stderr and p.stdout == ""  # nothing started


def _refuse(name):
    raise ValueError(f"not JSON: {name}")


def test_a_host_name_runs_and_the_stats_are_strict_json():
    # one vehicle: no pair, so no smallest distance (null, never Infinity)
    p = _sim("--count", "1", "--gcs", "udp:localhost:9", "--duration", "0.2", "--stats")
    assert p.returncode == 0, p.stderr
    assert "shared udp -> localhost:9" in p.stderr
    stats = json.loads(p.stdout.strip().splitlines()[-1], parse_constant=_refuse)
    assert stats["vehicles"] == 1 and stats["min_distance_m"] is None
    assert stats["sim_time_s"] == pytest.approx(0.2)
