"""Closed surfaces used to fill objects with EDEM elements (Sect. 3.1.1, step 1).

Every shape offers the same interface (units: metres):

- ``volume``: enclosed volume in m^3. Box, Sphere and Cylinder give the *analytic*
  volume; the volume of their ``triangle_mesh()`` is smaller by O(1/resolution^2)
  (see ``mesh_volume``). ``TriangleMesh`` gives the exact volume of its mesh.
- ``contains(points (N,3)) -> bool (N,)``: True strictly inside or on the surface.
- ``signed_distance(points) -> (N,)``: negative inside, positive outside.
- ``closest_point_and_normal(points) -> (closest (N,3), outward normal (N,3))``: the
  nearest surface point and the outward unit normal there; used by the packer to keep
  elements inside.
- ``surface_query(points) -> (signed distance, closest, normal)``: both in one call.
- ``bounds() -> (lo (3,), hi (3,))``: axis-aligned bounding box.
- ``is_convex``: bool.
- ``triangle_mesh(resolution=...) -> (vertices (V,3) float64, triangles (T,3) int64)``:
  closed, 2-manifold, outward (counter-clockwise seen from outside) oriented.
- ``planes(...) -> (normals (P,3), offsets (P,))`` for convex shapes: the inside is
  ``normals @ x <= offsets``. Box is exact; Sphere/Cylinder give the planes of their
  triangle mesh (an inscribed polytope); a convex TriangleMesh gives its face planes
  (coplanar faces merged).

``TriangleMesh.from_file`` reads STL, OBJ, PLY, OFF, glTF/GLB and 3MF through
``meshio.load_mesh`` (welding, defect checks, optional repair, body selection) and
refuses an unusable mesh with ``MeshError`` whose message names the file, the defect and
its count. A TriangleMesh answers inside/distance queries through a bounding-volume
hierarchy (``meshbvh``); ``_mesh_query`` is the brute-force reference.
"""

from __future__ import annotations

import os

import numpy as np
from numba import njit, prange

from .meshbvh import MeshBVH, row_keys
from . import meshio
from .meshio import MeshError  # re-exported: part of this module's interface


def _as_points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1:
        p = p.reshape(1, 3)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    return p


def _vec3(v, name) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
    return a


def _positive(x, name) -> float:
    x = float(x)
    if not np.isfinite(x) or x <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {x!r}")
    return x


def _mesh_volume(v: np.ndarray, t: np.ndarray) -> float:
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _planes_from_mesh(v: np.ndarray, t: np.ndarray, tol: float = 1e-9):
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    n = np.cross(b - a, c - a)
    ln = np.linalg.norm(n, axis=1)
    keep = ln > 0
    n = n[keep] / ln[keep, None]
    d = np.einsum("ij,ij->i", n, a[keep])
    # merge coplanar faces (same normal and offset within tol)
    key = np.round(np.concatenate([n, d[:, None]], axis=1) / max(tol, 1e-12)) * tol
    _, idx = np.unique(key, axis=0, return_index=True)
    idx = np.sort(idx)
    return n[idx].copy(), d[idx].copy()


class Shape:
    """Base class; subclasses implement the interface described in the module docstring."""

    is_convex: bool = True
    # surface projection rounds per relaxation step of packing.fill: the analytic shapes'
    # queries are cheap, so every step projects until all spheres are inside
    projection_rounds: int = 20

    def contains(self, points) -> np.ndarray:
        return self.signed_distance(points) <= 0.0

    def surface_query(self, points):
        """(signed distance (N,), closest point (N,3), outward normal (N,3)) in one call."""
        cp, n = self.closest_point_and_normal(points)
        return self.signed_distance(points), cp, n

    def _mesh(self, resolution):
        return self.triangle_mesh() if resolution is None else self.triangle_mesh(resolution=resolution)

    def mesh_volume(self, resolution=None) -> float:
        """Volume of ``triangle_mesh(resolution)`` in m^3 (default resolution if None)."""
        v, t = self._mesh(resolution)
        return _mesh_volume(v, t)

    def planes(self, resolution=None):
        """Face planes (normals (P,3), offsets (P,)) of ``triangle_mesh(resolution)``: the
        inside of that convex polytope is normals @ x <= offsets."""
        if not self.is_convex:
            raise ValueError(f"{type(self).__name__} is not convex: planes() undefined")
        v, t = self._mesh(resolution)
        return _planes_from_mesh(v, t)


class Box(Shape):
    """Axis-aligned box. center (3,) m, half_extents (3,) m."""

    is_convex = True

    def __init__(self, center, half_extents):
        self.center = _vec3(center, "center")
        he = _vec3(half_extents, "half_extents")
        for i, h in enumerate(he):
            _positive(h, f"half_extents[{i}]")
        self.half_extents = he

    def __repr__(self):
        return f"Box(center={self.center.tolist()}, half_extents={self.half_extents.tolist()})"

    @property
    def volume(self) -> float:
        return float(8.0 * np.prod(self.half_extents))

    def bounds(self):
        return self.center - self.half_extents, self.center + self.half_extents

    def signed_distance(self, points) -> np.ndarray:
        p = _as_points(points) - self.center
        q = np.abs(p) - self.half_extents
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = np.minimum(q.max(axis=1), 0.0)
        return outside + inside

    def closest_point_and_normal(self, points):
        p = _as_points(points) - self.center
        h = self.half_extents
        q = np.abs(p) - h
        out = q.max(axis=1) > 0
        cp = np.clip(p, -h, h)
        # inside points: project onto the nearest face
        ins = ~out
        if np.any(ins):
            pi = p[ins]
            qi = q[ins]
            ax = np.argmax(qi, axis=1)
            r = np.arange(len(pi))
            sgn = np.where(pi[r, ax] >= 0, 1.0, -1.0)
            c = pi.copy()
            c[r, ax] = sgn * h[ax]
            cp[ins] = c
        normal = np.zeros_like(p)
        d = p - cp
        dl = np.linalg.norm(d, axis=1)
        good = out & (dl > 0)
        normal[good] = d[good] / dl[good, None]
        rest = ~good
        if np.any(rest):
            pr = p[rest]
            qr = np.abs(pr) - h
            ax = np.argmax(qr, axis=1)
            r = np.arange(len(pr))
            nr = np.zeros_like(pr)
            nr[r, ax] = np.where(pr[r, ax] >= 0, 1.0, -1.0)
            normal[rest] = nr
        return cp + self.center, normal

    def triangle_mesh(self, resolution: int = 1):
        lo, hi = self.bounds()
        v = np.array(
            [[lo[0], lo[1], lo[2]], [hi[0], lo[1], lo[2]], [hi[0], hi[1], lo[2]], [lo[0], hi[1], lo[2]],
             [lo[0], lo[1], hi[2]], [hi[0], lo[1], hi[2]], [hi[0], hi[1], hi[2]], [lo[0], hi[1], hi[2]]],
            dtype=np.float64)
        t = np.array(
            [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
             [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]], dtype=np.int64)
        return v, t

    def planes(self, resolution: int = 1):
        n = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
        c, h = self.center, self.half_extents
        d = np.array([c[0] + h[0], -(c[0] - h[0]), c[1] + h[1], -(c[1] - h[1]), c[2] + h[2], -(c[2] - h[2])])
        return n, d


class Sphere(Shape):
    """Sphere. center (3,) m, radius m. ``volume`` is analytic (4/3 pi r^3)."""

    is_convex = True

    def __init__(self, center, radius):
        self.center = _vec3(center, "center")
        self.radius = _positive(radius, "radius")

    def __repr__(self):
        return f"Sphere(center={self.center.tolist()}, radius={self.radius})"

    @property
    def volume(self) -> float:
        return float(4.0 / 3.0 * np.pi * self.radius ** 3)

    def bounds(self):
        return self.center - self.radius, self.center + self.radius

    def signed_distance(self, points) -> np.ndarray:
        p = _as_points(points)
        return np.linalg.norm(p - self.center, axis=1) - self.radius

    def closest_point_and_normal(self, points):
        p = _as_points(points) - self.center
        ln = np.linalg.norm(p, axis=1)
        n = np.zeros_like(p)
        n[:, 2] = 1.0
        ok = ln > 0
        n[ok] = p[ok] / ln[ok, None]
        return self.center + n * self.radius, n

    def triangle_mesh(self, resolution: int = 3):
        """Icosphere with ``resolution`` subdivisions (20 * 4^resolution triangles)."""
        resolution = int(resolution)
        if resolution < 0 or resolution > 7:
            raise ValueError("Sphere.triangle_mesh resolution (subdivisions) must be in 0..7")
        g = (1.0 + 5 ** 0.5) / 2.0
        v = [[-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0], [0, -1, g], [0, 1, g], [0, -1, -g], [0, 1, -g],
             [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1]]
        t = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
             [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
             [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
        verts = [np.array(x, dtype=np.float64) / np.linalg.norm(x) for x in v]
        tris = t
        for _ in range(resolution):
            cache = {}

            def mid(a, b):
                key = (a, b) if a < b else (b, a)
                if key not in cache:
                    m = verts[a] + verts[b]
                    verts.append(m / np.linalg.norm(m))
                    cache[key] = len(verts) - 1
                return cache[key]

            nt = []
            for a, b, c in tris:
                ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
                nt += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
            tris = nt
        vv = np.array(verts) * self.radius + self.center
        return vv, np.array(tris, dtype=np.int64)


class Cylinder(Shape):
    """Cylinder with axis z. center (3,) m, radius m, half_height m. Analytic volume."""

    is_convex = True

    def __init__(self, center, radius, half_height):
        self.center = _vec3(center, "center")
        self.radius = _positive(radius, "radius")
        self.half_height = _positive(half_height, "half_height")

    def __repr__(self):
        return f"Cylinder(center={self.center.tolist()}, radius={self.radius}, half_height={self.half_height})"

    @property
    def volume(self) -> float:
        return float(np.pi * self.radius ** 2 * 2.0 * self.half_height)

    def bounds(self):
        e = np.array([self.radius, self.radius, self.half_height])
        return self.center - e, self.center + e

    def signed_distance(self, points) -> np.ndarray:
        p = _as_points(points) - self.center
        dr = np.hypot(p[:, 0], p[:, 1]) - self.radius
        dz = np.abs(p[:, 2]) - self.half_height
        outside = np.hypot(np.maximum(dr, 0), np.maximum(dz, 0))
        inside = np.minimum(np.maximum(dr, dz), 0.0)
        return outside + inside

    def closest_point_and_normal(self, points):
        p = _as_points(points) - self.center
        rho = np.hypot(p[:, 0], p[:, 1])
        ex = np.zeros_like(p)
        ex[:, 0] = 1.0
        ok = rho > 0
        ex[ok, 0] = p[ok, 0] / rho[ok]
        ex[ok, 1] = p[ok, 1] / rho[ok]
        sz = np.where(p[:, 2] >= 0, 1.0, -1.0)
        dr = rho - self.radius
        dz = np.abs(p[:, 2]) - self.half_height
        cr = np.minimum(rho, self.radius)
        cz = np.clip(p[:, 2], -self.half_height, self.half_height)
        cp = ex * cr[:, None]
        cp[:, 2] = cz
        n = np.zeros_like(p)
        out = (dr > 0) | (dz > 0)
        # outside: normal from the closest point
        d = p - cp
        dl = np.linalg.norm(d, axis=1)
        g = out & (dl > 0)
        n[g] = d[g] / dl[g, None]
        ins = ~g
        side = ins & (dr >= dz)
        cap = ins & ~(dr >= dz)
        n[side] = ex[side]
        cp[side] = ex[side] * self.radius
        cp[side, 2] = p[side, 2]
        n[cap, 2] = sz[cap]
        cp[cap, 0] = p[cap, 0]
        cp[cap, 1] = p[cap, 1]
        cp[cap, 2] = sz[cap] * self.half_height
        return cp + self.center, n

    def triangle_mesh(self, resolution: int = 32):
        """``resolution`` segments around the axis; vertices lie on the true surface."""
        n = int(resolution)
        if n < 3:
            raise ValueError("Cylinder.triangle_mesh resolution must be >= 3 segments")
        a = 2 * np.pi * np.arange(n) / n
        ring = np.stack([np.cos(a) * self.radius, np.sin(a) * self.radius], axis=1)
        h = self.half_height
        bot = np.concatenate([ring, np.full((n, 1), -h)], axis=1)
        top = np.concatenate([ring, np.full((n, 1), h)], axis=1)
        v = np.concatenate([bot, top, [[0, 0, -h], [0, 0, h]]]) + self.center
        cb, ct = 2 * n, 2 * n + 1
        t = []
        for i in range(n):
            j = (i + 1) % n
            t += [[i, j, n + j], [i, n + j, n + i], [cb, j, i], [ct, n + i, n + j]]
        return v, np.array(t, dtype=np.int64)


# ---------------------------------------------------------------- triangle meshes

@njit(cache=True)
def _closest_on_triangle(p, a, b, c):
    # Ericson, Real-Time Collision Detection, 5.1.5
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = ab @ ap
    d2 = ac @ ap
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = p - b
    d3 = ab @ bp
    d4 = ac @ bp
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return a + (d1 / (d1 - d3)) * ab
    cp = p - c
    d5 = ab @ cp
    d6 = ac @ cp
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return a + (d2 / (d2 - d6)) * ac
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return b + w * (c - b)
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return a + ab * v + ac * w


@njit(cache=True, parallel=True)
def _mesh_query(points, verts, tris, fnormal):
    """Brute-force reference for ``MeshBVH.query``: closest point over every triangle and
    the generalised winding number (inside > 0.5), per point. O(N x T)."""
    n = points.shape[0]
    closest = np.empty((n, 3))
    normal = np.empty((n, 3))
    wind = np.empty(n)
    for i in prange(n):
        p = points[i]
        best = 1e300
        bt = 0
        bc = np.zeros(3)
        w = 0.0
        for t in range(tris.shape[0]):
            a = verts[tris[t, 0]]
            b = verts[tris[t, 1]]
            c = verts[tris[t, 2]]
            q = _closest_on_triangle(p, a, b, c)
            d = p - q
            dd = d @ d
            if dd < best:
                best = dd
                bt = t
                bc = q
            # solid angle (van Oosterom & Strackee)
            ra = a - p
            rb = b - p
            rc = c - p
            la = np.sqrt(ra @ ra)
            lb = np.sqrt(rb @ rb)
            lc = np.sqrt(rc @ rc)
            num = ra[0] * (rb[1] * rc[2] - rb[2] * rc[1]) - ra[1] * (rb[0] * rc[2] - rb[2] * rc[0]) \
                + ra[2] * (rb[0] * rc[1] - rb[1] * rc[0])
            den = la * lb * lc + (ra @ rb) * lc + (rb @ rc) * la + (rc @ ra) * lb
            w += 2.0 * np.arctan2(num, den)
        closest[i] = bc
        wind[i] = w / (4.0 * np.pi)
        d = p - bc
        ln = np.sqrt(d @ d)
        if ln > 1e-12:
            s = 1.0 if wind[i] < 0.5 else -1.0
            normal[i] = s * d / ln
        else:
            normal[i] = fnormal[bt]
    return closest, normal, wind


def validate_mesh(v: np.ndarray, t: np.ndarray, name: str = "<mesh>") -> None:
    """Raise MeshError naming ``name`` and the defect unless (v, t) is a closed,
    2-manifold, consistently and outward oriented, non-degenerate triangle mesh."""
    if len(t) == 0 or len(v) < 4:
        raise MeshError(f"{name}: empty mesh ({len(v)} vertices, {len(t)} triangles)")
    if not np.all(np.isfinite(v)):
        raise MeshError(f"{name}: non-finite vertex coordinates")
    rep = (t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 0] == t[:, 2])
    if np.any(rep):
        raise MeshError(f"{name}: degenerate triangles (repeated vertex index): {int(rep.sum())}")
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    und = np.sort(e, axis=1)
    _, cnt = np.unique(row_keys(und), return_counts=True)
    if np.any(cnt == 1):
        raise MeshError(f"{name}: not closed: {int(np.sum(cnt == 1))} boundary edge(s) used by one triangle only")
    if np.any(cnt > 2):
        raise MeshError(f"{name}: non-manifold: {int(np.sum(cnt > 2))} edge(s) shared by more than two triangles")
    _, dcnt = np.unique(row_keys(e), return_counts=True)
    if np.any(dcnt > 1):
        raise MeshError(f"{name}: inconsistently oriented triangles ({int(np.sum(dcnt > 1))} directed edge(s) "
                        "appear twice): non-orientable or flipped faces")
    vol = _mesh_volume(v, t)
    scale = float(np.ptp(v, axis=0).max()) ** 3
    if abs(vol) <= 1e-12 * max(scale, 1e-300):
        raise MeshError(f"{name}: zero enclosed volume (flat or degenerate mesh)")
    if vol < 0:
        raise MeshError(f"{name}: inverted (inward-facing normals, signed volume {vol:.6g} m^3 < 0)")


class TriangleMesh(Shape):
    """Closed triangle mesh. vertices (V,3) m, triangles (T,3) int, outward oriented.

    Queries go through a bounding-volume hierarchy built on first use (``meshbvh``):
    closest point in O(log T), inside from the angle-weighted pseudo-normal of the
    closest feature (exact for a closed, outward 2-manifold). ``changes`` lists what
    ``from_file`` repaired.
    """

    # a BVH query per centre and round is the cost of packing a mesh: one round per
    # relaxation step (a centre left too near another face is caught in the next one),
    # and rounds until every sphere is inside only after the last step
    projection_rounds = 1

    def __init__(self, vertices, triangles, name: str = "<mesh>"):
        v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
        t = np.ascontiguousarray(triangles, dtype=np.int64).reshape(-1, 3)
        if t.size and (t.min() < 0 or t.max() >= len(v)):
            raise MeshError(f"{name}: triangle index out of range")
        validate_mesh(v, t, name)
        self.name = name
        self.vertices = v
        self.triangles = t
        self.changes = []
        a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
        fn = np.cross(b - a, c - a)
        ln = np.linalg.norm(fn, axis=1)
        if np.any(ln == 0):
            raise MeshError(f"{name}: zero-area triangles: {int(np.sum(ln == 0))}")
        self._fn = fn / ln[:, None]
        self._volume = _mesh_volume(v, t)
        self._bvh = None
        from scipy.spatial import ConvexHull  # deferred: ~0.6 s to import; a cached scene never needs scipy

        self.is_convex = bool(ConvexHull(v).volume <= self._volume * (1 + 1e-9))

    @classmethod
    def from_file(cls, path, weld_tolerance=None, repair: bool = False, body=None) -> "TriangleMesh":
        """Read a model file (formats, welding, checks: ``meshio.load_mesh``), file units."""
        path = os.fspath(path)
        wt = meshio.WELD_TOLERANCE if weld_tolerance is None else weld_tolerance
        r = meshio.load_mesh(path, weld_tolerance=wt, repair=repair, body=body)
        m = cls(r.vertices, r.triangles, name=path)
        m.changes = list(r.changes)
        return m

    def __repr__(self):
        return f"TriangleMesh({self.name!r}, {len(self.vertices)} vertices, {len(self.triangles)} triangles)"

    @property
    def volume(self) -> float:
        return self._volume

    def bounds(self):
        return self.vertices.min(axis=0).copy(), self.vertices.max(axis=0).copy()

    def _query(self, points):
        if self._bvh is None:

            self._bvh = MeshBVH(self.vertices, self.triangles)
        return self._bvh.query(_as_points(points))

    def contains(self, points) -> np.ndarray:
        return self._query(points)[2] <= 0.0

    def signed_distance(self, points) -> np.ndarray:
        return self._query(points)[2]

    def closest_point_and_normal(self, points):
        return self.surface_query(points)[1:]

    def surface_query(self, points):
        p = _as_points(points)
        cp, tri, sd = self._query(p)
        d = p - cp
        ln = np.linalg.norm(d, axis=1)
        n = self._fn[tri].copy()
        ok = ln > 1e-12 * max(1.0, float(np.abs(self.vertices).max()))
        n[ok] = d[ok] / (ln[ok] * np.where(sd[ok] < 0, -1.0, 1.0))[:, None]
        return sd, cp, n

    def triangle_mesh(self, resolution=None):
        return self.vertices.copy(), self.triangles.copy()

    def planes(self, resolution=None):
        if not self.is_convex:
            raise ValueError(f"{self.name}: mesh is not convex: planes() undefined")
        return _planes_from_mesh(self.vertices, self.triangles)
