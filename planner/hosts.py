"""Host parts of link addresses, checked before any socket is opened (``gcs --connect``,
``flock-sim --gcs``): an IP address or a host name, and unicast where datagrams go to it.

Pure: no name is looked up (``localhost`` passes; a name that does not resolve fails
when its link opens, with the resolver's reason).
"""

from __future__ import annotations

import ipaddress
import re

__all__ = ["host_problem"]

_LABEL = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?")
"""One label of a host name (RFC 1123: letters, digits and inner hyphens, 1-63 long)."""
_NUMERIC = re.compile(r"[0-9.]+")
"""Digits and dots only: meant as an IPv4 address, never a host name."""
_BROADCAST = ipaddress.IPv4Address("255.255.255.255")


def host_problem(host: str, listen: bool = False) -> str | None:
    """What is wrong with ``host`` (an IP address, an IPv6 one with or without brackets,
    or a host name) as one end of a MAVLink link, or None if nothing is.

    ``listen``: the host is a local address to bind (``udpin:``), where the unspecified
    address (0.0.0.0, ::) means every interface; elsewhere datagrams are sent to it, so it
    must be unicast. A multicast, broadcast or reserved (240.0.0.0/4) address is refused
    either way (MAVLink links here are point to point)."""
    text = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not text:
        return "an empty host"
    try:
        addr = ipaddress.ip_address(text)
    except ValueError:
        addr = None
    if addr is None:
        if ":" in text:
            return f"{host!r} is not an IPv6 address"
        if _NUMERIC.fullmatch(text):
            return f"{host!r} is not an IPv4 address"
        labels = text[:-1].split(".") if text.endswith(".") else text.split(".")
        if len(text) > 253 or not all(_LABEL.fullmatch(label) for label in labels):
            return f"{host!r} is not a valid host name"
        return None
    kind = ("multicast" if addr.is_multicast
            else "broadcast" if addr == _BROADCAST
            else "reserved" if addr.version == 4 and addr.is_reserved
            else "unspecified" if addr.is_unspecified and not listen else None)
    return None if kind is None else f"{addr} is {kind}, not a unicast address"
