"""Small test scenes for the renderer: a single-layer wall (cells span the full thickness, so a
crack between two cells is a through-gap visible from the front)."""
from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay

from destruction_sim.core.cells import compute_cells


def box_mesh(lo, hi):
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    t = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return v, t


def delaunay_springs(c):
    s = Delaunay(c).simplices
    e = np.concatenate([s[:, [i, j]] for i in range(4) for j in range(i + 1, 4)])
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0)


def wall(n=48, size=(0.4, 0.04, 0.4), seed=1, layers=1, lo=(0.0, 0.0, 0.0)):
    """Wall standing on z = 0 in the xz plane (thin along y): n random centres, jittered
    blue-noise-ish by rejection, in ``layers`` layers across the thickness."""
    rng = np.random.default_rng(seed)
    lo = np.asarray(lo, float)
    hi = lo + np.asarray(size, float)
    pts = []
    dmin = 0.6 * np.sqrt(size[0] * size[2] / n)
    while len(pts) < n:
        p = rng.uniform(lo + 0.01, hi - 0.01)
        if layers == 1:
            p[1] = lo[1] + size[1] * (0.5 + rng.uniform(-0.05, 0.05))
        if all(np.linalg.norm((p - q)[[0, 2]]) > dmin for q in pts):
            pts.append(p)
    c = np.array(pts)
    v, t = box_mesh(lo, hi)
    springs = delaunay_springs(c)
    g = compute_cells(c, v, t, springs)
    return g, springs


def random_wall(n, size=(1.0, 0.08, 1.0), seed=0):
    """Random centres inside a box (bench): no spacing control."""
    rng = np.random.default_rng(seed)
    hi = np.asarray(size, float)
    c = rng.uniform(0.005, hi - 0.005, (n, 3))
    v, t = box_mesh((0, 0, 0), hi)
    springs = delaunay_springs(c)
    return compute_cells(c, v, t, springs), springs
