"""dust_node: the dust grid fluid (Sect. 3.3, 4.3).

Thin: messages -> ``core.dust.DustSim`` -> messages.

Subscribes /edem/element_geometry (latched: fits the grid box around the scene, unless
``domain_lo``/``domain_hi`` are given), /dust/sources (events) and /debris/states (the
frame marker, which says how many dust sources frame k has). For each frame k: inject
k's sources (mass into the nearest cell, that cell's velocity set to the element's),
step the fluid by the frame's sim-time interval, publish /dust/grid, ack k.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from rclpy.node import Node

from destruction_sim_msgs.msg import DebrisStates, DustGrid, DustSources, ElementGeometry

from destruction_sim.core.dust.grid import Grid
from destruction_sim.core.dust.sim import DustParams, DustSim
from destruction_sim.messages import conversions as cv

from .common import (FrameAcker, FrameGate, declare, declare_threads, run_node, stamp_seconds, use_threads,
                     write_report)
from .qos import MODES, qos_for

SOURCES = "/dust/sources"


class DustNode(Node):
    def __init__(self):
        super().__init__("dust_node")
        d = DustParams()
        mode = declare(self, "mode", "offline", "offline (acks each frame) or realtime", choices=MODES)
        self.resolution = declare(self, "resolution", 64, "cells along each axis of the cubic grid", 4, 512)
        self.margin = declare(self, "margin", 0.5, "1, fraction of the scene extent added around it", 0.0, 10.0)
        self.domain_lo = declare(self, "domain_lo", [0.0, 0.0, 0.0], "m, grid min corner (with domain_hi; "
                                 "equal corners = fit to the scene)")
        self.domain_hi = declare(self, "domain_hi", [0.0, 0.0, 0.0], "m, grid max corner")
        self.floor_height = declare(self, "floor_height", 0.0, "m, z of the floor (grid bottom)", -1e4, 1e4)
        self.encoding = declare(self, "encoding", "float16", "density encoding on /dust/grid",
                                choices=["float32", "float16", "uint8"])
        self.splat = declare(self, "splat", False, "spread each source over the 8 nearest cells")
        self.steps_per_frame = declare(self, "steps_per_frame", 1, "fluid steps per frame", 1, 100)
        self.max_frame_dt = declare(self, "max_frame_dt_s", 0.05, "s, most simulated time one frame advances the "
                                    "dust (realtime: a node that fell behind gets frames far apart; the flux "
                                    "advection's cost grows with the step, so it would fall further behind)",
                                    1e-4, 10.0)
        self.publish_detail = declare(self, "publish_detail", True, "publish the advected detail coordinates")
        # wall_ball: detail 1.9 -> 1.25 MB per simulated second of the bag; its 640x360 frames move by at
        # most 3 levels of 255 on 0.16 % of the pixels (the JPEG q90 image: > 3 levels on 14 %)
        self.detail_cutoff = declare(self, "detail_cutoff", 1e-3, "1, detail is sent only within a cell of "
                                     "cells denser than this fraction of the grid's densest (0: of any dust)",
                                     0.0, 1.0)
        self.params = DustParams(
            boundary=declare(self, "boundary", d.boundary, "open or closed box", choices=["open", "closed"]),
            advection=declare(self, "advection", d.advection, "semi_lagrangian or maccormack",
                              choices=["semi_lagrangian", "maccormack"]),
            vorticity=declare(self, "vorticity", d.vorticity, "1, vorticity confinement strength", 0.0, 100.0),
            buoyancy=declare(self, "buoyancy", d.buoyancy, "m^4 kg^-1 s^-2, upward acceleration per kg/m^3 "
                             "of dust (negative: dusty air sinks)", -1e6, 1e6),
            max_buoyancy_acceleration=declare(self, "max_buoyancy_acceleration", d.max_buoyancy_acceleration,
                                              "m/s^2, cap on |buoyancy x density| (default g: dust denser "
                                              "than air falls at most in free fall)", 1e-6, 1e6),
            settling_velocity=declare(self, "settling_velocity", d.settling_velocity,
                                      "m/s, downward settling speed of the dust", 0.0, 10.0),
            density_dissipation=declare(self, "density_dissipation", d.density_dissipation, "1/s", 0.0, 1e3),
            velocity_dissipation=declare(self, "velocity_dissipation", d.velocity_dissipation, "1/s", 0.0, 1e3),
            detail=declare(self, "detail", d.detail, "advect detail texture coordinates (ref. [21])"),
            detail_period=declare(self, "detail_period", d.detail_period, "s, detail reset period", 1e-3, 1e3),
        )
        self.report_file = declare(self, "report_file", "", "JSON report written at exit")
        self.threads = declare_threads(self)
        self.sim = None
        self.last_stamp = None
        self.counts = {"/dust/grid": 0}
        self.injected = 0.0
        self.frames = 0
        self.step_time = 0.0
        self.time_dropped = 0.0     # s of simulated time not advanced (gaps above max_frame_dt_s)
        self.gate = FrameGate(self._on_frame, [SOURCES])
        self.pub = self.create_publisher(DustGrid, "/dust/grid", qos_for("state", mode))
        self.create_subscription(ElementGeometry, "/edem/element_geometry", self._on_geometry, qos_for("latched"))
        self.create_subscription(DustSources, SOURCES, lambda m: self.gate.event(SOURCES, m), qos_for("event"))
        self.create_subscription(DebrisStates, "/debris/states", self._on_marker, qos_for("state", mode))
        self.acker = FrameAcker(self, enabled=(mode == "offline"))
        self._waiting: list = []
        lo, hi = np.asarray(self.domain_lo, float), np.asarray(self.domain_hi, float)
        if np.any(hi != lo):
            if np.any(hi <= lo):
                raise ValueError(f"domain_hi {hi.tolist()} must exceed domain_lo {lo.tolist()} on every axis")
            self._make_sim(lo, hi, margin=0.0)

    def _make_sim(self, lo, hi, margin):
        grid = Grid.fit_to_scene(lo, hi, resolution=self.resolution, margin=margin, floor_z=self.floor_height)
        self.sim = DustSim(grid, self.params)
        self.get_logger().info(f"dust grid {grid.dims} cells of {grid.cell_size:.4f} m from {grid.origin.tolist()}")

    def _on_geometry(self, msg: ElementGeometry) -> None:
        if self.sim is None:
            c = np.array(cv.get(msg, "initial_positions", (-1, 3)), dtype=np.float64)
            r = np.array(cv.get(msg, "radii"), dtype=np.float64)
            lo, hi = (c - r[:, None]).min(axis=0), (c + r[:, None]).max(axis=0)
            self._make_sim(lo, hi, self.margin)
        waiting, self._waiting = self._waiting, []
        for m in waiting:
            self._on_marker(m)

    def _on_marker(self, msg: DebrisStates) -> None:
        if self.sim is None:
            self._waiting.append(msg)
            return
        self.gate.marker(int(msg.frame), msg, {SOURCES: int(msg.dust_sources_in_frame)})

    def _on_frame(self, frame: int, marker: DebrisStates, events: dict) -> None:
        t = stamp_seconds(marker.header.stamp)
        for sm in events[SOURCES]:
            cv.check_count(sm, {"positions": 3, "velocities": 3, "masses": 1})
            masses = cv.get(sm, "masses")
            if not np.all(np.isfinite(masses)) or np.any(masses < 0):
                self.get_logger().error(f"dust sources of frame {sm.frame}: negative or non-finite mass, ignored")
                continue
            self.sim.add_sources(cv.get(sm, "positions", (-1, 3)), cv.get(sm, "velocities", (-1, 3)), masses,
                                 splat=self.splat)
            self.injected += float(np.sum(masses, dtype=np.float64))
        if self.last_stamp is not None and t > self.last_stamp:
            t0 = time.perf_counter()
            gap = t - self.last_stamp
            if gap > self.max_frame_dt:
                self.time_dropped += gap - self.max_frame_dt
                gap = self.max_frame_dt
            dt = gap / self.steps_per_frame
            use_threads(self.threads)
            for _ in range(self.steps_per_frame):
                self.sim.step(dt)
            self.step_time += time.perf_counter() - t0
        self.last_stamp = t
        self.pub.publish(self.grid_msg(frame, marker.header.stamp))
        self.counts["/dust/grid"] += 1
        self.frames += 1
        # a 64^3 grid is ~1 MB: under load two of them were still in the writer's queue when
        # a restart test killed this node, and were lost though acked
        self.acker.ack(frame, marker.header.stamp, delivered=(self.pub,))

    def grid_msg(self, frame: int, stamp) -> DustGrid:
        g = self.sim.grid
        m = DustGrid(frame=int(frame), cell_size=float(g.cell_size))
        m.header.stamp = stamp
        m.header.frame_id = "world"
        m.origin = np.asarray(g.origin, dtype=np.float64)
        m.dims = np.asarray(g.dims, dtype=np.uint32)
        enc, scale, data = encoded = self.sim.encode(self.encoding)
        m.encoding, m.scale = int(enc), float(scale)
        cv.put(m, "data", data)
        m.total_mass = float(self.sim.total_mass())
        m.max_divergence = float(self.sim.max_divergence)
        if self.publish_detail and self.params.detail:
            cv.put(m, "detail", self.sim.encode_detail(self.encoding, self.detail_cutoff, encoded))
        return m

    def report(self) -> dict:
        s = self.sim
        return {"frames": self.frames, "dust_mass_injected": self.injected,
                "dust_mass_in_grid": 0.0 if s is None else s.total_mass(),
                "dust_mass_deposited": 0.0 if s is None else s.deposited_mass(),
                "dust_mass_outflow": 0.0 if s is None else float(s.mass_outflow),
                "mean_step_ms": 1e3 * self.step_time / max(1, self.frames),
                "sim_time_dropped_s": self.time_dropped,
                "published": dict(self.counts)}

    def close(self) -> None:
        write_report(self.report_file, self.report())


def main(args=None) -> int:
    return run_node(DustNode, None, args)


if __name__ == "__main__":
    sys.exit(main())
