"""Voronoi cells of the element centres clipped to the object's surface (Sect. 3.4, 4.4).

``compute_cells`` builds, once at initialisation, each element's mesh: its cell of
the Voronoi diagram of the centres, intersected with the object's closed surface,
as polygon faces with outward unit normals.  The result (``CellGeometry``) is a
struct of arrays laid out as ``ElementGeometry.msg`` carries it, used by debris
(face count N and face normals) and the renderer (eq. 8: every vertex knows the
<= 4 elements whose cells share it and its offset from each of them).

Method
------
1. Delaunay tetrahedralisation of the centres (scipy/Qhull, triangulated output
   so cospherical sets such as lattices still give a valid triangulation).  The
   Voronoi neighbours of a site are among its Delaunay neighbours, so the cell of
   i is the intersection of the bisector half-spaces of its Delaunay edges.
2. Convex surface: that intersection also includes the surface's planes and is
   computed directly by Qhull's half-space intersection.  Every vertex is then
   tested against every plane with a tolerance, so a vertex where 4+ planes meet
   (cospherical centres, vertices on the surface) is one vertex on all those
   faces; near-coincident vertices are merged first.
3. Non-convex surface: the convex cell is clipped to the surface's bounding box
   and then, unless it lies inside a ball inside the surface, intersected with the
   surface mesh by manifold3d.  Half-space clipping
   cannot represent a non-convex region, and a hand-made polyhedron/mesh boolean
   is where robustness bugs live; Manifold's booleans are guaranteed to return a
   closed manifold and carry a per-triangle ``face_id`` through, which tells for
   every output triangle whether it comes from a bisector plane (neighbour j) or
   from the surface.  Output triangles are regrouped into polygons by face id
   and edge connectivity (boundary loop, CCW from outside by construction).

Vertex sharing (eq. 8)
----------------------
A vertex p of cell i is shared by every element j whose centre is as close to p
as i's (|p - x_j| - |p - x_i| <= share_tol): exactly the sites whose closed cells
contain p.  In general position that is <= 4 elements; in degenerate cases
(e.g. a cubic lattice, where 8 cells meet at a corner) more.  Then we keep the
owner and 3 others, preferring (a) elements that are face neighbours of the
owner through a face containing p (those are the springs whose breaking must
split the vertex in eq. 8), then (b) the smallest distance excess, then (c) the
smallest index.  Unused slots are NO_ELEMENT (0xFFFFFFFF) with zero offsets.

Faces with an area below ``area_tol`` (zero-area faces from extra Delaunay edges
of a degenerate triangulation) are dropped.  Neighbour relations are checked for
symmetry; an unmatched face of negligible area is dropped, a large one raises.

Units: metres; vertex offsets are in the element frame at t = 0 (= world axes).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .meshbvh import MeshBVH


def _spatial():
    """scipy.spatial, imported on first use: a node that finds the cells in the scene cache
    never pays its import (~0.5-1 s here)."""
    import scipy.spatial  # deferred: ~0.6 s to import, not needed when the cells come from the cache

    return scipy.spatial


NO_ELEMENT = np.uint32(0xFFFFFFFF)
_SURFACE_ID_BASE = 1 << 24  # Manifold keeps face ids as 32-bit ints


@dataclass
class CellGeometry:
    """Clipped Voronoi cells of N elements as a struct of arrays (ElementGeometry.msg layout).

    Index conventions: element i owns vertices ``[cell_vertex_offsets[i],
    cell_vertex_offsets[i+1])`` and faces ``[cell_face_offsets[i], cell_face_offsets[i+1])``;
    face f lists ``face_vertex_indices[face_vertex_offsets[f]:face_vertex_offsets[f+1]]``
    (global vertex ids, counter-clockwise seen from outside the cell).

    Fields (V vertices, F faces, units m):
      centres             (N, 3) float64  element centres the cells were built from
      cell_vertex_offsets (N+1,) uint32
      vertex_positions    (V, 3) float64  vertex minus its owner's centre (owner frame)
      cell_face_offsets   (N+1,) uint32
      face_vertex_offsets (F+1,) uint32
      face_vertex_indices (sum,) uint32
      face_normals        (F, 3) float64  unit outward normal, owner frame
      face_neighbors      (F,)   int32    element across the face, -1 = object surface
      face_springs        (F,)   int32    pore spring across the face, -1 = none
      vertex_elements     (V, 4) uint32   sharing elements, slot 0 = owner, NO_ELEMENT unused
      vertex_relative     (V, 4, 3) float64 vertex minus each sharing element's centre
      cell_volumes        (N,)   float64  m^3
      face_areas          (F,)   float64  m^2
      vertex_share_count  (V,)   int32    elements found sharing the vertex before the cap of 4
    Floats are float64 here; the node casts to the message's float32.
    """

    centres: np.ndarray
    cell_vertex_offsets: np.ndarray
    vertex_positions: np.ndarray
    cell_face_offsets: np.ndarray
    face_vertex_offsets: np.ndarray
    face_vertex_indices: np.ndarray
    face_normals: np.ndarray
    face_neighbors: np.ndarray
    face_springs: np.ndarray
    vertex_elements: np.ndarray
    vertex_relative: np.ndarray
    cell_volumes: np.ndarray
    face_areas: np.ndarray
    vertex_share_count: np.ndarray
    convex: bool = True
    tolerance: float = 0.0
    stats: dict = field(default_factory=dict)

    @property
    def n_elements(self) -> int:
        return len(self.cell_volumes)

    @property
    def face_counts(self) -> np.ndarray:
        """(N,) number of faces of each cell (= debris count N of Sect. 3.2)."""
        return np.diff(self.cell_face_offsets.astype(np.int64))

    def face_count(self, i: int) -> int:
        """Number of faces of element i's cell."""
        return int(self.cell_face_offsets[i + 1]) - int(self.cell_face_offsets[i])

    def cell_face_normals(self, i: int) -> np.ndarray:
        """(F_i, 3) outward unit normals of element i's faces, element frame."""
        a, b = int(self.cell_face_offsets[i]), int(self.cell_face_offsets[i + 1])
        return self.face_normals[a:b]

    def world_vertices(self) -> np.ndarray:
        """(V, 3) vertex positions at t = 0 in world coordinates."""
        owner = np.repeat(np.arange(self.n_elements), np.diff(self.cell_vertex_offsets.astype(np.int64)))
        return self.vertex_positions + self.centres[owner]

    def cell_faces(self, i: int) -> list:
        """Faces of element i as lists of global vertex ids."""
        a, b = int(self.cell_face_offsets[i]), int(self.cell_face_offsets[i + 1])
        fo = self.face_vertex_offsets
        return [self.face_vertex_indices[fo[f]:fo[f + 1]].astype(np.int64) for f in range(a, b)]

    def cell_triangles(self, i: int):
        """Element i's cell as a triangle mesh: (vertices (v,3) owner frame, triangles (t,3) local ids)."""
        v0 = int(self.cell_vertex_offsets[i])
        v1 = int(self.cell_vertex_offsets[i + 1])
        tris = []
        for poly in self.cell_faces(i):
            p = poly - v0
            for k in range(1, len(p) - 1):
                tris.append((p[0], p[k], p[k + 1]))
        return self.vertex_positions[v0:v1].copy(), np.asarray(tris, dtype=np.int64).reshape(-1, 3)


# ----------------------------------------------------------------------------- helpers

def _mesh_volume(v, t):
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _plane_keys(n, d, tol):
    """Integer keys that coincide for (numerically) equal planes."""
    return np.hstack([np.rint(n / 1e-9), np.rint(d / max(tol, 1e-300))[:, None]]).astype(np.int64)


def _triangle_planes(v, t):
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    n = np.cross(b - a, c - a)
    ln = np.linalg.norm(n, axis=1)
    n = n / np.maximum(ln, 1e-300)[:, None]
    d = np.einsum("ij,ij->i", n, a)
    return n, d, ln > 0


def _surface_planes(v, t, tol):
    """Unique planes (n, d) with n.x <= d inside, from the triangles of a convex mesh."""
    n, d, ok = _triangle_planes(v, t)
    n, d = n[ok], d[ok]
    _, first = np.unique(_plane_keys(n, d, tol), axis=0, return_index=True)
    first = np.sort(first)
    return n[first], d[first]


def _delaunay_neighbours(centres):
    n = len(centres)
    try:
        tri = _spatial().Delaunay(centres, qhull_options="Qbb Qc Qz Q12 Qt")
        s = tri.simplices
        e = np.concatenate([s[:, [a, b]] for a in range(4) for b in range(a + 1, 4)])
    except Exception:  # too few or coplanar centres: every pair is a candidate
        if n > 256:
            raise
        ii, jj = np.triu_indices(n, 1)
        e = np.stack([ii, jj], axis=1)
    e = np.sort(e, axis=1)
    e = np.unique(e, axis=0)
    both = np.concatenate([e, e[:, ::-1]])
    order = np.lexsort((both[:, 1], both[:, 0]))
    both = both[order]
    counts = np.bincount(both[:, 0], minlength=n)
    off = np.concatenate([[0], np.cumsum(counts)])
    return both[:, 1], off


def _order_polygon(pts, normal):
    """Indices ordering coplanar points CCW around +normal."""
    c = pts.mean(axis=0)
    u = pts[0] - c
    if np.linalg.norm(u) == 0:
        u = pts[1] - c
    u = u - normal * np.dot(u, normal)
    u /= np.linalg.norm(u)
    w = _cross(normal, u)
    d = pts - c
    ang = np.arctan2(d @ w, d @ u)
    return np.argsort(ang, kind="stable")


def _cross(a, b):
    """np.cross for (..., 3) arrays without its per-call overhead (hot in small loops)."""
    a = np.asarray(a)
    b = np.asarray(b)
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _newell(pts):
    """Vector area (= area * unit normal) of a closed polygon."""
    nxt = np.concatenate([pts[1:], pts[:1]])
    return 0.5 * _cross(pts, nxt).sum(axis=0)


def _merge_points(p, tol):
    """Merge points closer than tol; returns (unique points, map old -> new)."""
    if len(p) == 0:
        return p, np.zeros(0, dtype=np.int64)
    tree = _spatial().cKDTree(p)
    pairs = tree.query_pairs(tol, output_type="ndarray")
    parent = np.arange(len(p))
    for a, b in pairs:  # tiny union-find, pairs are rare
        ra, rb = a, b
        while parent[ra] != ra:
            ra = parent[ra]
        while parent[rb] != rb:
            rb = parent[rb]
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    for k in range(len(p)):
        r = k
        while parent[r] != r:
            r = parent[r]
        parent[k] = r
    roots, inv = np.unique(parent, return_inverse=True)
    return p[roots], inv


def _interior_point(A, b, guess):
    """A point strictly inside {x : A x + b <= 0} (Chebyshev centre by linprog)."""
    if np.all(A @ guess + b < 0):
        return guess
    from scipy.optimize import linprog  # deferred: ~0.8 s to import, only for a cell with no obvious interior
    norm = np.linalg.norm(A, axis=1)
    res = linprog(np.array([0, 0, 0, -1.0]), A_ub=np.hstack([A, norm[:, None]]), b_ub=-b,
                  bounds=[(None, None)] * 3 + [(0, None)])
    if not res.success or res.x[3] <= 0:
        raise ValueError("empty cell: an element centre lies outside the surface")
    return res.x[:3]


def _convex_cell(c, A, b, labels, tol, area_tol):
    """Polytope {x : A x + b <= 0} as (vertices, [(local ids, normal, label)])."""
    ip = _interior_point(A, b, c)
    hs = _spatial().HalfspaceIntersection(np.hstack([A, b[:, None]]), ip)
    verts, _ = _merge_points(hs.intersections, tol)
    dist = verts @ A.T + b  # (v, k)
    faces = []
    seen = set()
    for k in range(len(A)):
        on = np.nonzero(np.abs(dist[:, k]) <= tol)[0]
        if len(on) < 3:
            continue
        key = tuple(on)
        if key in seen:
            continue
        order = _order_polygon(verts[on], A[k])
        ids = on[order]
        area = np.linalg.norm(_newell(verts[ids]))
        if area <= area_tol:
            continue
        seen.add(key)
        faces.append((ids, A[k].copy(), labels[k]))
    return verts, faces


def _boundary_loops(tris):
    """Boundary loops (CCW as the triangles) of a connected set of triangles, or None."""
    edges = {}
    for t in tris:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            if (b, a) in edges:
                del edges[(b, a)]
            else:
                edges[(a, b)] = True
    nxt = {}
    for a, b in edges:
        if a in nxt:
            return None  # pinched boundary: caller falls back to triangles
        nxt[a] = b
    loops = []
    while nxt:
        start = next(iter(nxt))
        loop = [start]
        cur = nxt.pop(start)
        while cur != start:
            if cur not in nxt:
                return None
            loop.append(cur)
            cur = nxt.pop(cur)
        loops.append(loop)
    return loops


def _components(tris):
    """Edge-connected components of a triangle list (indices into tris)."""
    n = len(tris)
    if n == 1:
        return [[0]]
    edge_owner = {}
    parent = list(range(n))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for ti, t in enumerate(tris):
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            key = (min(a, b), max(a, b))
            if key in edge_owner:
                ra, rb = find(ti), find(edge_owner[key])
                if ra != rb:
                    parent[ra] = rb
            else:
                edge_owner[key] = ti
    groups = {}
    for ti in range(n):
        groups.setdefault(find(ti), []).append(ti)
    return list(groups.values())


def _surface_groups(v, t, tol):
    """Group id per surface triangle: coplanar (same plane within tol) triangles share an id."""
    n, d, _ok = _triangle_planes(v, t)
    _, first, gid = np.unique(_plane_keys(n, d, tol), axis=0, return_index=True, return_inverse=True)
    return gid.reshape(-1).astype(np.int64), n[first]


def _clip_to_mesh(verts, faces, surf_manifold, surf_normals, tol, area_tol):
    """Intersect a convex cell with the surface solid; returns (vertices, faces) like _convex_cell."""
    import manifold3d as m3  # deferred: native library, only for non-convex surfaces

    # Triangulate the convex cell by its convex hull (always a closed, consistently
    # oriented mesh, even where tiny faces were dropped or near-coincident vertices
    # merged) and give every triangle the id of the cell face whose plane holds it.
    hull = _spatial().ConvexHull(verts)
    tv = hull.simplices.copy()
    a, b, cc = verts[tv[:, 0]], verts[tv[:, 1]], verts[tv[:, 2]]
    flip = np.einsum("ij,ij->i", _cross(b - a, cc - a), hull.equations[:, :3]) < 0
    tv[flip] = tv[flip][:, ::-1]
    fn = np.array([f[1] for f in faces])
    fd = np.array([np.dot(f[1], verts[f[0][0]]) for f in faces])
    dev = np.abs(verts[tv] @ fn.T - fd)            # (T, 3, F)
    fid = np.argmin(dev.max(axis=1), axis=1)
    mesh = m3.Mesh64(vert_properties=np.ascontiguousarray(verts, dtype=np.float64),
                     tri_verts=np.ascontiguousarray(tv, dtype=np.uint64),
                     face_id=fid.astype(np.uint64))
    cell = m3.Manifold(mesh)
    if cell.status() != m3.Error.NoError:
        raise RuntimeError(f"convex cell is not a manifold: {cell.status()}")
    out = (cell ^ surf_manifold).to_mesh64()
    ov = np.asarray(out.vert_properties)[:, :3].copy()
    ot = np.asarray(out.tri_verts).astype(np.int64)
    of = np.asarray(out.face_id).astype(np.int64)
    if len(ot) == 0:
        raise ValueError("cell does not intersect the surface: an element centre lies outside it")
    new_faces = []
    for key in np.unique(of):
        sel = np.nonzero(of == key)[0]
        if key < _SURFACE_ID_BASE:
            normal, label = faces[key][1], faces[key][2]
        else:
            normal, label = surf_normals[key - _SURFACE_ID_BASE], -1
        tris = [tuple(x) for x in ot[sel]]
        for comp in _components(tris):
            ct = [tris[c] for c in comp]
            loops = _boundary_loops(ct)
            polys = loops if (loops is not None and len(loops) == 1) else [list(x) for x in ct]
            for poly in polys:
                ids = np.asarray(poly, dtype=np.int64)
                area = np.linalg.norm(_newell(ov[ids]))
                if area <= area_tol:
                    continue
                new_faces.append((ids, normal, label))
    used = np.unique(np.concatenate([f[0] for f in new_faces]))
    remap = -np.ones(len(ov), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return ov[used], [(remap[ids], n, lab) for ids, n, lab in new_faces]


def _cell_volume(verts, faces, c):
    vol = 0.0
    for ids, _n, _l in faces:
        p = verts[ids] - c
        a = p[0]
        b = p[1:-1]
        cc = p[2:]
        vol += float((_cross(b, cc) @ a).sum()) / 6.0
    return vol


# ----------------------------------------------------------------------------- main

def _drop_unpaired_faces(cell_verts, cell_faces, diag) -> int:
    """Keep a face between cells i and j only where cell j has the face back (neighbour
    relations made symmetric); a face without its partner must be a sliver (area up to
    1e-6 diag^2), else the cells are inconsistent (RuntimeError). Returns how many were
    dropped. cell_faces is changed in place."""
    n = len(cell_faces)
    pairs = {}
    for i in range(n):
        for k, (ids, _nn, lab) in enumerate(cell_faces[i]):
            if lab >= 0:
                pairs.setdefault((i, int(lab)), []).append(k)
    dropped = 0
    for i in range(n):
        keep = []
        for k, f in enumerate(cell_faces[i]):
            lab = int(f[2])
            if lab >= 0 and (lab, i) not in pairs:
                area = np.linalg.norm(_newell(cell_verts[i][f[0]]))
                if area > 1e-6 * diag ** 2:
                    raise RuntimeError(f"face {i}->{lab} (area {area:.3g}) has no partner face")
                dropped += 1
                continue
            keep.append(f)
        cell_faces[i] = keep
    return dropped


def _vertex_sharing(c, world, owner, faces, share_tol):
    """Eq. (8): each cell vertex (world (V, 3), owner (V,) its cell) is shared by the
    elements whose centres c are no farther from it than its owner's, within share_tol
    (m); up to three of them besides the owner, those across a face of the owner that
    holds the vertex first, then by distance excess and id. faces = (fvi, flen, neigh):
    the face vertex indices, their counts per face and the face neighbours. Returns
    (vertex_elements (V, 4) uint32, vertex_relative (V, 4, 3) m, vertex_share_count (V,))."""
    fvi, flen, neigh = faces
    n = len(c)
    tree = _spatial().cKDTree(c)
    kq = min(n, 16)
    dq, iq = tree.query(world, k=kq)
    dq = dq.reshape(len(world), kq)
    iq = iq.reshape(len(world), kq)
    d_own = np.linalg.norm(world - c[owner], axis=1)
    # (vertex, neighbour) pairs through faces of the owner that contain the vertex
    face_nb_of_vertex = set()
    fn_rep = np.repeat(np.asarray(neigh), flen)
    for v_, j_ in zip(fvi[fn_rep >= 0], fn_rep[fn_rep >= 0]):
        face_nb_of_vertex.add((int(v_), int(j_)))
    vel = np.full((len(world), 4), NO_ELEMENT, dtype=np.uint32)
    vrel = np.zeros((len(world), 4, 3))
    share = np.ones(len(world), dtype=np.int32)
    vel[:, 0] = owner
    vrel[:, 0] = world - c[owner]
    cand_mask = (dq <= d_own[:, None] + share_tol) & (iq != owner[:, None])
    for v in np.nonzero(cand_mask.any(axis=1))[0]:
        js = iq[v][cand_mask[v]]
        ex = dq[v][cand_mask[v]] - d_own[v]
        pri = np.array([0 if (int(v), int(j)) in face_nb_of_vertex else 1 for j in js])
        order = np.lexsort((js, ex, pri))
        share[v] = 1 + len(js)
        for s, o in enumerate(order[:3]):
            j = js[o]
            vel[v, s + 1] = j
            vrel[v, s + 1] = world[v] - c[j]
    return vel, vrel, share


def _clipped_cells(c, nbrs, surface, box, tol, area_tol):
    """The cell of each centre: its Voronoi cell (bisector planes of its Delaunay
    neighbours, nbrs = (nbr, noff) CSR) clipped to the surface = (convex, pn, pd, depth,
    surf_manifold, surf_normals) as compute_cells sets it up; box = (box_n, box_d), the
    padded bounding box. Returns (cell_verts, cell_faces), one entry per centre."""
    nbr, noff = nbrs
    convex, pn, pd, depth, surf_manifold, surf_normals = surface
    box_n, box_d = box
    n = len(c)
    cell_verts, cell_faces = [], []
    for i in range(n):
        js = nbr[noff[i]:noff[i + 1]]
        dvec = c[js] - c[i]
        dl = np.linalg.norm(dvec, axis=1)
        nb = dvec / dl[:, None]
        mid = 0.5 * (c[js] + c[i])
        bb = -np.einsum("ij,ij->i", nb, mid)
        if convex and len(pn) > 12:
            # many surface planes (a tessellated sphere): only those that cut the
            # cell clipped to the bounding box can be faces; the others are redundant
            bv, _ = _convex_cell(c[i], np.vstack([nb, box_n]), np.concatenate([bb, -box_d]),
                                 np.zeros(len(nb) + 6, dtype=np.int64), tol, area_tol)
            cut = np.nonzero((bv @ pn.T - pd).max(axis=0) > -tol)[0]
            cn, cd = pn[cut], pd[cut]
        else:
            cn, cd = pn, pd
        A = np.vstack([nb, cn])
        b = np.concatenate([bb, -cd])
        labels = np.concatenate([js, np.full(len(cn), -1 if convex else -2)])
        verts, faces = _convex_cell(c[i], A, b, labels, tol, area_tol)
        # a cell inside a ball that lies inside the surface needs no boolean
        if not convex and not (depth is not None and
                               depth[i] > np.linalg.norm(verts - c[i], axis=1).max() * (1 + 1e-9) + tol):
            verts, faces = _clip_to_mesh(verts, faces, surf_manifold, surf_normals, tol, area_tol)
        cell_verts.append(verts)
        cell_faces.append(faces)
    return cell_verts, cell_faces


def compute_cells(centres, surface_vertices, surface_triangles, springs=None, convex=None,
                  planes=None, share_tol=None, tol=None, skip_inside=True) -> CellGeometry:
    """Voronoi cells of ``centres`` clipped to a closed triangle surface.

    centres: (N, 3) element centres [m], strictly inside the surface.
    surface_vertices (V, 3), surface_triangles (T, 3): closed, outward-oriented mesh.
    springs: (S, 2) element pairs of the pore springs (or None): ``face_springs``
      gives the spring across each face, -1 where none.
    convex: True / False / None (None: decided by comparing the mesh volume with
      its convex hull's, relative 1e-9).
    planes: optional (normals (P,3), offsets (P,)) with n.x <= d inside, for a
      convex surface (e.g. ``shape.planes()``); default: the mesh's triangle planes.
    tol: geometric tolerance [m] for "vertex on plane" and vertex merging
      (default 1e-9 x the surface's bounding-box diagonal); share_tol: tolerance
      on the distance excess for vertex sharing (default 1e-7 x diagonal).
    skip_inside: non-convex surface: a cell within a ball around its centre that lies wholly
      inside the surface (centre depth from ``meshbvh``) is kept as it is instead of being
      intersected with the surface (the same cell, without the boolean's cost).
    """
    c = np.ascontiguousarray(centres, dtype=np.float64).reshape(-1, 3)
    sv = np.ascontiguousarray(surface_vertices, dtype=np.float64).reshape(-1, 3)
    st = np.ascontiguousarray(surface_triangles, dtype=np.int64).reshape(-1, 3)
    n = len(c)
    if n == 0:
        raise ValueError("no centres")
    lo, hi = sv.min(axis=0), sv.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    tol = 1e-9 * diag if tol is None else float(tol)
    share_tol = 1e-7 * diag if share_tol is None else float(share_tol)
    area_tol = (1e-7 * diag) ** 2
    mesh_vol = _mesh_volume(sv, st)
    if mesh_vol <= 0:
        raise ValueError("surface volume is not positive: triangles must be closed and outward")
    if convex is None:
        convex = abs(_spatial().ConvexHull(sv).volume - mesh_vol) <= 1e-9 * mesh_vol
    if len(np.unique(np.round(c / max(tol, 1e-300)), axis=0)) < n:
        raise ValueError("coincident element centres")

    depth = None
    if convex:
        if planes is not None:
            pn = np.asarray(planes[0], dtype=np.float64).reshape(-1, 3)
            pd = np.asarray(planes[1], dtype=np.float64).reshape(-1)
            ln = np.linalg.norm(pn, axis=1)
            pn, pd = pn / ln[:, None], pd / ln
        else:
            pn, pd = _surface_planes(sv, st, tol)
        surf_manifold = surf_normals = None
    else:
        import manifold3d as m3  # deferred: native library, only for non-convex surfaces

        pad = 0.01 * diag
        pn = np.vstack([np.eye(3), -np.eye(3)])
        pd = np.concatenate([hi + pad, -(lo - pad)])
        gid, surf_normals = _surface_groups(sv, st, tol)
        surf_manifold = m3.Manifold(m3.Mesh64(vert_properties=sv.copy(), tri_verts=st.astype(np.uint64),
                                              face_id=(gid + _SURFACE_ID_BASE).astype(np.uint64)))
        if surf_manifold.status() != m3.Error.NoError:
            raise ValueError(f"surface mesh is not a closed manifold: {surf_manifold.status()}")
        if skip_inside:

            depth = -MeshBVH(sv, st).query(c)[2]

    box_n = np.vstack([np.eye(3), -np.eye(3)])
    box_d = np.concatenate([hi + 0.01 * diag, -(lo - 0.01 * diag)])
    nbr, noff = _delaunay_neighbours(c)
    spring_of = {}
    if springs is not None:
        for s, (a, b) in enumerate(np.asarray(springs, dtype=np.int64).reshape(-1, 2)):
            spring_of[(min(a, b), max(a, b))] = s

    cell_verts, cell_faces = _clipped_cells(c, (nbr, noff), (convex, pn, pd, depth, surf_manifold, surf_normals),
                                            (box_n, box_d), tol, area_tol)

    dropped = _drop_unpaired_faces(cell_verts, cell_faces, diag)

    # ---- assemble struct of arrays
    nv = np.array([len(v) for v in cell_verts], dtype=np.int64)
    nf = np.array([len(f) for f in cell_faces], dtype=np.int64)
    voff = np.concatenate([[0], np.cumsum(nv)])
    foff = np.concatenate([[0], np.cumsum(nf)])
    world = np.vstack(cell_verts)
    owner = np.repeat(np.arange(n), nv)
    fv_list, normals, neigh, fsp, areas = [], [], [], [], []
    vol = np.empty(n)
    for i in range(n):
        for ids, nn, lab in cell_faces[i]:
            g = ids + voff[i]
            fv_list.append(g)
            normals.append(nn)
            neigh.append(int(lab) if lab >= 0 else -1)
            fsp.append(spring_of.get((min(i, int(lab)), max(i, int(lab))), -1) if lab >= 0 else -1)
            areas.append(np.linalg.norm(_newell(world[g])))
        vol[i] = _cell_volume(cell_verts[i], cell_faces[i], c[i])
    flen = np.array([len(x) for x in fv_list], dtype=np.int64)
    fvoff = np.concatenate([[0], np.cumsum(flen)])
    fvi = np.concatenate(fv_list)
    face_owner = np.repeat(np.arange(n), nf)

    vel, vrel, share = _vertex_sharing(c, world, owner, (fvi, flen, neigh), share_tol)

    return CellGeometry(
        centres=c,
        cell_vertex_offsets=voff.astype(np.uint32),
        vertex_positions=world - c[owner],
        cell_face_offsets=foff.astype(np.uint32),
        face_vertex_offsets=fvoff.astype(np.uint32),
        face_vertex_indices=fvi.astype(np.uint32),
        face_normals=np.asarray(normals, dtype=np.float64).reshape(-1, 3),
        face_neighbors=np.asarray(neigh, dtype=np.int32),
        face_springs=np.asarray(fsp, dtype=np.int32),
        vertex_elements=vel,
        vertex_relative=vrel,
        cell_volumes=vol,
        face_areas=np.asarray(areas),
        vertex_share_count=share,
        convex=bool(convex),
        tolerance=tol,
        stats={"mesh_volume": mesh_vol, "dropped_unmatched_faces": dropped,
               "face_owner": face_owner},
    )


def merge_cell_geometries(geoms) -> CellGeometry:
    """Concatenate the CellGeometry of several objects (element ids offset in order).

    Neighbour, spring and vertex-element ids are shifted by the element count of
    the preceding objects; spring ids by their spring counts if given in
    ``geom.stats['spring_count']`` (else by the maximum spring id + 1).
    """
    out = {k: [] for k in ("centres", "vertex_positions", "face_vertex_indices", "face_normals",
                           "face_neighbors", "face_springs", "vertex_elements", "vertex_relative",
                           "cell_volumes", "face_areas", "vertex_share_count")}
    voffs, foffs, fvoffs = [np.zeros(1, np.int64)] * 3
    voffs, foffs, fvoffs = [voffs], [foffs], [fvoffs]
    e0 = v0 = f0 = fv0 = s0 = 0
    for g in geoms:
        out["centres"].append(g.centres)
        out["vertex_positions"].append(g.vertex_positions)
        out["face_vertex_indices"].append(g.face_vertex_indices.astype(np.int64) + v0)
        out["face_normals"].append(g.face_normals)
        fn = g.face_neighbors.astype(np.int64)
        out["face_neighbors"].append(np.where(fn >= 0, fn + e0, -1))
        fs = g.face_springs.astype(np.int64)
        out["face_springs"].append(np.where(fs >= 0, fs + s0, -1))
        ve = g.vertex_elements.astype(np.int64)
        out["vertex_elements"].append(np.where(ve != int(NO_ELEMENT), ve + e0, int(NO_ELEMENT)))
        out["vertex_relative"].append(g.vertex_relative)
        out["cell_volumes"].append(g.cell_volumes)
        out["face_areas"].append(g.face_areas)
        out["vertex_share_count"].append(g.vertex_share_count)
        voffs.append(g.cell_vertex_offsets[1:].astype(np.int64) + v0)
        foffs.append(g.cell_face_offsets[1:].astype(np.int64) + f0)
        fvoffs.append(g.face_vertex_offsets[1:].astype(np.int64) + fv0)
        e0 += g.n_elements
        v0 += len(g.vertex_positions)
        f0 += len(g.face_normals)
        fv0 += len(g.face_vertex_indices)
        s0 += int(g.stats.get("spring_count", (fs.max() + 1) if len(fs) and fs.max() >= 0 else 0))
    cat = {k: np.concatenate(v) for k, v in out.items()}
    return CellGeometry(
        centres=cat["centres"],
        cell_vertex_offsets=np.concatenate(voffs).astype(np.uint32),
        vertex_positions=cat["vertex_positions"],
        cell_face_offsets=np.concatenate(foffs).astype(np.uint32),
        face_vertex_offsets=np.concatenate(fvoffs).astype(np.uint32),
        face_vertex_indices=cat["face_vertex_indices"].astype(np.uint32),
        face_normals=cat["face_normals"],
        face_neighbors=cat["face_neighbors"].astype(np.int32),
        face_springs=cat["face_springs"].astype(np.int32),
        vertex_elements=cat["vertex_elements"].astype(np.uint32),
        vertex_relative=cat["vertex_relative"],
        cell_volumes=cat["cell_volumes"],
        face_areas=cat["face_areas"],
        vertex_share_count=cat["vertex_share_count"],
        convex=all(g.convex for g in geoms),
        tolerance=max(g.tolerance for g in geoms),
    )
