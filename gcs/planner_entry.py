"""``flock-planner`` console entry: ``flock-planner node ...`` runs a bus planner node
(:mod:`gcs.bus.node`); every other subcommand goes to :func:`planner.cli.main`.

It lives in ``gcs`` because ``planner`` never imports ``gcs`` (the planner is pure and
has no I/O); point the console script here: ``flock-planner = "gcs.planner_entry:main"``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> None:
    """Dispatch ``argv`` (default ``sys.argv[1:]``)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "node":
        from .bus.node import main as node_main

        node_main(args[1:])
        return
    from planner.cli import main as planner_main

    planner_main(args)


if __name__ == "__main__":
    main()
