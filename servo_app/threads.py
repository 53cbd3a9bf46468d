"""One thread for the numerical libraries (BLAS, OpenMP) unless the user chose otherwise.

On a small machine shared with a 1 kHz control thread, OpenBLAS's default of one
thread per core makes small matrix work slower, not faster: the threads
oversubscribe the cores (the same frame's segmentation took from 8 ms to 2 s,
and a steady 50-60 ms with one thread). The libraries read these variables when
they load, so :func:`pin_numeric_threads` must run before ``numpy`` is imported;
the CLI and the test suite call it first thing. A variable that is already set
is left alone.
"""

from __future__ import annotations

import os
import sys

#: The environment variables of OpenMP, OpenBLAS, MKL and numexpr thread pools.
THREAD_VARS: tuple[str, ...] = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


def pin_numeric_threads(threads: int = 1) -> bool:
    """Set each unset ``THREAD_VARS`` to ``threads``; False if numpy was loaded already (too late)."""
    for var in THREAD_VARS:
        os.environ.setdefault(var, str(int(threads)))
    return "numpy" not in sys.modules
