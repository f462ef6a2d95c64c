"""``python -m sim``: the same as the ``flock-sim`` command."""

from .cli import main

raise SystemExit(main())
