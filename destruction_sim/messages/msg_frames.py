"""Messages -> renderer: the one code path of render_node and `dsim render BAG`.

Contract
--------
``RENDER_DEFAULTS`` are render_node's parameters (name -> default); ``settings(params)``
fills the missing ones. ``Drawer(settings)`` takes an ``ElementGeometry`` message
(``set_geometry``), the springs broken so far (``break_springs``) and, per frame, the
``ElementStates`` message with the matching ``DebrisStates`` / ``DustGrid`` messages
(``draw``), and returns the rgb8 image (H, W, 3) uint8. The live node and the offline
re-render call exactly these, so the same messages give the same pixels.
"""
from __future__ import annotations

import numpy as np

from destruction_sim.core.dust.sim import decode
from destruction_sim.render.camera import Camera
from destruction_sim.render.renderer import DebrisFrame, DustFrame, Renderer

from . import conversions as cv

__all__ = ["RENDER_DEFAULTS", "settings", "Drawer"]

# render_node's parameters and their defaults (descriptions and ranges: render_node)
RENDER_DEFAULTS = {
    "width": 640,                        # pixels
    "height": 360,                       # pixels
    "fov_y_deg": 40.0,                   # vertical field of view, degrees
    "camera_azimuth_deg": -60.0,         # orbit camera azimuth from +x, degrees
    "camera_elevation_deg": 20.0,        # orbit camera elevation, degrees
    "camera_eye": [0.0, 0.0, 0.0],       # m, fixed camera position (equal to target: orbit camera)
    "camera_target": [0.0, 0.0, 0.0],    # m, fixed camera target
    "with_debris": True,                 # wait for and draw /debris/states
    "with_dust": True,                   # wait for and draw /dust/grid
    "every_n_frames": 1,                 # draw every n-th frame
    "image_format": "jpeg",              # /render/image/compressed: jpeg or png (lossless)
    "jpeg_quality": 90,                  # 1..95, with image_format jpeg
    "publish_raw": False,                # also publish the uncompressed /render/image (rgb8)
    "vertex_tolerance_px": 0.25,         # cell vertices kept while their element moved less (0: none kept)
    "seal_tolerance_px": 0.25,           # interior faces closed to within this are not drawn (0: exact rule)
}


def settings(params: dict | None = None) -> dict:
    """RENDER_DEFAULTS updated with the known keys of ``params`` (e.g. a scene file's
    render_node section); unknown keys are ignored here (the node refuses them)."""
    s = dict(RENDER_DEFAULTS)
    for k, v in (params or {}).items():
        if k in s:
            s[k] = v
    return s


class Drawer:
    def __init__(self, st: dict):
        self.st = settings(st)
        self.renderer = None
        self.n_elements = 0             # of the geometry loaded last
        self.springs = None
        self.intact = None
        self.dirty = False
        self._drawn_intact = None
        self._broken_before = None

    @property
    def gl_renderer(self) -> str:
        return "" if self.renderer is None else self.renderer.gl_renderer

    def set_geometry(self, msg) -> None:
        """(Re)load the cell meshes; springs appended by a spawn keep the old ones' state."""
        g, springs, radii, _masses, _oids = cv.geometry_from_msg(msg)
        st = self.st
        w, h = int(st["width"]), int(st["height"])
        if self.renderer is None:
            lo = (g.centres - radii[:, None]).min(axis=0)
            hi = (g.centres + radii[:, None]).max(axis=0)
            eye, tgt = np.asarray(st["camera_eye"], float), np.asarray(st["camera_target"], float)
            cam = (Camera(eye, tgt, fov_y_deg=float(st["fov_y_deg"])) if np.any(eye != tgt) else
                   Camera.frame_bounds(lo, hi, w / h, float(st["camera_azimuth_deg"]),
                                       float(st["camera_elevation_deg"]), float(st["fov_y_deg"])))
            self.renderer = Renderer(w, h, cam)
            # kept vertices make a frame depend on the frames before it; 0 draws each from its message alone
            tol = float(st["vertex_tolerance_px"])
            self.renderer.params.cache_vertices = tol > 0
            self.renderer.params.vertex_tolerance_px = tol
            self.renderer.params.seal_tolerance_px = float(st["seal_tolerance_px"])
        old = self.intact
        self.springs = springs
        self.intact = np.ones(len(springs), bool)
        if old is not None:
            self.intact[:len(old)] = old[:len(springs)]
        self.renderer.set_geometry(g, springs, radii=radii)
        self.n_elements = int(len(radii))
        self.dirty = True
        if self._broken_before is not None:
            self.break_springs(self._broken_before)

    def geometry_lag(self, states) -> int:
        """Elements in ``states`` minus those of the loaded geometry: > 0, a spawn's geometry
        has not come yet; < 0, the frame is from before a spawn whose geometry came first.
        Only a frame with 0 can be drawn."""
        return int(states.count) - self.n_elements

    def break_springs(self, springs) -> np.ndarray | None:
        """Mark springs broken (copy on write: a frame already queued keeps its own mask).
        Before the geometry is known they are remembered and applied with it."""
        s = np.asarray(springs, dtype=np.int64)
        if self.intact is None:
            self._broken_before = s if self._broken_before is None else np.r_[self._broken_before, s]
            return None
        if len(s):
            self.intact = self.intact.copy()
            self.intact[s[(s >= 0) & (s < len(self.intact))]] = False
            self.dirty = True
        return self.intact

    def draw(self, states, intact, debris_msg=None, dust_msg=None) -> np.ndarray:
        n = cv.check_count(states, {"positions": 3, "orientations": 4, "active": 1})
        debris = dust = None
        if debris_msg is not None and debris_msg.count:
            d = debris_msg
            debris = DebrisFrame(cv.get(d, "positions", (-1, 3)), cv.get(d, "orientations", (-1, 4)),
                                 cv.get(d, "sizes"), cv.get(d, "source_elements"))
        if dust_msg is not None:
            g = dust_msg
            dims = tuple(int(x) for x in g.dims)
            # float16 kept: the renderer uploads it as it is (the same texels, no conversion of every cell)
            dens = decode(int(g.encoding), float(g.scale), cv.get(g, "data"), dims, half=True)
            detail = None
            if len(g.detail):
                nx, ny, nz = dims
                # kept float16: the renderer uploads it as it is (the same texels as float32, half the bytes)
                c = np.frombuffer(bytes(g.detail), dtype="<f2").reshape(nz, ny, nx, 3)
                detail = np.transpose(c, (3, 2, 1, 0))
            dust = DustFrame(dens, np.asarray(g.origin), float(g.cell_size), detail=detail)
        if intact is None or len(intact) != len(self.springs):   # geometry re-sent (spawn) since
            intact = self.intact
        changed = self.dirty or intact is not self._drawn_intact
        img = self.renderer.render(cv.get(states, "positions", (n, 3)), cv.get(states, "orientations", (n, 4)),
                                   active=cv.get(states, "active"), debris=debris, dust=dust,
                                   springs_intact=intact if changed else None)
        self.dirty = False
        self._drawn_intact = intact
        return img

    def release(self) -> None:
        if self.renderer is not None:
            self.renderer.release()
            self.renderer = None
