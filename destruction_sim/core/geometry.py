"""Static element geometry of a whole EDEM scene: every object's clipped Voronoi cells.

Contract
--------
``scene_geometry(sim, objects=None) -> CellGeometry`` builds the cells of every object of
an ``EdemSim`` (or only ``objects``, a list of object ids) in global element order:

* a bonded (``edem``) object: the Voronoi cells of its element centres at t = 0 clipped
  to the object's closed surface (``cells.compute_cells``), with ``face_springs`` the
  *global* ids of the sim's pore springs across each face;
* a rigid sphere (one large element): its own sphere surface as a single cell (the
  mesh that is drawn and, were it ever fractured, the directions of its debris);
* a rigid box: its box as a single cell.

Elements must be contiguous per object (``EdemSim`` guarantees it: ``object_elements``).
This runs once at start (and once per spawned object); it is not on a per-frame path.
"""
from __future__ import annotations

import numpy as np

from . import cache
from . import cells as cells_mod
from . import shapes as shapes_mod

__all__ = ["scene_geometry", "object_geometry"]

SPHERE_RESOLUTION = 2     # icosphere subdivisions for rigid spheres' drawn mesh


def object_geometry(sim, object_id: int) -> cells_mod.CellGeometry:
    """CellGeometry of one object, element and spring ids local to the object except
    ``face_springs``, which holds global spring ids."""
    info = sim.objects[object_id]
    sl = sim.object_elements(object_id)
    centres = np.asarray(sim.initial_positions[sl], dtype=np.float64)
    if info.kind == "edem":
        shape = info.shape
        v, t = shape.triangle_mesh()
        pairs = np.asarray(sim.springs, dtype=np.int64)
        inside = (pairs[:, 0] >= sl.start) & (pairs[:, 0] < sl.stop) & \
                 (pairs[:, 1] >= sl.start) & (pairs[:, 1] < sl.stop)
        global_ids = np.nonzero(inside)[0]
        local = pairs[inside] - sl.start
        planes = shape.planes() if getattr(shape, "is_convex", False) and hasattr(shape, "planes") else None
        conv = getattr(shape, "is_convex", None)
        ck = cache.key(centres, np.asarray(v, float), np.asarray(t), local, conv,
                       planes, cache.source_hash(cells_mod))
        g = cache.get_or_compute("cells", ck, lambda: cells_mod.compute_cells(centres, v, t, springs=local,
                                                                             convex=conv, planes=planes))
        fs = g.face_springs.astype(np.int64)
        g.face_springs = np.where(fs >= 0, global_ids[np.clip(fs, 0, None)] if len(global_ids) else -1,
                                  -1).astype(np.int32)
        g.stats["spring_count"] = 0   # face_springs are already global: merge must not shift them
        return g
    # rigid bodies: a single element whose cell is the body itself
    r = float(sim.element_radius[sl.start])
    if info.kind == "rigid_box" and info.shape is not None:
        shape = info.shape
    elif info.kind == "rigid_box":
        he = np.asarray(getattr(info, "half_extents", (r, r, r)), dtype=np.float64)
        shape = shapes_mod.Box(centres[0], he)
    else:
        shape = shapes_mod.Sphere(centres[0], r)
    try:
        v, t = shape.triangle_mesh(resolution=SPHERE_RESOLUTION)
    except TypeError:
        v, t = shape.triangle_mesh()
    ck = cache.key(centres, np.asarray(v, float), np.asarray(t), "rigid", cache.source_hash(cells_mod))
    g = cache.get_or_compute("cells", ck, lambda: cells_mod.compute_cells(centres, v, t, springs=None, convex=True))
    g.stats["spring_count"] = 0
    return g


def scene_geometry(sim, objects=None) -> cells_mod.CellGeometry:
    """Merged CellGeometry of ``objects`` (default: all) in element order."""
    ids = range(len(sim.objects)) if objects is None else objects
    geoms = [object_geometry(sim, i) for i in ids]
    return cells_mod.merge_cell_geometries(geoms)
