"""The whole pipeline in one process, without ROS: EDEM -> debris -> dust -> renderer.

Contract
--------
``InProcess(scene_cfg, width=0, height=0)`` builds the scene (``core.scene.build``), the
debris and dust simulations (the nodes' defaults: dust 64^3 fitted to the scene, debris
stepped in ``debris_substeps`` per frame) and, with a size, a headless renderer with the
render node's default orbit camera. ``step()`` advances one frame (1/frame_rate s) of all
three simulations and returns the frame's ``FrameEvents``; ``render()`` draws the current
state and returns the rgb8 image (H, W, 3) uint8. This is what the nodes do frame by
frame, minus the messages: the benchmarks' in-process reference and the golden images.
``threads``: numba threads of the debris and dust steps (``core.threads.auto_threads``, as
the nodes); EDEM uses the scene's ``threads``.
"""
from __future__ import annotations

import numba
import numpy as np

from destruction_sim.core import scene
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
                 debris_substeps: int = 4, threads: int = 0):
        self.sim = sim = scene.build(cfg)
        self.geometry = scene_geometry(sim)
        r = sim.element_radius
        self.density = sim.element_mass / (4.0 / 3.0 * np.pi * r ** 3)
        self.lo = (sim.initial_positions - r[:, None]).min(0)
        self.hi = (sim.initial_positions + r[:, None]).max(0)
        self.dust = DustSim(Grid.fit_to_scene(self.lo, self.hi, dust_resolution, margin=0.5, floor_z=0.0))
        self.debris = DebrisSim()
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
        sim = self.sim
        ev = sim.advance_frame()
        f = ev.element_fractures
        if len(f):
            src = self.debris.spawn_from_fractures(f.element, f.position, f.velocity, f.mass, f.r_max, f.r_dust,
                                                   f.gs_modulus, cells=self.geometry, orientations=f.orientation,
                                                   density=self.density[f.element])
            self.dust.add_sources(src.positions, src.velocities, src.masses)
        dt = 1.0 / sim.frame_rate
        numba.set_num_threads(self.threads)   # as the nodes: core.threads.auto_threads
        for _ in range(self.debris_substeps):
            self.debris.step(dt / self.debris_substeps)
        self.dust.step(dt)
        return ev

    def render(self) -> np.ndarray:
        if self.renderer is None:
            raise RuntimeError("InProcess was built without a renderer (width, height = 0)")
        sim, s = self.sim, self.debris.state
        return self.renderer.render(
            sim.positions, sim.orientations, active=sim.active,
            debris=DebrisFrame(s.positions, s.orientations, s.sizes, s.source_elements) if s.n else None,
            dust=DustFrame(self.dust.density, self.dust.grid.origin, self.dust.grid.cell_size),
            springs_intact=sim.spring_intact.astype(bool))

    def release(self) -> None:
        if self.renderer is not None:
            self.renderer.release()
            self.renderer = None
