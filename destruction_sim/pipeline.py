"""The whole pipeline in one process, without ROS: EDEM -> debris -> dust -> renderer.

Contract
--------
``InProcess(scene_cfg, width=0, height=0)`` builds the scene (``core.scene.build``; or takes a
built ``EdemSim``: ``InProcess.from_sim(sim, ...)``), the debris and dust simulations (the
nodes' defaults: dust 64^3 fitted to the scene, debris stepped in ``debris_substeps`` per
frame) and, with a size, a headless renderer with the render node's default orbit camera.
``step()`` advances one frame (1/frame_rate s) of all three simulations and returns the
frame's ``FrameEvents``; it is ``step_edem()``, ``step_debris(events)`` (the fractures through
``core.coupling.couple_fractures``, as debris_node does, then the debris steps) and
``step_dust()``, which the benchmarks time one by one. ``render()`` draws the current state and
returns the rgb8 image (H, W, 3) uint8. ``debris=False`` / ``dust=False`` leave those
simulations out (EDEM alone). This is what the nodes do frame by frame, minus the messages:
the benchmarks' in-process loop, ``dsim warm`` and the golden images.
``threads``: numba threads of the debris and dust steps (``core.threads.auto_threads``, as
the nodes); EDEM uses the scene's ``threads``.
"""
from __future__ import annotations

import numba
import numpy as np

from destruction_sim.core import scene
from destruction_sim.core.coupling import couple_fractures, element_densities
from destruction_sim.core.debris.sim import DebrisSim
from destruction_sim.core.dust.grid import Grid
from destruction_sim.core.dust.sim import DustSim
from destruction_sim.core.geometry import scene_geometry
from destruction_sim.core.threads import auto_threads
from destruction_sim.messages.msg_frames import RENDER_DEFAULTS
from destruction_sim.render.camera import Camera
from destruction_sim.render.renderer import DebrisFrame, DustFrame, Renderer

__all__ = ["InProcess"]


class InProcess:
    def __init__(self, cfg, width: int = 0, height: int = 0, dust_resolution: int = 64,
                 debris_substeps: int = 4, threads: int = 0, debris: bool = True, dust: bool = True):
        self._setup(scene.build(cfg), width, height, dust_resolution, debris_substeps, threads, debris, dust)

    @classmethod
    def from_sim(cls, sim, width: int = 0, height: int = 0, dust_resolution: int = 64, debris_substeps: int = 4,
                 threads: int = 0, debris: bool = True, dust: bool = True) -> "InProcess":
        """The same loop around an EdemSim already built (the benchmarks build a scene once)."""
        self = cls.__new__(cls)
        self._setup(sim, width, height, dust_resolution, debris_substeps, threads, debris, dust)
        return self

    def _setup(self, sim, width, height, dust_resolution, debris_substeps, threads, debris, dust):
        self.sim = sim
        r = sim.element_radius
        self.geometry = scene_geometry(sim) if (debris or (width and height)) else None
        self.density = element_densities(sim.element_mass, r)
        self.lo = (sim.initial_positions - r[:, None]).min(0)
        self.hi = (sim.initial_positions + r[:, None]).max(0)
        self.dust = DustSim(Grid.fit_to_scene(self.lo, self.hi, dust_resolution, margin=0.5, floor_z=0.0)) \
            if dust else None
        self.debris = DebrisSim() if debris else None
        self.debris_substeps = int(debris_substeps)
        self.threads = auto_threads(threads)   # debris and dust kernels (EDEM: cfg.threads)
        self.renderer = None
        if width and height:
            D = RENDER_DEFAULTS
            cam = Camera.frame_bounds(self.lo, self.hi, width / height, D["camera_azimuth_deg"],
                                      D["camera_elevation_deg"], D["fov_y_deg"])
            self.renderer = Renderer(width, height, cam)
            self.renderer.set_geometry(self.geometry, sim.springs, radii=r)

    def step(self):
        ev = self.step_edem()
        self.step_debris(ev)
        self.step_dust()
        return ev

    def step_edem(self):
        return self.sim.advance_frame()

    def step_debris(self, ev) -> None:
        """The frame's fractures -> debris and dust sources, then the debris substeps."""
        if self.debris is None:
            return
        couple_fractures(self.debris, ev.element_fractures, self.geometry, self.density, self.dust)
        dt = 1.0 / self.sim.frame_rate
        numba.set_num_threads(self.threads)   # as the nodes: core.threads.auto_threads
        for _ in range(self.debris_substeps):
            self.debris.step(dt / self.debris_substeps)

    def step_dust(self) -> None:
        if self.dust is not None:
            numba.set_num_threads(self.threads)
            self.dust.step(1.0 / self.sim.frame_rate)

    def another_renderer(self, params) -> Renderer:
        """A second renderer of the same frames (camera, geometry and GL context of this one) with
        other ``params``: the benchmarks draw each frame with both. Release it before this one."""
        if self.renderer is None:
            raise RuntimeError("InProcess was built without a renderer (width, height = 0)")
        r = self.renderer
        other = Renderer(r.width, r.height, r.camera, params=params, ctx=r.ctx)
        other.set_geometry(self.geometry, self.sim.springs, radii=self.sim.element_radius)
        return other

    def render(self, renderer: Renderer | None = None) -> np.ndarray:
        """The frame drawn by this pipeline's renderer, or by ``renderer`` (another_renderer)."""
        if self.renderer is None:
            raise RuntimeError("InProcess was built without a renderer (width, height = 0)")
        sim, s, d = self.sim, (self.debris.state if self.debris is not None else None), self.dust
        return (renderer or self.renderer).render(
            sim.positions, sim.orientations, active=sim.active,
            debris=DebrisFrame(s.positions, s.orientations, s.sizes, s.source_elements) if s is not None and s.n
            else None,
            dust=DustFrame(d.density, d.grid.origin, d.grid.cell_size) if d is not None else None,
            springs_intact=sim.spring_intact.astype(bool))

    def release(self) -> None:
        if self.renderer is not None:
            self.renderer.release()
            self.renderer = None
