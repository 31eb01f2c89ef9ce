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


class ThreadChooser:
    """Picks, frame by frame, the thread count that runs the EDEM substeps faster now.

    Which is faster follows the awake set and the machine's load, not the core count alone:
    on the 2-core VM, quiet, 2 threads took 0.51-0.83x the time of 1 from 128 to 16384
    awake elements, while with another process on a core they took up to 20x. So every
    ``period`` frames the first ``probe_fraction`` of a frame's substeps run with the other
    count and as many again with the current one, each a call of its own (``plan``), and
    ``report`` compares the two (equal calls pay the same fixed cost per call, which a
    100-substep probe against the 400 after it did not: it kept 128 elements on 1 thread).
    A probe faster by ``margin`` switches; a probe that loses doubles the period (up to
    ``max_period``), so a count that stalls under load is tried rarely. Results do not
    depend on it: the kernels give the same state for any thread count, and a frame split
    into calls equals one call (both tested).
    """

    def __init__(self, counts=(1, 2), start: int | None = None, period: int = 8, max_period: int = 512,
                 probe_fraction: float = 0.2, margin: float = 0.1):
        if len(counts) != 2 or counts[0] == counts[1] or min(counts) < 1:
            raise ValueError(f"counts must be two different thread counts >= 1, got {counts!r}")
        self.counts = tuple(int(c) for c in counts)
        self.current = self.counts[0] if start is None else int(start)
        if self.current not in self.counts:
            raise ValueError(f"start must be one of {self.counts}, got {start!r}")
        self.base_period = self.period = int(period)
        self.max_period = int(max_period)
        self.probe_fraction = float(probe_fraction)
        self.margin = float(margin)
        self.countdown = 1           # frame 0 pays the first call's set-up: probe on frame 1
        self.switches = 0

    @property
    def other(self) -> int:
        return self.counts[1] if self.current == self.counts[0] else self.counts[0]

    def plan(self, nsteps: int) -> list[tuple[int, int]]:
        """[(threads, substeps), ...] for a frame of ``nsteps`` substeps, in order."""
        k = int(nsteps * self.probe_fraction)
        if self.countdown > 0 or k < 1 or nsteps < 2 * k:
            self.countdown -= 1
            return [(self.current, nsteps)]
        plan = [(self.other, k), (self.current, k)]
        return plan + [(self.current, nsteps - 2 * k)] if nsteps > 2 * k else plan

    def report(self, parts: list[tuple[int, int, float]]) -> None:
        """The frame's [(threads, substeps, seconds), ...] as planned."""
        if len(parts) < 2:
            return
        (t_probe, n_probe, s_probe), (_t, n_ref, s_ref) = parts[:2]
        if s_probe / n_probe < (1.0 - self.margin) * s_ref / n_ref:
            self.current = t_probe
            self.switches += 1
            self.period = self.base_period
        else:
            self.period = min(2 * self.period, self.max_period)
        self.countdown = self.period
