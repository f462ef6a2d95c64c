"""``python -m gcs`` is ``gcs``."""

from .cli import main

main()
