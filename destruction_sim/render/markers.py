"""RViz2 / Foxglove views of the scene without our renderer: ROS message builders only.

* ``element_markers``: ``visualization_msgs/MarkerArray`` of TRIANGLE_LIST markers (frame
  ``world``) with the element cells placed by eq. (8) on the CPU (the same weights as the
  renderer's weight texture), inactive elements left out, chunked so no marker is huge.
* ``debris_cloud``: ``sensor_msgs/PointCloud2`` with fields x y z size rgb (float32; rgb packed
  PCL-style as 0x00RRGGBB reinterpreted as float32, what RViz expects).
* ``dust_cloud``: PointCloud2 of the dust cells above a threshold, fields x y z intensity
  (intensity = density kg/m^3).

Imports message classes (visualization_msgs, sensor_msgs, geometry_msgs, std_msgs) lazily; never
rclpy.  Source tools/env.sh before importing them.  No GL here.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from .renderer import NO_ELEMENT, eq8_positions, eq8_weights, slot_springs, triangulate_faces

FRAME_ID = "world"


class MeshState:
    """CPU eq. (8) for the cell meshes: static slots built once, weights from the spring state."""

    def __init__(self, geometry, spring_elements):
        g = geometry
        self.geometry = g
        n = g.n_elements
        off = np.asarray(g.cell_vertex_offsets, dtype=np.int64)
        self.owners = np.repeat(np.arange(n), np.diff(off))
        self.elems = np.asarray(g.vertex_elements, dtype=np.uint32).reshape(-1, 4)
        self.rel = np.asarray(g.vertex_relative, dtype=np.float64).reshape(-1, 4, 3)
        self.slot_spring = slot_springs(self.elems, self.owners, spring_elements, n)
        self.tris, self.tri_face, self.tri_off = triangulate_faces(g)
        self.tri_owner = self.owners[self.tris[:, 0]]

    def vertex_positions(self, positions, orientations, intact=None, active=None) -> np.ndarray:
        """(V,3) world positions by eq. (8) (owner in slot 0)."""
        s = self.slot_spring
        intact = np.ones(max(int(s.max()) + 1, 0), bool) if intact is None else np.asarray(intact, bool)
        w = eq8_weights(s, intact)
        return eq8_positions(self.elems, self.rel, w, positions, orientations, active=active)


def _header(stamp=None, frame_id=FRAME_ID):
    from std_msgs.msg import Header
    h = Header()
    h.frame_id = frame_id
    if stamp is not None:
        h.stamp = stamp
    return h


def _points(xyz):
    from geometry_msgs.msg import Point
    return [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in xyz]


def element_markers(mesh: MeshState, positions, orientations, intact=None, active=None, stamp=None,
                    color=(0.72, 0.66, 0.58, 1.0), ns="elements", max_triangles: int = 20000,
                    frame_id: str = FRAME_ID):
    """MarkerArray: a DELETEALL marker, then TRIANGLE_LIST markers ids 0.. of <= max_triangles."""
    from visualization_msgs.msg import Marker, MarkerArray
    from std_msgs.msg import ColorRGBA

    p = mesh.vertex_positions(positions, orientations, intact, active)
    keep = np.ones(len(mesh.tris), bool) if active is None else np.asarray(active, bool)[mesh.tri_owner]
    tris = mesh.tris[keep]
    out = MarkerArray()
    clear = Marker()
    clear.header = _header(stamp, frame_id)
    clear.ns = ns
    clear.action = Marker.DELETEALL
    out.markers.append(clear)
    for k, a in enumerate(range(0, len(tris), max_triangles)):
        m = Marker()
        m.header = _header(stamp, frame_id)
        m.ns = ns
        m.id = k
        m.type = Marker.TRIANGLE_LIST
        m.action = Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 1.0
        m.color = ColorRGBA(r=float(color[0]), g=float(color[1]), b=float(color[2]), a=float(color[3]))
        m.points = _points(p[tris[a:a + max_triangles].reshape(-1)])
        out.markers.append(m)
    return out


def _cloud(fields, data: np.ndarray, stamp=None, frame_id: str = FRAME_ID):
    from sensor_msgs.msg import PointCloud2, PointField
    msg = PointCloud2()
    msg.header = _header(stamp, frame_id)
    msg.height = 1
    msg.width = int(len(data))
    msg.fields = [PointField(name=nm, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, nm in enumerate(fields)]
    msg.is_bigendian = False
    msg.point_step = 4 * len(fields)
    msg.row_step = msg.point_step * msg.width
    msg.is_dense = True
    msg.data = np.ascontiguousarray(data, dtype="<f4").tobytes()
    return msg


def pack_rgb(colors) -> np.ndarray:
    """(n,3) colours in [0,1] -> (n,) float32 holding 0x00RRGGBB bits."""
    c = np.clip(np.round(np.asarray(colors, dtype=np.float64).reshape(-1, 3) * 255), 0, 255).astype(np.uint32)
    return ((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]).astype("<u4").view("<f4")


def debris_cloud(positions, sizes, colors=None, stamp=None, default_color=(0.60, 0.55, 0.48),
                 frame_id: str = FRAME_ID):
    """PointCloud2 x y z size rgb of the debris (size = R, m)."""
    p = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
    n = len(p)
    cols = np.tile(default_color, (n, 1)) if colors is None else colors
    data = np.empty((n, 5), "<f4")
    data[:, :3] = p
    data[:, 3] = np.asarray(sizes, dtype=np.float32).reshape(n)
    data[:, 4] = pack_rgb(cols)
    return _cloud(("x", "y", "z", "size", "rgb"), data, stamp, frame_id)


def dust_cloud(density, origin, cell_size, threshold: float = 1e-5, dims: Optional[tuple] = None,
               stamp=None, frame_id: str = FRAME_ID):
    """PointCloud2 x y z intensity of the cells with density > threshold (cell centres, m).

    density: (nx, ny, nz) indexed [i, j, k], or flat x fastest with dims."""
    d = np.asarray(density, dtype=np.float32)
    if d.ndim != 3:
        nx, ny, nz = (int(v) for v in dims)
        d = d.reshape(nz, ny, nx).transpose(2, 1, 0)
    ijk = np.argwhere(d > threshold)
    data = np.empty((len(ijk), 4), "<f4")
    data[:, :3] = np.asarray(origin, float) + (ijk + 0.5) * float(cell_size)
    data[:, 3] = d[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    return _cloud(("x", "y", "z", "intensity"), data, stamp, frame_id)


def read_cloud(msg) -> dict:
    """PointCloud2 of float32 fields -> {name: (n,) array} (tests and tools)."""
    names = [f.name for f in msg.fields]
    a = np.frombuffer(bytes(msg.data), "<f4").reshape(msg.width * msg.height, len(names))
    return {nm: a[:, i] for i, nm in enumerate(names)}


__all__ = ["MeshState", "element_markers", "debris_cloud", "dust_cloud", "pack_rgb", "read_cloud", "NO_ELEMENT"]
