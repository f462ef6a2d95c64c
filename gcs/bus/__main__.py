"""``python -m gcs.bus --router ...``: :func:`gcs.bus.router.main`."""

from .router import main

if __name__ == "__main__":
    main()
