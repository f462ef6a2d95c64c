"""One BLAS thread in the bridge.

The bridge is one asyncio loop; its only matrix products are the weight network's
forward pass (``planner.network.WeightModel.forward``, (N, 30) @ (30, 30)). OpenBLAS
splits those over every core, and on a machine whose other core runs the simulator (or
anything) the threads wait for each other: at 1000 vehicles the forward pass took 32 ms
with 2 threads on a busy 2-core machine and 5.4 ms with one. The bridge
therefore asks the OpenBLAS that numpy loaded for one thread (as ``threadpoolctl`` would,
through its ``*_set_num_threads`` entry point); where that library or symbol is not
found nothing changes. ``OPENBLAS_NUM_THREADS`` set by the user is left alone.
"""

from __future__ import annotations

import ctypes
import os

__all__ = ["single_blas_thread"]

_SYMBOLS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_", "openblas_set_num_threads")


def single_blas_thread() -> bool:
    """Set numpy's OpenBLAS to one thread; True if it was found and set."""
    if os.environ.get("OPENBLAS_NUM_THREADS"):
        return False
    import numpy as np  # noqa: F401  (loads the library)
    try:
        with open("/proc/self/maps") as f:
            paths = {ln.split()[-1] for ln in f if "openblas" in ln.lower() and "/" in ln}
    except OSError:
        return False
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SYMBOLS:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.argtypes = [ctypes.c_int]
                fn(1)
                return True
    return False
