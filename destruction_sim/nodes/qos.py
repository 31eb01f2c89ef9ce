"""The graph's topics, their types and QoS, in one table (README's table is this one).

Contract
--------
``TOPICS`` maps each topic to ``Topic(type, kind, rate, publisher, doc)``. ``kind``
chooses the QoS:

* ``state``  high-rate state (element states, debris, dust grid, images): reliable,
  keep_last(depth) in ``offline`` mode, where lockstep acks bound how far ahead the
  publisher runs so nothing is dropped; best_effort keep_last(1) in ``realtime`` mode,
  where a slow consumer drops frames rather than delaying the simulation.
* ``event``  spring breaks, element fractures, dust sources, acks: reliable, keep_all in
  both modes: an event is never dropped.
* ``latched`` static data (element geometry, /tf_static): reliable, transient_local,
  keep_last(1): late joiners (a restarted node, a recorder, RViz) still get it.
* ``input``  commands from other software (the impactor pose): subscribed best_effort
  keep_last(1), which matches reliable and best-effort publishers alike; only the
  newest pose matters.
* ``clock``  /clock: best_effort keep_last(1) in realtime (as ROS does), reliable in
  offline so the recorder keeps every tick.
* ``view``   viz_node's RViz/Foxglove topics: reliable keep_last(8) in both modes (outside the
  lockstep; keep_last never holds the publisher back).
"""
from __future__ import annotations

from dataclasses import dataclass

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile,
                       ReliabilityPolicy)

__all__ = ["Topic", "TOPICS", "qos_for", "MODES"]

MODES = ("offline", "realtime")


@dataclass(frozen=True)
class Topic:
    type: str        # ROS type name, pkg/msg/Type
    kind: str        # state | event | latched | clock
    rate: str        # when it is published
    publisher: str   # node that publishes it
    doc: str


TOPICS: dict[str, Topic] = {
    "/clock": Topic("rosgraph_msgs/msg/Clock", "clock", "per frame", "edem_node",
                    "simulation time; every other node runs with use_sim_time"),
    "/tf_static": Topic("tf2_msgs/msg/TFMessage", "latched", "once", "edem_node",
                        "identity `world` -> `destruction_sim` frame"),
    "/edem/element_states": Topic("destruction_sim_msgs/msg/ElementStates", "state", "per frame",
                                  "edem_node", "pose, radius, active flag of every element (velocities: publish_velocities)"),
    "/edem/element_geometry": Topic("destruction_sim_msgs/msg/ElementGeometry", "latched", "once",
                                    "edem_node", "Voronoi cells, vertex sharing (eq. 8), pore springs"),
    "/edem/spring_breaks": Topic("destruction_sim_msgs/msg/SpringBreaks", "event",
                                 "per frame with breaks", "edem_node", "broken pore springs, batched"),
    "/edem/broken_springs": Topic("destruction_sim_msgs/msg/SpringBreaks", "latched", "when a consumer rejoins",
                                  "edem_node", "every spring broken so far, for late joiners (a restarted node)"),
    "/edem/element_fractures": Topic("destruction_sim_msgs/msg/ElementFractures", "event",
                                     "per frame with fractures", "edem_node",
                                     "elements that left EDEM by Bond's law (eqs. 3-4)"),
    "/edem/impactor_pose": Topic("geometry_msgs/msg/PoseStamped", "input", "any", "user",
                                 "drives the kinematic impactor (subscribed by edem_node)"),
    "/debris/states": Topic("destruction_sim_msgs/msg/DebrisStates", "state", "per frame",
                            "debris_node", "live fine-debris particles"),
    "/dust/sources": Topic("destruction_sim_msgs/msg/DustSources", "event", "per frame with sources",
                           "debris_node", "dust mass injected per fracture (eq. 7)"),
    "/dust/grid": Topic("destruction_sim_msgs/msg/DustGrid", "state", "per frame", "dust_node",
                        "dust density grid"),
    "/render/image/compressed": Topic("sensor_msgs/msg/CompressedImage", "state", "per frame", "render_node",
                                      "rendered frame, JPEG (default, `jpeg_quality` 90) or PNG (`image_format`); format "
                                      "`rgb8; jpeg compressed bgr8` as image_transport writes it; recorded"),
    "/render/image": Topic("sensor_msgs/msg/Image", "state", "per frame with `publish_raw`", "render_node",
                           "rendered frame, rgb8, uncompressed; not published (nor recorded) by default"),
    "/pipeline/ack": Topic("destruction_sim_msgs/msg/FrameAck", "event", "per frame per consumer",
                           "every consumer", "offline lockstep acknowledgements"),
    "/viz/elements": Topic("visualization_msgs/msg/MarkerArray", "latched", "<= rate_hz, when changed", "viz_node",
                           "element cells by eq. (8) (TRIANGLE_LIST, frame `world`), sealed interior faces culled; "
                           "DELETEALL first"),
    "/viz/debris": Topic("sensor_msgs/msg/PointCloud2", "view", "<= rate_hz", "viz_node",
                         "debris points: x y z size rgb (float32)"),
    "/viz/dust": Topic("sensor_msgs/msg/PointCloud2", "view", "<= rate_hz", "viz_node",
                       "dust cells denser than `dust_threshold` (1e-4 kg/m^3): x y z intensity (= density)"),
}

STATE_DEPTH_OFFLINE = 8   # frames buffered per state topic in offline mode (>= lockstep window)
# Largest lockstep window that cannot lose a state frame: normally `window` frames are in
# flight; after a consumer rejoins (Lockstep) up to 2 windows + 1.
MAX_LOCKSTEP_WINDOW = (STATE_DEPTH_OFFLINE - 1) // 2


def qos_for(kind: str, mode: str = "offline") -> QoSProfile:
    """QoS profile for a topic kind (see module docstring) in ``mode``."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if kind == "event":
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    if kind == "latched":
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    if kind == "input":
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)
    if kind == "view":
        mode = "offline"      # viz_node: outside the lockstep, reliable keep_last(8) in both modes
    if kind in ("state", "clock", "view"):
        if mode == "offline":
            return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STATE_DEPTH_OFFLINE,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)
    raise ValueError(f"unknown topic kind {kind!r}")


def topic_qos(topic: str, mode: str = "offline") -> QoSProfile:
    """QoS of a topic of the table."""
    if topic not in TOPICS:
        raise KeyError(f"{topic} is not a destruction_sim topic (known: {', '.join(TOPICS)})")
    return qos_for(TOPICS[topic].kind, mode)


def markdown_table() -> str:
    """The README table."""
    rows = ["| topic | type | QoS (offline / realtime) | rate | publisher | what |",
            "|---|---|---|---|---|---|"]
    names = {"state": "reliable keep_last(8) / best_effort keep_last(1)",
             "event": "reliable keep_all",
             "latched": "reliable transient_local keep_last(1)",
             "clock": "reliable keep_last(8) / best_effort keep_last(1)",
             "input": "subscribed best_effort keep_last(1)",
             "view": "reliable keep_last(8)"}
    for name, t in TOPICS.items():
        rows.append(f"| `{name}` | `{t.type}` | {names[t.kind]} | {t.rate} | {t.publisher} | {t.doc} |")
    return "\n".join(rows)
