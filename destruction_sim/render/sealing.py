"""Interior faces that cannot be seen, judged from the vertices as drawn.

Contract
--------
``sealed_within(x, cluster, n_clusters, elems, active, view, faces)`` -> (F,) bool: the faces
whose every vertex is *closed*: all copies of the geometric vertex (``cluster``, as in
``Renderer``) lie within ``tol_px`` pixels of each other (the diagonal of their bounding box,
measured at the nearest copy's depth) and every element sharing them is active, on a face whose
two cells are active. ``x`` (V, 3 or 4; xyz first) the vertex positions the cells are drawn with (the vertex
cache's), ``view`` = (eye (3,), unit forward (3,), focal length in pixels, tol_px), ``faces`` =
(vertex indices, first index and vertex count of each face, owner cell, neighbour cell or -1).

Why: the exact rule (``renderer.sealed_faces``) culls a face only while the eq. (8) weights of
all its vertices are full, so that the copies coincide bit for bit. Once a spring near it has
broken, a face stays drawn even where its cells still move as one piece and its copies differ
by a rounding step: on wall_ball that is half of the 36 k triangles drawn. Such a face is closed
on all sides to within ``tol_px``, so it shows at most through a sub-pixel gap. With ``tol_px``
0 the rule is positional and exact: it culls every face the weight rule culls (copies equal bit
for bit) and those whose copies happen to coincide as well.
``sealed_within_reference`` is the same rule in plain numpy (for the tests).
"""
from __future__ import annotations

import numpy as np
from numba import njit

NO_ELEMENT = np.uint32(0xFFFFFFFF)

__all__ = ["sealed_within", "sealed_within_reference"]


@njit(cache=True, nogil=True)
def sealed_within(x, cluster, n_clusters, elems, active, view, faces):
    eye, fwd, f_px, tol_px = view
    fvi, fstart, fcount, owner, nb = faces
    lo = np.full((n_clusters, 3), np.inf)
    hi = np.full((n_clusters, 3), -np.inf)
    near = np.full(n_clusters, np.inf)
    closed = np.ones(n_clusters, np.bool_)
    for v in range(x.shape[0]):
        c = cluster[v]
        d = 0.0
        for k in range(3):
            xk = np.float64(x[v, k])
            lo[c, k] = min(lo[c, k], xk)
            hi[c, k] = max(hi[c, k], xk)
            d += (xk - eye[k]) * fwd[k]
        near[c] = min(near[c], max(d, 1e-3))
        for s in range(4):
            e = elems[v, s]
            if e != NO_ELEMENT and not active[e]:
                closed[c] = False
    for c in range(n_clusters):
        spread2 = 0.0
        for k in range(3):
            spread2 += (hi[c, k] - lo[c, k]) ** 2
        lim = tol_px * near[c] / f_px
        if not spread2 <= lim * lim:
            closed[c] = False
    out = np.zeros(owner.shape[0], np.bool_)
    for f in range(owner.shape[0]):
        n = nb[f]
        if n < 0 or fcount[f] == 0 or not active[owner[f]] or not active[n]:
            continue
        ok = True
        for j in range(fstart[f], fstart[f] + fcount[f]):
            if not closed[cluster[fvi[j]]]:
                ok = False
                break
        out[f] = ok
    return out


def sealed_within_reference(x, cluster, elems, active, view, faces) -> np.ndarray:
    """``sealed_within`` in numpy: the same rule, array by array."""
    eye, fwd, f_px, tol_px = view
    fvi, fstart, fcount, owner, nb = faces
    x = np.asarray(x, np.float64)[:, :3]
    m = int(cluster.max()) + 1
    lo = np.full((m, 3), np.inf)
    hi = np.full((m, 3), -np.inf)
    np.minimum.at(lo, cluster, x)
    np.maximum.at(hi, cluster, x)
    near = np.full(m, np.inf)
    np.minimum.at(near, cluster, np.maximum((x - eye) @ fwd, 1e-3))
    used = elems != NO_ELEMENT
    act_v = np.all(active[np.where(used, elems, 0).astype(np.int64)] | ~used, axis=1)
    closed = np.ones(m, bool)
    np.logical_and.at(closed, cluster, act_v)
    closed &= np.sum((hi - lo) ** 2, axis=1) <= (tol_px * near / f_px) ** 2
    out = np.zeros(len(owner), bool)
    for f in range(len(owner)):
        if nb[f] < 0 or fcount[f] == 0 or not active[owner[f]] or not active[nb[f]]:
            continue
        out[f] = bool(closed[cluster[fvi[fstart[f]:fstart[f] + fcount[f]]]].all())
    return out
