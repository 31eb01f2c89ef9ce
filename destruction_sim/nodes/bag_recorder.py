"""bag_recorder: record topics, as serialized CDR, into a rosbag2-compatible MCAP bag.

Contract
--------
* Subscribes with ``raw=True`` to the topics of parameter ``topics`` (empty: every topic
  discovered, minus ``exclude`` and hidden ones), each once a publisher is seen, with the
  request QoS rosbag2 derives from the offers: reliable when every publisher is reliable,
  else best effort; transient_local when every publisher is (so latched data is
  received), else volatile; history keep_all (``qos_depth`` 0) or keep_last(qos_depth).
* Each topic's channel stores every publisher's offered QoS (``get_publishers_info_by_topic``,
  v9 YAML) and its RIHS01 type hash. ``log_time`` is the node clock at receipt (sim time
  under ``use_sim_time``), ``publish_time`` the DDS source timestamp.
* Writes through :class:`~destruction_sim.bag.writer.BagWriter` (flush policy there: a
  kill loses at most the open chunk, ``chunk_size`` bytes or ``flush_interval_s``).
* ``ack``: after writing a message of ``ack_topic_frame_source`` the recorder flushes the
  chunk (``flush_on_ack``: the frame is in the OS before it is acknowledged, so a
  recorder killed after acking a frame has that frame on disk) and publishes
  ``FrameAck(kind=FRAME, node, frame)`` on /pipeline/ack, ``frame`` and ``header.stamp``
  read from the deserialized message. READY acks start once every listed topic (or, when
  recording everything, the frame source) is subscribed and matched.
* SIGINT/SIGTERM set a flag; the spin loop stops between callbacks (never inside a
  write), takes what DDS already delivered (until quiet, at most ``drain_s``), the bag
  is finalized (summary + metadata.yaml) and the per-topic counts are
  printed as one JSON line on stdout (and written to ``stats_file``). :func:`main`
  returns 0, 2 for a bad parameter or unusable output directory, 1 on a write failure
  (what was flushed stays readable).
* Topic names are never used as file names.
"""
from __future__ import annotations

import importlib
import json
import os
import signal
import sys
import time
import traceback
from datetime import datetime
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions

from destruction_sim.bag import rosbag2 as r2
from destruction_sim.bag.rosbag2 import BagError, BagWriteError
from destruction_sim.bag.writer import DEFAULT_CHUNK_SIZE, BagWriter
from destruction_sim.nodes.common import FrameAcker, ParameterError, declare, steady_clock, teardown_watchdog

SCENE_METADATA = "destruction_sim"   # MCAP metadata record: scene_file, scene_yaml

__all__ = ["BagRecorder", "main", "import_type", "request_qos"]


def import_type(type_name: str):
    """The generated Python class of ``pkg/msg/Type`` (ImportError/AttributeError if absent)."""
    pkg, ns, typ = r2.split_type_name(type_name)
    return getattr(importlib.import_module(f"{pkg}.{ns}"), typ)


def request_qos(offers: list, depth: int) -> QoSProfile:
    """rosbag2's request adapted to the offered profiles (see module docstring)."""
    q = QoSProfile(depth=max(1, depth))
    q.history = HistoryPolicy.KEEP_ALL if depth == 0 else HistoryPolicy.KEEP_LAST
    offers = list(offers)
    reliable = bool(offers) and all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = bool(offers) and all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                   for o in offers)
    q.reliability = ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT
    q.durability = DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
    return q


def _strings(node: Node, name: str, default: list[str], description: str) -> list[str]:
    """Declare a string-array parameter (an empty default would be typed as bytes)."""
    p = node.declare_parameter(name, Parameter.Type.STRING_ARRAY,
                               ParameterDescriptor(description=description))
    v = p.value
    if v is None:
        return list(default)
    if isinstance(v, str):
        raise ParameterError(f"parameter '{name}' must be a list of strings, got {v!r}")
    return [str(x) for x in v]


class BagRecorder(Node):
    """The recorder node (see module docstring)."""

    def __init__(self, **kwargs):
        super().__init__("bag_recorder", **kwargs)
        self.output = declare(self, "output", "", "bag directory to create (must not exist or "
                              "be empty); '' = rosbag2_YYYY_MM_DD-HH_MM_SS here")
        self.topic_list = _strings(self, "topics", [], "topics to record; empty = every "
                                   "topic discovered (minus 'exclude' and hidden topics)")
        self.exclude = set(_strings(self, "exclude", ["/rosout", "/parameter_events"],
                                    "topics never recorded when recording everything"))
        self.include_hidden = declare(self, "include_hidden", False,
                                      "also record hidden topics (a name part starting with _)")
        compression = declare(self, "compression", "zstd", "chunk compression",
                              choices=["zstd", "lz4", "none"])
        chunk_size = declare(self, "chunk_size", DEFAULT_CHUNK_SIZE,
                             "bytes per MCAP chunk (a kill loses at most the open chunk)",
                             lo=1024, hi=1 << 30)
        flush_s = declare(self, "flush_interval_s", 0.5, "longest time a chunk stays open "
                          "before it is written (0 = only when full)", lo=0.0, hi=3600.0)
        self.discovery_period = declare(self, "discovery_period_s", 0.2,
                                        "how often the graph is checked for new publishers",
                                        lo=0.01, hi=60.0)
        self.qos_depth = declare(self, "qos_depth", 0, "subscription history: 0 = keep_all, "
                                 "else keep_last(depth)", lo=0, hi=1_000_000)
        self.duration_s = declare(self, "duration_s", 0.0, "stop after this many seconds of "
                                  "wall time (0 = until SIGINT/SIGTERM)", lo=0.0, hi=1e9)
        self.ack_enabled = declare(self, "ack", False, "publish FrameAck on /pipeline/ack "
                                   "after each frame of ack_topic_frame_source is written")
        self.ack_source = declare(self, "ack_topic_frame_source", "/edem/element_states",
                                  "topic whose messages are frames (fields frame, header)")
        self.flush_on_ack = declare(self, "flush_on_ack", True, "write the open chunk to the "
                                    "OS before acknowledging a frame")
        self.drain_s = declare(self, "drain_s", 2.0, "on stop, keep taking messages DDS has "
                               "already delivered for at most this long", lo=0.0, hi=600.0)
        self.stats_file = declare(self, "stats_file", "", "also write the final per-topic "
                                  "counts as JSON to this file ('' = no)")
        msg_dirs = _strings(self, "msg_dirs", [], "extra directories searched for .msg files")
        fsync = declare(self, "fsync", False, "fsync after every chunk (survives power loss)")
        scene_file = declare(self, "scene_file", "", "store this params YAML (the run's scene) in the "
                             "bag as MCAP metadata 'destruction_sim' (dsim render reads it)")

        if not self.output:
            self.output = datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")
        self.writer = BagWriter(self.output, compression=compression, chunk_size=chunk_size,
                                flush_interval_s=flush_s, msg_dirs=msg_dirs, fsync=fsync)
        if scene_file:
            try:
                text = open(scene_file, encoding="utf-8").read()
            except OSError as e:
                raise ParameterError(f"scene_file {scene_file!r}: {e.strerror or e}") from None
            self.writer.add_metadata(SCENE_METADATA, {"scene_file": os.path.basename(scene_file),
                                                      "scene_yaml": text})
        self.subs: dict[str, object] = {}
        self.types: dict[str, str] = {}
        self.skipped: dict[str, str] = {}
        self.received: dict[str, int] = {}
        self.failed: BagError | None = None
        self.stop_requested = False
        self.acker = None
        self._ack_cls = None
        self._warned: set[str] = set()
        self._t0 = time.monotonic()
        self.create_timer(self.discovery_period, self._discover, clock=steady_clock())
        if flush_s > 0:
            self.create_timer(max(flush_s / 2, 0.005), self._flush_tick, clock=steady_clock())
        self._discover()
        self.get_logger().info(f"recording into {self.writer.bag_dir} "
                               f"({'all topics' if not self.topic_list else self.topic_list})")

    # ------------------------------------------------------------------ discovery
    def _wanted(self, name: str) -> bool:
        if self.topic_list:
            return name in self.topic_list
        if name in self.exclude:
            return False
        if not self.include_hidden and any(p.startswith("_") for p in name.split("/")):
            return False
        return True

    def _discover(self) -> None:
        if self.failed is not None:
            return
        for name, types in self.get_topic_names_and_types():
            if name in self.subs or name in self.skipped or not self._wanted(name):
                continue
            infos = [i for i in self.get_publishers_info_by_topic(name)]
            if not infos:
                continue                        # no publisher yet: its QoS is unknown
            self._subscribe(name, types, infos)
        self._check_new_offers()
        if self.ack_enabled and self.acker is None and self._ready_for_frames():
            self._start_acks()
        if self.duration_s and time.monotonic() - self._t0 >= self.duration_s:
            self.stop_requested = True

    def _subscribe(self, name: str, types: list[str], infos) -> None:
        if len(types) != 1:
            self._skip(name, f"published with several types {types}; not recorded")
            return
        type_name = types[0]
        try:
            cls = import_type(type_name)
        except (ImportError, AttributeError, ValueError) as exc:
            self._skip(name, f"type {type_name} is not available here ({exc}); not recorded")
            return
        offers = [i.qos_profile for i in infos]
        hashes = {str(i.topic_type_hash) for i in infos if str(i.topic_type_hash) != "INVALID"}
        try:
            self.writer.add_topic(name, type_name,
                                  offered_qos_profiles=[r2.qos_to_dict(q) for q in offers],
                                  type_hash=sorted(hashes)[0] if hashes else "")
        except BagError as exc:
            self._skip(name, f"cannot be recorded: {exc}")
            return
        qos = request_qos(offers, self.qos_depth)
        is_frame = self.ack_enabled and name == self.ack_source
        self.subs[name] = self.create_subscription(
            cls, name, self._make_callback(name, cls if is_frame else None), qos, raw=True)
        self.types[name] = type_name
        self.received.setdefault(name, 0)
        self.get_logger().info(
            f"recording {name} [{type_name}] {qos.reliability.name.lower()}/"
            f"{qos.durability.name.lower()} from {len(infos)} publisher(s)")

    def _skip(self, name: str, why: str) -> None:
        self.skipped[name] = why
        self.get_logger().error(f"topic {name}: {why}")

    def _check_new_offers(self) -> None:
        """Warn about publishers that joined later with a QoS the subscription cannot match."""
        for name, sub in self.subs.items():
            infos = self.get_publishers_info_by_topic(name)
            if sub.get_publisher_count() < len(infos) and name not in self._warned:
                self._warned.add(name)
                self.get_logger().warning(
                    f"topic {name}: {len(infos)} publishers but {sub.get_publisher_count()} "
                    "matched (incompatible QoS from a later publisher?); some may be missed")

    def _ready_for_frames(self) -> bool:
        need = self.topic_list or [self.ack_source]
        return all(n in self.subs and self.subs[n].get_publisher_count() > 0 for n in need)

    def _start_acks(self) -> None:
        self.acker = FrameAcker(self)
        self.get_logger().info("subscribed to every recorded topic: sending READY acks")

    # ------------------------------------------------------------------ writing
    def _make_callback(self, name: str, frame_cls):
        writer = self.writer
        clock = self.get_clock()

        def on_message(data: bytes, info=None):
            if self.failed is not None:
                return
            t = clock.now().nanoseconds
            pub = info.get("source_timestamp") if isinstance(info, dict) else None
            seq = info.get("publication_sequence_number", 0) if isinstance(info, dict) else 0
            try:
                writer.write(name, data, t, pub if isinstance(pub, int) and pub >= 0 else t,
                             seq or 0)
            except BagError as exc:
                self.failed = exc
                self.get_logger().error(f"write failed, stopping: {exc}")
                self.stop_requested = True
                return
            self.received[name] += 1
            if frame_cls is not None:
                self._ack(data, frame_cls)

        return on_message

    def _ack(self, data: bytes, cls) -> None:
        try:
            msg = deserialize_message(data, cls)
            frame = int(msg.frame)
            stamp = msg.header.stamp
        except Exception as exc:  # noqa: BLE001 - a bad frame message must not stop recording
            self.get_logger().error(f"cannot read frame/header from {self.ack_source}: {exc}")
            return
        if self.flush_on_ack:
            try:
                self.writer.flush()
            except BagError as exc:
                self.failed = exc
                self.stop_requested = True
                self.get_logger().error(f"flush failed, stopping: {exc}")
                return
        if self.acker is None:
            self._start_acks()
        self.acker.ack(frame, stamp)

    def _flush_tick(self) -> None:
        if self.failed is None:
            try:
                self.writer.maybe_flush()
            except BagError as exc:
                self.failed = exc
                self.stop_requested = True
                self.get_logger().error(f"flush failed, stopping: {exc}")

    # ------------------------------------------------------------------ end
    def drain(self, executor) -> None:
        """After a stop request: take what DDS already delivered (until quiet or drain_s)."""
        if self.failed is not None or self.drain_s <= 0:
            return
        deadline = time.monotonic() + self.drain_s
        quiet = 0
        while time.monotonic() < deadline and quiet < 3:
            before = self.writer.message_count
            executor.spin_once(timeout_sec=0.02)
            quiet = quiet + 1 if self.writer.message_count == before else 0

    def counts(self) -> dict[str, int]:
        return dict(self.writer.counts)

    def close(self) -> dict:
        """Finalize the bag; return (and print / store) the summary of what was recorded."""
        err = None
        try:
            self.writer.close()
        except BagError as exc:
            err = exc
            self.get_logger().error(str(exc))
        report = {"bag": str(self.writer.bag_dir), "message_count": self.writer.message_count,
                  "counts": self.counts(), "skipped": self.skipped,
                  "finalized": err is None and self.failed is None,
                  "error": str(self.failed or err) if (self.failed or err) else None}
        print(json.dumps(report), flush=True)
        if self.stats_file:
            Path(self.stats_file).write_text(json.dumps(report, indent=2) + "\n")
        return report


def main(args: list[str] | None = None) -> int:
    """Console entry: record until SIGINT/SIGTERM (or ``duration_s``); see module docstring."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rclpy.init(args=args if args is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    prog = "bag_recorder"
    node = None
    rc = 0
    stop = {"sig": None}

    def on_signal(signum, _frame):
        stop["sig"] = signum          # only a flag: never interrupt a write half-way

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        node = BagRecorder()
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        while stop["sig"] is None and not node.stop_requested:
            ex.spin_once(timeout_sec=0.05)
        node.drain(ex)
        ex.remove_node(node)
        if node.failed is not None:
            rc = 1
    except ParameterError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        rc = 2
    except BagWriteError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        rc = 2
    except Exception:  # noqa: BLE001
        traceback.print_exc()
        rc = 1
    finally:
        if node is not None:
            try:
                rep = node.close()
                if not rep["finalized"]:
                    rc = rc or 1
            except Exception:  # noqa: BLE001
                traceback.print_exc()
                rc = rc or 1
            teardown_watchdog(rc)      # the bag is finalized; DDS teardown must not hang us
            node.destroy_node()
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return rc


if __name__ == "__main__":
    sys.exit(main())
