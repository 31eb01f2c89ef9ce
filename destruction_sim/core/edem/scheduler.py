"""The load balance of the parallel passes: shares of chunks per thread, claimed at run
time (see the comment below). Which thread runs which chunk never changes a result."""

from __future__ import annotations

import numpy as np
from numba import njit

from .intrinsics import _fetch_add


# ------------------------------------------------------------------ load balance of the parallel passes
# spring_pass and element_pass hand out their work in chunks: each thread first takes the
# chunks of its own contiguous share, in order (the share numba's static split would give
# it, so the rows one pass writes are mostly read by the same core in the next), then
# helps with what is left of the other shares. numba's OpenMP backend splits a prange
# statically, so on cores running at different speeds (shared machines) a slower thread
# finishes last while the others wait. Which thread gets which chunk changes nothing in
# the results: every chunk writes only its own rows and elements, and the counts summed
# over chunks are integers.
# The loops over a chunk run on an unsigned index (np.uint64 range bounds): numba indexes
# arrays with a signed index through a negative-index fix-up, which costs in the element
# pass's inner loops.
BALANCE_SPRING_BLOCKS = 32     # spring_pass: blocks of SPRING_LANES springs per chunk
BALANCE_ELEMENTS = 32          # element_pass: elements per chunk
# fused_pass: elements per chunk (its spring part: the springs whose end a is in the
# chunk). Larger than element_pass's: the sweep gains from fewer, longer runs of each
# part (code, prefetch streams); 256 was the fastest of 32 ... 1024 on the standing slab.
FUSE_ELEMENTS = 256
# EdemSim gives run_substeps fused_pass's plan from this many elements on: below it the
# state and the spring rows fit a cache anyway, and the coarser chunks balance two
# threads worse (docs/paper_notes.md has the measurements).
FUSE_MIN_ELEMENTS = 16384
PART_STRIDE = 16               # int64 slots from one share to the next: 128 bytes, so no two shares
                               # touch one 64-byte line whatever the alignment of the array


@njit(cache=True)
def _shares(nchunks, nth):
    """Scheduler state for nth threads over nchunks chunks, PART_STRIDE slots per share p:
    slot PART_STRIDE p holds the next chunk of share p, which owns chunks
    [p nchunks / nth, (p + 1) nchunks / nth); slot PART_STRIDE p + 3 the share thread p
    takes from now; slots + 1, + 2 and + 4 are free for the thread's counts."""
    ctr = np.zeros(PART_STRIDE * nth, np.int64)
    for p in range(nth):
        ctr[PART_STRIDE * p] = p * nchunks // nth
        ctr[PART_STRIDE * p + 3] = p
    return ctr


@njit(cache=True, inline="always")
def _share_sum(ctr, nth, k):
    """Sum over the shares of the per-thread count kept in slot k of each share's slots."""
    tot = 0
    for p in range(nth):
        tot += ctr[PART_STRIDE * p + k]
    return tot


@njit(cache=True)
def _claim(ctr, t, nth, nchunks):
    """The next chunk for thread t (its own share first, then what is left of the others,
    in turn), or -1 when no share has chunks left. Each chunk goes to exactly one claim.
    The share thread t takes from lives in ctr, not in a variable of the prange body:
    numba's parfor lowering does not keep such a variable per thread reliably."""
    p = ctr[PART_STRIDE * t + 3]
    while True:
        c = _fetch_add(ctr, PART_STRIDE * p, 1)
        if c < (p + 1) * nchunks // nth:
            ctr[PART_STRIDE * t + 3] = p
            return c
        p = p + 1 if p + 1 < nth else 0
        if p == t:
            ctr[PART_STRIDE * t + 3] = p
            return -1


@njit(cache=True)
def _live_list(counts):
    """The chunks whose count is not 0, in order: with elements asleep the passes hand out
    only these (claiming each of a million elements' 32k chunks, to skip most, cost an
    atomic add apiece: ~0.65 ms a substep), and run_substeps keeps the list while the
    counts stay (scanning 32k + 44k counts each substep cost ~0.1 ms)."""
    k = 0
    for c in counts:
        if c != 0:
            k += 1
    out = np.empty(k, np.int64)
    k = 0
    for ch in range(counts.shape[0]):
        if counts[ch] != 0:
            out[k] = ch
            k += 1
    return out


@njit(cache=True)
def _chunk_ids_ok(ids, nchunks):
    """Every id in ids is a chunk of nchunks (the passes index with them unchecked)."""
    for c in ids:
        if c < 0 or c >= nchunks:
            return False
    return True
