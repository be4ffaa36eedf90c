"""One thread for numerics in every node: the BLAS and OpenMP pools limited to one thread.

numpy's OpenBLAS starts a worker per core that busy-waits between calls. In a loop process
under SCHED_FIFO that worker is a real-time thread that spins: it steals the period from
the loop and trips RLIMIT_RTTIME (SIGXCPU, measured: 5 drops in a 20 s run, 0.8 s of CPU in
9 s). The law's numerics are a few 2×2 solves, for which one thread is fastest anyway.
:func:`limit_numeric_threads` sets the pools' variables before numpy loads (the node
executables call it first) and, if numpy is loaded already, tells OpenBLAS directly.
ROS-free.
"""

from __future__ import annotations

import ctypes
import os
import re
import sys

__all__ = ["POOL_VARIABLES", "blas_threads", "limit_numeric_threads"]

POOL_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _openblas() -> list[tuple[ctypes.CDLL, str, str]]:
    """The OpenBLAS libraries mapped into this process, with their symbol prefix and suffix."""
    try:
        maps = open("/proc/self/maps").read()
    except OSError:                              # not Linux: nothing to find this way
        return []
    found = []
    for path in sorted(set(re.findall(r"(/\S*openblas\S*\.so\S*)", maps))):
        lib = ctypes.CDLL(path)
        for prefix, suffix in (("scipy_openblas_", "64_"), ("openblas_", "64_"), ("openblas_", "")):
            if hasattr(lib, f"{prefix}get_num_threads{suffix}"):
                found.append((lib, prefix, suffix))
                break
    return found


def limit_numeric_threads(threads: int = 1) -> None:
    """Limit the BLAS/OpenMP pools of this process (and of its children) to ``threads``."""
    for name in POOL_VARIABLES:
        os.environ[name] = str(threads)
    if "numpy" in sys.modules:                   # loaded already: its pool exists, resize it
        for lib, prefix, suffix in _openblas():
            getattr(lib, f"{prefix}set_num_threads{suffix}")(threads)


def blas_threads() -> int | None:
    """The number of threads of OpenBLAS's pool in this process (None: no OpenBLAS mapped)."""
    libs = _openblas()
    if not libs:
        return None
    return max(int(getattr(lib, f"{prefix}get_num_threads{suffix}")()) for lib, prefix, suffix in libs)
