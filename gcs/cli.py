"""``gcs``: fly a flock over MAVLink; ``gcs review FILE.rrd``; ``gcs bench``.

``gcs --sitl N`` starts the built-in simulator (``flock-sim``) with N vehicles on
127.0.0.1 (the bridge binds its UDP port first and tells the simulator, so there is no
port race), flies the scenario and stops the simulator. ``gcs --connect URL ...`` flies
vehicles on the given links. Only this module calls ``sys.exit``: bad input (URL, port in
use, vehicle never appearing, scenario or model that will not load) prints one line
naming it and exits with status 2 before anything is armed.

This module only parses: its arguments become a :class:`gcs.flight.assemble.FlightOptions` and
:func:`gcs.flight.assemble.fly` flies them (the parser's ranges and defaults are the options'
own, :data:`gcs.flight.assemble.LIMITS`).
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Sequence

from .errors import GcsConfigError, GcsError
from .flight.assemble import fly
from .flight.options import UsageError, build_parser, options_from_args
from .flight.summary import print_summary, summary_json

__all__ = ["main"]


def _flag(name: str) -> str:
    """The option a FlightOptions field is given by (``save_run`` -> ``--save-run``)."""
    return name if name.startswith("-") else "--" + name.replace("_", "-")


def _review(argv: list[str]) -> int:
    from .record.review import main as review_main
    try:
        return review_main(argv)
    except ValueError as exc:  # its arguments
        raise UsageError(f"gcs review: {exc}") from None


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv[:1] == ["review"]:
            sys.exit(_review(argv[1:]))
        if argv[:1] == ["monitor"]:
            from .bus.monitor import main as monitor_main
            monitor_main(argv[1:])
            sys.exit(0)
        if argv[:1] == ["bench"]:
            from .measure.bench import main as bench_main
            sys.exit(bench_main(argv[1:]))
        args = build_parser().parse_args(argv)
        logging.basicConfig(level=getattr(logging, args.log_level.upper()),
                            format="gcs: %(levelname)s: %(message)s", stream=sys.stderr)
        if args.sitl is None and not args.connect:
            raise UsageError("give --sitl N or --connect URL")
        os.environ.setdefault("MAVLINK20", "1")
        report = fly(options_from_args(args))
    except UsageError as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except GcsConfigError as exc:
        print(f"gcs: error: {_flag(exc.field)} = {exc.value!r}: expected {exc.expected}",
              file=sys.stderr)
        sys.exit(2)
    except GcsError as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("gcs: interrupted", file=sys.stderr)
        sys.exit(130)
    if args.json:
        print(summary_json(report.summary))
    else:
        print_summary(report.summary)
    sys.exit(0 if report.flew else 1)
