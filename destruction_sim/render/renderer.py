"""Headless renderer (moderngl on a standalone EGL context): crack-free Voronoi cell meshes by
eq. (8) in the vertex shader, instanced debris, volumetric dust.  No rclpy here.

Paper: Imagire et al. 2009, Sect. 3.4 / 4.4 (eq. 8, weight texture, Fig. 5).

Data on the GPU
---------------
* pose texture (RGBA32F, ``POSE_TEX_WIDTH`` texels per row, 2 texels per element):
  texel 2i = (x, y, z, active), texel 2i+1 = quaternion (x, y, z, w).  Rewritten every frame.
* per vertex (uploaded once by ``set_geometry``): the <= 4 sharing elements as a uvec4
  (``NO_ELEMENT`` = unused), the owner's slot, and the 4 relative coordinates (vertex minus the
  element's centre in that element's frame).  Slots are stored **sorted by element id** (owner
  wherever it falls, ``owner_slot`` says where) and the relative coordinates of all copies of
  one geometric vertex are taken from one representative copy, so every copy of a shared vertex
  evaluates eq. (8) with the same terms in the same order: while the springs hold, the copies
  land on bit-identical positions and the rasterizer leaves no crack.
* weight texture (RGBA8, one texel per vertex, ``WEIGHT_TEX_WIDTH`` per row): channel k is the
  weight of slot k: 1 if that slot is the owner, or the owner and that element are joined by an
  intact pore spring; else 0 (also 0 for an unused slot, and when no spring joins the pair).
  ``update_springs`` rewrites only the texels of the vertices of the faces whose spring changed
  (two faces per spring, one in each cell; ``face_springs`` tells which).

Eq. (8), read with orientation: p_A = sum_J w_J (x_J + R_J rel_AJ) / sum_J w_J.  In the shader a
neighbour whose element is inactive (fractured) also gets weight 0; the cells of inactive
elements are not drawn.  ``naive=True`` draws every cell rigidly with its owner's pose (Fig. 3).

Passes (each timed, ``last_timings`` in ms): upload, meshes (floor + element cells), debris,
dust_light (compute shader: transmittance of every grid cell towards the light), dust (ray
march, composited against the opaque depth), readback.
"""
from __future__ import annotations

import ctypes
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
from scipy.spatial import ConvexHull

from .camera import Camera
from .vertex_cache import VertexCache

NO_ELEMENT = np.uint32(0xFFFFFFFF)
POSE_TEX_WIDTH = 2048     # texels per row of the pose texture (1024 elements per row)
WEIGHT_TEX_WIDTH = 1024   # texels (vertices) per row of the weight texture
TRI_KIND_WIDTH = 2048
SHADER_DIR = Path(__file__).resolve().parent / "shaders"


_GL_FLUSH = []


def _gl_flush() -> None:
    """glFlush on the current context (moderngl 5 has none), looked up through EGL as the
    context's own functions are; a no-op where EGL does not load. It only hands the commands so
    far to the driver, so it changes no pixel."""
    if not _GL_FLUSH:
        fn = None
        try:
            get = ctypes.CDLL("libEGL.so.1").eglGetProcAddress
            get.restype, get.argtypes = ctypes.c_void_p, [ctypes.c_char_p]
            addr = get(b"glFlush")
            fn = ctypes.CFUNCTYPE(None)(addr) if addr else None
        except (OSError, AttributeError):
            pass
        _GL_FLUSH.append(fn)
    if _GL_FLUSH[0] is not None:
        _GL_FLUSH[0]()


def _shader(name: str, defines=()) -> str:
    """A shader's source with eq8.glsl included and ``#define NAME`` lines after its #version."""
    src = (SHADER_DIR / name).read_text()
    if "//#include eq8.glsl" in src:
        src = src.replace("//#include eq8.glsl", (SHADER_DIR / "eq8.glsl").read_text())
    if defines:
        head, rest = src.split("\n", 1)
        src = head + "\n" + "".join(f"#define {d}\n" for d in defines) + rest
    return src


# ----------------------------------------------------------------------------- parameters

@dataclass
class RenderParams:
    """Lights, materials and pass settings.  Colours linear RGB in [0, 1]."""

    background: tuple = (0.70, 0.77, 0.86)
    light_dir: tuple = (-0.45, -0.60, 0.66)       # towards the light (normalised on use)
    light_color: tuple = (0.95, 0.92, 0.85)
    sky_color: tuple = (0.42, 0.46, 0.52)          # hemisphere ambient, from above
    ground_color: tuple = (0.22, 0.20, 0.18)       # hemisphere ambient, from below
    mesh_color: tuple = (0.72, 0.66, 0.58)         # default element colour
    color_variation: float = 0.12                  # per-element brightness jitter (0 = none)
    interior_tint: float = 0.72                    # multiplier on interior (fracture) faces
    specular: float = 0.06
    shininess: float = 24.0
    debris_color: tuple = (0.60, 0.55, 0.48)
    debris_lod_px: float = 2.0          # pieces smaller on screen (pixels across) are drawn as a
                                        # 20-triangle proxy of their cell; 0: always the cell mesh
    floor: bool = True
    floor_z: float = 0.0
    floor_tile: float = 0.25                       # m, checker tile (dark lines every metre)
    floor_half_extent: Optional[float] = None      # m; None: 4 x the scene's radius, >= 2 m
    floor_a: tuple = (0.78, 0.78, 0.76)
    floor_b: tuple = (0.62, 0.62, 0.60)
    # dust
    dust_extinction: float = 1000.0     # m^2/kg: 1/m of extinction per kg/m^3 (~1 um particles)
    dust_albedo: tuple = (0.80, 0.75, 0.68)
    dust_ambient: tuple = (0.30, 0.32, 0.36)
    dust_g: float = 0.3                 # Henyey-Greenstein asymmetry (forward scattering)
    dust_step_cells: float = 1.0        # view-march step, in cells
    dust_light_steps: int = 256         # cap on light-march steps per light cell
    dust_light_downsample: int = 2      # density cells per light-transmittance cell (1 or 2)
    dust_resolution_scale: int = 0      # screen pixels per dust ray along x and y (1, 2 or 4; 0: by
                                        # the width, 2 up to 639 px, 4 from 640);
                                        # the ray stops at the nearest opaque depth of its footprint
    dust_upsample: str = "depth"        # low-res dust to the screen: "depth" (bilinear, nearest
                                        # depth across edges) or "nearest"
    dust_depth_tol: float = 0.02        # relative depth difference that counts as an edge
    dust_gather: bool = True            # the depth upsample reads its 4 dust pixels by textureGather and
                                        # writes a dust-free block instead of discarding it (same pixels;
                                        # llvmpipe: ~1/4 less of the upsample at 1280x720)
    dust_skip_empty: bool = True        # jump over empty bricks (exact: the samples are the same)
    dust_brick: int = 4                 # density cells per brick edge of the occupancy grid
    dust_light_clip: bool = True        # light march only for the cells near the occupied box, stopped
                                        # past it (exact: the view march reads no other cell, it adds 0 there)
    dust_scissor: bool = True           # march and upsample only over the occupied box's projection (exact)
    dust_detail_box: bool = True        # the detail layers uploaded over the occupied box only (exact:
                                        # the march reads no other detail texel)
    detail_strength: float = 0.6        # 0: detail field ignored
    noise_period_cells: float = 8.0     # advected coordinates (in cells) per noise tile
    noise_size: int = 32
    noise_seed: int = 7
    sync_timings: bool = True           # ctx.finish() after every pass (true per-pass times)
    cull_hidden_faces: bool = True      # skip interior faces sealed on both sides (see Renderer)
    cache_vertices: bool = True         # keep eq. (8) vertices of elements that did not move (vertex_cache)
    vertex_tolerance_px: float = 0.25   # ... by more than this many pixels
    sort_front_to_back: bool = True     # draw the cells nearest first (by rest centre; early depth test)
    floor_last: bool = True             # the floor after the meshes: its hidden fragments fail the depth test
                                        # (a drawn floor only: floor_blit, the default, copies it in first)
    split_interior: bool = True         # interior (fracture) triangles drawn after the others, tinted by a
                                        # uniform: no per-fragment lookup of its kind (llvmpipe: ~1/4 of the cells' draw)
    flush_runs: bool = True             # glFlush after the cells' exterior run and the near debris: llvmpipe rasterizes
                                        # them on its threads while this one sets up the next draws (same commands, same image)
    floor_cache: bool = True            # the floor's shaded colour kept while the camera stays (exact)
    floor_blit: bool = True             # with floor_cache: each frame starts as a copy of the cached floor's
                                        # colour and depth (the floor drawn first, as without floor_last)
                                        # instead of a clear and a floor draw (llvmpipe: ~4 ms at 1280x720)
    cull_back_faces: bool = True        # cells and debris are closed convex meshes wound CCW outwards:
                                        # their back faces are hidden by their own front faces
    seal_tolerance_px: float = 0.25     # interior faces whose vertex copies all agree within this many
                                        # pixels are culled as sealed (sealing.py); 0: only faces whose
                                        # copies coincide by their weights (exact)

    @classmethod
    def previous(cls, **kw) -> "RenderParams":
        """The renderer before the fast path (for side-by-side timing): no back-face culling,
        every debris its cell mesh, dust at half resolution, nearest upsample, no skip."""
        base = dict(cull_back_faces=False, cache_vertices=False, sort_front_to_back=False, floor_last=False, debris_lod_px=0.0, dust_resolution_scale=2, dust_upsample="nearest",
                    dust_skip_empty=False, dust_scissor=False, floor_cache=False, floor_blit=False, seal_tolerance_px=0.0,
                    dust_light_clip=False, split_interior=False, flush_runs=False, dust_gather=False,
                    dust_detail_box=False)
        return cls(**(base | kw))

    @classmethod
    def full_detail(cls, **kw) -> "RenderParams":
        """The reference the fast path is compared with: every debris its cell mesh, one dust
        ray per pixel, no culling beyond the sealed faces, no skip."""
        return cls.previous(**({"dust_resolution_scale": 1} | kw))

    def dust_scale(self, width: int) -> int:
        """Screen pixels per dust ray (``dust_resolution_scale``, or by the width when 0)."""
        s = int(self.dust_resolution_scale)
        if s == 0:
            s = 4 if width >= 640 else 2
        if s not in (1, 2, 4):
            raise ValueError(f"dust_resolution_scale {s}: must be 0 (auto), 1, 2 or 4")
        return s


@dataclass
class DebrisFrame:
    """Debris of one frame: positions (D,3), orientations (D,4 xyzw), sizes R (D,) [m],
    source elements (D,) whose cell mesh is drawn scaled by R / (2 r)."""

    positions: np.ndarray
    orientations: np.ndarray
    sizes: np.ndarray
    source_elements: np.ndarray
    colors: Optional[np.ndarray] = None   # (D,3) optional


@dataclass
class DustFrame:
    """Dust density on a regular grid.

    density: (nx, ny, nz) array indexed [i, j, k] (any memory order), or flat with x fastest
      (index i + nx (j + ny k)) together with ``dims``; kg/m^3.
    origin (3,) m: min corner; cell_size m.
    detail: optional advected texture coordinates in cells, (3, nx, ny, nz) indexed [c, i, j, k],
      or two layers (2, 3, nx, ny, nz) blended with ``detail_weights`` (2,).
    """

    density: np.ndarray
    origin: np.ndarray
    cell_size: float
    dims: Optional[tuple] = None
    detail: Optional[np.ndarray] = None
    detail_weights: Optional[np.ndarray] = None

    def grid_dims(self):
        if self.dims is not None:
            return tuple(int(d) for d in self.dims)
        d = np.asarray(self.density)
        if d.ndim != 3:
            raise ValueError("flat dust density needs dims=(nx, ny, nz)")
        return tuple(int(s) for s in d.shape)

    def density_xfast(self) -> np.ndarray:
        """float32 C-array of shape (nz, ny, nx) (flat order x fastest); float16 when the density is."""
        nx, ny, nz = self.grid_dims()
        d = np.asarray(self.density)
        d = d if d.dtype == np.float16 else d.astype(np.float32, copy=False)
        if d.ndim == 3:
            if d.shape != (nx, ny, nz):
                raise ValueError(f"density shape {d.shape} != dims {(nx, ny, nz)}")
            return np.ascontiguousarray(d.transpose(2, 1, 0))
        return np.ascontiguousarray(d.reshape(nz, ny, nx))

    def detail_layers(self):
        """List of (nz, ny, nx, 3) float32 arrays (float16 when the detail is float16), and weights."""
        if self.detail is None:
            return [], []
        nx, ny, nz = self.grid_dims()
        d = np.asarray(self.detail)
        d = d if d.dtype == np.float16 else d.astype(np.float32, copy=False)
        if d.ndim == 4:
            d = d[None]
        if d.shape[1:] != (3, nx, ny, nz):
            raise ValueError(f"detail shape {d.shape} does not match dims {(nx, ny, nz)}")
        layers = [np.ascontiguousarray(x.transpose(3, 2, 1, 0)) for x in d[:2]]
        w = np.ones(len(layers)) if self.detail_weights is None else np.asarray(self.detail_weights, float)
        return layers, list(w[:len(layers)])


# ----------------------------------------------------------------------------- CPU side of eq. (8)

def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v (..., 3) by unit quaternions q (..., 4) in x y z w order."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def spring_lookup(spring_elements: np.ndarray, n_elements: int):
    """Sorted pair keys and spring ids: key = min * N + max."""
    se = np.asarray(spring_elements, dtype=np.int64).reshape(-1, 2)
    a, b = np.minimum(se[:, 0], se[:, 1]), np.maximum(se[:, 0], se[:, 1])
    keys = a * n_elements + b
    order = np.argsort(keys, kind="stable")
    return keys[order], order


def slot_springs(vertex_elements, owners, spring_elements, n_elements) -> np.ndarray:
    """(V,4) int64: spring joining the vertex owner and the slot's element; -2 for the owner's
    own slot, -1 for an unused slot or a pair without a spring."""
    ve = np.asarray(vertex_elements, dtype=np.int64)
    ve = np.where(ve == int(NO_ELEMENT), -1, ve)
    own = np.asarray(owners, dtype=np.int64)[:, None]
    out = np.full(ve.shape, -1, dtype=np.int64)
    used = ve >= 0
    out[used & (ve == own)] = -2
    other = used & (ve != own)
    keys, ids = spring_lookup(spring_elements, n_elements)
    if len(keys):
        a = np.minimum(ve, own)[other]
        b = np.maximum(ve, own)[other]
        k = a * n_elements + b
        pos = np.clip(np.searchsorted(keys, k), 0, len(keys) - 1)
        hit = keys[pos] == k
        vals = np.where(hit, ids[pos], -1)
        out[other] = vals
    return out


def eq8_weights(slot_spring: np.ndarray, intact: np.ndarray) -> np.ndarray:
    """(V,4) uint8 in {0, 1}: owner slot 1, slot with an intact spring 1, else 0."""
    intact = np.asarray(intact, dtype=bool)
    ss = slot_spring
    w = (ss == -2)
    ok = ss >= 0
    w[ok] = intact[ss[ok]]
    return w.astype(np.uint8)


def eq8_positions(elems, rel, weights, positions, orientations, active=None, owner_slot=None) -> np.ndarray:
    """Reference (numpy, float64) eq. (8): (V,3) vertex positions.  elems (V,4) with
    NO_ELEMENT/-1 unused, rel (V,4,3), weights (V,4) 0/1, owner_slot (V,) (default 0).
    With ``active``, an inactive non-owner element gets weight 0 (as in the shader)."""
    e = np.asarray(elems, dtype=np.int64)
    e = np.where(e == int(NO_ELEMENT), -1, e)
    w = np.asarray(weights, dtype=np.float64) * (e >= 0)
    ec = np.clip(e, 0, None)
    x = np.asarray(positions, dtype=np.float64)[ec]
    q = np.asarray(orientations, dtype=np.float64)[ec]
    if active is not None:
        os_ = np.zeros(len(e), dtype=np.int64) if owner_slot is None else np.asarray(owner_slot, np.int64)
        is_owner = np.arange(4)[None, :] == os_[:, None]
        w = w * (np.asarray(active, dtype=bool)[ec] | is_owner)
    p = x + quat_rotate(q, np.asarray(rel, dtype=np.float64))
    return (w[..., None] * p).sum(axis=1) / np.maximum(w.sum(axis=1), 1.0)[:, None]


def sealed_faces(weights, vertex_elements, active, cluster, face_vertex_indices, face_starts, face_nonempty,
                 face_owner, face_neighbor) -> np.ndarray:
    """(F,) bool: faces sealed inside the solid, which cannot be seen: the cells on both
    sides are active and every copy of every vertex of the face is fully connected (each
    used slot's weight 1 and its element active), so all copies coincide bit for bit and
    the face touches its twin. weights (V, 4) of eq. (8); cluster (V,) the copies of each
    geometric vertex; the face arrays as in CellGeometry. The renderer culls these, and
    markers leaves them out of the MarkerArray."""
    ve = vertex_elements
    used = ve != NO_ELEMENT
    e_act = active[np.where(used, ve, 0).astype(np.int64)] | ~used
    fully = np.all(((weights == 1) | ~used) & e_act, axis=1)
    cl = np.ones(cluster.max() + 1 if len(cluster) else 0, bool)
    np.logical_and.at(cl, cluster, fully)
    fv = cl[cluster][face_vertex_indices].astype(np.uint8)
    face_full = np.zeros(len(face_owner), bool)
    if face_nonempty.any():
        face_full[face_nonempty] = np.minimum.reduceat(fv, face_starts[face_nonempty]).astype(bool)
    nb = face_neighbor
    return (nb >= 0) & face_full & active[face_owner] & active[np.maximum(nb, 0)]


def _positive(a: np.ndarray) -> np.ndarray:
    """a > 0 (bool, same shape); for float16 on the bits (numpy converts every half to compare it):
    the positive halves, inf included, are the bit patterns 1 .. 0x7C00."""
    if a.dtype != np.float16:
        return a > 0
    return (a.view(np.uint16) - np.uint16(1)) < np.uint16(0x7C00)


def occupied_ranges(occupied: np.ndarray) -> list:
    """[(first, end) along x, y, z] of the cells of ``occupied`` (nz, ny, nx) bool holding a True,
    widened by one cell each way (clamped to the grid; end exclusive): the cells a trilinear
    sample with a nonzero result reads. Needs one True. Each axis is searched only within the
    ranges found before it (z, then y, then x), so a small plume costs one pass over the grid."""
    nz, ny, nx = occupied.shape
    zs = np.flatnonzero(occupied.reshape(nz, ny * nx).any(axis=1))
    sub = occupied[zs[0]:zs[-1] + 1]
    ys = np.flatnonzero(sub.any(axis=(0, 2)))
    xs = np.flatnonzero(sub[:, ys[0]:ys[-1] + 1].any(axis=(0, 1)))
    return [(max(int(a[0]) - 1, 0), min(int(a[-1]) + 2, n)) for a, n in ((xs, nx), (ys, ny), (zs, nz))]


def brick_occupancy(occupied: np.ndarray, brick: int) -> np.ndarray:
    """(bz, by, bx) bool from (nz, ny, nx) bool cells: a brick of ``brick``^3 cells is marked when
    it or one of its 26 neighbours holds an occupied cell, so a trilinear sample anywhere inside
    an unmarked brick (it reads cells at most one beyond the brick) is exactly 0."""
    o = np.asarray(occupied, bool)
    pad = [(0, -(-n // brick) * brick - n) for n in o.shape]
    if any(p[1] for p in pad):
        o = np.pad(o, pad)
    nb = [n // brick for n in o.shape]
    # or-ing the brick's slices axis by axis: numpy's any() over the three short axes at once took
    # ~1.7 ms of a 64^3 frame, this ~0.2 ms
    a = o.reshape(nb[0] * brick, nb[1] * brick, nb[2], brick)
    b = a[..., 0].copy()
    for k in range(1, brick):
        b |= a[..., k]
    a = b.reshape(nb[0] * brick, nb[1], brick, nb[2])
    b = a[:, :, 0].copy()
    for k in range(1, brick):
        b |= a[:, :, k]
    a = b.reshape(nb[0], brick, nb[1], nb[2])
    b = a[:, 0].copy()
    for k in range(1, brick):
        b |= a[:, k]
    d = np.pad(b, 1)
    out = np.zeros_like(b)
    for dz in range(3):
        for dy in range(3):
            for dx in range(3):
                out |= d[dz:dz + nb[0], dy:dy + nb[1], dx:dx + nb[2]]
    return out


def _icosahedron():
    """12 unit directions and 20 triangles wound CCW seen from outside."""
    phi = (1.0 + 5.0 ** 0.5) / 2.0
    v = np.array([(0, a, b * phi) for a in (-1, 1) for b in (-1, 1)] + [(a, b * phi, 0) for a in (-1, 1) for b in (-1, 1)]
                 + [(a * phi, 0, b) for a in (-1, 1) for b in (-1, 1)], float)
    v /= np.linalg.norm(v, axis=1)[:, None]
    t = ConvexHull(v).simplices.copy()
    flip = np.einsum("ij,ij->i", np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), v[t].sum(1)) < 0
    t[flip] = t[flip][:, ::-1]
    return v, t


PROXY_DIRS, PROXY_TRIS = _icosahedron()


def support_distances(g, dirs) -> np.ndarray:
    """(N, K) float32: for each cell, max over its vertices (owner frame) of dot(v, dir_k); the
    debris proxy puts its vertex k at support_k * dir_k, an icosahedron fitted to the cell."""
    off = np.asarray(g.cell_vertex_offsets, dtype=np.int64)
    d = np.asarray(g.vertex_positions, float) @ np.asarray(dirs, float).T
    out = np.full((len(off) - 1, d.shape[1]), 0.0)
    ne = np.diff(off) > 0
    out[ne] = np.maximum.reduceat(d, off[:-1][ne], axis=0)
    return out.astype(np.float32)


def triangulate_faces(g):
    """Fan triangulation of every (convex, CCW) cell face.  Returns (tris (T,3) uint32 global
    vertex ids, face of each triangle (T,), per-element triangle offsets (N+1,))."""
    fo = np.asarray(g.face_vertex_offsets, dtype=np.int64)
    fvi = np.asarray(g.face_vertex_indices, dtype=np.int64)
    face_len = np.diff(fo)
    tri_count = np.maximum(face_len - 2, 0)
    t_face = np.repeat(np.arange(len(face_len)), tri_count)
    t_k = np.arange(len(t_face)) - np.repeat(np.cumsum(tri_count) - tri_count, tri_count)
    base = fo[t_face]
    tris = np.stack([fvi[base], fvi[base + t_k + 1], fvi[base + t_k + 2]], axis=1).astype(np.uint32)
    cfo = np.asarray(g.cell_face_offsets, dtype=np.int64)
    tri_off = np.concatenate([[0], np.cumsum(tri_count)])[cfo]
    return tris, t_face, tri_off


# ----------------------------------------------------------------------------- renderer

class Renderer:
    """Headless renderer.

    Renderer(width, height, camera=None, params=None, ctx=None)
      set_geometry(cell_geometry, spring_elements, radii=None, element_colors=None)
      update_springs(intact) -> int          (texels written)
      render(positions, orientations, active=None, debris=None, dust=None, naive=False)
          -> (H, W, 3) uint8
      eq8_vertex_positions(positions, orientations, active=None, naive=False) -> (V, 4) float32
    """

    def __init__(self, width: int, height: int, camera: Optional[Camera] = None,
                 params: Optional[RenderParams] = None, ctx=None):
        import moderngl  # deferred: GL only here; markers and viz_node use the mesh code without it

        self.width, self.height = int(width), int(height)
        self.camera = camera
        self.params = params or RenderParams()
        self._mgl = moderngl
        self._own_ctx = ctx is None
        self.ctx = ctx or moderngl.create_standalone_context(backend="egl")
        if self.ctx.version_code < 430:
            raise RuntimeError(f"need OpenGL 4.3 (compute, indirect), got {self.ctx.version_code}")
        self.gl_renderer = self.ctx.info.get("GL_RENDERER", "?")
        ctx = self.ctx
        self.color_tex = ctx.texture((self.width, self.height), 4)
        self.depth_tex = ctx.depth_texture((self.width, self.height))
        self.fbo = ctx.framebuffer(color_attachments=[self.color_tex], depth_attachment=self.depth_tex)
        self.fbo_dust = ctx.framebuffer(color_attachments=[self.color_tex])
        self.prog_mesh = ctx.program(vertex_shader=_shader("mesh.vert"), fragment_shader=_shader("lit.frag"))
        # the cells with each triangle's kind looked up per fragment (split_interior off)
        kind = _shader("lit.frag", ["TRI_KIND"])
        self.prog_mesh_kind = ctx.program(vertex_shader=_shader("mesh.vert"), fragment_shader=kind)
        self.prog_cached_kind = ctx.program(vertex_shader=_shader("mesh_cached.vert"), fragment_shader=kind)
        self.prog_debris = ctx.program(vertex_shader=_shader("debris.vert"), fragment_shader=_shader("lit.frag"))
        self.prog_cached = ctx.program(vertex_shader=_shader("mesh_cached.vert"), fragment_shader=_shader("lit.frag"))
        self.prog_proxy = ctx.program(vertex_shader=_shader("debris_proxy.vert"), fragment_shader=_shader("lit.frag"))
        self.prog_floor = ctx.program(vertex_shader=_shader("floor.vert"), fragment_shader=_shader("floor.frag"))
        self.prog_dust = ctx.program(vertex_shader=_shader("fullscreen.vert"), fragment_shader=_shader("dust.frag"))
        self.prog_feedback = ctx.program(vertex_shader=_shader("feedback.vert"), varyings=["out_pos"])
        self.cs_light = ctx.compute_shader(_shader("dust_light.comp"))
        self._floor_quad = ctx.buffer(np.array([-1, -1, 1, -1, -1, 1, 1, 1], dtype="f4").tobytes())
        self.floor_vao = ctx.vertex_array(self.prog_floor, [(self._floor_quad, "2f", "in_xy")])
        self.prog_floor_cached = ctx.program(vertex_shader=_shader("floor.vert"),
                                             fragment_shader=_shader("floor_cached.frag"))
        self.floor_cached_vao = ctx.vertex_array(self.prog_floor_cached, [(self._floor_quad, "2f", "in_xy")])
        self._floor_cache = None        # (key, colour texture, depth texture, framebuffer)
        self.fullscreen_vao = ctx.vertex_array(self.prog_dust, [])
        self._noise_tex = None
        self._dust_tex = {}
        self._dust_lo_targets: dict = {}
        self._comp: dict = {}            # dust upsample programs, by dust_gather: (program, vertex array)
        self.geometry = None
        self.last_timings: dict = {}
        self.last_weight_texels: np.ndarray = np.zeros(0, dtype=np.int64)
        self.stats: dict = {}

    # ------------------------------------------------------------------ geometry
    def set_geometry(self, geometry, spring_elements, radii=None, element_colors=None) -> None:
        """Upload the static cell meshes once.

        geometry: ``destruction_sim.core.cells.CellGeometry`` (ElementGeometry.msg layout).
        spring_elements: (S, 2) element pairs of the pore springs (all intact initially).
        radii: (N,) element radii r [m] for the debris scale R / (2r); default: the radius of
          the sphere with the cell's volume.
        element_colors: optional (N, 3) colours in [0, 1].
        """
        g = geometry
        n = int(g.n_elements)
        nv, owners, slots = self._vertex_tables(g, spring_elements)
        self._spring_vertices(g, nv)
        tris, interior = self._triangle_tables(g, n)
        self._colours_and_radii(g, n, radii, element_colors)
        self._upload_geometry(g, (n, nv, owners), slots, (tris, interior))
        self.geometry = g
        self._n = n
        self._nv = nv
        wv = g.world_vertices()
        lo, hi = wv.min(axis=0), wv.max(axis=0)
        self.scene_bounds = (lo, hi)
        if self.camera is None:
            self.camera = Camera.frame_bounds(lo, hi, aspect=self.width / self.height)

    def _vertex_tables(self, g, spring_elements):
        """Per-vertex sharing slots sorted by element, their eq. (8) springs and weights.
        Returns (vertex count, owner of each vertex, (slot elements, slot offsets, owner slot))."""
        n = int(g.n_elements)
        off = np.asarray(g.cell_vertex_offsets, dtype=np.int64)
        nv = int(off[-1])
        owners = np.repeat(np.arange(n), np.diff(off))
        ve = np.asarray(g.vertex_elements, dtype=np.uint32).reshape(nv, 4)
        rel = np.asarray(g.vertex_relative, dtype=np.float64).reshape(nv, 4, 3)
        if not np.all(ve[:, 0] == owners):
            raise ValueError("vertex_elements slot 0 must be the vertex owner")
        se = np.asarray(spring_elements, dtype=np.int64).reshape(-1, 2)
        n_springs = len(se)

        # canonical relative coordinates: every copy of a geometric vertex takes, for each of
        # its sharing elements, the offset stored with one representative copy
        rel, self._cluster = self.canonical_relative(g, ve, rel, owners)
        self._cluster = np.ascontiguousarray(self._cluster, dtype=np.int64)
        self._n_clusters = int(self._cluster.max()) + 1 if len(self._cluster) else 0
        # sort slots by element id (NO_ELEMENT = max sorts last)
        order = np.argsort(ve, axis=1, kind="stable")
        ve_s = np.take_along_axis(ve, order, axis=1)
        rel_s = np.take_along_axis(rel, order[..., None], axis=1)
        owner_slot = np.argmax(order == 0, axis=1).astype(np.int32)

        self._slot_spring = slot_springs(ve_s, owners, se, n)
        self._intact = np.ones(n_springs, dtype=bool)
        self._weights = eq8_weights(self._slot_spring, self._intact)
        self._vertex_elements = ve_s
        self._vertex_relative = rel_s
        self._owner_slot = owner_slot
        self._owners = owners
        return nv, owners, (ve_s, rel_s, owner_slot)

    def _spring_vertices(self, g, nv):
        """spring -> vertices of the faces across it (CSR), plus any vertex whose slot references
        the spring without lying on those faces (none in general position; counted in stats)."""
        n_springs = len(self._intact)
        fo = np.asarray(g.face_vertex_offsets, dtype=np.int64)
        fvi = np.asarray(g.face_vertex_indices, dtype=np.int64)
        fs = np.asarray(g.face_springs, dtype=np.int64)
        face_len = np.diff(fo)
        face_of_idx = np.repeat(np.arange(len(fs)), face_len)
        sp_of_idx = fs[face_of_idx]
        m = sp_of_idx >= 0
        pair_face = np.unique(sp_of_idx[m] * nv + fvi[m])
        ss = self._slot_spring
        sl = ss >= 0
        pair_slot = np.unique(ss[sl] * nv + np.nonzero(sl)[0])
        extra = np.setdiff1d(pair_slot, pair_face)
        pairs = np.union1d(pair_face, extra)
        sp_ids, v_ids = pairs // max(nv, 1), pairs % max(nv, 1)
        self._spring_vptr = np.searchsorted(sp_ids, np.arange(n_springs + 1))
        self._spring_verts = v_ids
        self.stats = {"vertices": nv, "elements": int(g.n_elements), "springs": n_springs,
                      "weight_vertices_off_face": int(len(np.unique(extra % max(nv, 1)))),
                      "springs_without_face": int(n_springs - len(np.unique(sp_of_idx[m])))}

    def _triangle_tables(self, g, n):
        """Triangles (fans of the CCW polygons), grouped by element (faces are ordered by
        element), and the face tables culling reads. Returns (triangles, interior flags)."""
        tris, t_face, tri_off = triangulate_faces(g)
        self._elem_index_first = (3 * tri_off[:-1]).astype(np.uint32)
        self._elem_index_count = (3 * np.diff(tri_off)).astype(np.uint32)
        self.n_triangles = len(tris)
        interior = (np.asarray(g.face_neighbors) >= 0)[t_face].astype(np.uint8) * 255
        self._tris, self._tri_face, self._tri_interior = tris, t_face, interior
        fo_ = np.asarray(g.face_vertex_offsets, dtype=np.int64)
        self._face_vertex_indices = np.asarray(g.face_vertex_indices, dtype=np.int64)
        self._face_starts = fo_[:-1]
        self._face_nonempty = np.diff(fo_) > 0
        self._face_owner = np.repeat(np.arange(n), np.diff(np.asarray(g.cell_face_offsets, dtype=np.int64)))
        self._face_neighbor = np.asarray(g.face_neighbors, dtype=np.int64)
        self._face_table = (self._face_vertex_indices, self._face_starts, np.diff(fo_), self._face_owner,
                            self._face_neighbor)      # sealing.sealed_within's faces
        self._cull_key = self._seal_in = None
        return tris, interior

    def _colours_and_radii(self, g, n, radii, element_colors):
        if element_colors is None:
            base_c = np.asarray(self.params.mesh_color, dtype=np.float64)
            h = (np.arange(n, dtype=np.uint64) * np.uint64(2654435761)) % np.uint64(1 << 32)
            jitter = (h.astype(np.float64) / 2.0 ** 32 - 0.5) * 2.0 * self.params.color_variation
            element_colors = np.clip(base_c[None, :] * (1.0 + jitter[:, None]), 0, 1)
        self._element_colors = np.asarray(element_colors, dtype=np.float32).reshape(n, 3)
        # radii for debris
        if radii is None:
            radii = np.cbrt(3.0 * np.asarray(g.cell_volumes, dtype=np.float64) / (4.0 * np.pi))
        self._radii = np.asarray(radii, dtype=np.float64).reshape(n)

    def _upload_geometry(self, g, sizes, slots, triangles):
        """GPU buffers, vertex arrays and textures of the geometry; sizes = (elements,
        vertices, vertex owners), slots as _vertex_tables gives them, triangles =
        (triangles, interior flags)."""
        n, nv, owners = sizes
        ve_s, rel_s, owner_slot = slots
        tris, interior = triangles
        ctx = self.ctx
        self._release_geometry()
        vdata = np.zeros(nv, dtype=[("elems", "<u4", 4), ("owner", "<i4"), ("rel", "<f4", (4, 3)),
                                    ("color", "<f4", 3)])
        vdata["elems"] = ve_s
        vdata["owner"] = owner_slot
        vdata["rel"] = rel_s.astype(np.float32)
        vdata["color"] = self._element_colors[owners]
        self._vbo = ctx.buffer(vdata.tobytes())
        self._ibo = ctx.buffer(tris.tobytes())
        fmt = "4u4 i4 3f4 3f4 3f4 3f4 3f4"
        names = ["in_elems", "in_owner_slot", "in_rel0", "in_rel1", "in_rel2", "in_rel3", "in_color"]
        self._mesh_ibo = ctx.buffer(tris.tobytes())
        self._mesh_vao, self._mesh_vao_kind = (
            ctx.vertex_array(prog, [(self._vbo, fmt, *names)], index_buffer=self._mesh_ibo, index_element_size=4)
            for prog in (self.prog_mesh, self.prog_mesh_kind))
        self.n_drawn_triangles = len(tris)
        self._fb_vao = ctx.vertex_array(self.prog_feedback, [(self._vbo, "4u4 i4 3f4 3f4 3f4 3f4 12x", *names[:6])])
        self._n, self._nv = n, nv
        self._vcache = VertexCache(self)
        self._cached_vao, self._cached_vao_kind = (
            ctx.vertex_array(prog, [(self._vcache.buffer, "4f4", "in_pos"), (self._vbo, "68x 3f4", "in_color")],
                             index_buffer=self._mesh_ibo, index_element_size=4)
            for prog in (self.prog_cached, self.prog_cached_kind))
        self._debris_vbo = ctx.buffer(g.vertex_positions.astype(np.float32).tobytes())
        self._debris_inst = None
        self._debris_vao = None
        self._debris_cap = 0
        self._support = support_distances(g, PROXY_DIRS)
        self._proxy_vbo = ctx.buffer(PROXY_DIRS.astype(np.float32).tobytes())
        self._proxy_ibo = ctx.buffer(PROXY_TRIS.astype(np.uint32).tobytes())
        self._proxy_inst = None
        self._proxy_vao = None
        self._proxy_cap = 0

        ph = -(-(2 * n) // POSE_TEX_WIDTH)
        self._pose_tex = ctx.texture((POSE_TEX_WIDTH, ph), 4, dtype="f4")
        self._pose_tex.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
        self._pose_buf = np.zeros((ph * POSE_TEX_WIDTH, 4), dtype=np.float32)
        wh = -(-nv // WEIGHT_TEX_WIDTH)
        self._weight_tex = ctx.texture((WEIGHT_TEX_WIDTH, wh), 4, dtype="f1")
        self._weight_tex.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
        wfull = np.zeros((wh * WEIGHT_TEX_WIDTH, 4), dtype=np.uint8)
        wfull[:nv] = self._weights * 255
        self._weight_tex.write(wfull.tobytes())
        th = max(-(-len(tris) // TRI_KIND_WIDTH), 1)
        tk = np.zeros(th * TRI_KIND_WIDTH, dtype=np.uint8)
        tk[:len(tris)] = interior
        self._tri_kind_tex = ctx.texture((TRI_KIND_WIDTH, th), 1, tk.tobytes(), dtype="f1")
        self._tri_kind_tex.filter = (self._mgl.NEAREST, self._mgl.NEAREST)

    @staticmethod
    def canonical_relative(g, ve, rel, owners):
        """Copies of one geometric vertex (same sharing set, within the cells' tolerance) take
        their per-element offsets from the copy with the smallest index."""
        # deferred: scipy.sparse and scipy.spatial take ~1 s to import; only set_geometry needs them
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components  # deferred: as above
        from scipy.spatial import cKDTree  # deferred: as above

        wv = g.world_vertices()
        nv = len(wv)
        diag = float(np.linalg.norm(wv.max(axis=0) - wv.min(axis=0))) or 1.0
        pairs = cKDTree(wv).query_pairs(1e-7 * diag, output_type="ndarray")
        if len(pairs) == 0:
            return rel, np.arange(nv)
        same = np.all(np.sort(ve[pairs[:, 0]], axis=1) == np.sort(ve[pairs[:, 1]], axis=1), axis=1)
        pairs = pairs[same]
        adj = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(nv, nv))
        _, lab = connected_components(adj, directed=False)
        rep = np.full(lab.max() + 1, nv, dtype=np.int64)
        np.minimum.at(rep, lab, np.arange(nv))
        r = rep[lab]                                        # representative copy of each vertex
        # for slot k of v find the slot of the same element in r
        match = ve[:, :, None] == ve[r][:, None, :]         # (V, 4, 4)
        has = match.any(axis=2)
        src = np.argmax(match, axis=2)
        out = rel.copy()
        rr = rel[r]
        canon = np.take_along_axis(rr, src[..., None], axis=1)
        out[has] = canon[has]
        return out, lab

    def release_geometry(self):
        """Free the geometry's GPU objects (the renderer needs set_geometry again)."""
        self._release_geometry()
        self.geometry = None

    def _release_geometry(self):
        for name in ("_mesh_vao", "_fb_vao", "_debris_vao", "_vbo", "_ibo", "_mesh_ibo", "_debris_vbo", "_debris_inst",
                     "_debris_ind", "_pose_tex", "_weight_tex", "_tri_kind_tex", "_proxy_vao", "_proxy_vbo",
                     "_proxy_ibo", "_proxy_inst", "_cached_vao", "_vcache", "_mesh_vao_kind", "_cached_vao_kind"):
            obj = getattr(self, name, None)
            if obj is not None:
                obj.release()
            setattr(self, name, None)

    # ------------------------------------------------------------------ springs
    @property
    def weights(self) -> np.ndarray:
        """(V,4) uint8 CPU copy of the weight texture (slot order: sorted, see module doc)."""
        return self._weights

    @property
    def vertex_slots(self):
        """(elements (V,4) uint32 sorted, owner_slot (V,), relative (V,4,3)) as uploaded."""
        return self._vertex_elements, self._owner_slot, self._vertex_relative

    def vertices_of_spring(self, s: int) -> np.ndarray:
        return self._spring_verts[self._spring_vptr[s]:self._spring_vptr[s + 1]]

    def update_springs(self, intact) -> int:
        """New intact state (S,) bool of the pore springs.  Rewrites only the weight texels of the
        vertices of the faces whose spring changed; returns the number of texels written (their
        vertex ids are in ``last_weight_texels``)."""
        intact = np.asarray(intact, dtype=bool).reshape(-1)
        if intact.shape != self._intact.shape:
            raise ValueError(f"intact has {intact.size} springs, geometry has {self._intact.size}")
        changed = np.nonzero(intact != self._intact)[0]
        self._intact = intact.copy()
        if len(changed) == 0:
            self.last_weight_texels = np.zeros(0, dtype=np.int64)
            return 0
        ptr = self._spring_vptr
        verts = np.unique(np.concatenate([self._spring_verts[ptr[s]:ptr[s + 1]] for s in changed]))
        self._weights[verts] = eq8_weights(self._slot_spring[verts], self._intact)
        if getattr(self, "_vcache", None) is not None:
            self._vcache.weights_changed(verts)
        # contiguous runs within a texture row -> one write each
        rows = verts // WEIGHT_TEX_WIDTH
        brk = np.nonzero((np.diff(verts) != 1) | (np.diff(rows) != 0))[0] + 1
        starts = np.concatenate([[0], brk])
        ends = np.concatenate([brk, [len(verts)]])
        for a, b in zip(starts, ends):
            v0 = int(verts[a])
            data = (self._weights[v0:v0 + (b - a)] * 255).astype(np.uint8)
            self._weight_tex.write(data.tobytes(), viewport=(v0 % WEIGHT_TEX_WIDTH, v0 // WEIGHT_TEX_WIDTH,
                                                             int(b - a), 1))
        self.last_weight_texels = verts
        return int(len(verts))

    def _update_culling(self, active, naive=False, vertices=None):
        """Drop interior faces that cannot be seen: both cells active and every copy of every
        vertex of the face fully connected (all slots weight 1 and active), so all copies of
        those vertices coincide bit for bit (see module doc) and the face is sealed inside the
        solid.  91% of a wall's triangles are interior; at rest they are all culled.  With the
        cached ``vertices`` (V, 4) and ``seal_tolerance_px`` > 0, a face is sealed when those
        copies agree within that many pixels instead (sealing.py): the faces inside a piece
        that moves as one stay culled after a spring near them broke."""
        act = np.ones(self._n, bool) if active is None else np.asarray(active, bool).reshape(self._n)
        cull = bool(self.params.cull_hidden_faces) and not naive   # rigid cells do not seal
        view = (bool(self.params.sort_front_to_back), bool(self.params.split_interior),
                None if self.camera is None else tuple(np.r_[self.camera.eye, self.camera.target]))
        tol = float(self.params.seal_tolerance_px)
        keep_face = None
        if cull and tol > 0 and vertices is not None and self.camera is not None:
            seal_in = (act.tobytes(), tol) + view
            if self._vcache.last_transformed == 0 and seal_in == self._seal_in:
                return                            # no vertex redone, same flags and view: same faces
            self._seal_in = seal_in
            keep_face = ~self._sealed_within(vertices, act, tol)
            key = (keep_face.tobytes(),) + view
        else:
            self._seal_in = None
            key = (self._intact.tobytes(), act.tobytes(), cull) + view
        if key == self._cull_key:
            return
        self._cull_key = key
        if keep_face is None and not cull:
            keep_face = np.ones(len(self._face_owner), bool)
        elif keep_face is None:
            keep_face = ~sealed_faces(self._weights, self._vertex_elements, act, self._cluster,
                                      self._face_vertex_indices, self._face_starts, self._face_nonempty,
                                      self._face_owner, self._face_neighbor)
        keep = np.nonzero(keep_face[self._tri_face])[0]
        if self.params.sort_front_to_back and self.camera is not None:
            # nearest cells first: the depth test then rejects most hidden fragments before shading
            keep = keep[np.argsort(self._element_depth()[self._owners[self._tris[keep, 0]]], kind="stable")]
        if self.params.split_interior:
            # exterior first, then interior, each still nearest first: two draws, the tint a uniform
            keep = keep[np.argsort(self._tri_interior[keep] > 0, kind="stable")]
        tris = self._tris[keep]
        self._mesh_ibo.orphan(max(tris.nbytes, 12))
        if len(tris):
            self._mesh_ibo.write(tris.tobytes())
        self.n_exterior_triangles = int(np.count_nonzero(self._tri_interior[keep] == 0))
        if not self.params.split_interior:
            tk = np.zeros(self._tri_kind_tex.width * self._tri_kind_tex.height, np.uint8)
            tk[:len(tris)] = self._tri_interior[keep]
            self._tri_kind_tex.write(tk.tobytes())
        self.n_drawn_triangles = int(len(tris))

    def _focal_px(self) -> float:
        """The camera's focal length in pixels (pixels per metre at 1 m depth)."""
        return self.height / (2.0 * np.tan(np.radians(self.camera.fov_y_deg) / 2.0))

    def _sealed_within(self, vertices, act, tol_px) -> np.ndarray:
        from .sealing import sealed_within  # deferred: numba takes ~1 s to load; viz_node imports the renderer, never draws

        cam = self.camera
        eye = np.asarray(cam.eye, np.float64)
        fwd = np.asarray(cam.target, np.float64) - eye
        f_px = self._focal_px()
        return sealed_within(vertices, self._cluster, self._n_clusters, self._vertex_elements, act,
                             (eye, fwd / np.linalg.norm(fwd), float(f_px), float(tol_px)), self._face_table)

    def _element_depth(self) -> np.ndarray:
        """(N,) view depth of each element's rest centre (the draw order of the cells)."""
        cam = self.camera
        fwd = np.asarray(cam.target, float) - np.asarray(cam.eye, float)
        return (np.asarray(self.geometry.centres, float) - np.asarray(cam.eye, float)) @ (fwd / np.linalg.norm(fwd))

    def read_weight_texture(self) -> np.ndarray:
        """(V,4) uint8 read back from the GPU (for tests)."""
        raw = np.frombuffer(self._weight_tex.read(), dtype=np.uint8).reshape(-1, 4)
        return raw[:self._nv] // 255

    # ------------------------------------------------------------------ per frame
    def _upload_poses(self, positions, orientations, active):
        n = self._n
        p = np.asarray(positions, dtype=np.float32).reshape(n, 3)
        q = np.asarray(orientations, dtype=np.float32).reshape(n, 4)
        a = np.ones(n, np.float32) if active is None else np.asarray(active, dtype=np.float32).reshape(n)
        buf = self._pose_buf
        buf[0:2 * n:2, :3] = p
        buf[0:2 * n:2, 3] = a
        buf[1:2 * n:2] = q
        self._pose_tex.write(buf.tobytes())

    def _set_common(self, prog, vp, eye):
        pr = self.params
        ld = np.asarray(pr.light_dir, float)
        ld = ld / np.linalg.norm(ld)
        vals = {"u_vp": vp.T.astype("f4").tobytes(), "u_eye": tuple(eye), "u_light_dir": tuple(ld),
                "u_light_color": pr.light_color, "u_sky_color": pr.sky_color,
                "u_ground_color": pr.ground_color, "u_specular": pr.specular, "u_shininess": pr.shininess,
                "u_interior_tint": pr.interior_tint}
        for k, v in vals.items():
            if k in prog:
                if isinstance(v, bytes):
                    prog[k].write(v)
                else:
                    prog[k].value = v

    def _bind_eq8(self, prog, naive):
        self._pose_tex.use(0)
        self._weight_tex.use(1)
        prog["u_pose"].value = 0
        if "u_weights" in prog:
            prog["u_weights"].value = 1
        prog["u_pose_width"].value = POSE_TEX_WIDTH
        if "u_weight_width" in prog:
            prog["u_weight_width"].value = WEIGHT_TEX_WIDTH
        prog["u_naive"].value = int(bool(naive))

    def eq8_vertex_positions(self, positions, orientations, active=None, naive=False) -> np.ndarray:
        """(V,4) float32: the vertex shader's eq. (8) output (xyz, owner active) by transform feedback."""
        self._upload_poses(positions, orientations, active)
        self._bind_eq8(self.prog_feedback, naive)
        out = self.ctx.buffer(reserve=self._nv * 16)
        self._fb_vao.transform(out, mode=self._mgl.POINTS, vertices=self._nv)
        res = np.frombuffer(out.read(), dtype=np.float32).reshape(self._nv, 4).copy()
        out.release()
        return res

    def _floor_extent(self):
        lo, hi = self.scene_bounds
        rad = 0.5 * float(np.linalg.norm(hi - lo))
        half = self.params.floor_half_extent or max(4.0 * rad, 2.0)
        c = 0.5 * (lo + hi)
        return (float(c[0]), float(c[1]), float(self.params.floor_z)), float(half)

    def render(self, positions, orientations, active=None, debris: Optional[DebrisFrame] = None,
               dust: Optional[DustFrame] = None, naive: bool = False, springs_intact=None) -> np.ndarray:
        """Draw one frame; returns (H, W, 3) uint8 (row 0 = top).  ``springs_intact`` (S,) is
        passed to ``update_springs`` first when given."""
        if self.geometry is None:
            raise RuntimeError("set_geometry first")
        mgl, ctx, pr = self._mgl, self.ctx, self.params
        sync = ctx.finish if pr.sync_timings else (lambda: None)
        tm = {}
        t0 = t_prev = time.perf_counter()

        def lap(name):
            nonlocal t_prev
            sync()
            t = time.perf_counter()
            tm[name] = (t - t_prev) * 1e3
            t_prev = t

        if springs_intact is not None:
            self.update_springs(springs_intact)
        self._upload_poses(positions, orientations, active)
        n_near = n_far = 0
        if debris is not None and len(np.asarray(debris.sizes).reshape(-1)):
            n_near, n_far = self._upload_debris(debris)
        dust_ok = dust is not None and self._upload_dust(dust)
        lap("upload")

        aspect = self.width / self.height
        cam = self.camera
        vp = cam.view_projection(aspect)
        self.fbo.use()
        ctx.viewport = (0, 0, self.width, self.height)
        ctx.enable(mgl.DEPTH_TEST)
        ctx.disable(mgl.BLEND | mgl.CULL_FACE)
        blit = pr.floor and pr.floor_cache and pr.floor_blit
        if blit:             # the clear and the floor in one copy of the cached floor frame
            ctx.copy_framebuffer(self.fbo, self._floor_cache_fbo(vp))
        else:
            ctx.clear(*pr.background, 1.0, depth=1.0)
        draw_floor = pr.floor and not blit
        if draw_floor and not pr.floor_last:
            self._draw_floor(vp)
        if pr.cull_back_faces:
            ctx.enable(mgl.CULL_FACE)
            ctx.front_face, ctx.cull_face = "ccw", "back"
        cached = bool(pr.cache_vertices) and not naive
        if cached:
            fwd = np.asarray(cam.target, float) - np.asarray(cam.eye, float)
            f_px = self._focal_px()
            self.last_vertices_transformed = self._vcache.update(
                positions, orientations, active, f_px, np.asarray(cam.eye, float), fwd / np.linalg.norm(fwd),
                float(pr.vertex_tolerance_px))
        p, vao = self._cell_program(cached)
        self._set_common(p, vp, cam.eye)
        if not cached:
            self._bind_eq8(p, naive)
        self._update_culling(active, naive, self._vcache.cpu if cached else None)
        self._draw_cells(p, vao)
        lap("meshes")

        if n_near:           # one multi-draw: each piece its scaled cell mesh
            p = self.prog_debris
            self._set_common(p, vp, cam.eye)
            if "u_use_tri_kind" in p:
                p["u_use_tri_kind"].value = 0
            self._debris_vao.render_indirect(self._debris_ind, mgl.TRIANGLES, count=n_near)
            if pr.flush_runs:
                _gl_flush()      # as the cells' runs: rasterized while the proxies and the floor are set up
        if n_far:            # one instanced draw: the few-pixel pieces as their 20-triangle proxy
            p = self.prog_proxy
            self._set_common(p, vp, cam.eye)
            if "u_use_tri_kind" in p:
                p["u_use_tri_kind"].value = 0
            self._proxy_vao.render(mgl.TRIANGLES, instances=n_far)
        ctx.disable(mgl.CULL_FACE)
        if draw_floor and pr.floor_last:
            self._draw_floor(vp)
        lap("debris")

        if dust_ok:
            self._dust_light()
            lap("dust_light")
            self._dust_march(vp, cam.eye)
            lap("dust")
        else:
            tm["dust_light"] = tm["dust"] = 0.0

        raw = self.fbo.read(components=3, alignment=1)
        img = np.frombuffer(raw, dtype=np.uint8).reshape(self.height, self.width, 3)[::-1].copy()
        lap("readback")
        tm["total"] = (time.perf_counter() - t0) * 1e3
        self.last_timings = tm
        return img

    def _cell_program(self, cached):
        """(program, vertex array) of the cells: from the cached vertices or eq. (8) in the shader,
        with the per-fragment kind lookup unless ``split_interior``."""
        if self.params.split_interior:
            return (self.prog_cached, self._cached_vao) if cached else (self.prog_mesh, self._mesh_vao)
        return (self.prog_cached_kind, self._cached_vao_kind) if cached else (self.prog_mesh_kind, self._mesh_vao_kind)

    def _draw_cells(self, p, vao):
        """The culled cells' triangles (the index buffer _update_culling wrote) with program ``p``:
        one draw looking up each triangle's kind, or with ``split_interior`` the exterior and
        the interior runs, each tinted by ``u_tint``."""
        mgl, n = self._mgl, self.n_drawn_triangles
        if not self.params.split_interior:
            self._tri_kind_tex.use(2)
            p["u_tri_kind"].value = 2
            p["u_tri_kind_width"].value = TRI_KIND_WIDTH
            p["u_use_tri_kind"].value = 1
            if n:
                vao.render(mgl.TRIANGLES, vertices=3 * n)
            return
        ne = self.n_exterior_triangles
        for first, count, tint in ((0, ne, 1.0), (ne, n - ne, self.params.interior_tint)):
            if count:
                p["u_tint"].value = tint
                vao.render(mgl.TRIANGLES, vertices=3 * count, first=3 * first)
                if first == 0 and self.params.flush_runs:
                    _gl_flush()

    def _draw_floor(self, vp):
        c, half = self._floor_extent()
        if self.params.floor_cache:
            p = self.prog_floor_cached
            self._floor_color(vp).use(7)
            p["u_floor_color"].value = 7
            p["u_vp"].write(vp.T.astype("f4").tobytes())
            p["u_floor_center"].value = c
            p["u_floor_half"].value = half
            self.floor_cached_vao.render(self._mgl.TRIANGLE_STRIP)
            return
        self._draw_floor_shaded(vp)

    def _floor_color(self, vp):
        """The floor's colour drawn alone (no depth test against anything else), redrawn when the
        camera or a floor or light parameter changes: each pixel's floor colour depends on those only."""
        pr = self.params
        key = (np.asarray(vp, "f4").tobytes(), self._floor_extent(), pr.floor_tile, pr.floor_a, pr.floor_b,
               pr.background, pr.light_dir, pr.light_color, pr.sky_color)
        if self._floor_cache is not None and self._floor_cache[0] == key:
            return self._floor_cache[1]
        if self._floor_cache is None:
            tex = self.ctx.texture((self.width, self.height), 4)
            depth = self.ctx.depth_texture((self.width, self.height))     # the frame's format: it can be copied
            self._floor_cache = (None, tex, depth, self.ctx.framebuffer(color_attachments=[tex],
                                                                        depth_attachment=depth))
        _, tex, depth, fbo = self._floor_cache
        fbo.use()
        self.ctx.viewport = (0, 0, self.width, self.height)
        # the frame's clear around it (floor_blit starts each frame as this; the cached draw reads floor texels only)
        fbo.clear(*pr.background, 1.0, depth=1.0)
        self._draw_floor_shaded(vp)
        self.fbo.use()
        self.ctx.viewport = (0, 0, self.width, self.height)
        self._floor_cache = (key, tex, depth, fbo)
        return tex

    def _floor_cache_fbo(self, vp):
        """The framebuffer of _floor_color: the cleared frame with the floor drawn, colour and depth."""
        self._floor_color(vp)
        return self._floor_cache[3]

    def _draw_floor_shaded(self, vp):
        p, pr = self.prog_floor, self.params
        self._set_common(p, vp, self.camera.eye)
        c, half = self._floor_extent()
        vals = {"u_floor_center": c, "u_floor_half": half, "u_tile": pr.floor_tile, "u_floor_a": pr.floor_a,
                "u_floor_b": pr.floor_b, "u_background": pr.background}
        for k, v in vals.items():
            p[k].value = v
        self.floor_vao.render(self._mgl.TRIANGLE_STRIP)

    # ------------------------------------------------------------------ debris
    def debris_pixels(self, positions, sizes) -> np.ndarray:
        """(D,) on-screen diameter in pixels of debris of size R at ``positions`` (the cell
        mesh scaled by R / (2 r) is about R across); inf for a piece at or behind the eye."""
        cam = self.camera
        fwd = np.asarray(cam.target, float) - np.asarray(cam.eye, float)
        fwd /= np.linalg.norm(fwd)
        z = (np.asarray(positions, float).reshape(-1, 3) - np.asarray(cam.eye, float)) @ fwd
        f_px = self._focal_px()
        with np.errstate(divide="ignore"):
            return np.where(z > 1e-9, np.asarray(sizes, float).reshape(-1) * f_px / np.maximum(z, 1e-9), np.inf)

    def _upload_debris(self, d: DebrisFrame) -> tuple:
        """Instance data of the debris: pieces under ``debris_lod_px`` pixels as the proxy
        (instanced), the others as their scaled cell mesh (indirect). Returns (near, far)."""
        src = np.asarray(d.source_elements, dtype=np.int64).reshape(-1)
        nd = len(src)
        if np.any((src < 0) | (src >= self._n)):
            raise ValueError("debris source element out of range")
        inst = np.zeros(nd, dtype=[("pos", "<f4", 3), ("quat", "<f4", 4), ("scale", "<f4"), ("color", "<f4", 3)])
        inst["pos"] = np.asarray(d.positions, dtype=np.float32).reshape(nd, 3)
        inst["quat"] = np.asarray(d.orientations, dtype=np.float32).reshape(nd, 4)
        inst["scale"] = np.asarray(d.sizes, dtype=np.float64).reshape(nd) / (2.0 * self._radii[src])
        inst["color"] = (np.asarray(d.colors, dtype=np.float32).reshape(nd, 3) if d.colors is not None
                         else np.asarray(self.params.debris_color, dtype=np.float32))
        lod = float(self.params.debris_lod_px)
        far = (self.debris_pixels(inst["pos"], d.sizes) < lod) if lod > 0 else np.zeros(nd, bool)
        self._upload_near(inst[~far], src[~far])
        self._upload_far(inst[far], src[far])
        self.last_debris_lod = (int(nd - far.sum()), int(far.sum()))
        return self.last_debris_lod

    def _upload_near(self, inst, src) -> None:
        ctx, nd = self.ctx, len(src)
        ind = np.zeros((nd, 5), dtype=np.uint32)     # count, instances, first index, base vertex, base instance
        ind[:, 0] = self._elem_index_count[src]
        ind[:, 1] = 1
        ind[:, 2] = self._elem_index_first[src]
        ind[:, 4] = np.arange(nd, dtype=np.uint32)
        if nd > self._debris_cap:
            for name in ("_debris_vao", "_debris_inst", "_debris_ind"):
                if getattr(self, name, None) is not None:
                    getattr(self, name).release()
            cap = max(nd, 2 * self._debris_cap, 256)
            self._debris_inst = ctx.buffer(reserve=cap * inst.itemsize)
            self._debris_ind = ctx.buffer(reserve=cap * 20)
            self._debris_vao = ctx.vertex_array(
                self.prog_debris,
                [(self._debris_vbo, "3f4", "in_vert"),
                 (self._debris_inst, "3f4 4f4 f4 3f4/i", "i_pos", "i_quat", "i_scale", "i_color")],
                index_buffer=self._ibo, index_element_size=4)
            self._debris_cap = cap
        if nd:
            self._debris_inst.write(inst.tobytes())
            self._debris_ind.write(ind.tobytes())

    def _upload_far(self, inst, src) -> None:
        ctx, nd = self.ctx, len(src)
        if nd == 0:
            return
        far = np.zeros(nd, dtype=[("pos", "<f4", 3), ("quat", "<f4", 4), ("scale", "<f4"), ("color", "<f4", 3),
                                  ("support", "<f4", PROXY_DIRS.shape[0])])
        for k in ("pos", "quat", "scale", "color"):
            far[k] = inst[k]
        far["support"] = self._support[src]
        if nd > self._proxy_cap:
            for name in ("_proxy_vao", "_proxy_inst"):
                if getattr(self, name, None) is not None:
                    getattr(self, name).release()
            cap = max(nd, 2 * self._proxy_cap, 256)
            self._proxy_inst = ctx.buffer(reserve=cap * far.itemsize)
            self._proxy_vao = ctx.vertex_array(
                self.prog_proxy,
                [(self._proxy_vbo, "3f4", "in_dir"),
                 (self._proxy_inst, "3f4 4f4 f4 3f4 4f4 4f4 4f4/i", "i_pos", "i_quat", "i_scale", "i_color",
                  "i_support0", "i_support1", "i_support2")],
                index_buffer=self._proxy_ibo, index_element_size=4)
            self._proxy_cap = cap
        self._proxy_inst.write(far.tobytes())

    # ------------------------------------------------------------------ dust
    def _tex3d(self, key, dims, comps, dtype="f4"):
        t = self._dust_tex.get(key)
        if t is None or t.size != dims or t.components != comps or t.dtype != dtype:
            if t is not None:
                t.release()
            t = self.ctx.texture3d(dims, comps, dtype=dtype)
            t.filter = (self._mgl.LINEAR, self._mgl.LINEAR)
            t.repeat_x = t.repeat_y = t.repeat_z = False
            self._dust_tex[key] = t
        return t

    def _noise(self):
        if self._noise_tex is None:
            s = int(self.params.noise_size)
            rng = np.random.default_rng(self.params.noise_seed)
            f = np.zeros((s, s, s))
            # tileable fractal noise: band-limited white noise (periodic FFT filter), 3 octaves
            k = np.fft.fftfreq(s) * s
            kk = np.sqrt(k[:, None, None] ** 2 + k[None, :, None] ** 2 + k[None, None, :] ** 2)
            for octave, amp in ((2.0, 1.0), (4.0, 0.5), (8.0, 0.25)):
                w = np.fft.fftn(rng.standard_normal((s, s, s)))
                band = np.exp(-((kk - octave) / (0.5 * octave)) ** 2)
                f += amp * np.real(np.fft.ifftn(w * band))
            f = (f - f.mean()) / (3.0 * f.std()) + 0.5
            data = np.clip(f, 0, 1).astype(np.float32)
            t = self.ctx.texture3d((s, s, s), 1, data.tobytes(), dtype="f4")
            t.filter = (self._mgl.LINEAR, self._mgl.LINEAR)
            t.repeat_x = t.repeat_y = t.repeat_z = True
            self._noise_tex = t
        return self._noise_tex

    def _upload_dust(self, dust: DustFrame) -> bool:
        dims = dust.grid_dims()
        rho = dust.density_xfast()
        occ = _positive(rho)
        if not occ.any():
            return False
        self._tex3d("density", dims, 1, "f2" if rho.dtype == np.float16 else "f4").write(rho.tobytes())
        down = max(1, int(self.params.dust_light_downsample))
        self._tex3d("light", tuple(-(-d // down) for d in dims), 1)
        # occupied box (x y z index ranges, widened by one cell for the linear filter)
        rng_ = occupied_ranges(occ)
        layers, w = dust.detail_layers()
        (x0, x1), (y0, y1), (z0, z1) = rng_
        for i, layer in enumerate(layers):
            # half floats (the DustGrid message's) go up as they are: half the bytes, the same texels
            tex = self._tex3d(f"detail{i}", dims, 3, "f2" if layer.dtype == np.float16 else "f4")
            if self.params.dust_detail_box:
                # the march reads the detail only at samples with density > 0, whose trilinear
                # footprint lies in this box: the texels beyond it are never read
                tex.write(np.ascontiguousarray(layer[z0:z1, y0:y1, x0:x1]).tobytes(),
                          viewport=(x0, y0, z0, x1 - x0, y1 - y0, z1 - z0))
            else:
                tex.write(layer.tobytes())
        origin = np.asarray(dust.origin, float).reshape(3)
        h = float(dust.cell_size)
        box = (origin + h * np.array([r[0] for r in rng_]), origin + h * np.array([r[1] for r in rng_]))
        self._dust_frame = (origin, h, dims, len(layers), w, box)
        self._dust_box_cells = tuple(np.array([r[i] for r in rng_], float) for i in (0, 1))
        occ = brick_occupancy(occ, max(1, int(self.params.dust_brick)))
        t = self._dust_tex.get("occ")
        if t is None or t.size != occ.shape[::-1]:
            if t is not None:
                t.release()
            t = self.ctx.texture3d(occ.shape[::-1], 1, dtype="f1")
            t.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
            self._dust_tex["occ"] = t
        t.write((occ * 255).astype(np.uint8).tobytes())
        return True

    def _light_dir(self):
        ld = np.asarray(self.params.light_dir, float)
        return ld / np.linalg.norm(ld)

    def _dust_light(self):
        origin, h, dims, _, _, _ = self._dust_frame
        cs = self.cs_light
        lt = self._dust_tex["light"]
        down = max(1, int(self.params.dust_light_downsample))
        self._dust_tex["density"].use(0)
        cs["u_density"].value = 0
        self._dust_tex["light"].bind_to_image(0, read=False, write=True)
        base, end = self._light_cells(lt.size, down)
        cs["u_base"].value, cs["u_dims"].value = base, end
        cs["u_down"].value = down
        cs["u_light_dir"].value = tuple(self._light_dir())
        cs["u_sigma_cell"].value = self.params.dust_extinction * h
        cs["u_steps"].value = int(self.params.dust_light_steps)
        brick = max(1, int(self.params.dust_brick))
        self._dust_tex["occ"].use(1)
        cs["u_occ"].value = 1
        cs["u_brick"].value = brick
        # exact only when an empty brick lies beyond the light texels a dusty sample reads
        cs["u_skip"].value = int(bool(self.params.dust_skip_empty) and brick > 1 + down)
        cs["u_box_lo"].value, cs["u_box_hi"].value = (tuple(b) for b in self._dust_box_cells)
        cs["u_clip"].value = int(bool(self.params.dust_light_clip))
        cs.run(*[-(-(e - b) // 4) for b, e in zip(base, end)])
        self.ctx.memory_barrier()

    def _light_cells(self, size, down):
        """(first, end) light cells (x y z) to compute: all of them, or with ``dust_light_clip`` those
        a trilinear read of the view march can touch: it reads the light only where the density
        is > 0, inside the occupied box (widened by a cell), so the other cells are never seen."""
        if not self.params.dust_light_clip:
            return (0, 0, 0), tuple(size)
        lo, hi = self._dust_box_cells
        first = np.maximum(np.floor(lo / down - 0.5), 0).astype(int)
        end = np.minimum(np.floor(hi / down - 0.5) + 2, size).astype(int)
        return tuple(int(v) for v in first), tuple(int(v) for v in end)

    @staticmethod
    def box_pixels(vp, lo, hi, width, height, margin=0):
        """(x, y, w, h) pixel rectangle (GL: y up) holding the projection of the world box
        [lo, hi] grown by ``margin`` pixels, clipped to the screen; the whole screen when a corner
        is at or behind the eye plane (the projection is unbounded there); None when the box
        projects outside the screen."""
        c = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        clip = c @ np.asarray(vp, float).T
        if np.any(clip[:, 3] <= 1e-9):
            return (0, 0, int(width), int(height))
        ndc = clip[:, :2] / clip[:, 3:4]
        x0 = max(int(np.floor((ndc[:, 0].min() + 1) * 0.5 * width)) - margin, 0)
        x1 = min(int(np.ceil((ndc[:, 0].max() + 1) * 0.5 * width)) + margin, int(width))
        y0 = max(int(np.floor((ndc[:, 1].min() + 1) * 0.5 * height)) - margin, 0)
        y1 = min(int(np.ceil((ndc[:, 1].max() + 1) * 0.5 * height)) + margin, int(height))
        if x1 <= x0 or y1 <= y0:
            return None
        return (x0, y0, x1 - x0, y1 - y0)

    def _dust_march(self, vp, eye):
        origin, h, dims, n_layers, w, box = self._dust_frame
        pr, p, mgl, ctx = self.params, self.prog_dust, self._mgl, self.ctx
        sc = pr.dust_scale(self.width)
        # a ray or composite pixel off the occupied box's projection adds nothing (L = 0, T = 1 leave
        # the frame as it is), so both passes are scissored to it; the 2-texel margin covers the
        # pixel-centre rounding and the composite's bilinear neighbours (their ray-stop depths too)
        lo_w, lo_h = -(-self.width // sc), -(-self.height // sc)
        rect = self.box_pixels(vp, box[0], box[1], lo_w, lo_h, margin=2) if pr.dust_scissor else (0, 0, lo_w, lo_h)
        self.last_dust_rays = 0 if rect is None else rect[2] * rect[3]
        if rect is None:
            return
        ctx.disable(mgl.DEPTH_TEST)
        if sc == 1:
            self.fbo_dust.use()
            ctx.enable(mgl.BLEND)
            ctx.blend_func = (mgl.ONE, mgl.SRC_ALPHA)
            self.fbo_dust.scissor = rect
        else:
            lo_size = (-(-self.width // sc), -(-self.height // sc))
            if lo_size not in self._dust_lo_targets:      # kept per size (the bench alternates scales)
                lo = ctx.texture(lo_size, 4, dtype="f2")
                lo_depth = ctx.texture(lo_size, 1, dtype="f4")
                lo.filter = lo_depth.filter = (mgl.NEAREST, mgl.NEAREST)
                # clamped at the edges: the gather upsample reads what the texelFetch one reads there
                lo.repeat_x = lo.repeat_y = lo_depth.repeat_x = lo_depth.repeat_y = False
                self._dust_lo_targets[lo_size] = (lo, lo_depth, ctx.framebuffer(color_attachments=[lo, lo_depth]))
            self._dust_lo, self._dust_lo_depth, self._fbo_lo = self._dust_lo_targets[lo_size]
            gather = bool(pr.dust_gather)
            if gather not in self._comp:
                prog = ctx.program(vertex_shader=_shader("fullscreen.vert"),
                                   fragment_shader=_shader("composite.frag", ["GATHER"] if gather else []))
                self._comp[gather] = (prog, ctx.vertex_array(prog, []))
            self._fbo_lo.use()
            ctx.viewport = (0, 0) + lo_size
            ctx.disable(mgl.BLEND)
            self._fbo_lo.scissor = None
            self._fbo_lo.clear(0.0, 0.0, 0.0, 1.0)
            self._fbo_lo.scissor = rect
        units = {"u_density": (self._dust_tex["density"], 0), "u_light_tr": (self._dust_tex["light"], 1),
                 "u_noise": (self._noise(), 2), "u_depth": (self.depth_tex, 3),
                 "u_occ": (self._dust_tex["occ"], 6)}
        for i in range(2):
            t = self._dust_tex.get(f"detail{min(i, n_layers - 1)}") if n_layers else self._noise()
            units[f"u_detail{i}"] = (t, 4 + i)
        for name, (tex, unit) in units.items():
            tex.use(unit)
            if name in p:
                p[name].value = unit
        vals = {"u_detail_layers": n_layers if pr.detail_strength > 0 else 0,
                "u_detail_w0": float(w[0]) if n_layers else 1.0,
                "u_detail_w1": float(w[1]) if n_layers > 1 else 0.0,
                "u_detail_strength": pr.detail_strength, "u_noise_period": pr.noise_period_cells,
                "u_eye": tuple(eye), "u_grid_lo": tuple(origin), "u_depth_scale": sc,
                "u_box_lo": tuple(box[0]), "u_box_hi": tuple(box[1]),
                "u_grid_hi": tuple(origin + h * np.asarray(dims, float)), "u_step": h * pr.dust_step_cells,
                "u_max_steps": int(np.ceil(np.linalg.norm(dims) / pr.dust_step_cells)) + 2,
                "u_sigma": pr.dust_extinction, "u_albedo": pr.dust_albedo,
                "u_light_dir": tuple(self._light_dir()), "u_light_color": pr.light_color,
                "u_ambient": pr.dust_ambient, "u_g": pr.dust_g,
                "u_brick": max(1, int(pr.dust_brick)), "u_skip": int(bool(pr.dust_skip_empty))}
        for k, v in vals.items():
            if k in p:
                p[k].value = v
        p["u_inv_vp"].write(np.linalg.inv(vp).T.astype("f4").tobytes())
        self.fullscreen_vao.render(mgl.TRIANGLES, vertices=3)
        if sc != 1:
            self._fbo_lo.scissor = None
            self.fbo_dust.use()
            ctx.viewport = (0, 0, self.width, self.height)
            x, y, rw, rh = rect
            self.fbo_dust.scissor = (x * sc, y * sc, min(rw * sc, self.width - x * sc), min(rh * sc, self.height - y * sc))
            ctx.enable(mgl.BLEND)
            ctx.blend_func = (mgl.ONE, mgl.SRC_ALPHA)
            pc, comp_vao = self._comp[bool(pr.dust_gather)]
            self._dust_lo.use(0)
            self._dust_lo_depth.use(1)
            self.depth_tex.use(2)
            cam = self.camera
            vals = {"u_lo": 0, "u_lo_depth": 1, "u_depth": 2, "u_scale": sc,
                    "u_depth_aware": int(pr.dust_upsample == "depth"), "u_near": float(cam.near),
                    "u_far": float(cam.far), "u_depth_tol": float(pr.dust_depth_tol)}
            for k, v in vals.items():
                if k in pc:
                    pc[k].value = v
            comp_vao.render(mgl.TRIANGLES, vertices=3)
        self.fbo_dust.scissor = None
        ctx.disable(mgl.BLEND)
        self.fbo.use()

    def release(self):
        self._release_geometry()
        for t in self._dust_tex.values():
            t.release()
        self._dust_tex = {}
        for targets in self._dust_lo_targets.values():
            for obj in targets:
                obj.release()
        self._dust_lo_targets = {}
        for prog, vao in self._comp.values():
            vao.release()
            prog.release()
        self._comp = {}
        if self._floor_cache is not None:
            for obj in self._floor_cache[1:]:
                obj.release()
            self._floor_cache = None
        for obj in (self.prog_mesh, self.prog_cached, self.prog_mesh_kind, self.prog_cached_kind, self.prog_debris, self.prog_proxy, self.prog_floor, self.prog_dust, self.prog_feedback,
                    self.prog_floor_cached, self.floor_cached_vao, self.floor_vao, self._floor_quad,
                    self.cs_light, self.fbo, self.fbo_dust, self.color_tex, self.depth_tex, self._noise_tex):
            if obj is not None:
                obj.release()
        if self._own_ctx:
            self.ctx.release()
