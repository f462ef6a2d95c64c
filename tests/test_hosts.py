"""Link hosts checked before a socket opens: planner.hosts.host_problem, gcs --connect."""

from __future__ import annotations

import subprocess
import sys

import pytest

from gcs.errors import LinkUrlError
from gcs.mavlink.link import parse_url
from planner.hosts import host_problem


@pytest.mark.parametrize("host", ["127.0.0.1", "10.0.0.2", "localhost", "gcs-1.lab.local",
                                  "::1", "[::1]", "fe80::1", "192.168.1.255"])
def test_unicast_hosts_and_names_pass(host: str) -> None:
    assert host_problem(host) is None
    assert host_problem(host, listen=True) is None


@pytest.mark.parametrize("host, why", [
    ("999.1.1.1", "is not an IPv4 address"),  # 999 > 255: digits and dots, never a name
    ("1.2.3", "is not an IPv4 address"),
    ("not a host", "is not a valid host name"),
    ("-bad.example", "is not a valid host name"),
    ("a" * 64 + ".example", "is not a valid host name"),  # a label is at most 63
    ("::zz", "is not an IPv6 address"),
    ("224.0.0.1", "224.0.0.1 is multicast"),
    ("ff02::1", "ff02::1 is multicast"),
    ("255.255.255.255", "255.255.255.255 is broadcast"),
    ("240.0.0.1", "240.0.0.1 is reserved"),
    ("0.0.0.0", "0.0.0.0 is unspecified"),  # nowhere to send to
    ("", "an empty host"),
])
def test_bad_hosts_are_named(host: str, why: str) -> None:
    assert why in host_problem(host)


def test_listening_on_every_interface_is_allowed_only_for_listening() -> None:
    assert host_problem("0.0.0.0", listen=True) is None and host_problem("::", listen=True) is None
    assert "multicast" in host_problem("239.1.1.1", listen=True)


@pytest.mark.parametrize("url, why", [
    ("udpout:999.1.1.1:5", "'999.1.1.1' is not an IPv4 address"),
    ("tcp:0.0.0.0:5760", "0.0.0.0 is unspecified"),
    ("udpin:224.1.1.1:14550", "224.1.1.1 is multicast"),
    ("udp:bad_name:14550", "'bad_name' is not a valid host name"),
])
def test_parse_url_names_the_bad_host(url: str, why: str) -> None:
    with pytest.raises(LinkUrlError) as err:
        parse_url(url)
    text = str(err.value)
    assert repr(url) in text and why in text and "\n" not in text


def test_gcs_connect_to_a_bad_host_is_one_line_and_exit_2() -> None:
    res = subprocess.run([sys.executable, "-m", "gcs", "--connect", "udpout:999.1.1.1:5",
                          "--expect", "1"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "999.1.1.1" in lines[0] and "not an IPv4 address" in lines[0]
