"""edem_node: owns the EDEM core and is the graph's clock.

Thin: parameters -> ``core.scene`` -> ``EdemSim``; each frame ``advance_frame()`` and the
results become messages (``conversions``). Publishes (see ``qos.TOPICS``): /clock,
/edem/element_states, /edem/element_geometry (latched, once and after each spawn),
/edem/spring_breaks and /edem/element_fractures (reliable keep_all, frames with events),
/tf_static. Serves /edem/spawn_impactor; subscribes /edem/impactor_pose
(geometry_msgs/PoseStamped in frame ``world``) to drive a kinematic impactor.

Modes
-----
``offline``: lockstep. Frame k goes out only when every consumer has acked
k - ``lockstep_window`` (``FrameAck`` on /pipeline/ack), and frame 0 only when every
consumer said READY; nothing is dropped however slow a consumer is. The consumers are
``consumers`` or, when that is empty, every node that says READY (open join: frame 0 waits
until every node with an ack publisher said READY and none appeared for ``join_wait_s``;
a node that says READY later joins from the next frame). The log names the consumers
waited for and each one that joined. After the last frame
the node waits for the final acks, writes ``report_file`` and exits 0.
``realtime``: frames are paced to the wall clock (frame k at t0 + k / frame_rate); a
consumer that falls behind drops state frames (best effort), never events.
In both modes frame 0 also waits until the event publishers matched the subscriptions
discovery shows, and, with ``/bag_recorder`` among ``consumers``, until the recorder has
subscribed to the event topics and ``wait_for_subscribers`` programs outside the run to
the fractures (``_events_matched``).

Scene: the node's parameters other than those declared below are the scene (ROS params
file keyed ``edem_node``, e.g. ``config/wall_ball.yaml``); or ``scene`` names a built-in
scene / file, whose values the node's own overrides then amend.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
import yaml
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from tf2_msgs.msg import TFMessage

from destruction_sim_msgs.msg import (ElementFractures, ElementGeometry, ElementStates,
                                      SpringBreaks)
from destruction_sim_msgs.srv import SpawnImpactor

from destruction_sim.core import scene as scene_mod
from destruction_sim.core.cells import merge_cell_geometries
from destruction_sim.core.edem.sim import SpringBreaks as CoreBreaks
from destruction_sim.core.geometry import object_geometry
from destruction_sim.core.params import ConfigError, flatten
from destruction_sim.core.scene_files import resolve_scene
from destruction_sim.messages import conversions as cv
from .lifecycle import run_node, write_report
from .lockstep import Lockstep, matching_view, subscribers_outside, topics_without
from .params import ParameterError, declare, overrides
from .repeated_impact import PARAMS as REPEATED_IMPACT_PARAMS
from .repeated_impact import RepeatedImpact
from .qos import MAX_LOCKSTEP_WINDOW, MODES, qos_for

NODE_PARAMS = ("scene", "mode", "frames", "consumers", "join_wait_s", "lockstep_window", "startup_timeout_s",
               "ack_timeout_s", "report_file", "progress", "impactor", "impactor_radius",
               "impactor_mass", "spawn_rate_limit_hz", "max_impactor_speed", "max_impactor_spin",
               "publish_velocities", "wait_for_subscribers", "use_sim_time") + REPEATED_IMPACT_PARAMS


# frame 0 waits until discovery has had DISCOVERY_MIN_S to find the programs already subscribed
# to the event topics and the event publishers matched every subscription it shows (unchanged for
# EVENT_MATCH_SETTLE_S; at most EVENT_MATCH_LIMIT_S after the consumers were ready): the events are
# volatile, and with sleeping elements the frames before an impact cost next to nothing, so a
# program started before the run lost the impact's events (test_examples' live-graph test)
DISCOVERY_MIN_S = 1.5
RECORDER = "/bag_recorder"          # a consumer that records the event topics (see _events_matched)
EVENT_MATCH_SETTLE_S = 0.5
EVENT_MATCH_LIMIT_S = 5.0

SPAWN_QUEUE_DEPTH = 64   # spawn requests queued before DDS drops them (rclpy's default: 10)
# A service answer can be lost while discovery is incomplete (Fast DDS drops a response whose
# reader has not matched: "failed to send response (timeout)"), so a client may send the same
# request again: a named request identical to one accepted in the last SPAWN_REPEAT_WINDOW_S is
# answered with the object already spawned, not spawned twice (examples/ spawn_impactor retries)
SPAWN_REPEAT_WINDOW_S = 30.0


def stamp_of(t: float):
    """The stamp of sim time ``t`` [s], rounded to the nanosecond. Rounded as a whole: t just
    below a second (a sum of substeps, 0.99999999999) is that second, not 0 s again."""
    sec, nanosec = divmod(int(round(t * 1e9)), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


class EdemNode(Node):
    accepts_undeclared_parameters = True   # the scene's keys: checked by the scene parser (ConfigError)

    def __init__(self):
        super().__init__("edem_node")
        self.mode = declare(self, "mode", "offline", "offline (lockstep, nothing lost) or realtime (paced)",
                            choices=MODES)
        self.frames = declare(self, "frames", 0, "frames to simulate (1/frame_rate s each); 0 = until stopped",
                              0, 10_000_000, unit="frames")
        self.consumers = [c for c in declare(self, "consumers", [""], "nodes whose acks gate the next frame "
                                             "(offline mode), fully qualified names; empty: every node that "
                                             "says READY joins (see join_wait_s)") if c]
        # nodes started by hand announce themselves once their imports (numba kernels, GL) are
        # loaded, seconds apart on 2 loaded cores: 2 s of quiet let frame 0 go out before
        # dust_node and render_node had announced in a fresh checkout
        self.join_wait = declare(self, "join_wait_s", 5.0, "offline mode without consumers: frame 0 waits "
                                 "until every node with an ack publisher (discovery) said READY and no new "
                                 "one appeared for this long; a node that says READY later joins then",
                                 0.0, 3600.0, unit="s")
        self.window = declare(self, "lockstep_window", 2, "frames the sim may run ahead of the slowest consumer "
                              "(at most qos.MAX_LOCKSTEP_WINDOW: state topics keep 8 frames)",
                              1, MAX_LOCKSTEP_WINDOW, unit="frames")
        self.startup_timeout = declare(self, "startup_timeout_s", 60.0,
                                       "how long to wait for consumers to say READY", 0.1, 3600.0, unit="s")
        # discovery of a program already running can take longer than DISCOVERY_MIN_S on a loaded
        # machine (a CI run lost a subscriber's first events): one that must not miss any says so
        self.wait_for_subscribers = declare(
            self, "wait_for_subscribers", 0, "frame 0 waits until this many subscriptions to "
            "/edem/element_fractures from nodes outside consumers have matched (a program of yours "
            "that must get every event); at most startup_timeout_s, then an error", 0, 1000, unit="subscriptions")
        self.ack_timeout = declare(self, "ack_timeout_s", 120.0,
                                   "how long to wait for a consumer's ack before giving up", 0.1, 3600.0, unit="s")
        self.report_file = declare(self, "report_file", "", "write a JSON report here at exit (empty: none)",
                                   unit="path")
        self.progress = declare(self, "progress", False, "print one PROGRESS JSON line per frame on stdout")
        self.impactor_name = declare(self, "impactor", "", "object driven by /edem/impactor_pose "
                                     "(empty: the first kinematic object, spawned on the first pose if none)")
        self.impactor_radius = declare(self, "impactor_radius", 0.05,
                                       "radius of the kinematic ball spawned by the first pose", 1e-4, 10.0, unit="m")
        self.impactor_mass = declare(self, "impactor_mass", 5.0, "its mass", 1e-6, 1e6, unit="kg")
        self.spawn_rate = declare(self, "spawn_rate_limit_hz", 5.0,
                                  "spawn requests accepted per second at most", 0.01, 1000.0, unit="Hz")
        self.max_speed = declare(self, "max_impactor_speed", 500.0,
                                 "fastest impactor a request may ask for", 0.0, 1e5, unit="m/s")
        self.max_spin = declare(self, "max_impactor_spin", 100.0, "fastest rotation taken from "
                                "successive impactor poses (clamped above)", 0.0, 1e5, unit="rad/s")
        # empty by default, as sensor_msgs/JointState leaves velocity empty: nothing in the graph
        # reads them and they were 2.7 of a wall_ball bag's 13.1 MB per simulated second
        self.publish_velocities = declare(self, "publish_velocities", False, "fill ElementStates' "
                                          "linear_velocities and angular_velocities (empty otherwise)")
        self.repeated = RepeatedImpact(self)
        scene_ref = declare(self, "scene", "", "built-in scene name or params file; empty: this node's "
                            "own scene parameters", unit="name or path")

        flat = overrides(self, exclude=NODE_PARAMS)
        if scene_ref:
            # the named scene's parameters, amended by this node's own overrides (-p wall.elements:=512)
            path = _resolve_scene(scene_ref)
            doc = yaml.safe_load(path.read_text()) or {}
            base = {k: v for k, v in flatten(((doc.get("edem_node") or {}).get("ros__parameters")) or {}).items()
                    if k not in NODE_PARAMS}      # the node's own parameters are not the scene's
            base.update(flat)
            cfg = scene_mod.scene_from_params(base, name=path.stem, base_dir=str(path.parent))
        else:
            if not flat:
                raise ParameterError("no scene: give --params-file config/<scene>.yaml or -p scene:=<name>")
            cfg = scene_mod.scene_from_params(flat)
        t0 = time.monotonic()
        self.sim = scene_mod.build(cfg)
        self.frame_rate = float(self.sim.frame_rate)
        self.get_logger().info(f"scene built in {time.monotonic() - t0:.2f} s: {self.sim.state.n_elements} elements, "
                               f"{len(self.sim.springs)} pore springs, {self.sim.substeps_per_frame} substeps/frame "
                               f"(dt {self.sim.dt:.4g} s; allowed {self.sim.dt_limit:.4g} s: "
                               f"{self.sim.stability_safety:g} x {self.sim.dt_limit_source})")
        self.counts = {t: 0 for t in ("/clock", "/edem/element_states", "/edem/element_geometry",
                                      "/edem/spring_breaks", "/edem/element_fractures", "/tf_static",
                                      "/edem/broken_springs")}
        self.rejected = {"spawn": 0, "pose": 0}
        self.accepted = {"spawn": 0, "pose": 0, "spawn_repeat": 0}
        self._spawned: dict = {}     # _spawn_key of a named request -> (object id, time accepted)

        m = self.mode
        self.pub_clock = self.create_publisher(Clock, "/clock", qos_for("clock", m))
        self.pub_states = self.create_publisher(ElementStates, "/edem/element_states", qos_for("state", m))
        self.pub_geom = self.create_publisher(ElementGeometry, "/edem/element_geometry", qos_for("latched"))
        self.pub_breaks = self.create_publisher(SpringBreaks, "/edem/spring_breaks", qos_for("event"))
        self.pub_frac = self.create_publisher(ElementFractures, "/edem/element_fractures", qos_for("event"))
        self.pub_tf = self.create_publisher(TFMessage, "/tf_static", qos_for("latched"))
        self.pub_broken = self.create_publisher(SpringBreaks, "/edem/broken_springs", qos_for("latched"))
        self._break_log: list = []      # every frame's SpringBreaks (core), for /edem/broken_springs
        # a request queue deeper than rclpy's default 10: a burst of requests is answered (most
        # of them "rate limited") instead of being dropped unseen by DDS
        self.srv = self.create_service(SpawnImpactor, "/edem/spawn_impactor", self._on_spawn,
                                       qos_profile=QoSProfile(depth=SPAWN_QUEUE_DEPTH,
                                                              reliability=ReliabilityPolicy.RELIABLE))
        self.sub_pose = self.create_subscription(PoseStamped, "/edem/impactor_pose", self._on_pose,
                                                 qos_for("input"))
        self.lockstep = Lockstep(self, self.consumers, self.window, enabled=(m == "offline"),
                                 open_join=True, join_wait_s=self.join_wait)
        self._told_waiting = 0.0
        self._match_view, self._match_since = None, 0.0
        self._spawn_times: list[float] = []
        self._pose_target = None
        self._last_pose = None

        self._publish_tf_static()
        self.geometry = None
        self._publish_geometry()
        self.frame = 0              # next frame to publish
        self.done = False
        self.frame_walls: list[float] = []   # s since frame 0, at each frame's publication
        self.activity: dict[str, list[int]] = {"awake": [], "wakeups": [], "sleeps": []}   # per frame (sleep key)
        self.t_wall0 = None
        self.t_ready = None
        self.t_start = time.monotonic()
        self._last_progress_t = self.t_start      # last frame published (ack timeouts count from it)

    # ------------------------------------------------------------------ static data
    def _publish_tf_static(self) -> None:
        t = TransformStamped()
        t.header.frame_id = "world"
        t.child_frame_id = "destruction_sim"
        t.transform.rotation.w = 1.0
        self.pub_tf.publish(TFMessage(transforms=[t]))
        self.counts["/tf_static"] += 1

    def _publish_geometry(self) -> None:
        """(Re)publish the latched geometry; cells are computed once per object."""
        t0 = time.monotonic()
        cache = self.__dict__.setdefault("_object_cells", [])
        while len(cache) < len(self.sim.objects):
            cache.append(object_geometry(self.sim, len(cache)))
        g = merge_cell_geometries(cache)
        self.geometry = g
        sim = self.sim
        msg = element_geometry_msg(g, sim.object_id, sim.element_radius, sim.element_mass,
                                   sim.initial_positions, list(sim.object_names),
                                   [str(getattr(mt, "name", mt)) for mt in sim.object_materials],
                                   sim.springs, sim.state.rest_len, stamp_of(sim.sim_time))
        self.pub_geom.publish(msg)
        self.counts["/edem/element_geometry"] += 1
        self.get_logger().info(f"element geometry: {len(g.face_normals)} faces, "
                               f"{len(g.vertex_positions)} vertices ({time.monotonic() - t0:.2f} s)")

    # ------------------------------------------------------------------ inputs
    def _reject(self, kind: str, reason: str):
        self.rejected[kind] += 1
        self.get_logger().warning(f"{kind} rejected: {reason}", throttle_duration_sec=1.0)
        return reason

    def _on_spawn(self, req: SpawnImpactor.Request, resp: SpawnImpactor.Response):
        now = time.monotonic()
        key = _spawn_key(req)
        # forget the answers a repeat can no longer ask for (a long run spawning named objects
        # must not keep every request)
        self._spawned = {k: v for k, v in self._spawned.items() if now - v[1] < SPAWN_REPEAT_WINDOW_S}
        if key in self._spawned:
            oid = self._spawned[key][0]
            self.accepted["spawn_repeat"] += 1
            self.get_logger().info(f"spawn request repeated (its answer lost?): object {oid} "
                                   f"({self.sim.object_names[oid]}) is spawned already")
            resp.accepted, resp.reason, resp.object_id = True, "", int(oid)
            return resp
        self._spawn_times = [t for t in self._spawn_times if now - t < 1.0]
        reason = None
        if len(self._spawn_times) >= max(1, int(self.spawn_rate)):
            reason = f"rate limited: at most {self.spawn_rate} spawn requests per second"
        else:
            reason = validate_spawn(req, self.max_speed)
        if reason is None:
            p, q = req.pose.position, req.pose.orientation
            v, w = req.linear_velocity, req.angular_velocity
            try:
                if req.shape == SpawnImpactor.Request.SHAPE_SPHERE:
                    oid = self.sim.spawn_rigid_sphere((p.x, p.y, p.z), req.radius, mass=req.mass,
                                                      velocity=(v.x, v.y, v.z), angular_velocity=(w.x, w.y, w.z),
                                                      kinematic=req.kinematic, name=req.name or None)
                else:
                    h = req.half_extents
                    oid = self.sim.spawn_rigid_box((p.x, p.y, p.z), (h.x, h.y, h.z),
                                                   orientation=_unit_quat(q), mass=req.mass,
                                                   velocity=(v.x, v.y, v.z), angular_velocity=(w.x, w.y, w.z),
                                                   kinematic=req.kinematic, name=req.name or None)
            except (ValueError, TypeError) as e:
                reason = str(e)
        if reason is not None:
            resp.accepted, resp.reason = False, self._reject("spawn", reason)
            return resp
        self._spawn_times.append(now)
        self.accepted["spawn"] += 1
        try:
            self._publish_geometry()
        except Exception as e:  # noqa: BLE001 - a bad body must not take the node down
            self.get_logger().error(f"geometry of spawned object {oid} failed: {e}")
        resp.accepted, resp.reason, resp.object_id = True, "", int(oid)
        if key is not None:
            self._spawned[key] = (int(oid), now)
        self.get_logger().info(f"spawned object {oid} ({self.sim.object_names[oid]})")
        return resp

    def _on_pose(self, msg: PoseStamped) -> None:
        if msg.header.frame_id not in ("world", ""):
            self._reject("pose", f"PoseStamped in frame '{msg.header.frame_id}', expected 'world'")
            return
        p, q = msg.pose.position, msg.pose.orientation
        vals = [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
        if not all(math.isfinite(x) for x in vals):
            self._reject("pose", "non-finite pose")
            return
        if max(abs(p.x), abs(p.y), abs(p.z)) > 1e4:
            self._reject("pose", f"position {p.x, p.y, p.z} is more than 10 km from the origin")
            return
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        pos = np.array([p.x, p.y, p.z])
        quat = _unit_quat(q)
        vel = np.zeros(3)
        spin = np.zeros(3)
        if self._last_pose is not None and t > self._last_pose[0]:
            dt = t - self._last_pose[0]
            vel = (pos - self._last_pose[1]) / dt
            sp = float(np.linalg.norm(vel))
            if sp > self.max_speed:
                vel *= self.max_speed / sp
            spin = pose_angular_velocity(self._last_pose[2], quat, dt)
            ws = float(np.linalg.norm(spin))
            if ws > self.max_spin:
                spin *= self.max_spin / ws
        self._last_pose = (t, pos, quat)
        self._pose_target = (pos, quat, vel, spin)
        self.accepted["pose"] += 1

    def _apply_pose(self) -> None:
        if self._pose_target is None:
            return
        pos, quat, vel, spin = self._pose_target
        oid = self._impactor_id()
        if oid is None:
            oid = self.sim.spawn_rigid_sphere(tuple(pos), self.impactor_radius, mass=self.impactor_mass,
                                              kinematic=True, name=self.impactor_name or "impactor")
            self._publish_geometry()
        self.sim.set_kinematic_pose(oid, pos, quat, vel, spin)

    def _impactor_id(self):
        names = list(self.sim.object_names)
        if self.impactor_name:
            return names.index(self.impactor_name) if self.impactor_name in names else None
        for i, ob in enumerate(self.sim.objects):
            if ob.kinematic:
                return i
        return None

    # ------------------------------------------------------------------ frames
    def _events_matched(self, now: float) -> bool:
        """Frame 0 only: DISCOVERY_MIN_S since the start, the recorder (when it is a consumer)
        subscribed to the event topics, and the event publishers matched every subscription
        discovery shows, unchanged for EVENT_MATCH_SETTLE_S. Other subscribers are waited
        for at most EVENT_MATCH_LIMIT_S after the consumers were ready (then a warning), the
        recorder and the ``wait_for_subscribers`` outside subscriptions to the fractures up to
        startup_timeout_s (then an error: a bag without the events is not a record of the run,
        and a program that asked for every event would silently miss some)."""
        pubs = {"/edem/spring_breaks": self.pub_breaks, "/edem/element_fractures": self.pub_frac}
        view = matching_view(self, pubs)
        # the recorder subscribes to a topic only once it has seen its publisher (to take its
        # QoS): until then discovery does not show it, and counting matches is not enough when
        # render_node and debris_node already subscribe (a realtime CI soak lost frames 0-3)
        unrecorded = topics_without(self, pubs, RECORDER) if RECORDER in self.consumers else []
        if view != self._match_view:
            self._match_view, self._match_since = view, now
        settled = (not unrecorded and all(m >= seen for seen, m in view.values())
                   and now - self._match_since >= EVENT_MATCH_SETTLE_S and now - self.t_start >= DISCOVERY_MIN_S)
        if unrecorded and now - self.t_ready > self.startup_timeout:
            raise RuntimeError(f"{RECORDER} has not subscribed to {', '.join(unrecorded)} "
                               f"{self.startup_timeout:g} s after the other consumers were ready")
        if self.wait_for_subscribers:
            mine = [self.get_fully_qualified_name(), *self.lockstep.consumers]    # consumers, joined ones too
            have = subscribers_outside(self, self.pub_frac, mine)
            if have < self.wait_for_subscribers:
                if now - self.t_ready > self.startup_timeout:
                    raise RuntimeError(f"wait_for_subscribers: {self.wait_for_subscribers} subscriptions to "
                                       f"/edem/element_fractures asked for, {have} matched "
                                       f"{self.startup_timeout:g} s after the consumers were ready")
                if now - self._told_waiting > 5.0:
                    self._told_waiting = now
                    self.get_logger().info(f"waiting for {self.wait_for_subscribers} subscriptions to "
                                           f"/edem/element_fractures (wait_for_subscribers; {have} matched)")
                return False
        if not settled and not unrecorded and now - self.t_ready > EVENT_MATCH_LIMIT_S:
            self.get_logger().warning(f"event topics not matched by every subscription {EVENT_MATCH_LIMIT_S:g} s "
                                      f"after the consumers were ready ({view}); frame 0 goes out anyway")
            settled = True
        return settled

    def tick(self) -> float:
        """Do what can be done now; return how long the caller may wait for input."""
        if self.done:
            return 0.0
        now = time.monotonic()
        if self.frame == 0 and not self.lockstep.all_ready():
            if now - self.t_start > self.startup_timeout:
                raise RuntimeError(f"consumers not ready after {self.startup_timeout} s: "
                                   f"{', '.join(self.lockstep.missing())}")
            if now - self._told_waiting > 5.0 and self.lockstep.missing():
                self._told_waiting = now
                self.get_logger().info(f"offline lockstep: waiting for READY from {', '.join(self.lockstep.missing())}")
            return 0.05
        if self.t_ready is None and not self.lockstep.start_matched():
            if now - self._told_waiting > 5.0:
                self._told_waiting = now
                self.get_logger().info("offline lockstep: waiting for the consumers' endpoints to match ("
                                       + "; ".join(f"{c}: {m}" for c in self.lockstep.consumers
                                                   for m in self.lockstep.unmatched(c)) + ")")
            return 0.05
        if self.t_ready is None:
            self.t_ready = now
            if self.mode == "offline":
                got = ", ".join(self.lockstep.consumers) or "none (nothing said READY: running free)"
                self.get_logger().info(f"offline lockstep: frame 0 goes out; consumers {got} (endpoints matched "
                                       f"{self.lockstep.start_match_wait_s:.2f} s after READY)")
        if self.lockstep.enabled and now - self.t_ready < 0.5:
            return 0.05      # READY seen: give the remaining endpoints of the same peers time to match
        if self.frame == 0 and not self._events_matched(now):
            return 0.02
        if self.lockstep.rejoin_pending is not None:
            # a consumer came back (restarted): hold the next frame until its endpoints have
            # matched (Lockstep.rejoin_settled), then give it what it missed that it cannot
            # rebuild (the springs broken so far)
            if not self.lockstep.rejoin_settled():
                return 0.05
            self.lockstep.rejoin_pending = None
            self._publish_broken_springs()
            r = self.lockstep.rejoins[-1]
            if r.get("late_join"):
                self.get_logger().info(f"{r['node']} joined the lockstep after frame {r['resumed_after']}")
            else:
                self.get_logger().warning(f"{r['node']} rejoined after frame {r['resumed_after']} "
                                          f"(it had acked {r['last_acked']}: {r['frames_missed']} frames missed)")
            self._last_progress_t = now
        last = self.frames if self.frames > 0 else None
        if last is not None and self.frame > last:
            return self._finish(now)
        if not self.lockstep.may_publish(self.frame):
            name, k = self.lockstep.slowest()
            if self.lockstep.enabled and now - self._last_progress_t > self.ack_timeout:
                raise RuntimeError(f"no ack from {name} for {self.ack_timeout} s (it acked frame {k})")
            return 0.01
        if self.mode == "realtime":
            if self.t_wall0 is None:
                self.t_wall0 = now
            due = self.t_wall0 + self.frame / self.frame_rate
            if now < due:
                return min(0.01, due - now)
        if self.t_wall0 is None:
            self.t_wall0 = now
        self._publish_frame()
        return 0.0

    def _publish_frame(self) -> None:
        k = self.frame
        if k == 0:
            ev = None
        else:
            self._apply_pose()
            self.repeated.step(self.sim, self._publish_geometry)
            ev = self.sim.advance_frame()
        stamp = stamp_of(self.sim.sim_time)
        nb = nf = 0
        if ev is not None:
            nb, nf = len(ev.spring_breaks), len(ev.element_fractures)
            for key in self.activity:
                self.activity[key].append(int(getattr(ev, key)))
            if nb:
                self.pub_breaks.publish(spring_breaks_msg(ev.spring_breaks, k, stamp))
                self.counts["/edem/spring_breaks"] += 1
                self._break_log.append(ev.spring_breaks)
            if nf:
                self.pub_frac.publish(fractures_msg(ev.element_fractures, self.geometry, k, stamp))
                self.counts["/edem/element_fractures"] += 1
        self.pub_clock.publish(Clock(clock=stamp))
        self.counts["/clock"] += 1
        self.pub_states.publish(states_msg(self.sim, k, stamp, (nb, nf), self.publish_velocities))
        self.counts["/edem/element_states"] += 1
        self.lockstep.published = k
        self.frame += 1
        self._last_progress_t = time.monotonic()
        self.frame_walls.append(round(self._last_progress_t - self.t_wall0, 6))
        if self.progress:
            print("PROGRESS " + json.dumps(self._status()), flush=True)

    def _publish_broken_springs(self) -> None:
        """Latched: every spring broken up to the last published frame, one SpringBreaks
        (frame = that frame). Published when a consumer rejoins; a renderer that starts late
        applies it before the next frame's breaks."""
        log = self._break_log
        cat = CoreBreaks(*[np.concatenate([getattr(b, f) for b in log]) if log else
                           np.zeros((0, 3) if f == "position" else 0, np.uint8 if f == "cause" else
                                    (np.int64 if f in ("spring", "a", "b") else float))
                           for f in ("spring", "a", "b", "time", "position", "stretch", "rotation", "energy",
                                     "cause")])
        self.pub_broken.publish(spring_breaks_msg(cat, max(self.frame - 1, 0), stamp_of(self.sim.sim_time)))
        self.counts["/edem/broken_springs"] += 1

    def _status(self) -> dict:
        wall = (time.monotonic() - self.t_wall0) if self.t_wall0 else 0.0
        st = self.sim.sim_time
        return {"frame": self.frame - 1, "sim_time": st, "wall": wall,
                "rtf": (st / wall) if wall > 0 else 0.0,
                "springs_broken": int(self.sim.springs_broken),
                "elements_fractured": int(self.sim.elements_fractured)}

    def _finish(self, now: float) -> float:
        last = self.frame - 1
        if self.lockstep.enabled and self.lockstep.acked and min(self.lockstep.acked.values()) < last:
            if now - self._last_progress_t > self.ack_timeout:
                name, k = self.lockstep.slowest()
                raise RuntimeError(f"final ack missing from {name} (acked {k} of {last})")
            return 0.01
        self.done = True
        return 0.0

    def report(self) -> dict:
        st = self._status()
        return {"frames": max(0, self.frame - 1), "elements": int(self.sim.state.n_elements),
                "pore_springs_initial": int(len(self.sim.springs)),
                "springs_broken": st["springs_broken"], "elements_fractured": st["elements_fractured"],
                "sim_time_s": st["sim_time"], "wall_time_s": st["wall"],
                "realtime_factor": st["rtf"], "substeps_per_frame": int(self.sim.substeps_per_frame),
                "dt_s": float(self.sim.dt), "dt_limit_s": float(self.sim.dt_limit),
                "dt_limit_source": self.sim.dt_limit_source,
                "published": dict(self.counts), "accepted": dict(self.accepted),
                "frame_wall_s": self.frame_walls,
                "sleep": bool(self.sim.sleep), "activity": self.activity,
                "threads": {"last": int(self.sim.threads), "switches": int(self.sim.thread_switches)},
                "rejected": dict(self.rejected), "mode": self.mode,
                "rejoins": list(self.lockstep.rejoins), "start_unmatched": list(self.lockstep.start_unmatched),
                "start_match_wait_s": round(self.lockstep.start_match_wait_s, 3),
                "impacts": self.repeated.launches}

    def close(self) -> None:
        write_report(self.report_file, self.report())


# ---------------------------------------------------------------------- messages
GEOMETRY_FIELDS = ("cell_vertex_offsets", "vertex_positions", "cell_face_offsets", "face_vertex_offsets",
                   "face_vertex_indices", "face_normals", "face_neighbors", "face_springs",
                   "vertex_elements", "vertex_relative")


def element_geometry_msg(g, object_ids, radii, masses, initial_positions, names, materials,
                         springs, rest_lengths, stamp) -> ElementGeometry:
    """CellGeometry ``g`` and per-element/spring arrays -> ElementGeometry message."""
    msg = ElementGeometry()
    msg.header.frame_id = "world"
    msg.header.stamp = stamp
    msg.element_count = len(radii)
    cv.put(msg, "object_ids", object_ids)
    cv.put(msg, "radii", radii)
    cv.put(msg, "masses", masses)
    cv.put(msg, "initial_positions", initial_positions)
    cv.put(msg, "cell_volumes", g.cell_volumes)
    msg.object_names = list(names)
    msg.object_materials = list(materials)
    for f in GEOMETRY_FIELDS:
        cv.put(msg, f, getattr(g, f))
    msg.spring_count = len(springs)
    cv.put(msg, "spring_elements", springs)
    cv.put(msg, "spring_rest_lengths", rest_lengths)
    return msg


def states_msg(sim, frame: int, stamp, events=(0, 0), velocities: bool = True) -> ElementStates:
    """The frame's ElementStates; events = (spring breaks, fractures) published for it;
    without ``velocities`` the two velocity arrays are left empty."""
    n = sim.state.n_elements
    m = ElementStates(frame=int(frame), count=n, spring_breaks_in_frame=events[0],
                      fractures_in_frame=events[1])
    m.header.stamp = stamp
    m.header.frame_id = "world"
    cv.put(m, "ids", np.arange(n, dtype=np.uint32))
    cv.put(m, "object_ids", sim.object_id)
    cv.put(m, "positions", sim.positions)
    cv.put(m, "orientations", sim.orientations)
    if velocities:
        cv.put(m, "linear_velocities", sim.velocities)
        cv.put(m, "angular_velocities", sim.angular_velocities)
    cv.put(m, "radii", sim.element_radius)
    cv.put(m, "active", sim.active)
    return m


def spring_breaks_msg(b, frame: int, stamp) -> SpringBreaks:
    m = SpringBreaks(frame=int(frame), count=len(b))
    m.header.stamp = stamp
    m.header.frame_id = "world"
    cv.put(m, "times", b.time)
    cv.put(m, "springs", b.spring)
    cv.put(m, "elements_a", b.a)
    cv.put(m, "elements_b", b.b)
    cv.put(m, "positions", b.position)
    cv.put(m, "stretches", b.stretch)
    cv.put(m, "rotations", b.rotation)
    cv.put(m, "energies", b.energy)
    cv.put(m, "causes", b.cause)
    return m


def fractures_msg(f, geometry, frame: int, stamp) -> ElementFractures:
    m = ElementFractures(frame=int(frame), count=len(f))
    m.header.stamp = stamp
    m.header.frame_id = "world"
    cv.put(m, "times", f.time)
    cv.put(m, "elements", f.element)
    cv.put(m, "object_ids", getattr(f, "object_id", np.zeros(len(f), np.uint32)))
    cv.put(m, "fracture_energies", f.w_i)
    cv.put(m, "specific_energies", f.w_i_per_mass)
    cv.put(m, "r_max", f.r_max)
    cv.put(m, "r_dust", f.r_dust)
    cv.put(m, "gs_modulus", f.gs_modulus)
    cv.put(m, "masses", f.mass)
    cv.put(m, "positions", f.position)
    cv.put(m, "velocities", f.velocity)
    cv.put(m, "orientations", f.orientation)
    fc = geometry.face_counts[np.asarray(f.element, dtype=np.int64)] if geometry is not None else np.zeros(len(f))
    cv.put(m, "face_counts", fc)
    return m


def validate_spawn(req, max_speed: float):
    """Reason a spawn request is refused, or None. Nothing from outside is trusted."""
    S = SpawnImpactor.Request
    if req.shape not in (S.SHAPE_SPHERE, S.SHAPE_BOX):
        return f"unknown shape {req.shape} (SHAPE_SPHERE=0, SHAPE_BOX=1)"
    p, q = req.pose.position, req.pose.orientation
    v, w, h = req.linear_velocity, req.angular_velocity, req.half_extents
    named = {"mass": req.mass, "radius": req.radius, "pose.position": (p.x, p.y, p.z),
             "pose.orientation": (q.x, q.y, q.z, q.w), "linear_velocity": (v.x, v.y, v.z),
             "angular_velocity": (w.x, w.y, w.z), "half_extents": (h.x, h.y, h.z)}
    for k, val in named.items():
        vals = val if isinstance(val, tuple) else (val,)
        if not all(math.isfinite(x) for x in vals):
            return f"{k} is not finite: {val}"
    if not (0.0 < req.mass <= 1e6):
        return f"mass {req.mass} kg must be in (0, 1e6]"
    if req.shape == S.SHAPE_SPHERE and not (1e-4 <= req.radius <= 10.0):
        return f"radius {req.radius} m must be in [1e-4, 10]"
    if req.shape == S.SHAPE_BOX and not all(1e-4 <= x <= 10.0 for x in (h.x, h.y, h.z)):
        return f"half_extents {(h.x, h.y, h.z)} m must each be in [1e-4, 10]"
    if max(abs(p.x), abs(p.y), abs(p.z)) > 1e3:
        return f"position {(p.x, p.y, p.z)} is more than 1 km from the origin"
    sp = math.sqrt(v.x ** 2 + v.y ** 2 + v.z ** 2)
    if sp > max_speed:
        return f"speed {sp:.1f} m/s exceeds max_impactor_speed {max_speed}"
    if math.sqrt(w.x ** 2 + w.y ** 2 + w.z ** 2) > 1e4:
        return "angular velocity above 1e4 rad/s"
    nq = math.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2)
    if req.shape == S.SHAPE_BOX and nq < 1e-6:
        return "pose.orientation is a zero quaternion"
    if len(req.name) > 64 or any(not (c.isalnum() or c in "_-") for c in req.name):
        return "name must be at most 64 characters of [A-Za-z0-9_-]"
    return None


def pose_angular_velocity(q0, q1, dt: float) -> np.ndarray:
    """World-axes angular velocity (rad/s) turning unit quaternion q0 into q1 (x y z w,
    body -> world) in dt seconds at a constant rate: dq = q1 q0^-1 = exp(dt w / 2); the
    shorter of the two rotations (q and -q are the same orientation)."""
    ax, ay, az, aw = q1
    bx, by, bz, bw = -q0[0], -q0[1], -q0[2], q0[3]
    dx = aw * bx + ax * bw + ay * bz - az * by
    dy = aw * by - ax * bz + ay * bw + az * bx
    dz = aw * bz + ax * by - ay * bx + az * bw
    dw = aw * bw - ax * bx - ay * by - az * bz
    if dw < 0.0:
        dx, dy, dz, dw = -dx, -dy, -dz, -dw
    s = math.sqrt(dx * dx + dy * dy + dz * dz)
    if s < 1e-15 or dt <= 0.0:
        return np.zeros(3)
    ang = 2.0 * math.atan2(s, dw)
    return np.array([dx, dy, dz]) * (ang / (s * dt))


def _spawn_key(req) -> tuple | None:
    """What makes two spawn requests the same (None for an unnamed one: never a repeat). Not
    the serialized bytes: two equal requests were seen to serialize to different bytes."""
    if not req.name:
        return None
    p, q, h = req.pose.position, req.pose.orientation, req.half_extents
    v, w = req.linear_velocity, req.angular_velocity
    return (req.name, int(req.shape), float(req.radius), float(req.mass), bool(req.kinematic),
            *(float(x) for x in (p.x, p.y, p.z, q.x, q.y, q.z, q.w, h.x, h.y, h.z, v.x, v.y, v.z, w.x, w.y, w.z)))


def _unit_quat(q) -> tuple:
    n = math.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2)
    if n < 1e-9:
        return (0.0, 0.0, 0.0, 1.0)
    return (q.x / n, q.y / n, q.z / n, q.w / n)


def _resolve_scene(ref: str) -> Path:
    try:
        return Path(resolve_scene(ref))
    except ConfigError as e:
        raise ParameterError(f"parameter 'scene': {e}") from None


def spin(node: EdemNode, should_stop) -> None:
    ex = SingleThreadedExecutor(context=node.context)
    ex.add_node(node)
    while rclpy.ok(context=node.context) and not node.done and not should_stop():
        wait = node.tick()
        ex.spin_once(timeout_sec=wait)
    # let the last reliable messages drain to the consumers
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.05)


def main(args=None) -> int:
    return run_node(EdemNode, spin, args)


if __name__ == "__main__":
    sys.exit(main())
