"""Read a user's model file into closed triangle meshes, with welding, defect checks,
optional repair and body selection.

Contract
--------
``load_mesh(path, weld_tolerance=1e-6, repair=False, body=None) -> MeshLoad`` reads
STL (ascii and binary), OBJ, PLY, OFF, glTF/GLB or 3MF through trimesh (scene-graph
transforms applied, all meshes of the file concatenated), then

1. welds vertices closer than ``weld_tolerance`` x the bounding-box diagonal (STL stores
   every corner separately, with float noise) and drops the triangles that collapse;
2. counts the defects, in this order: duplicate faces, zero-area faces, non-manifold
   edges (used by more than two triangles), open edges (used by one), inconsistently
   oriented edges (a directed edge used twice), inverted bodies (negative volume) and
   self-intersecting triangle pairs;
3. without ``repair``: the first defect raises ``MeshError`` with one line naming the file,
   the defect and its count. With ``repair``: duplicate and zero-area faces are removed,
   winding made consistent, holes filled (trimesh fans), inverted bodies flipped, and
   what was changed is listed in ``MeshLoad.changes``; a defect left after that (non-manifold
   edges, self-intersections, holes a fan cannot close) still raises;
4. splits the mesh into bodies (edge-connected closed parts with positive volume; a
   negative-volume part inside a body is a cavity of that body). More than one body
   raises ``MeshError`` naming the count and volumes unless ``body`` (0 = the largest)
   picks one.

``MeshLoad`` holds ``vertices (V,3) float64``, ``triangles (T,3) int64`` (file units),
``changes`` (list of str), ``welded`` (vertices merged), ``bodies`` (count in the file).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .meshbvh import MeshBVH, row_keys

FORMATS = (".stl", ".obj", ".ply", ".off", ".gltf", ".glb", ".3mf")
WELD_TOLERANCE = 1e-6      # x bounding-box diagonal


class MeshError(ValueError):
    """A triangle mesh is unusable as a closed surface (message names file and defect)."""


@dataclass
class MeshLoad:
    vertices: np.ndarray
    triangles: np.ndarray
    changes: list = field(default_factory=list)
    welded: int = 0
    bodies: int = 1


def read_raw(path: str):
    """(vertices, triangles) of every mesh in the file, as stored (no welding)."""
    import trimesh  # deferred: ~1 s to import; only scenes with mesh files need it

    if not os.path.isfile(path):
        raise MeshError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    if ext not in FORMATS:
        raise MeshError(f"{path}: unsupported mesh format {ext!r} (use {', '.join(FORMATS)})")
    try:
        g = trimesh.load(path, process=False)
    except Exception as e:  # trimesh raises many kinds on a malformed file
        raise MeshError(f"{path}: cannot read as {ext[1:].upper()}: {type(e).__name__}: {e}") from None
    if isinstance(g, trimesh.Scene):
        meshes = [m for m in g.dump() if isinstance(m, trimesh.Trimesh)] if g.geometry else []
        if not meshes:
            raise MeshError(f"{path}: empty mesh (no triangles in the file)")
        g = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
    if not isinstance(g, trimesh.Trimesh):
        raise MeshError(f"{path}: empty mesh (the file holds a {type(g).__name__}, not triangles)")
    v = np.asarray(g.vertices, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(g.faces, dtype=np.int64).reshape(-1, 3)
    if len(t) == 0 or len(v) < 4:
        raise MeshError(f"{path}: empty mesh ({len(v)} vertices, {len(t)} triangles)")
    if not np.all(np.isfinite(v)):
        raise MeshError(f"{path}: non-finite vertex coordinates: {int((~np.isfinite(v)).any(axis=1).sum())}")
    return v, t


def weld(v, t, tolerance):
    """Merge vertices closer than ``tolerance`` (m, absolute); drop triangles left with a
    repeated vertex and unused vertices. Returns (v, t, vertices merged, triangles dropped)."""
    from scipy.sparse import coo_matrix  # deferred: ~0.6 s to import; a cached scene never needs scipy
    from scipy.sparse.csgraph import connected_components  # deferred: as above
    from scipy.spatial import cKDTree  # deferred: as above

    pairs = cKDTree(v).query_pairs(tolerance, output_type="ndarray") if tolerance > 0 else np.zeros((0, 2), int)
    n = len(v)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    k, lab = connected_components(g, directed=False)
    first = np.full(k, n, np.int64)
    np.minimum.at(first, lab, np.arange(n))
    t2 = lab[t]
    ok = (t2[:, 0] != t2[:, 1]) & (t2[:, 1] != t2[:, 2]) & (t2[:, 0] != t2[:, 2])
    t2 = t2[ok]
    used, inv = np.unique(t2, return_inverse=True)
    return v[first[used]], inv.reshape(-1, 3).astype(np.int64), n - k, int((~ok).sum())


def _edges(t):
    return np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])


def _components(v, t):
    """Label per triangle of its edge-connected component."""
    from scipy.sparse import coo_matrix  # deferred: ~0.6 s to import; a cached scene never needs scipy
    from scipy.sparse.csgraph import connected_components  # deferred: as above

    nt = len(t)
    e = np.sort(_edges(t), axis=1)
    _, inv = np.unique(row_keys(e), return_inverse=True)
    inv = inv.reshape(-1)
    tri = np.tile(np.arange(nt), 3)
    # triangle - edge incidence graph: triangles sharing an edge are connected
    g = coo_matrix((np.ones(3 * nt), (tri, nt + inv)), shape=(nt + inv.max() + 1,) * 2)
    _, lab = connected_components(g, directed=False)
    return np.unique(lab[:nt], return_inverse=True)[1].reshape(-1)


def _signed_volumes(v, t, lab):
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return np.bincount(lab, weights=vol)


def defects(v, t, check_self_intersection=True):
    """[(defect text, count)] of (v, t), in the order of the module docstring."""
    out = []
    st = np.sort(t, axis=1)
    _, cnt = np.unique(row_keys(st), return_counts=True)
    if np.any(cnt > 1):
        out.append(("duplicate faces", int((cnt - 1).sum())))
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    if np.any(area2 <= (1e-12 * diag) ** 2):
        out.append(("zero-area faces", int((area2 <= (1e-12 * diag) ** 2).sum())))
    e = _edges(t)
    _, ecnt = np.unique(row_keys(np.sort(e, axis=1)), return_counts=True)
    if np.any(ecnt > 2):
        out.append(("non-manifold: edges shared by more than two triangles", int((ecnt > 2).sum())))
    if np.any(ecnt == 1):
        out.append(("not closed: boundary edges used by one triangle only", int((ecnt == 1).sum())))
    _, dcnt = np.unique(row_keys(e), return_counts=True)
    if np.any(dcnt > 1):
        out.append(("inconsistently oriented: directed edges used twice (flipped faces)", int((dcnt > 1).sum())))
    if out:
        return out
    lab = _components(v, t)
    vols = _signed_volumes(v, t, lab)
    if vols.sum() <= 0:
        out.append(("inverted: inward-facing normals, signed volume <= 0", int((vols <= 0).sum())))
    elif check_self_intersection:

        k = MeshBVH(v, t).self_intersections()
        if k:
            out.append(("self-intersecting: crossing triangle pairs", k))
    return out


_FIXABLE = ("duplicate", "zero-area", "not closed", "inconsistently", "inverted")


def _repair(v, t):
    """Fix what trimesh can; returns (v, t, [changes])."""
    import trimesh  # deferred: ~1 s to import; only scenes with mesh files need it

    m = trimesh.Trimesh(v, t, process=False)
    changes = []
    n0 = len(m.faces)
    m.update_faces(m.unique_faces())
    if len(m.faces) < n0:
        changes.append(f"removed {n0 - len(m.faces)} duplicate face(s)")
    n0 = len(m.faces)
    m.update_faces(m.nondegenerate_faces(height=1e-12 * float(np.linalg.norm(m.extents))))
    if len(m.faces) < n0:
        changes.append(f"removed {n0 - len(m.faces)} zero-area face(s)")
    m.remove_unreferenced_vertices()
    before = np.asarray(m.faces).copy()
    trimesh.repair.fix_winding(m)
    flipped = int(np.sum(np.any(np.asarray(m.faces) != before, axis=1)))
    if flipped:
        changes.append(f"re-wound {flipped} face(s) to a consistent orientation")
    open0 = _open_edges(m.faces)
    if open0:
        n0 = len(m.faces)
        trimesh.repair.fill_holes(m)
        left = _open_edges(m.faces)
        changes.append(f"filled holes: {len(m.faces) - n0} face(s) added, {open0 - left} of {open0} open edge(s) "
                       "closed")
    vv, tt = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    lab = _components(vv, tt)
    vols = _signed_volumes(vv, tt, lab)
    if vols.sum() < 0:
        tt = tt[:, ::-1].copy()
        changes.append(f"flipped all {len(tt)} faces (the mesh was inside out)")
    return np.ascontiguousarray(vv), np.ascontiguousarray(tt), changes


def _open_edges(t):
    _, c = np.unique(row_keys(np.sort(_edges(np.asarray(t)), axis=1)), return_counts=True)
    return int((c == 1).sum())


def select_body(v, t, body, name):
    """(v, t, body count): the body ``body`` (None: the only one) with its cavities."""
    lab = _components(v, t)
    vols = _signed_volumes(v, t, lab)
    bodies = np.nonzero(vols > 0)[0]
    bodies = bodies[np.argsort(-vols[bodies], kind="stable")]
    nb = len(bodies)
    if body is None and nb > 1:
        shown = ", ".join(f"{x:.4g}" for x in vols[bodies][:6]) + (", ..." if nb > 6 else "")
        raise MeshError(f"{name}: {nb} separate bodies (volumes {shown} in file units^3): give 'body: 0' .. "
                        f"'body: {nb - 1}' to take one of them (0 = the largest), one object per body")
    k = 0 if body is None else int(body)
    if not 0 <= k < nb:
        raise MeshError(f"{name}: body {k} does not exist: the file has {nb} bod{'y' if nb == 1 else 'ies'}")
    if nb == 1 and len(vols) == 1:
        return v, t, nb
    keep = lab == bodies[k]
    cav = np.nonzero(vols <= 0)[0]
    if len(cav):

        bv = MeshBVH(v, t[keep])
        for c in cav:
            probe = v[t[lab == c][0, 0]][None, :]
            if bv.query(probe)[2][0] <= 0:
                keep |= lab == c
    tk = t[keep]
    used, inv = np.unique(tk, return_inverse=True)
    return v[used], inv.reshape(-1, 3).astype(np.int64), nb


def load_mesh(path, weld_tolerance: float = WELD_TOLERANCE, repair: bool = False, body=None) -> MeshLoad:
    """Read, weld, check (or repair) and pick one body of a model file (module docstring)."""
    path = os.fspath(path)
    v, t = read_raw(path)
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    v, t, merged, collapsed = weld(v, t, weld_tolerance * diag)
    changes = []
    if collapsed:
        changes.append(f"welding dropped {collapsed} triangle(s) collapsed to an edge or point")
    if len(t) == 0:
        raise MeshError(f"{path}: empty mesh (every triangle collapsed when welding at {weld_tolerance:g} x size)")
    found = defects(v, t)
    if found and repair:
        v, t, ch = _repair(v, t)
        changes += ch
        found = defects(v, t)
        if found:
            d, n = found[0]
            raise MeshError(f"{path}: {d}: {n} left after repair ({'; '.join(changes)})")
    elif found:
        d, n = found[0]
        hint = " (repair: true can fix this)" if d.startswith(_FIXABLE) else ""
        raise MeshError(f"{path}: {d}: {n}{hint}")
    v, t, nb = select_body(v, t, body, path)
    return MeshLoad(np.ascontiguousarray(v), np.ascontiguousarray(t), changes, merged, nb)
