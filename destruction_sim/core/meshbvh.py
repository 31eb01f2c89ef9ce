"""A bounding-volume hierarchy over a closed triangle mesh: closest points, signed
distance and self-intersection in O(log T) per query instead of O(T).

Contract
--------
``MeshBVH(vertices (V,3) float64, triangles (T,3) int64)`` builds, once, an axis-aligned
box tree (median split on the longest centroid axis, <= ``LEAF_SIZE`` triangles a leaf).

* ``query(points (N,3)) -> (closest (N,3), triangle (N,) int64, signed_distance (N,))``:
  the nearest surface point, the triangle it lies on, and the distance to it, negative
  inside. The sign is that of (p - closest) . n, with n the angle-weighted pseudo-normal
  of the closest feature (face, edge or vertex; Baerentzen & Aanaes 2005), which is exact
  for a closed, consistently outward-oriented 2-manifold mesh; points on the surface get
  distance 0 (inside).
* ``self_intersections() -> int``: the number of pairs of triangles with no common
  vertex whose interiors cross (an edge of one pierces the other). Coplanar overlaps and folds through a shared vertex are not detected.

The brute-force reference (every triangle per point, generalised winding number) is
``shapes._mesh_query``; the tests compare the two.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


def row_keys(rows):
    """One int64 per row of a small non-negative int array, equal iff the rows are: np.unique
    on them is much faster than np.unique(axis=0). Falls back to void rows on overflow."""
    rows = np.asarray(rows, dtype=np.int64)
    base = int(rows.max()) + 1 if rows.size else 1
    if base ** rows.shape[1] >= 2 ** 63:
        return np.ascontiguousarray(rows).view(np.dtype((np.void, 8 * rows.shape[1]))).ravel()
    k = np.zeros(len(rows), np.int64)
    for j in range(rows.shape[1]):
        k = k * base + rows[:, j]
    return k

LEAF_SIZE = 4
_STACK = 128


@njit(cache=True)
def _build(tlo, thi, cent, leaf_size):
    t = cent.shape[0]
    order = np.arange(t)
    m = 2 * t + 1           # every leaf holds >= 1 triangle
    nlo = np.empty((m, 3))
    nhi = np.empty((m, 3))
    left = np.full(m, -1, np.int64)
    start = np.zeros(m, np.int64)
    count = np.zeros(m, np.int64)
    stack = np.empty((_STACK, 3), np.int64)
    stack[0, 0], stack[0, 1], stack[0, 2] = 0, 0, t
    sp = 1
    nn = 1
    while sp > 0:
        sp -= 1
        node, s, e = stack[sp, 0], stack[sp, 1], stack[sp, 2]
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        clo = np.full(3, np.inf)
        chi = np.full(3, -np.inf)
        for k in range(s, e):
            i = order[k]
            for a in range(3):
                lo[a] = min(lo[a], tlo[i, a])
                hi[a] = max(hi[a], thi[i, a])
                clo[a] = min(clo[a], cent[i, a])
                chi[a] = max(chi[a], cent[i, a])
        nlo[node] = lo
        nhi[node] = hi
        start[node] = s
        count[node] = e - s
        if e - s <= leaf_size:
            continue
        ax = np.argmax(chi - clo)
        sub = order[s:e].copy()
        idx = np.argsort(cent[sub, ax], kind="mergesort")
        order[s:e] = sub[idx]
        mid = (s + e) // 2
        left[node] = nn
        stack[sp, 0], stack[sp, 1], stack[sp, 2] = nn, s, mid
        stack[sp + 1, 0], stack[sp + 1, 1], stack[sp + 1, 2] = nn + 1, mid, e
        sp += 2
        nn += 2
    return order, nlo[:nn].copy(), nhi[:nn].copy(), left[:nn].copy(), start[:nn].copy(), count[:nn].copy()


@njit(cache=True)
def _dot(ax, ay, az, bx, by, bz):
    return ax * bx + ay * by + az * bz


@njit(cache=True)
def closest_on_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """(x, y, z, feature) of the point of triangle (a, b, c) nearest to p; feature: 0 face,
    1/2/3 vertex a/b/c, 4/5/6 edge ab/bc/ca (Ericson, Real-Time Collision Detection, 5.1.5).
    Scalars only: nothing is allocated per triangle."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = _dot(abx, aby, abz, apx, apy, apz)
    d2 = _dot(acx, acy, acz, apx, apy, apz)
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az, 1
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = _dot(abx, aby, abz, bpx, bpy, bpz)
    d4 = _dot(acx, acy, acz, bpx, bpy, bpz)
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz, 2
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz, 4
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = _dot(abx, aby, abz, cpx, cpy, cpz)
    d6 = _dot(acx, acy, acz, cpx, cpy, cpz)
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz, 3
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz, 6
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz), 5
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w, 0


@njit(cache=True)
def _box_d2(px, py, pz, nlo, nhi, node):
    dx = max(nlo[node, 0] - px, 0.0, px - nhi[node, 0])
    dy = max(nlo[node, 1] - py, 0.0, py - nhi[node, 1])
    dz = max(nlo[node, 2] - pz, 0.0, pz - nhi[node, 2])
    return dx * dx + dy * dy + dz * dz


@njit(cache=True)
def _query_one(px, py, pz, tv, order, nlo, nhi, left, start, count, stack, hint):
    """(squared distance, triangle, feature, closest x, y, z) of one point; ``tv`` (T, 9):
    the corners of the triangles in leaf order; ``hint``: a leaf-order triangle index likely
    to be near (its distance bounds the search from the start), or -1."""
    stack[0] = 0
    sp = 1
    best = np.inf
    bk = 0
    bf = 0
    bx = by = bz = 0.0
    if hint >= 0:
        k = hint
        bx, by, bz, bf = closest_on_triangle(px, py, pz, tv[k, 0], tv[k, 1], tv[k, 2], tv[k, 3], tv[k, 4],
                                             tv[k, 5], tv[k, 6], tv[k, 7], tv[k, 8])
        best = (px - bx) ** 2 + (py - by) ** 2 + (pz - bz) ** 2
        bk = k
    while sp > 0:
        sp -= 1
        node = stack[sp]
        if _box_d2(px, py, pz, nlo, nhi, node) >= best:
            continue
        l = left[node]
        if l < 0:
            for k in range(start[node], start[node] + count[node]):
                if k == hint:
                    continue
                qx, qy, qz, f = closest_on_triangle(px, py, pz, tv[k, 0], tv[k, 1], tv[k, 2], tv[k, 3], tv[k, 4],
                                                    tv[k, 5], tv[k, 6], tv[k, 7], tv[k, 8])
                dd = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
                if dd < best:
                    best, bk, bf, bx, by, bz = dd, k, f, qx, qy, qz
        else:
            dl = _box_d2(px, py, pz, nlo, nhi, l)
            dr = _box_d2(px, py, pz, nlo, nhi, l + 1)
            # the nearer child is pushed last, so visited first
            if dl < dr:
                stack[sp] = l + 1
                stack[sp + 1] = l
            else:
                stack[sp] = l
                stack[sp + 1] = l + 1
            sp += 2
    return best, bk, bf, bx, by, bz


@njit(cache=True, parallel=True)
def _query(points, hints, tv, tris, order, nlo, nhi, left, start, count, fnormal, enormal, vnormal):
    n = points.shape[0]
    closest = np.empty((n, 3))
    tri_of = np.empty(n, np.int64)
    sd = np.empty(n)
    for i in prange(n):
        stack = np.empty(_STACK, np.int64)
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        best, bk, bf, bx, by, bz = _query_one(px, py, pz, tv, order, nlo, nhi, left, start, count, stack,
                                              hints[i])
        bt = order[bk]
        if bf == 0:
            nx, ny, nz = fnormal[bt, 0], fnormal[bt, 1], fnormal[bt, 2]
        elif bf <= 3:
            vi = tris[bt, bf - 1]
            nx, ny, nz = vnormal[vi, 0], vnormal[vi, 1], vnormal[vi, 2]
        else:
            nx, ny, nz = enormal[bt, bf - 4, 0], enormal[bt, bf - 4, 1], enormal[bt, bf - 4, 2]
        dist = np.sqrt(best)
        closest[i, 0], closest[i, 1], closest[i, 2] = bx, by, bz
        tri_of[i] = bt
        s = _dot(px - bx, py - by, pz - bz, nx, ny, nz)
        sd[i] = -dist if s < 0.0 or dist == 0.0 else dist
    return closest, tri_of, sd


@njit(cache=True)
def _segment_crosses(q0, q1, a, b, c, eps):
    e1 = b - a
    e2 = c - a
    dr = q1 - q0
    pv = np.cross(dr, e2)
    det = e1 @ pv
    scale = np.sqrt(dr @ dr) * np.sqrt(e1 @ e1) * np.sqrt(e2 @ e2)
    if abs(det) <= 1e-12 * scale:
        return False           # parallel or coplanar: not counted
    inv = 1.0 / det
    s = q0 - a
    u = (s @ pv) * inv
    if u <= eps or u >= 1.0 - eps:
        return False
    qv = np.cross(s, e1)
    v = (dr @ qv) * inv
    if v <= eps or u + v >= 1.0 - eps:
        return False
    tt = (e2 @ qv) * inv
    return eps < tt < 1.0 - eps


@njit(cache=True)
def _tris_cross(verts, tris, i, j, eps):
    for s in range(2):
        x = np.int64(i) if s == 0 else np.int64(j)
        y = np.int64(j) if s == 0 else np.int64(i)
        a, b, c = verts[tris[y, 0]], verts[tris[y, 1]], verts[tris[y, 2]]
        for k in range(3):
            q0 = verts[tris[x, k]]
            q1 = verts[tris[x, (k + 1) % 3]]
            if _segment_crosses(q0, q1, a, b, c, eps):
                return True
    return False


@njit(cache=True, parallel=True)
def _self_intersections(verts, tris, order, nlo, nhi, left, start, count, tlo, thi, eps):
    t = tris.shape[0]
    hits = np.zeros(t, np.int64)
    for i in prange(t):
        stack = np.empty(_STACK, np.int64)
        stack[0] = 0
        sp = 1
        while sp > 0:
            sp -= 1
            node = stack[sp]
            ov = True
            for a in range(3):
                if nlo[node, a] > thi[i, a] or nhi[node, a] < tlo[i, a]:
                    ov = False
            if not ov:
                continue
            l = left[node]
            if l >= 0:
                stack[sp] = l
                stack[sp + 1] = l + 1
                sp += 2
                continue
            for k in range(start[node], start[node] + count[node]):
                j = order[k]
                if j <= i:
                    continue
                shared = False
                for u in range(3):
                    for w in range(3):
                        if tris[i, u] == tris[j, w]:
                            shared = True
                if shared:
                    continue
                sep = False
                for a in range(3):
                    if tlo[j, a] > thi[i, a] or thi[j, a] < tlo[i, a]:
                        sep = True
                if not sep and _tris_cross(verts, tris, i, j, eps):
                    hits[i] += 1
    return hits.sum()


def pseudo_normals(v, t):
    """(face (T,3), edge (T,3,3): edge k of triangle t = (t[k], t[k+1]), vertex (V,3))
    unit angle-weighted pseudo-normals of a closed mesh."""
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    fn = np.cross(b - a, c - a)
    fn /= np.maximum(np.linalg.norm(fn, axis=1), 1e-300)[:, None]
    vn = np.zeros_like(v)
    corners = (a, b, c)
    for k in range(3):
        e1 = corners[(k + 1) % 3] - corners[k]
        e2 = corners[(k + 2) % 3] - corners[k]
        cosang = np.einsum("ij,ij->i", e1, e2) / np.maximum(
            np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300)
        ang = np.arccos(np.clip(cosang, -1.0, 1.0))
        np.add.at(vn, t[:, k], fn * ang[:, None])
    vn /= np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None]
    nt = len(t)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, inv = np.unique(row_keys(e), return_inverse=True)
    inv = inv.reshape(-1)
    acc = np.zeros((inv.max() + 1, 3))
    np.add.at(acc, inv, np.tile(fn, (3, 1)))
    acc /= np.maximum(np.linalg.norm(acc, axis=1), 1e-300)[:, None]
    en = np.stack([acc[inv[k * nt:(k + 1) * nt]] for k in range(3)], axis=1)
    return fn, np.ascontiguousarray(en), vn


class MeshBVH:
    """Box tree over a closed mesh (see module docstring)."""

    def __init__(self, vertices, triangles):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        tv = self.vertices[self.triangles]
        self._tlo = np.ascontiguousarray(tv.min(axis=1))
        self._thi = np.ascontiguousarray(tv.max(axis=1))
        cent = np.ascontiguousarray(tv.mean(axis=1))
        self._tree = _build(self._tlo, self._thi, cent, LEAF_SIZE)
        self._tv = np.ascontiguousarray(tv[self._tree[0]].reshape(-1, 9))   # corners in leaf order
        self._leaf_pos = np.empty(len(self.triangles), np.int64)
        self._leaf_pos[self._tree[0]] = np.arange(len(self.triangles))
        self._normals = None        # pseudo-normals: computed on the first query

    def _pseudo(self):
        if self._normals is None:
            self._normals = pseudo_normals(self.vertices, self.triangles)
        return self._normals

    @property
    def face_normals(self):
        return self._pseudo()[0]

    def query(self, points, hints=None):
        """See the module docstring; ``hints`` (N,) int64: a triangle likely near each point
        (e.g. its closest one before it moved), -1 for none: a speed-up, same result."""
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if hints is None:
            h = np.full(len(p), -1, np.int64)
        else:
            h = self._leaf_pos[np.asarray(hints, dtype=np.int64)]
            h[np.asarray(hints) < 0] = -1
        return _query(p, h, self._tv, self.triangles, *self._tree, *self._pseudo())

    def self_intersections(self):
        return int(_self_intersections(self.vertices, self.triangles, *self._tree, self._tlo, self._thi, 1e-9))
