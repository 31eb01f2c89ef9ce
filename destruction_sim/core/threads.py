"""How many numba threads the kernels use: one policy for the EDEM, debris and dust cores.

``auto_threads(requested)``: ``requested`` > 0 is taken (capped at numba's thread count);
0 = auto: all of numba's threads on machines with >= ``AUTO_MIN_CORES`` cores, 1 on
smaller ones. Why: on the 2-core VM a parallel region waits for a thread that another
process (or llvmpipe's rasteriser threads in the same process) has descheduled. Measured
here: 2048 elements of EDEM at 0.18 M element-substeps/s with 2 threads against 3.95 M
with 1 while another process used a core; a 2048-particle debris step 7 ms with 2 threads
under load (34 ns/particle at 1M); the in-process 8^3 dust step 156 ms next to the
renderer. The kernels give the same results for any thread count.
``numba.set_num_threads`` is per calling thread: set it where the kernels run.
"""
from __future__ import annotations

import os

import numba

AUTO_MIN_CORES = 4   # cores at least for auto to use every numba thread


def auto_threads(requested: int = 0) -> int:
    n = int(requested)
    if n < 0:
        raise ValueError(f"threads must be >= 0 (0 = auto), got {requested!r}")
    if n == 0:
        n = numba.config.NUMBA_NUM_THREADS if (os.cpu_count() or 1) >= AUTO_MIN_CORES else 1
    return max(1, min(n, numba.config.NUMBA_NUM_THREADS))
