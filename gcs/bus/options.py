"""Command-line options shared by the bridge, planner nodes, monitors and the router."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from .keys import DEFAULT_ENDPOINT, BusConfig

__all__ = ["add_bus_arguments", "bus_config_from_args"]


def add_bus_arguments(p: argparse.ArgumentParser, *, with_fleet: bool = True) -> None:
    """Add ``--fleet``, ``--zenoh-connect``, ``--zenoh-listen``, ``--zenoh-config``,
    ``--zenoh-mode`` and ``--zenoh-multicast`` to a parser."""
    if with_fleet:
        p.add_argument("--fleet", default="default", help="fleet name (keys flock/<fleet>/...)")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to connect to, repeatable (e.g. {DEFAULT_ENDPOINT})")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, repeatable")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file")
    p.add_argument("--zenoh-mode", default="peer", choices=("peer", "client", "router"))
    p.add_argument("--zenoh-multicast", action="store_true",
                   help="enable multicast scouting (off by default)")


def bus_config_from_args(args: argparse.Namespace, *, default_connect: Sequence[str] = (),
                         default_listen: Sequence[str] = (), **extra: object) -> BusConfig:
    """A :class:`BusConfig` from :func:`add_bus_arguments`'s options. Without any endpoint
    or config file the defaults apply (the bridge listens on :data:`DEFAULT_ENDPOINT`,
    nodes and monitors connect to it). Raises :class:`BusError`."""
    connect, listen = list(args.zenoh_connect), list(args.zenoh_listen)
    if not connect and not listen and not args.zenoh_config and not args.zenoh_multicast:
        connect, listen = list(default_connect), list(default_listen)
    return BusConfig(fleet=getattr(args, "fleet", "default"), mode=args.zenoh_mode,
                     connect=tuple(connect), listen=tuple(listen),
                     config_file=args.zenoh_config, multicast=args.zenoh_multicast,
                     **extra)  # type: ignore[arg-type]
