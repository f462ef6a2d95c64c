"""A Zenoh router in Python: ``python -m gcs.bus --router --zenoh-listen tcp/HOST:PORT``."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from .keys import DEFAULT_ENDPOINT, BusError, open_session
from .options import add_bus_arguments, bus_config_from_args

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m gcs.bus --router --zenoh-listen tcp/HOST:PORT``: a Zenoh router in
    Python (no zenohd binary needed), until interrupted."""
    p = argparse.ArgumentParser(prog="python -m gcs.bus", description=main.__doc__)
    p.add_argument("--router", action="store_true", help="run a router (required)")
    add_bus_arguments(p, with_fleet=False)
    p.error = lambda message: (sys.stderr.write(f"{p.prog}: error: {message}\n"),  # type: ignore
                               sys.exit(2))
    args = p.parse_args(argv)
    if not args.router:
        p.error("nothing to do: pass --router")
    try:
        args.zenoh_mode = "router"
        cfg = bus_config_from_args(args, default_listen=(DEFAULT_ENDPOINT,))
        session = open_session(cfg)
    except BusError as exc:
        sys.stderr.write(f"gcs.bus: error: {exc}\n")
        sys.exit(2)
    print(f"zenoh router listening on {', '.join(cfg.listen) or '(config file)'}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    sys.exit(0)
