"""Neighbour search: the uniform grid (counting sort by cell, 27-cell search) and the
candidate (Verlet) lists built from it, with the local refresh of the rows of elements
that moved and the brute-force check of the lists used by tests."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .scheduler import BALANCE_ELEMENTS

# local_refresh (candidate lists): when an element has moved more than skin/2, every
# element that has moved more than REFRESH_FRACTION * skin/2 gets a new row, so the
# elements about to cross do not each need a refresh of their own a step later. Any
# fraction in (0, 1] is correct; 0.6 gave the cheapest refreshes on the impact scenes.
REFRESH_FRACTION = 0.6


# ------------------------------------------------------------------ uniform grid
@njit(cache=True)
def grid_params(pos, use, h_min, max_cells):
    """Axis-aligned grid over the elements with use[i] != 0: cell size h >= h_min
    (enlarged only if the box would need more than max_cells cells). Returns
    (ok, lo (3,), h, dims (3,) int64); ok False when a used position is not finite."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    n = pos.shape[0]
    for i in range(n):
        if use[i]:
            for a in range(3):
                v = pos[i, a]
                if not np.isfinite(v):
                    return False, lo, h_min, np.zeros(3, np.int64)
                if v < lo[a]:
                    lo[a] = v
                if v > hi[a]:
                    hi[a] = v
    h, dims = _grid_dims(lo, hi, h_min, max_cells)
    return True, lo, h, dims


@njit(cache=True)
def _grid_dims(lo, hi, h_min, max_cells):
    """(h, dims) of a grid over the box lo..hi (lo set to 0 when the box is empty)."""
    dims = np.ones(3, np.int64)
    if not np.isfinite(lo[0]):
        lo[:] = 0.0
        return h_min, dims
    h = h_min
    while True:
        tot = 1
        for a in range(3):
            dims[a] = int((hi[a] - lo[a]) / h) + 1
            tot *= dims[a]
        if tot <= max_cells:
            break
        h *= 1.5
    return h, dims


@njit(cache=True, inline="always")
def _cell_of(x, y, z, lo, h, dims):
    cx = int((x - lo[0]) / h)
    cy = int((y - lo[1]) / h)
    cz = int((z - lo[2]) / h)
    cx = min(max(cx, 0), dims[0] - 1)
    cy = min(max(cy, 0), dims[1] - 1)
    cz = min(max(cz, 0), dims[2] - 1)
    return cx, cy, cz


@njit(cache=True)
def grid_build(pos, use, lo, h, dims, cell_start, cell_elems, elem_cell):
    """Counting sort of the used elements by cell; stable (index order within a cell).
    cell_start needs >= ncell + 1 entries, cell_elems and elem_cell >= n. Returns the
    number of binned elements."""
    n = pos.shape[0]
    ncell = dims[0] * dims[1] * dims[2]
    for c in range(ncell + 1):
        cell_start[c] = 0
    for i in range(n):
        if use[i]:
            cx, cy, cz = _cell_of(pos[i, 0], pos[i, 1], pos[i, 2], lo, h, dims)
            c = (cz * dims[1] + cy) * dims[0] + cx
            elem_cell[i] = c
            cell_start[c + 1] += 1
        else:
            elem_cell[i] = -1
    for c in range(ncell):
        cell_start[c + 1] += cell_start[c]
    m = cell_start[ncell]
    # descending scatter keeps index order within a cell and needs no scratch array:
    # afterwards cell_start[c + 1] holds the start of cell c; shift it back.
    for i in range(n - 1, -1, -1):
        c = elem_cell[i]
        if c >= 0:
            cell_start[c + 1] -= 1
            cell_elems[cell_start[c + 1]] = i
    for c in range(ncell):
        cell_start[c] = cell_start[c + 1]
    cell_start[ncell] = m
    return m


@njit(cache=True)
def grid_build_list(pos, sel, m, h_min, max_cells, cell_start, cell_elems, elem_cell):
    """grid_params + grid_build of the elements sel[:m] only (ascending indices; their
    positions finite), for a grid over part of the scene (activity.near_elements): the
    same cells and in-cell order as grid_build of a mask of them on the same grid.
    cell_start is replaced by a larger array when needed. Returns (lo, h, dims, cell_start)."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for k in range(m):
        i = sel[k]
        for a in range(3):
            v = pos[i, a]
            if v < lo[a]:
                lo[a] = v
            if v > hi[a]:
                hi[a] = v
    h, dims = _grid_dims(lo, hi, h_min, max_cells)
    ncell = dims[0] * dims[1] * dims[2]
    if ncell + 1 > cell_start.shape[0]:
        cell_start = np.zeros(2 * ncell + 1, np.int64)
    for c in range(ncell + 1):
        cell_start[c] = 0
    for k in range(m):      # elem_cell[k]: the cell of sel[k]
        i = sel[k]
        cx, cy, cz = _cell_of(pos[i, 0], pos[i, 1], pos[i, 2], lo, h, dims)
        c = (cz * dims[1] + cy) * dims[0] + cx
        elem_cell[k] = c
        cell_start[c + 1] += 1
    for c in range(ncell):
        cell_start[c + 1] += cell_start[c]
    for k in range(m - 1, -1, -1):      # as grid_build: descending scatter, then shift back
        c = elem_cell[k]
        cell_start[c + 1] -= 1
        cell_elems[cell_start[c + 1]] = sel[k]
    for c in range(ncell):
        cell_start[c] = cell_start[c + 1]
    cell_start[ncell] = m
    return lo, h, dims, cell_start


@njit(cache=True, parallel=True)
def grid_pairs_count(pos, radius, use, lo, h, dims, cell_start, cell_elems, counts):
    """Number of contact partners (distance < r_i + r_j) of each used element found by
    the 27-cell search; the same loop the force kernel uses (for tests)."""
    n = pos.shape[0]
    for i in prange(n):
        counts[i] = 0
        if not use[i]:
            continue
        cx, cy, cz = _cell_of(pos[i, 0], pos[i, 1], pos[i, 2], lo, h, dims)
        c = 0
        for oz in range(-1, 2):
            z = cz + oz
            if z < 0 or z >= dims[2]:
                continue
            for oy in range(-1, 2):
                y = cy + oy
                if y < 0 or y >= dims[1]:
                    continue
                for ox in range(-1, 2):
                    x = cx + ox
                    if x < 0 or x >= dims[0]:
                        continue
                    cell = (z * dims[1] + y) * dims[0] + x
                    for q in range(cell_start[cell], cell_start[cell + 1]):
                        j = cell_elems[q]
                        if j == i:
                            continue
                        dx = pos[j, 0] - pos[i, 0]
                        dy = pos[j, 1] - pos[i, 1]
                        dz = pos[j, 2] - pos[i, 2]
                        rs = radius[i] + radius[j]
                        if dx * dx + dy * dy + dz * dz < rs * rs:
                            c += 1
        counts[i] = c


@njit(cache=True, parallel=True)
def relax_displacements(pos, radius, lo, h, dims, cell_start, cell_elems, out, max_overlap, relax):
    """Packing relaxation (Sect. 3.1.1 step 3, contact force only): each element moves by
    ``relax`` times every overlap along the contact normal (the overdamped limit of the
    linear contact spring, velocity = force / damping; relax = 0.5 would separate an
    isolated pair in one step, smaller values avoid the jitter of many simultaneous
    contacts). Writes displacements to out; max_overlap[i] = largest overlap of i (m)."""
    n = pos.shape[0]
    for i in prange(n):
        cx, cy, cz = _cell_of(pos[i, 0], pos[i, 1], pos[i, 2], lo, h, dims)
        ux = 0.0
        uy = 0.0
        uz = 0.0
        mo = 0.0
        for oz in range(-1, 2):
            z = cz + oz
            if z < 0 or z >= dims[2]:
                continue
            for oy in range(-1, 2):
                y = cy + oy
                if y < 0 or y >= dims[1]:
                    continue
                for ox in range(-1, 2):
                    x = cx + ox
                    if x < 0 or x >= dims[0]:
                        continue
                    cell = (z * dims[1] + y) * dims[0] + x
                    for q in range(cell_start[cell], cell_start[cell + 1]):
                        j = cell_elems[q]
                        if j == i:
                            continue
                        dx = pos[i, 0] - pos[j, 0]
                        dy = pos[i, 1] - pos[j, 1]
                        dz = pos[i, 2] - pos[j, 2]
                        rs = radius[i] + radius[j]
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 < rs * rs:
                            d = np.sqrt(d2)
                            ov = rs - d
                            if ov > mo:
                                mo = ov
                            if d > 1e-12 * rs:
                                s = relax * ov / d
                                ux += s * dx
                                uy += s * dy
                                uz += s * dz
                            else:
                                # coincident centres: separate along a fixed, index-ordered axis
                                sg = relax * ov if i > j else -relax * ov
                                ux += sg
        out[i, 0] = ux
        out[i, 1] = uy
        out[i, 2] = uz
        max_overlap[i] = mo


# ------------------------------------------------------------------ candidate (Verlet) lists
@njit(cache=True, inline="always")
def _nbr_scan(i, pos, radius, skin, grid, bonds, mark, w, stride, nbr_idx, extend, ext):
    """Candidates of element i (see nbr_build) written in the row of stride slots from
    slot w on; returns how many there are (more than stride - 1: the row overflowed).
    extend (a literal bool, folded by the compiler): the range to candidate j is widened
    by ext[j] (m), see local_refresh_moved.
    mark (n,) uint8 must be 0 everywhere and is left so. The writes are unconditional
    (the slot index only advances on a hit, clamped to the row's last slot, which is
    scratch): a branch on the distance test here cost as much as the whole scan.
    grid = (lo, h, dims, cell_start, cell_elems) (bundles.Grid), bonds = (sp_ptr, sp_other,
    sp_idx, intact) (bundles.Bonds)."""
    lo, h, dims, cell_start, cell_elems = grid
    sp_ptr, sp_other, sp_idx, intact = bonds
    d0 = dims[0]
    d1 = dims[1]
    d2 = dims[2]
    xi = pos[i, 0]
    yi = pos[i, 1]
    zi = pos[i, 2]
    ri = radius[i] + skin
    cx, cy, cz = _cell_of(xi, yi, zi, lo, h, dims)
    x0 = max(cx - 1, 0)
    x1 = min(cx + 1, d0 - 1)
    for qq in range(sp_ptr[i], sp_ptr[i + 1]):
        mark[sp_other[qq]] = intact[sp_idx[qq]]
    c = 0
    last = stride - 1
    for z in range(max(cz - 1, 0), min(cz + 1, d2 - 1) + 1):
        for y in range(max(cy - 1, 0), min(cy + 1, d1 - 1) + 1):
            row = (z * d1 + y) * d0
            for q in range(cell_start[row + x0], cell_start[row + x1 + 1]):
                j = cell_elems[q]
                dx = pos[j, 0] - xi
                dy = pos[j, 1] - yi
                dz = pos[j, 2] - zi
                rs = ri + radius[j]
                if extend:
                    rs += ext[j]
                hit = (dx * dx + dy * dy + dz * dz < rs * rs) and j != i and mark[j] == 0
                nbr_idx[w + min(c, last)] = j
                c += 1 if hit else 0
    for qq in range(sp_ptr[i], sp_ptr[i + 1]):
        mark[sp_other[qq]] = 0
    return c


@njit(cache=True, parallel=True)
def nbr_build(pos, radius, use, skin, grid, bonds, counts, stride, nbr_idx, marks):
    """Candidate list from the 27-cell search: for each used element i, the used j != i with
    |x_i - x_j| < r_i + r_j + skin that are not joined to i by an intact pore spring (their
    contact is the spring's; a spring that breaks later adds its pair, see
    _row_append), in the fixed grid order (cells z, y, x; index order in a cell), in row i
    of fixed width stride: nbr_idx[i * stride : i * stride + counts[i]] (n * stride
    entries; the last slot of a row is scratch). Returns the largest count: above
    stride - 1 the rows overflowed (their tails are lost) and the caller must build again
    with wider rows. Leaving the bonded pairs out (97 % of the candidates of a standing
    wall) saves the element pass a test per candidate.
    The three cells x-1..x+1 of a grid row are adjacent in cell order, so each of the 9
    rows is one contiguous run of cell_elems (same order as cell by cell). Bonded pairs
    are found with a scratch row of marks (C, n) uint8, all 0, one row per chunk of
    elements: element i's intact springs are marked, its candidates read the mark, the
    marks are cleared (cheaper than a search of i's springs per candidate). One pass into
    fixed rows, not count, prefix sum and fill: the scan runs once.
    grid = (lo, h, dims, cell_start, cell_elems) (bundles.Grid), bonds = (sp_ptr, sp_other,
    sp_idx, intact) (bundles.Bonds)."""
    n = pos.shape[0]
    nch = marks.shape[0]
    cmax = np.zeros(nch, np.int64)
    for ch in prange(nch):
        mark = marks[ch]
        m = 0
        for i in range(ch * n // nch, (ch + 1) * n // nch):
            c = 0
            if use[i]:
                c = _nbr_scan(i, pos, radius, skin, grid, bonds, mark, i * stride, stride, nbr_idx, False, radius)
            counts[i] = c
            if c > m:
                m = c
        cmax[ch] = m
    return cmax.max()


@njit(cache=True, parallel=True)
def _refresh_rows(moved, pos, radius, skin, grid, bonds, marks, stride, nbr_idx, ext, found):
    """New rows of the elements in moved (see local_refresh_moved), in parallel: each writes
    only its own row; found[k] = the count of moved[k]'s row."""
    nm = moved.shape[0]
    nch = marks.shape[0]
    for ch in prange(nch):
        mark = marks[ch]
        for k in range(ch * nm // nch, (ch + 1) * nm // nch):
            m = moved[k]
            found[k] = _nbr_scan(m, pos, radius, skin, grid, bonds, mark, m * stride, stride, nbr_idx, True, ext)


@njit(cache=True)
def moved_elements(use, disp2, refresh2, el_live):
    """The used elements with disp2 > refresh2 (or not finite), ascending: the set M of
    local_refresh. el_live (sleeping: the live count per chunk of BALANCE_ELEMENTS
    elements, activity.py) skips the chunks with no element awake, which do not move;
    empty: all chunks."""
    n = use.shape[0]
    nch = (n + BALANCE_ELEMENTS - 1) // BALANCE_ELEMENTS
    nm = 0
    for ch in range(nch):
        if el_live.shape[0] == 0 or el_live[ch] > 0:
            for i in range(ch * BALANCE_ELEMENTS, min((ch + 1) * BALANCE_ELEMENTS, n)):
                if use[i] and not (disp2[i] <= refresh2):
                    nm += 1
    moved = np.empty(nm, np.int64)
    nm = 0
    for ch in range(nch):
        if el_live.shape[0] == 0 or el_live[ch] > 0:
            for i in range(ch * BALANCE_ELEMENTS, min((ch + 1) * BALANCE_ELEMENTS, n)):
                if use[i] and not (disp2[i] <= refresh2):
                    moved[nm] = i
                    nm += 1
    return moved


@njit(cache=True)
def local_refresh(pos, radius, use, skin, refresh2, grid, bonds, marks, cand, disp2, pos_ref):
    """local_refresh_moved of every used element that moved more than sqrt(refresh2)."""
    return local_refresh_moved(moved_elements(use, disp2, refresh2, np.zeros(0, np.int64)), pos, radius, skin,
                               grid, bonds, marks, cand, disp2, pos_ref, np.zeros(0, np.int64), np.zeros(0))


@njit(cache=True)
def local_refresh_moved(moved, pos, radius, skin, grid, bonds, marks, cand, disp2, pos_ref, binned, ext):
    """Update the candidate lists for the elements in moved, those that moved more than
    sqrt(refresh2) (at most skin/2; see REFRESH_FRACTION) since their reference position
    (the set M, disp2 > refresh2: moved_elements), instead of rebuilding all.
    The grid (lo, h, dims, cell_start, cell_elems) must bin the current positions of
    every element within h of one in M, with h >= largest 2 r + 1.5 skin. The new rows
    are found in parallel (marks: (C, n) uint8 scratch, all 0), the appends are made
    serially in element order: deterministic.

    Each m in M gets pos_ref = pos (disp2 = 0) and a new row from the 27-cell search with
    the range to j widened by e_j = |x_j - pos_ref_j| (< skin/2 for j outside M); m is
    appended to the row of every j found there, unless it is in it already.
    Why no contact is missed (the skin argument, per pair): a pair (i, j) left out when
    i's row was last built at time t_b had |x_i - x_j| >= r_i + r_j + skin + e_j(t_b).
    Until i or j is refreshed again, i moves less than skin/2 from x_i(t_b) and j less
    than skin/2 + e_j(t_b) from x_j(t_b), so they stay apart. (An element left out of M
    with disp2 above refresh2 but below skin^2/4, as a sleeping one, is covered by the
    same argument.) Rows only grow between full builds (stale entries cost a distance test).
    grid, bonds: as nbr_build's; cand = (counts, stride, nbr_idx) (bundles.Candidates).
    binned: the elements the grid bins when it bins only part of the scene (grid_build_list),
    ext (n,) scratch for their e_j; both empty: the grid bins every used element (e_j of all).
    Returns False when a row would overflow: the caller then rebuilds everything."""
    counts, stride, nbr_idx = cand
    nm = moved.shape[0]
    for m in moved:
        for c in range(3):
            pos_ref[m, c] = pos[m, c]
        disp2[m] = 0.0
    if ext.shape[0] == 0:
        ext = np.sqrt(disp2)
    else:
        for j in binned:      # the search reads e_j of binned elements only
            ext[j] = np.sqrt(disp2[j])
    found = np.empty(nm, np.int64)
    _refresh_rows(moved, pos, radius, skin, grid, bonds, marks, stride, nbr_idx, ext, found)
    for k in range(nm):
        if found[k] > stride - 1:
            return False
        counts[moved[k]] = found[k]
    for k in range(nm):
        m = moved[k]
        w = m * stride
        for q in range(w, w + found[k]):
            if not _row_append(nbr_idx[q], m, counts, stride, nbr_idx):
                return False
    return True


@njit(cache=True, inline="always")
def _row_put(w, c, j, stride, nbr_idx):
    """Put j in the candidate row at nbr_idx[w:] holding c entries, unless it is there.
    The row's new count, or -1 if the row is full (stride - 1 entries)."""
    for k in range(w, w + c):
        if nbr_idx[k] == j:
            return c
    if c >= stride - 1:
        return -1
    nbr_idx[w + c] = j
    return c + 1


@njit(cache=True, inline="always")
def _row_append(i, j, counts, stride, nbr_idx):
    """Put j in i's candidate row unless it is there. False if the row is full."""
    c = _row_put(i * stride, counts[i], j, stride, nbr_idx)
    if c < 0:
        return False
    counts[i] = c
    return True


@njit(cache=True, inline="always")
def _pending_pairs(i, c, stride, nbr_idx, sp_ptr, sp_code, sp_broke, sp_other):
    """Element i's candidate row of c entries with the other ends of i's springs that
    broke in this substep (sp_broke) put after them in CSR order, as _row_append would
    (none twice, none already there, what fits): the new length, not stored in counts."""
    w = i * stride
    for q in range(sp_ptr[i], sp_ptr[i + 1]):
        if sp_broke[sp_code[q] >> 1]:
            c2 = _row_put(w, c, sp_other[q], stride, nbr_idx)
            if c2 < 0:
                break
            c = c2
    return c


@njit(cache=True)
def verify_candidates(pos, radius, use, sp_ptr, sp_other, sp_idx, intact, counts, stride, nbr_idx):
    """Brute force, O(n^2): the number of pairs of used elements in contact (closer than
    r_i + r_j) and not joined by an intact pore spring that are missing from either one's
    candidate row. 0 when the lists are right. For tests (run_substeps's verify_lists)."""
    n = pos.shape[0]
    miss = 0
    bonded = np.zeros(n, np.uint8)
    for i in range(n):
        if not use[i]:
            continue
        for qq in range(sp_ptr[i], sp_ptr[i + 1]):
            bonded[sp_other[qq]] = intact[sp_idx[qq]]
        for j in range(i + 1, n):
            if not use[j] or bonded[j]:
                continue
            d2 = (pos[j, 0] - pos[i, 0]) ** 2 + (pos[j, 1] - pos[i, 1]) ** 2 + (pos[j, 2] - pos[i, 2]) ** 2
            rs = radius[i] + radius[j]
            if d2 >= rs * rs:
                continue
            for a, b in ((i, j), (j, i)):
                found = False
                for k in range(a * stride, a * stride + counts[a]):
                    if nbr_idx[k] == b:
                        found = True
                        break
                if not found:
                    miss += 1
        for qq in range(sp_ptr[i], sp_ptr[i + 1]):
            bonded[sp_other[qq]] = 0
    return miss


@njit(cache=True)
def _grid(pos, use, h_min, max_cells, cell_start, cell_elems, elem_cell):
    """grid_params + grid_build of the used elements' current positions; cell_start is
    replaced by a larger array when the grid needs more cells. Returns (ok, lo, h, dims,
    cell_start); ok False when a position is not finite."""
    ok, lo, h, dims = grid_params(pos, use, h_min, max_cells)
    if ok:
        ncell = dims[0] * dims[1] * dims[2]
        if ncell + 1 > cell_start.shape[0]:
            cell_start = np.zeros(2 * ncell + 1, np.int64)
        grid_build(pos, use, lo, h, dims, cell_start, cell_elems, elem_cell)
    return ok, lo, h, dims, cell_start
