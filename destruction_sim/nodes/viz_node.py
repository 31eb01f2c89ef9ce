"""viz_node: the scene for RViz2 / Foxglove, without our renderer (issue 6).

Thin: messages -> ``render.markers`` (CPU eq. (8), no GL) -> /viz/elements
(``visualization_msgs/MarkerArray`` of TRIANGLE_LIST markers, frame ``world``),
/viz/debris (``sensor_msgs/PointCloud2`` x y z size rgb) and /viz/dust (PointCloud2
x y z intensity: the dust cells above ``dust_threshold``, intensity = density kg/m^3).

Not part of the lockstep, and it never holds the simulation back: it acks nothing, its
state subscriptions are keep_last(1) (a frame it is too slow for is replaced by the next
one inside DDS; the publishers keep_last too, so nothing waits for this node), and a timer
on the wall clock publishes at most ``rate_hz`` times a second the newest frame of each
input. ``reliable_inputs`` (default true) asks for the state topics reliably: still
keep_last(1), so a slow viz_node never back-pressures the publisher, but a 2 MB dust grid
is repaired fragment by fragment instead of lost whole (best effort, measured on
wall_ball: 1 dust grid of 21 arrived; reliable: every one). /viz/elements is published only when an
element moved by more than ``min_move_m``, one fractured or a spring broke since the last
one (a wall at rest costs nothing), and is latched (a viewer that joins late gets the
current mesh). Frames received but never shown (replaced before the next tick, lost in
DDS, or unchanged) are counted in the report.

Inputs: /edem/element_geometry (latched), /edem/spring_breaks (events, reliable: a crack
must not be lost) and /edem/broken_springs (latched, after a rejoin), /edem/element_states,
/debris/states, /dust/grid. The springs broken by frame k are applied to frame k only
once its breaks are in (``spring_breaks_in_frame``), so the mesh of frame k is the one
render_node draws for frame k.
"""
from __future__ import annotations

import resource
import sys
import time

import numpy as np
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from destruction_sim_msgs.msg import DebrisStates, DustGrid, ElementGeometry, ElementStates, SpringBreaks

from destruction_sim.core.dust.sim import decode
from destruction_sim.messages import conversions as cv
from destruction_sim.render.markers import MeshState, debris_cloud, dust_cloud, element_markers_cdr
from destruction_sim.render.renderer import RenderParams

from .common import declare, run_node, steady_clock, write_report
from .qos import qos_for

ELEMENTS, DEBRIS, DUST = "/viz/elements", "/viz/debris", "/viz/dust"
STATES, DEBRIS_IN, DUST_IN = "/edem/element_states", "/debris/states", "/dust/grid"



class VizNode(Node):
    def __init__(self):
        super().__init__("viz_node")
        self.rate_hz = declare(self, "rate_hz", 5.0, "Hz of wall time: most messages per second on each /viz "
                               "topic (the newest frame of each input is shown)", 0.1, 240.0)
        self.cull = declare(self, "cull_hidden_faces", True, "leave out interior faces sealed on both sides "
                            "(the renderer's rule); false: every cell face")
        self.max_triangles = declare(self, "max_triangles_per_marker", 20000, "triangles per TRIANGLE_LIST marker",
                                     1, 10_000_000)
        self.min_move = declare(self, "min_move_m", 1e-4, "m: /viz/elements is republished once an element moved "
                                "(or turned) by more than this since the last one", 0.0, 10.0)
        self.dust_threshold = declare(self, "dust_threshold", 1e-4, "kg/m^3: dust cells denser than this are "
                                      "points of /viz/dust", 0.0, 1e6)
        self.with_debris = declare(self, "with_debris", True, "publish /viz/debris from /debris/states")
        self.with_dust = declare(self, "with_dust", True, "publish /viz/dust from /dust/grid")
        self.frame_id = declare(self, "frame_id", "world", "frame_id of every /viz message")
        self.reliable_inputs = declare(self, "reliable_inputs", True, "state inputs reliable keep_last(1) "
                                       "(false: best effort keep_last(1); large grids then arrive rarely)")
        self.report_file = declare(self, "report_file", "", "JSON report written at exit")
        rp = RenderParams()
        self.mesh_color = tuple(rp.mesh_color) + (1.0,)
        self.debris_color = tuple(rp.debris_color)

        self.mesh = None
        self.radius_max = 0.0
        self.intact = None
        self.breaks: dict[int, list] = {}    # frame -> spring ids not yet applied
        self.applied_frame = -1              # breaks of frames <= this are in self.intact
        self.latest = {STATES: None, DEBRIS_IN: None, DUST_IN: None}
        self.shown = {STATES: -1, DEBRIS_IN: -1, DUST_IN: -1}     # frame last published
        self.last_frame = {STATES: None, DEBRIS_IN: None, DUST_IN: None}
        self.received = {t: 0 for t in self.latest}
        self.missed = {t: 0 for t in self.latest}           # frame gaps: dropped inside DDS
        self.superseded = {t: 0 for t in self.latest}       # replaced before a tick showed them
        self.unchanged = 0                                   # states frames with nothing to redraw
        self.waited_for_breaks = 0
        self.counts = {ELEMENTS: 0, DEBRIS: 0, DUST: 0}
        self.bytes = {t: [] for t in self.counts}
        self.build_s = {t: [] for t in self.counts}
        self.points = {DEBRIS: [], DUST: []}
        self.triangles: list[int] = []
        self._t0 = time.monotonic()
        self._last_pose = None               # (positions, orientations, active) of the last /viz/elements
        self._mesh_dirty = True

        self.pub_elements = self.create_publisher(MarkerArray, ELEMENTS, qos_for("latched"))
        self.pub_debris = self.create_publisher(PointCloud2, DEBRIS, qos_for("view"))
        self.pub_dust = self.create_publisher(PointCloud2, DUST, qos_for("view"))
        drop_old = qos_for("state", "realtime")              # best effort keep_last(1)
        if self.reliable_inputs:
            drop_old.reliability = ReliabilityPolicy.RELIABLE
        self.create_subscription(ElementGeometry, "/edem/element_geometry", self._on_geometry, qos_for("latched"))
        self.create_subscription(SpringBreaks, "/edem/spring_breaks", self._on_breaks, qos_for("event"))
        self.create_subscription(SpringBreaks, "/edem/broken_springs", self._on_breaks, qos_for("latched"))
        self.create_subscription(ElementStates, STATES, lambda m: self._on_state(STATES, m), drop_old)
        if self.with_debris:
            self.create_subscription(DebrisStates, DEBRIS_IN, lambda m: self._on_state(DEBRIS_IN, m), drop_old)
        if self.with_dust:
            self.create_subscription(DustGrid, DUST_IN, lambda m: self._on_state(DUST_IN, m), drop_old)
        self.create_timer(1.0 / self.rate_hz, self._tick, clock=steady_clock())

    # ------------------------------------------------------------------ inputs
    def _on_geometry(self, msg: ElementGeometry) -> None:
        g, springs, radii, _masses, _oids = cv.geometry_from_msg(msg)
        old = self.intact
        self.mesh = MeshState(g, springs)
        self.radius_max = float(np.max(radii)) if len(radii) else 0.0
        self.intact = np.ones(len(springs), bool)
        if old is not None:                   # re-sent after a spawn: the old springs keep their state
            self.intact[:len(old)] = old[:len(springs)]
        self._mesh_dirty = True
        self.get_logger().info(f"geometry: {g.n_elements} elements, {len(self.mesh.tris)} triangles, "
                               f"{len(springs)} springs")

    def _on_breaks(self, msg: SpringBreaks) -> None:
        self.breaks.setdefault(int(msg.frame), []).append(np.array(cv.get(msg, "springs"), dtype=np.int64))

    def _on_state(self, topic: str, msg) -> None:
        k = int(msg.frame)
        last = self.last_frame[topic]
        if last is not None:
            if k > last + 1:
                self.missed[topic] += k - last - 1
            elif k <= last:                   # a bag that loops, or a new run: start over
                self.shown[topic] = -1
                if topic == STATES:
                    self._restart()
        prev = self.latest[topic]
        if prev is not None and int(prev.frame) > self.shown[topic]:
            self.superseded[topic] += 1
        self.latest[topic] = msg
        self.last_frame[topic] = k
        self.received[topic] += 1

    def _restart(self) -> None:
        if self.intact is not None:
            self.intact = np.ones(len(self.intact), bool)
        self.applied_frame = -1
        self._mesh_dirty = True

    # ------------------------------------------------------------------ output
    def _tick(self) -> None:
        self._publish_elements()
        if self.with_debris:
            self._publish_debris()
        if self.with_dust:
            self._publish_dust()

    def _breaks_in(self, frame: int, expected: int) -> bool:
        got = sum(len(s) for s in self.breaks.get(frame, []))
        return got >= expected

    def _apply_breaks(self, frame: int) -> bool:
        """Apply the breaks of frames <= ``frame`` (in order); True if any spring broke."""
        changed = False
        for f in sorted(k for k in self.breaks if k <= frame):
            for s in self.breaks.pop(f):
                s = s[(s >= 0) & (s < len(self.intact))]
                if len(s) and self.intact[s].any():
                    self.intact[s] = False
                    changed = True
        self.applied_frame = max(self.applied_frame, frame)
        return changed

    def _moved(self, pos, quat, active) -> bool:
        last = self._last_pose
        if last is None or len(last[0]) != len(pos) or not np.array_equal(last[2], active):
            return True
        if not len(pos):
            return False
        dx = float(np.max(np.abs(pos - last[0])))
        dq = float(np.max(np.abs(quat - last[1]))) * 2.0 * self.radius_max   # ~ chord of the turn at r
        return max(dx, dq) > self.min_move

    def _publish_elements(self) -> None:
        msg = self.latest[STATES]
        if msg is None or self.mesh is None:
            return
        k = int(msg.frame)
        if k <= self.shown[STATES]:
            return
        if not self._breaks_in(k, int(msg.spring_breaks_in_frame)):
            self.waited_for_breaks += 1       # its breaks are still in flight: next tick
            return
        t0 = time.perf_counter()
        n = cv.check_count(msg, {"positions": 3, "orientations": 4, "active": 1})
        if n != self.mesh.n_elements:
            self.get_logger().warning(f"frame {k}: {n} elements, geometry has {self.mesh.n_elements}; waiting "
                                      "for the geometry")
            return
        broke = self._apply_breaks(k)
        pos = np.array(cv.get(msg, "positions", (n, 3)), dtype=np.float64)
        quat = np.array(cv.get(msg, "orientations", (n, 4)), dtype=np.float64)
        active = np.array(cv.get(msg, "active"), dtype=bool)
        self.shown[STATES] = k
        if not (broke or self._mesh_dirty or self._moved(pos, quat, active)):
            self.unchanged += 1
            return
        data, ntri = element_markers_cdr(self.mesh, pos, quat, self.intact, active, stamp=msg.header.stamp,
                                         color=self.mesh_color, max_triangles=self.max_triangles,
                                         frame_id=self.frame_id, cull=self.cull)
        self.pub_elements.publish(data)
        self._last_pose = (pos, quat, active)
        self._mesh_dirty = False
        self.triangles.append(int(ntri))
        self._count(ELEMENTS, len(data), time.perf_counter() - t0)

    def _publish_debris(self) -> None:
        msg = self.latest[DEBRIS_IN]
        if msg is None or int(msg.frame) <= self.shown[DEBRIS_IN]:
            return
        t0 = time.perf_counter()
        n = cv.check_count(msg, {"positions": 3, "sizes": 1})
        out = debris_cloud(cv.get(msg, "positions", (n, 3)), cv.get(msg, "sizes"), stamp=msg.header.stamp,
                           default_color=self.debris_color, frame_id=self.frame_id)
        data = serialize_message(out)
        self.pub_debris.publish(data)
        self.shown[DEBRIS_IN] = int(msg.frame)
        self.points[DEBRIS].append(int(out.width))
        self._count(DEBRIS, len(data), time.perf_counter() - t0)

    def _publish_dust(self) -> None:
        msg = self.latest[DUST_IN]
        if msg is None or int(msg.frame) <= self.shown[DUST_IN]:
            return
        t0 = time.perf_counter()
        dims = tuple(int(x) for x in msg.dims)
        dens = decode(int(msg.encoding), float(msg.scale), cv.get(msg, "data"), dims)
        out = dust_cloud(dens, np.asarray(msg.origin, float), float(msg.cell_size), self.dust_threshold,
                         stamp=msg.header.stamp, frame_id=self.frame_id)
        data = serialize_message(out)
        self.pub_dust.publish(data)
        self.shown[DUST_IN] = int(msg.frame)
        self.points[DUST].append(int(out.width))
        self._count(DUST, len(data), time.perf_counter() - t0)

    def _count(self, topic: str, nbytes: int, dt: float) -> None:
        self.counts[topic] += 1
        self.bytes[topic].append(int(nbytes))
        self.build_s[topic].append(dt)

    # ------------------------------------------------------------------ report
    def report(self) -> dict:
        def stats(v, scale=1.0):
            a = np.asarray(v, float) * scale
            return {"median": float(np.median(a)), "max": float(a.max())} if len(a) else {"median": 0.0, "max": 0.0}
        # a received frame that never became a /viz message (the elements' "unchanged" frames
        # are shown: their mesh is the latched one)
        dropped = {t: self.missed[t] + self.superseded[t] for t in self.received}
        ru = resource.getrusage(resource.RUSAGE_SELF)
        return {"published": dict(self.counts), "received": dict(self.received),
                "cpu_s": round(ru.ru_utime + ru.ru_stime, 3), "wall_s": round(time.monotonic() - self._t0, 3),
                "frames_dropped": dropped, "frames_missed_in_dds": dict(self.missed),
                "frames_superseded": dict(self.superseded), "elements_unchanged": self.unchanged,
                "waited_for_breaks": self.waited_for_breaks, "rate_hz": self.rate_hz,
                "bytes": {t: stats(v) for t, v in self.bytes.items()},
                "build_ms": {t: stats(v, 1e3) for t, v in self.build_s.items()},
                "triangles": stats(self.triangles), "points": {t: stats(v) for t, v in self.points.items()}}

    def close(self) -> None:
        write_report(self.report_file, self.report())


def main(args=None) -> int:
    return run_node(VizNode, None, args)


if __name__ == "__main__":
    sys.exit(main())
