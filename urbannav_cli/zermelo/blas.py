"""Run OpenBLAS single-threaded while SLSQP solves many tiny problems.

scipy's SLSQP calls BLAS on 25×25 matrices; with OpenBLAS's thread pool on a busy 2-core machine
each call costs ~10 ms of spinning instead of ~0.1 ms (measured: 0.43 s vs 0.005 s for one solve).
We parallelise over plans instead, so BLAS is pinned to one thread for the duration.
"""

from __future__ import annotations

import contextlib
import ctypes
from typing import Iterator

_SYMBOLS = [  # (getter, setter) across numpy's and scipy's bundled OpenBLAS builds
    ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
    ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
    ("openblas_get_num_threads", "openblas_set_num_threads"),
]


def _loaded_openblas() -> list[tuple]:
    """(get, set) ctypes functions of every OpenBLAS loaded in this process (Linux; else [])."""
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line.lower() and line.rstrip().endswith(".so")}
    except OSError:
        return []
    found = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get_name, set_name in _SYMBOLS:
            if hasattr(lib, get_name) and hasattr(lib, set_name):
                found.append((getattr(lib, get_name), getattr(lib, set_name)))
                break
    return found


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Inside the block every loaded OpenBLAS uses one thread; restored afterwards."""
    import scipy.optimize  # noqa: F401 - make sure scipy's OpenBLAS is loaded before we look

    libs = _loaded_openblas()
    previous = [get() for get, _ in libs]
    for _, set_threads in libs:
        set_threads(1)
    try:
        yield
    finally:
        for (_, set_threads), n in zip(libs, previous):
            set_threads(n)
