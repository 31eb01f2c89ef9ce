"""debris_node: fine debris and dust sources from element fractures (Sect. 3.2, 3.3).

Thin: messages -> ``core.coupling.couple_fractures`` (the coupling ``pipeline.InProcess`` runs
too) and ``core.debris.DebrisSim`` -> messages.

Subscribes /edem/element_geometry (latched: cell face normals, masses, radii),
/edem/element_fractures (events) and /edem/element_states (the frame marker: it says
how many fractures frame k has, so the node waits for them before it steps k).
For each frame k: spawn the debris of k's fractures (N = cell faces, sizes eq. 5,
velocity along the face normals), step the particles by the frame's sim-time interval
in ``substeps`` steps, publish /dust/sources (frames with fractures) then
/debris/states (every frame), then ack k on /pipeline/ack.

Restart: a restarted node re-reads the latched geometry and resumes at the next frame;
debris spawned before the restart is gone (counted as the gap in the report).
"""
from __future__ import annotations

import sys
import time

import numpy as np
from rclpy.node import Node

from destruction_sim_msgs.msg import (DebrisStates, DustSources, ElementFractures,
                                      ElementGeometry, ElementStates)

from destruction_sim.core.coupling import Fractures, couple_fractures, element_densities
from destruction_sim.core.debris.sim import DebrisParams, DebrisSim, DustSources as DS
from destruction_sim.messages import conversions as cv

from .common import (FrameAcker, FrameGate, declare, declare_threads, run_node, stamp_seconds, use_threads,
                     write_report)
from .qos import MODES, qos_for

FRACTURES = "/edem/element_fractures"


class DebrisNode(Node):
    def __init__(self):
        super().__init__("debris_node")
        d = DebrisParams()
        mode = declare(self, "mode", "offline", "offline (acks each frame) or realtime", choices=MODES)
        p = DebrisParams(
            speed_factor=declare(self, "speed_factor", d.speed_factor,
                                 "1, debris speed relative to the element's, along its face normals", 0.0, 100.0),
            air_drag=declare(self, "air_drag", d.air_drag, "apply air drag (Stokes + quadratic)"),
            air_density=declare(self, "air_density", d.air_density, "kg/m^3", 0.0, 100.0),
            air_viscosity=declare(self, "air_viscosity", d.air_viscosity, "Pa s", 0.0, 1.0),
            restitution=declare(self, "restitution", d.restitution, "1, floor restitution", 0.0, 1.0),
            friction=declare(self, "friction", d.friction, "1, floor Coulomb friction", 0.0, 10.0),
            sleep_speed=declare(self, "sleep_speed", d.sleep_speed, "m/s, below this on the floor a "
                                "particle may sleep", 0.0, 10.0),
            sleep_time=declare(self, "sleep_time", d.sleep_time, "s, slow for this long -> sleep", 0.0, 100.0),
            max_live=declare(self, "max_live", d.max_live, "live debris cap (oldest resting retired first)",
                             0, 100_000_000),
            floors=(((0.0, 0.0, 1.0), declare(self, "floor_height", 0.0, "m, z of the floor plane",
                                               -1e4, 1e4)),),
            seed=declare(self, "seed", d.seed, "seed of the debris spin axes", 0, 2**31 - 1),
        )
        self.substeps = declare(self, "substeps", 4, "particle steps per frame", 1, 1000)
        self.report_file = declare(self, "report_file", "", "JSON report written at exit")
        self.threads = declare_threads(self)
        self.sim = DebrisSim(p)
        self.geometry = None
        self.density = None
        self.last_stamp = None
        self.counts = {"/debris/states": 0, "/dust/sources": 0}
        self.received = {"fractures": 0, "fracture_records": 0, "frames": 0}
        self.dust_mass = 0.0
        self.t_start = time.monotonic()
        self.gate = FrameGate(self._on_frame, [FRACTURES])
        self.pub_states = self.create_publisher(DebrisStates, "/debris/states", qos_for("state", mode))
        self.pub_dust = self.create_publisher(DustSources, "/dust/sources", qos_for("event"))
        self.create_subscription(ElementGeometry, "/edem/element_geometry", self._on_geometry, qos_for("latched"))
        self.create_subscription(ElementFractures, FRACTURES, lambda m: self.gate.event(FRACTURES, m),
                                 qos_for("event"))
        self.create_subscription(ElementStates, "/edem/element_states", self._on_states, qos_for("state", mode))
        self.acker = FrameAcker(self, enabled=(mode == "offline"))
        self._waiting: list = []

    def _on_geometry(self, msg: ElementGeometry) -> None:
        self.geometry, _springs, radii, masses, _oids = cv.geometry_from_msg(msg)
        self.density = element_densities(masses, radii)
        self.get_logger().info(f"geometry: {msg.element_count} elements")
        waiting, self._waiting = self._waiting, []
        for m in waiting:
            self._on_states(m)

    def _on_states(self, msg: ElementStates) -> None:
        if self.geometry is None:       # latched geometry not in yet: hold the frame
            self._waiting.append(msg)
            return
        self.gate.marker(int(msg.frame), msg, {FRACTURES: int(msg.fractures_in_frame)})

    def _on_frame(self, frame: int, marker: ElementStates, events: dict) -> None:
        t = stamp_seconds(marker.header.stamp)
        dust = None
        for fm in events[FRACTURES]:
            n = cv.check_count(fm, {"elements": 1, "positions": 3, "velocities": 3, "masses": 1,
                                    "r_max": 1, "r_dust": 1, "gs_modulus": 1, "orientations": 4})
            el = np.array(cv.get(fm, "elements"), dtype=np.int64)
            if n and el.max() >= self.geometry.n_elements:
                self.get_logger().error(f"fracture of element {el.max()} beyond the geometry's "
                                        f"{self.geometry.n_elements}: ignored")
                continue
            self.received["fractures"] += 1
            self.received["fracture_records"] += n
            src = couple_fractures(self.sim, fractures_from_msg(fm), self.geometry, self.density)
            dust = src if dust is None else _concat(dust, src)
        if self.last_stamp is not None and t > self.last_stamp:
            dt = (t - self.last_stamp) / self.substeps
            use_threads(self.threads)
            for _ in range(self.substeps):
                self.sim.step(dt)
        self.last_stamp = t
        n_src = 0
        if dust is not None and dust.count:
            n_src = dust.count
            self.pub_dust.publish(dust_sources_msg(dust, frame, marker.header.stamp))
            self.counts["/dust/sources"] += 1
            self.dust_mass += float(np.sum(dust.masses))
        self.pub_states.publish(debris_states_msg(self.sim, frame, marker.header.stamp, n_src))
        self.counts["/debris/states"] += 1
        self.received["frames"] += 1
        self.acker.ack(frame, marker.header.stamp)

    def report(self) -> dict:
        return {"frames": self.received["frames"], "debris_spawned": int(self.sim.spawned_total),
                "debris_retired": int(self.sim.retired_total), "debris_live": int(self.sim.count),
                "dust_mass_emitted": self.dust_mass, "debris_mass_spawned": float(self.sim.mass_spawned),
                "fracture_records": self.received["fracture_records"], "published": dict(self.counts)}

    def close(self) -> None:
        write_report(self.report_file, self.report())


def fractures_from_msg(fm: ElementFractures) -> Fractures:
    """An ElementFractures message as the coupling's batch (views of the message's buffers)."""
    return Fractures(np.array(cv.get(fm, "elements"), dtype=np.int64), cv.get(fm, "positions", (-1, 3)),
                     cv.get(fm, "velocities", (-1, 3)), cv.get(fm, "masses"), cv.get(fm, "r_max"),
                     cv.get(fm, "r_dust"), cv.get(fm, "gs_modulus"), cv.get(fm, "orientations", (-1, 4)))


def _concat(a, b):
    return DS(*(np.concatenate([getattr(a, f), getattr(b, f)]) for f in
                ("source_elements", "positions", "velocities", "masses", "fractions")))


def dust_sources_msg(src, frame: int, stamp) -> DustSources:
    m = DustSources(frame=int(frame), count=int(src.count))
    m.header.stamp = stamp
    m.header.frame_id = "world"
    cv.put(m, "source_elements", src.source_elements)
    cv.put(m, "positions", src.positions)
    cv.put(m, "velocities", src.velocities)
    cv.put(m, "masses", src.masses)
    cv.put(m, "fractions", src.fractions)
    return m


def debris_states_msg(sim, frame: int, stamp, n_sources: int) -> DebrisStates:
    s = sim.state
    m = DebrisStates(frame=int(frame), count=int(s.n), spawned_total=int(sim.spawned_total),
                     retired_total=int(sim.retired_total), dust_sources_in_frame=int(n_sources))
    m.header.stamp = stamp
    m.header.frame_id = "world"
    cv.put(m, "ids", s.ids)
    cv.put(m, "source_elements", s.source_elements)
    cv.put(m, "positions", s.positions)
    cv.put(m, "velocities", s.velocities)
    cv.put(m, "orientations", s.orientations)
    cv.put(m, "sizes", s.sizes)
    cv.put(m, "masses", s.masses)
    cv.put(m, "sleeping", s.sleeping)
    return m


def main(args=None) -> int:
    return run_node(DebrisNode, None, args)


if __name__ == "__main__":
    sys.exit(main())
