"""RViz2 / Foxglove views of the scene without our renderer: ROS message builders only.

* ``element_markers``: ``visualization_msgs/MarkerArray`` of TRIANGLE_LIST markers (frame
  ``world``) with the element cells placed by eq. (8) on the CPU (the same weights as the
  renderer's weight texture), inactive elements left out, chunked so no marker is huge.
  ``cull=True`` leaves out the interior faces sealed on both sides, by the renderer's rule
  (``MeshState.visible_triangles``): a wall at rest is its outer surface only (2048-element
  wall: 74072 -> about 10 % of the triangles), a crack shows its faces as it opens.
* ``element_markers_cdr``: the same MarkerArray as serialized CDR bytes, built with numpy
  (for ``Publisher.publish(bytes)``): rclpy's conversion of 10^5 ``geometry_msgs/Point``
  objects costs ~0.5 s per array; this costs milliseconds and gives the same bytes.
* ``debris_cloud``: ``sensor_msgs/PointCloud2`` with fields x y z size rgb (float32; rgb packed
  PCL-style as 0x00RRGGBB reinterpreted as float32, what RViz expects).
* ``dust_cloud``: PointCloud2 of the dust cells above a threshold, fields x y z intensity
  (intensity = density kg/m^3).

Imports message classes (visualization_msgs, sensor_msgs, geometry_msgs, std_msgs) lazily; never
rclpy.  Source tools/env.sh before importing them.  No GL here.
"""
from __future__ import annotations

import struct
from typing import Optional

import numpy as np

from .renderer import (NO_ELEMENT, Renderer, eq8_positions, eq8_weights, sealed_faces, slot_springs,
                       triangulate_faces)

FRAME_ID = "world"


class MeshState:
    """CPU eq. (8) for the cell meshes: static slots built once, weights from the spring state."""

    def __init__(self, geometry, spring_elements):
        g = geometry
        self.geometry = g
        n = self.n_elements = int(g.n_elements)
        off = np.asarray(g.cell_vertex_offsets, dtype=np.int64)
        self.owners = np.repeat(np.arange(n), np.diff(off))
        self.elems = np.asarray(g.vertex_elements, dtype=np.uint32).reshape(-1, 4)
        self.rel = np.asarray(g.vertex_relative, dtype=np.float64).reshape(-1, 4, 3)
        self.n_springs = len(np.asarray(spring_elements).reshape(-1, 2))
        self.slot_spring = slot_springs(self.elems, self.owners, spring_elements, n)
        self.tris, self.tri_face, self.tri_off = triangulate_faces(g)
        self.tri_owner = self.owners[self.tris[:, 0]]
        # for culling: the copies of each geometric vertex (the renderer's clusters; static,
        # no GL), and per face its owner, neighbour and vertex list
        _rel, self.cluster = Renderer.canonical_relative(g, self.elems, self.rel, self.owners)
        fo = np.asarray(g.face_vertex_offsets, dtype=np.int64)
        self.face_vertex_indices = np.asarray(g.face_vertex_indices, dtype=np.int64)
        self.face_starts = fo[:-1]
        self.face_nonempty = np.diff(fo) > 0
        self.face_owner = np.repeat(np.arange(n), np.diff(np.asarray(g.cell_face_offsets, dtype=np.int64)))
        self.face_neighbor = np.asarray(g.face_neighbors, dtype=np.int64)
        self._cull_key = None
        self._cull_keep = None

    def sealed_triangles(self, intact=None, active=None) -> np.ndarray:
        """(T,) bool: triangles of faces sealed inside the solid, by the renderer's rule
        (``renderer.sealed_faces``): the cells on both sides are active and every copy of
        every vertex of the face is fully connected (each used slot's spring intact and its
        element active), so the copies coincide and the face touches its twin.  The renderer
        draws exactly the others (its shader then drops those of inactive elements)."""
        n = self.n_elements
        act = np.ones(n, bool) if active is None else np.asarray(active, bool).reshape(n)
        intact = np.ones(self.n_springs, bool) if intact is None else np.asarray(intact, bool)
        sealed = sealed_faces(eq8_weights(self.slot_spring, intact), self.elems, act, self.cluster,
                              self.face_vertex_indices, self.face_starts, self.face_nonempty, self.face_owner,
                              self.face_neighbor)
        return sealed[self.tri_face]

    def visible_triangles(self, intact=None, active=None) -> np.ndarray:
        """(T,) bool: the triangles of active elements that are not sealed (cached on
        (intact, active): a frame without breaks or fractures reuses the last mask)."""
        n = self.n_elements
        act = np.ones(n, bool) if active is None else np.asarray(active, bool).reshape(n)
        intact = np.ones(self.n_springs, bool) if intact is None else np.asarray(intact, bool)
        key = (intact.tobytes(), act.tobytes())
        if key != self._cull_key:
            self._cull_key = key
            self._cull_keep = ~self.sealed_triangles(intact, act) & act[self.tri_owner]
        return self._cull_keep

    def vertex_positions(self, positions, orientations, intact=None, active=None) -> np.ndarray:
        """(V,3) world positions by eq. (8) (owner in slot 0)."""
        s = self.slot_spring
        intact = np.ones(max(int(s.max()) + 1, 0), bool) if intact is None else np.asarray(intact, bool)
        w = eq8_weights(s, intact)
        return eq8_positions(self.elems, self.rel, w, positions, orientations, active=active)


def _header(stamp=None, frame_id=FRAME_ID):
    from std_msgs.msg import Header  # deferred: render/ never needs ROS; only these builders make messages
    h = Header()
    h.frame_id = frame_id
    if stamp is not None:
        h.stamp = stamp
    return h


def _points(xyz):
    from geometry_msgs.msg import Point  # deferred: render/ never needs ROS; only these builders make messages
    return [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in xyz]


def _kept_triangles(mesh: MeshState, positions, orientations, intact, active, cull: bool):
    """(k, 3, 3) float64 world corners of the triangles to show."""
    p = mesh.vertex_positions(positions, orientations, intact, active)
    if cull:
        keep = mesh.visible_triangles(intact, active)
    else:
        keep = np.ones(len(mesh.tris), bool) if active is None else np.asarray(active, bool)[mesh.tri_owner]
    return p[mesh.tris[keep]]


def element_markers(mesh: MeshState, positions, orientations, intact=None, active=None, stamp=None,
                    color=(0.72, 0.66, 0.58, 1.0), ns="elements", max_triangles: int = 20000,
                    frame_id: str = FRAME_ID, cull: bool = False):
    """MarkerArray: a DELETEALL marker, then TRIANGLE_LIST markers ids 0.. of <= max_triangles."""
    from visualization_msgs.msg import Marker, MarkerArray  # deferred: render/ never needs ROS; only these builders make messages
    from std_msgs.msg import ColorRGBA  # deferred: as above

    corners = _kept_triangles(mesh, positions, orientations, intact, active, cull)
    out = MarkerArray()
    clear = Marker()
    clear.header = _header(stamp, frame_id)
    clear.ns = ns
    clear.action = Marker.DELETEALL
    out.markers.append(clear)
    for k, a in enumerate(range(0, len(corners), max_triangles)):
        m = Marker()
        m.header = _header(stamp, frame_id)
        m.ns = ns
        m.id = k
        m.type = Marker.TRIANGLE_LIST
        m.action = Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 1.0
        m.color = ColorRGBA(r=float(color[0]), g=float(color[1]), b=float(color[2]), a=float(color[3]))
        m.points = _points(corners[a:a + max_triangles].reshape(-1, 3))
        out.markers.append(m)
    return out


class _Cdr:
    """Little-endian plain CDR (XCDR1, what rmw_fastrtps writes for ROS 2 types): primitives
    aligned to their size relative to the start of the payload, after the 4-byte
    encapsulation header; strings as uint32 length (with the NUL) + bytes + NUL."""

    def __init__(self):
        self.parts = [b"\x00\x01\x00\x00"]
        self.n = 0                      # payload bytes so far (alignment origin)

    def _align(self, a: int) -> None:
        pad = (-self.n) % a
        if pad:
            self.parts.append(b"\x00" * pad)
            self.n += pad

    def raw(self, b: bytes, align: int) -> None:
        self._align(align)
        self.parts.append(b)
        self.n += len(b)

    def fmt(self, f: str, *v, align: int) -> None:
        self.raw(struct.pack("<" + f, *v), align)

    def string(self, s: str) -> None:
        b = s.encode() + b"\x00"
        self.fmt("I", len(b), align=4)
        self.parts.append(b)
        self.n += len(b)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def _cdr_marker(w: _Cdr, stamp, frame_id: str, ns: str, mid: int, mtype: int, action: int, color, pts) -> None:
    sec, nsec = (0, 0) if stamp is None else (int(stamp.sec), int(stamp.nanosec))
    w.fmt("iI", sec, nsec, align=4)                      # header.stamp
    w.string(frame_id)
    w.string(ns)
    w.fmt("iii", mid, mtype, action, align=4)
    w.fmt("7d", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, align=8)   # pose (Quaternion w defaults to 1)
    s = 1.0 if action == 0 else 0.0
    w.fmt("3d", s, s, s, align=8)                          # scale
    w.fmt("4f", *(float(c) for c in color), align=4)     # color
    w.fmt("iI", 0, 0, align=4)                           # lifetime
    w.fmt("?", False, align=1)                           # frame_locked
    w.fmt("I", len(pts), align=4)                        # points
    if len(pts):
        w.raw(np.ascontiguousarray(pts, dtype="<f8").tobytes(), 8)
    w.fmt("I", 0, align=4)                               # colors
    w.string("")                                         # texture_resource
    w.fmt("iI", 0, 0, align=4)                           # texture.header.stamp
    w.string("")                                         # texture.header.frame_id
    w.string("")                                         # texture.format
    w.fmt("I", 0, align=4)                               # texture.data
    w.fmt("I", 0, align=4)                               # uv_coordinates
    w.string("")                                         # text
    w.string("")                                         # mesh_resource
    w.string("")                                         # mesh_file.filename
    w.fmt("I", 0, align=4)                               # mesh_file.data
    w.fmt("?", False, align=1)                           # mesh_use_embedded_materials


TRIANGLE_LIST, ADD, DELETEALL = 11, 0, 3     # visualization_msgs/Marker constants


def element_markers_cdr(mesh: MeshState, positions, orientations, intact=None, active=None, stamp=None,
                        color=(0.72, 0.66, 0.58, 1.0), ns="elements", max_triangles: int = 20000,
                        frame_id: str = FRAME_ID, cull: bool = False) -> tuple[bytes, int]:
    """``element_markers`` serialized (same arguments): (CDR bytes, triangles)."""
    corners = _kept_triangles(mesh, positions, orientations, intact, active, cull)
    chunks = range(0, len(corners), max_triangles)
    w = _Cdr()
    w.fmt("I", 1 + len(chunks), align=4)
    _cdr_marker(w, stamp, frame_id, ns, 0, 0, DELETEALL, (0.0, 0.0, 0.0, 0.0), ())
    for k, a in enumerate(chunks):
        _cdr_marker(w, stamp, frame_id, ns, k, TRIANGLE_LIST, ADD, color,
                    corners[a:a + max_triangles].reshape(-1, 3))
    return w.bytes(), len(corners)


def _cloud(fields, data: np.ndarray, stamp=None, frame_id: str = FRAME_ID):
    from sensor_msgs.msg import PointCloud2, PointField  # deferred: render/ never needs ROS; only these builders make messages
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


__all__ = ["MeshState", "element_markers", "element_markers_cdr", "debris_cloud", "dust_cloud", "pack_rgb",
           "read_cloud", "NO_ELEMENT"]
