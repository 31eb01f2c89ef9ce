"""bag_player: replay a rosbag2 MCAP bag into the graph with its recorded timing.

Contract
--------
* Message ``k`` (log time ``t_k``) is published at wall time
  ``T0 + (t_k - t_start) / rate``, where ``t_start`` = first log time + ``start_offset``
  and ``T0`` the start of the pass; messages come in file order, one whose time already
  passed goes out at once. ``loop`` starts another pass after the last message.
* ``topics`` limits playback (empty: all), ``remaps`` entries ``from:=to`` rename topics
  (quote them for the YAML parser: ``-p 'remaps:=["/a:=/b"]'``; ``--ros-args -r /a:=/b``
  applies too).
* Publishers use the recorded QoS: when every recorded publisher offered the same
  reliability/durability those are used (else rosbag2's default: reliable, volatile),
  history keep_last(``qos_depth``). Transient_local topics are re-latched: their
  publisher keeps the last ``min(count, qos_depth)`` messages for late subscribers, and
  with a ``start_offset`` the latched messages recorded before the offset are published
  first so a subscriber still gets the static data.
* ``/clock`` (rosgraph_msgs/Clock): when the bag has no /clock topic and
  ``publish_clock`` is true, the player publishes the bag time before each message and at
  ``clock_hz`` while it waits; it never goes backwards within a pass (a loop restarts it).
* Types are imported as ``pkg.msg.Type``. A topic whose type is unknown here, whose
  schema is missing or unusable in the bag, or (``check_type_hash``) whose recorded
  RIHS01 hash differs from the installed type's, is reported by name and skipped while
  the rest plays; truncated or damaged files play up to what is readable, and each problem
  the reader finds is reported (BagError text: file, offset, topic).
* Before the first message (``wait_for_matched``, on by default) the player waits until
  each played topic's publisher has matched every QoS-compatible subscription that
  discovery shows on it and that view has held for ``match_settle_s`` (0.5 s), and at
  least ``discovery_wait_s`` (5 s) have passed since the player joined the graph (an
  existing participant shows up in discovery only when it next announces itself), at most
  ``match_timeout_s`` (10 s; then it plays anyway and names what had not matched): a
  subscriber that was running before the player started receives the bag from its first
  message. ``delay_s`` waits before that (rosbag2's ``--delay``).
* At the end the player waits up to ``ack_timeout_s`` for reliable subscribers to
  acknowledge (rosbag2's ``--wait-for-all-acked``), prints a JSON line ``{"published": {topic: n}, "skipped": {...},
  "problems": [...]}``, and exits (``exit_at_end``) or keeps serving latched data until
  SIGINT/SIGTERM. :func:`main` returns 0, or 2 for a bad parameter or an unreadable bag:
  one from which not a single message can be read and the reader says why (empty file,
  not MCAP, cut or damaged before its first complete chunk), refused with one line
  ``bag_player: error: nothing to play: <each problem>``.
* ``timing_file`` (empty: off) writes one CSV line per published message,
  ``topic,log_time_ns,wall_ns``, ``wall_ns`` being ``time.monotonic_ns()`` taken just
  before the publish call: how well playback kept the recorded timing, measured where it
  is decided rather than at a subscriber that may be waiting for a core.
"""
from __future__ import annotations

import heapq
import json
import os
import signal
import sys
import threading
import time
import traceback

import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from destruction_sim.bag.reader import BagReader
from destruction_sim.bag.rosbag2 import BagError, type_hash_from_share
from destruction_sim.nodes.bag_recorder import _strings, import_type
from destruction_sim.nodes.common import Lockstep, ParameterError, declare, teardown_watchdog
from destruction_sim.nodes.lockstep import matching_view
from destruction_sim.nodes.qos import MAX_LOCKSTEP_WINDOW

__all__ = ["BagPlayer", "main", "playback_qos"]

CLOCK_TOPIC = "/clock"
LOCKSTEP_SUBSCRIBER_WAIT_S = 10.0   # s, lockstep replay: longest wait for the consumers' subscriptions to match
FRAME_LOOKAHEAD = 8                 # frames read ahead to put a lockstep replay in frame order (>= state depth)
LOCKSTEP_MATCH_MARGIN_S = 0.5       # s, then this long for the far side of each match (as edem_node at start)
MATCH_SETTLE_S = 0.5                # s the matched view must hold before the first message (wait_for_matched)
DISCOVERY_WAIT_S = 5.0              # s after joining the graph before the first message (wait_for_matched)


def playback_qos(offers: list[dict], count: int, depth: int) -> QoSProfile:
    """The publisher QoS for a recorded topic (v9 offer dicts; see module docstring)."""
    rel = {o["reliability"] for o in offers}
    dur = {o["durability"] for o in offers}
    q = QoSProfile(depth=max(1, depth))
    q.history = HistoryPolicy.KEEP_LAST
    q.reliability = (ReliabilityPolicy.BEST_EFFORT if rel == {"best_effort"}
                     else ReliabilityPolicy.RELIABLE)
    q.durability = DurabilityPolicy.VOLATILE
    if dur == {"transient_local"}:
        q.durability = DurabilityPolicy.TRANSIENT_LOCAL
        q.depth = max(1, min(int(count) or 1, depth))
    return q


class _Stop(Exception):
    pass


class BagPlayer(Node):
    """The player node (see module docstring); :meth:`play` runs the playback."""

    def __init__(self, stop_flag=None, **kwargs):
        super().__init__("bag_player", **kwargs)
        self._t_joined = time.monotonic()          # discovery runs from here
        self._stop_flag = stop_flag or (lambda: False)
        self.bag = declare(self, "bag", "", "bag directory (or .mcap file) to play", unit="path")
        self.rate = declare(self, "rate", 1.0, "playback speed factor", lo=0.001, hi=1000.0, unit="x")
        self.loop = declare(self, "loop", False, "start again after the last message")
        self.start_offset = declare(self, "start_offset", 0.0, "seconds of bag time to skip "
                                    "at the start", lo=0.0, hi=1e9, unit="s")
        self.topic_filter = _strings(self, "topics", [], "topics to play; empty = all")
        remaps = _strings(self, "remaps", [], "topic renames, each 'from:=to'")
        self.publish_clock = declare(self, "publish_clock", True, "publish /clock from the "
                                     "bag's times when the bag has no /clock")
        self.clock_hz = declare(self, "clock_hz", 100.0, "/clock rate while waiting",
                                lo=1.0, hi=10000.0, unit="Hz")
        self.qos_depth = declare(self, "qos_depth", 1000, "publisher history depth",
                                 lo=1, hi=1_000_000, unit="messages")
        self.delay_s = declare(self, "delay_s", 0.0, "wait before playing (rosbag2's --delay)",
                               lo=0.0, hi=3600.0, unit="s")
        self.wait_subs_s = declare(self, "wait_for_subscribers_s", 0.0, "before playing, wait "
                                   "up to this long for a subscriber on every topic",
                                   lo=0.0, hi=3600.0, unit="s")
        self.wait_matched = declare(self, "wait_for_matched", True, "before the first message, wait "
                                    "until each played topic's publisher matched every (QoS-compatible) "
                                    "subscription discovery shows on it, the view unchanged for "
                                    "match_settle_s, so subscribers already running lose nothing")
        self.match_settle_s = declare(self, "match_settle_s", MATCH_SETTLE_S, "how long discovery's view "
                                      "must stay matched and unchanged before the first message",
                                      lo=0.0, hi=60.0, unit="s")
        self.discovery_wait_s = declare(self, "discovery_wait_s", DISCOVERY_WAIT_S, "with wait_for_matched: "
                                        "play no message before this long after the player joined the "
                                        "graph (discovery shows an existing participant only once it "
                                        "announces itself again: 2.3-2.8 s here for a C program on rcl, over 3.4 s "
                                        "on a loaded CI machine)",
                                        lo=0.0, hi=60.0, unit="s")
        self.match_timeout_s = declare(self, "match_timeout_s", 10.0, "longest wait for the matching; "
                                       "then play anyway, with a warning naming what had not matched",
                                       lo=0.0, hi=3600.0, unit="s")
        self.exit_at_end = declare(self, "exit_at_end", True, "exit after the last message "
                                   "(false: keep serving latched data until stopped)")
        self.check_type_hash = declare(self, "check_type_hash", True, "skip a topic whose "
                                       "recorded RIHS01 type hash differs from the installed type")
        self.ack_timeout_s = declare(self, "ack_timeout_s", 5.0, "at the end, wait this long "
                                     "for reliable subscribers to acknowledge (rosbag2's --wait-for-all-acked)", lo=0.0, hi=600.0, unit="s")
        self.lockstep_consumers = _strings(self, "lockstep_consumers", [], "offline replay: hold each "
                                           "message of frame_topic until these nodes acked frame - window "
                                           "on /pipeline/ack (empty: play on the recorded timing only)")
        self.lockstep_window = declare(self, "lockstep_window", 2, "frames the replay may run ahead of "
                                       "the slowest consumer (at most qos.MAX_LOCKSTEP_WINDOW: state topics keep 8 frames)", lo=1, hi=MAX_LOCKSTEP_WINDOW, unit="frames")
        self.frame_topic = declare(self, "frame_topic", "/edem/element_states",
                                   "topic whose messages are frames (field 'frame') for the lockstep")
        self.lockstep_timeout_s = declare(self, "lockstep_timeout_s", 120.0, "give up waiting for an ack "
                                          "after this long", lo=0.1, hi=3600.0, unit="s")
        self.timing_file = declare(self, "timing_file", "", "write 'topic,log_time_ns,wall_ns' "
                                   "(monotonic, just before publishing) per message to this CSV "
                                   "file; empty = off", unit="path")
        if not self.bag:
            raise ParameterError("parameter 'bag' is required (the bag directory to play)")
        self.lockstep = None
        if self.lockstep_consumers:
            # acks arrive through main()'s spinner thread, which spins this node
            self.lockstep = Lockstep(self, self.lockstep_consumers, self.lockstep_window)
        self.remap = {}
        for r in remaps:
            if ":=" not in r:
                raise ParameterError(f"parameter 'remaps' entry {r!r} is not 'from:=to'")
            a, b = r.split(":=", 1)
            self.remap[a] = b
        self.reader = BagReader(self.bag)          # BagNotFoundError if absent
        self.published: dict[str, int] = {}
        self.skipped: dict[str, str] = {}
        self.problems: list[str] = []
        self._reported = 0
        self._timing = None
        self.pubs: dict[str, object] = {}
        self.latched: set[str] = set()
        self._setup()

    # ------------------------------------------------------------------ set-up
    def _report(self, text: str) -> None:
        self.problems.append(text)
        self.get_logger().error(text)

    def _drain_problems(self) -> None:
        while self._reported < len(self.reader.problems):
            e = self.reader.problems[self._reported]
            self._reported += 1
            self._report(f"{type(e).__name__}: {e}")

    def _setup(self) -> None:
        info = self.reader.info()
        self.info = info
        self._drain_problems()
        if info.message_count == 0 and self.reader.problems:
            # nothing readable and a reason: refuse (exit 2) rather than "play" an empty bag
            raise BagError("nothing to play: " + "; ".join(f"{type(e).__name__}: {e}" for e in self.reader.problems))
        names = [t.name for t in info.topics]
        for want in self.topic_filter:
            if want not in names:
                self._report(f"topic {want}: not in the bag")
        self.has_clock = CLOCK_TOPIC in names
        for t in info.topics:
            if self.topic_filter and t.name not in self.topic_filter:
                continue
            if not t.type or t.schema_encoding not in ("ros2msg", "ros2idl") or \
                    t.serialization_format != "cdr":
                self.skipped[t.name] = f"no usable schema in the bag (type {t.type!r})"
                self._report(f"topic {t.name}: {self.skipped[t.name]}; skipped")
                continue
            try:
                cls = import_type(t.type)
            except (ImportError, AttributeError, ValueError) as exc:
                self.skipped[t.name] = f"type {t.type} unknown here ({exc})"
                self._report(f"topic {t.name}: {self.skipped[t.name]}; skipped")
                continue
            if self.check_type_hash and t.type_hash.startswith("RIHS"):
                here = type_hash_from_share(t.type)
                if here.startswith("RIHS") and here != t.type_hash:
                    self.skipped[t.name] = (f"type {t.type} differs here (bag {t.type_hash}, "
                                            f"installed {here}): the bytes would not decode")
                    self._report(f"topic {t.name}: {self.skipped[t.name]}; skipped")
                    continue
            qos = playback_qos(t.offered_qos_profiles, t.message_count, self.qos_depth)
            out = self.remap.get(t.name, t.name)
            try:
                self.pubs[t.name] = self.create_publisher(cls, out, qos)
            except Exception as exc:  # noqa: BLE001 - e.g. an invalid remapped name
                self.skipped[t.name] = f"cannot publish on {out!r}: {exc}"
                self._report(f"topic {t.name}: {self.skipped[t.name]}; skipped")
                continue
            if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL:
                self.latched.add(t.name)
            self.published[t.name] = 0
        self.clock_pub = None
        self._clock_floor = 0
        if self.publish_clock and not self.has_clock:
            self._Clock = Clock
            self.clock_pub = self.create_publisher(
                Clock, self.remap.get(CLOCK_TOPIC, CLOCK_TOPIC),
                QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.get_logger().info(
            f"playing {self.bag}: {len(self.pubs)} topic(s), {info.message_count} messages, "
            f"rate {self.rate}, latched {sorted(self.latched)}")

    # ------------------------------------------------------------------ playback
    def _pub_clock(self, t_ns: int) -> None:
        """Publish bag time ``t_ns`` on /clock; never backwards within a pass."""
        if self.clock_pub is not None:
            t_ns = max(int(t_ns), self._clock_floor)
            self._clock_floor = t_ns
            msg = self._Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            self.clock_pub.publish(msg)

    def _sleep_until(self, wall: float, bag_now) -> None:
        period = 1.0 / self.clock_hz
        while True:
            if self._stop_flag():
                raise _Stop
            left = wall - time.monotonic()
            if left <= 0:
                return
            if self.clock_pub is not None:
                self._pub_clock(bag_now())
                time.sleep(min(left, period))
            else:
                time.sleep(min(left, 0.05))

    def _hold_for_lockstep(self, topic: str, data: bytes, frame: int | None) -> None:
        """Offline replay: frame k goes out once every consumer acked k - window (frame: the
        message's, when the caller already read it)."""
        if self.lockstep is None or topic != self.frame_topic:
            return
        if frame is None:
            frame = self._frame_of(topic, data)
            if frame is None:
                return
        t0 = time.monotonic()
        while not self.lockstep.may_publish(frame):
            if self._stop_flag():
                raise _Stop
            if time.monotonic() - t0 > self.lockstep_timeout_s:
                name, k = self.lockstep.slowest()
                raise RuntimeError(f"lockstep: no ack from {name} for {self.lockstep_timeout_s} s "
                                   f"(it acked frame {k}; waiting to publish frame {frame})")
            time.sleep(0.005)

    def _publish(self, topic: str, data: bytes, t: int, frame: int | None = None) -> None:
        self._hold_for_lockstep(topic, data, frame)
        if self._timing is not None:
            self._timing.write(f"{topic},{t},{time.monotonic_ns()}\n")
        self.pubs[topic].publish(data)
        self.published[topic] += 1

    def _wait_for_subscribers(self) -> None:
        deadline = time.monotonic() + self.wait_subs_s
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in self.pubs.values()):
                return
            if self._stop_flag():
                raise _Stop
            time.sleep(0.02)
        missing = [n for n, p in self.pubs.items() if p.get_subscription_count() == 0]
        if missing:
            self.get_logger().warning(f"no subscriber yet on {missing}; playing anyway")

    def _matching_view(self) -> dict[str, tuple[int, int]]:
        """{played topic: (subscriptions discovery shows there that our publisher can match,
        subscriptions it matched)}."""
        pubs = dict(self.pubs)
        if self.clock_pub is not None:
            pubs[CLOCK_TOPIC] = self.clock_pub
        return matching_view(self, pubs)

    def _wait_for_matched(self) -> None:
        """Before the first message: every played topic matched every subscription discovery
        shows for it, and that view unchanged for ``match_settle_s`` (a subscriber seen late
        restarts the settling); at most ``match_timeout_s``."""
        t0 = time.monotonic()
        last, since = None, t0
        while True:
            if self._stop_flag():
                raise _Stop
            view = self._matching_view()
            now = time.monotonic()
            if view != last:
                last, since = view, now
            unmatched = {t: v for t, v in view.items() if v[1] < v[0]}
            if not unmatched and now - since >= self.match_settle_s and now - self._t_joined >= self.discovery_wait_s:
                n = sum(v[0] for v in view.values())
                self.get_logger().info(f"{n} subscription(s) matched on {sum(1 for v in view.values() if v[0])} "
                                       f"topic(s) after {now - t0:.2f} s; playing")
                return
            if now - t0 > self.match_timeout_s:
                self.get_logger().warning(
                    "not every subscription matched after "
                    f"{self.match_timeout_s:.1f} s ({', '.join(f'{t}: {m} of {s}' for t, (s, m) in sorted(unmatched.items()))}); "
                    "playing anyway")
                return
            time.sleep(0.02)

    def _wait_for_consumers(self) -> None:
        """Lockstep replay: nothing goes out before every consumer said READY and our
        publishers matched subscriptions (frame 0's other topics come before its frame
        message in the file; sent to unmatched volatile readers they would be lost and the
        consumer would wait for them forever), then LOCKSTEP_MATCH_MARGIN_S for the far side."""
        t0 = time.monotonic()
        while not self.lockstep.all_ready():
            if self._stop_flag():
                raise _Stop
            if time.monotonic() - t0 > self.lockstep_timeout_s:
                raise RuntimeError(f"lockstep: no READY from {', '.join(self.lockstep.missing())} "
                                   f"in {self.lockstep_timeout_s} s")
            time.sleep(0.02)
        # the topics we play that the consumers read (from the graph), each matched here
        reads = set()
        for c in self.lockstep.consumers:
            ns, _, name = c.rpartition("/")
            try:
                reads |= {t for t, _ in self.get_subscriber_names_and_types_by_node(name, ns or "/")}
            except Exception:  # noqa: BLE001 - node gone or not yet in the graph: wait below anyway
                pass
        want = [t for t in self.pubs if t in reads]
        deadline = time.monotonic() + max(self.wait_subs_s, LOCKSTEP_SUBSCRIBER_WAIT_S)
        while any(self.pubs[t].get_subscription_count() == 0 for t in want):
            if self._stop_flag():
                raise _Stop
            if time.monotonic() > deadline:
                self.get_logger().warning("lockstep consumers' subscriptions not matched on "
                                          f"{[t for t in want if self.pubs[t].get_subscription_count() == 0]}; "
                                          "playing anyway")
                break
            time.sleep(0.02)
        time.sleep(LOCKSTEP_MATCH_MARGIN_S)

    def play(self) -> dict:
        """Run the playback (blocking); return the report."""
        if self.timing_file:
            try:
                self._timing = open(self.timing_file, "w", encoding="utf-8")
            except OSError as exc:
                raise ParameterError(f"parameter 'timing_file': cannot write "
                                     f"{self.timing_file!r}: {exc.strerror}") from exc
            self._timing.write("topic,log_time_ns,wall_ns\n")
        try:
            if self.delay_s:
                self._sleep_until(time.monotonic() + self.delay_s, lambda: self.info.start_ns)
            if self.lockstep is not None:
                self._wait_for_consumers()
            elif self.wait_subs_s:
                self._wait_for_subscribers()
            if self.wait_matched and self.pubs:
                self._wait_for_matched()
            if self.pubs:
                self._passes()
            self._finish()
        except _Stop:
            self.get_logger().info("stopped")
        finally:
            if self._timing is not None:
                self._timing.close()
                self._timing = None
        self._drain_problems()
        report = {"bag": str(self.bag), "published": self.published, "skipped": self.skipped,
                  "problems": self.problems}
        print(json.dumps(report), flush=True)
        return report

    def _passes(self) -> None:
        topics = list(self.pubs)
        t_first = self.info.start_ns
        t_start = t_first + int(round(self.start_offset * 1e9))
        first_pass = True
        while True:
            if first_pass and self.start_offset > 0 and self.latched:
                self._relatch(t_start)
            w0 = time.monotonic()
            rate = self.rate

            def bag_now():
                return t_start + int((time.monotonic() - w0) * rate * 1e9)

            last_clock = None
            self._clock_floor = 0          # a new pass may start the clock again
            n = 0
            msgs = self.reader.messages(topics=topics, start_ns=t_start)
            msgs = self._in_frame_order(msgs) if self.lockstep is not None else ((m, None) for m in msgs)
            for m, frame in msgs:
                self._drain_problems()
                target = w0 + (m.log_time - t_start) / 1e9 / rate
                self._sleep_until(target, bag_now)
                if self.clock_pub is not None and m.log_time != last_clock:
                    self._pub_clock(m.log_time)
                    last_clock = m.log_time
                self._publish(m.topic, m.data, m.log_time, frame)
                n += 1
            self._drain_problems()
            first_pass = False
            if not self.loop or n == 0 or self._stop_flag():
                return

    def _frame_of(self, topic: str, data: bytes):
        """The ``frame`` field of a message (None for types without one)."""
        types = self.__dict__.setdefault("_types_by_topic", {})   # topic -> class with a frame, or None
        cls = types.get(topic, False)
        if cls is False:
            t = next((t.type for t in self.info.topics if t.name == topic), None)
            try:
                cls = import_type(t) if t else None
            except Exception:  # noqa: BLE001 - unknown type: no frame, keep its place
                cls = None
            if cls is not None and "frame" not in cls.get_fields_and_field_types():
                cls = None
            types[topic] = cls
        if cls is None:
            return None
        try:
            return int(deserialize_message(data, cls).frame)
        except Exception:  # noqa: BLE001 - a bad message keeps its place; _publish reports it
            return None

    def _in_frame_order(self, msgs):
        """Lockstep replay: messages in frame order, not log-time order. The recorder logs a
        message when it arrives, so frame k's /debris/states can sit in the file after frame
        k + 3's element states; played in file order the player would hold those element
        states for the ack of frame k, which the consumer cannot give without frame k's
        debris: a deadlock. A look-ahead of FRAME_LOOKAHEAD frames reorders by (frame, file
        order); messages without a frame go out with the newest frame seen before them.
        Yields (message, its frame or None), so the frame is read once."""
        heap, seq, newest = [], 0, -1
        for m in msgs:
            f = self._frame_of(m.topic, m.data)
            if f is not None and f > newest:
                newest = f
            heapq.heappush(heap, (newest if f is None else f, seq, m, f))
            seq += 1
            while heap and heap[0][0] <= newest - FRAME_LOOKAHEAD:
                yield heapq.heappop(heap)[2:]
        while heap:
            yield heapq.heappop(heap)[2:]

    def _relatch(self, t_start: int) -> None:
        """Publish latched messages recorded before the start offset (last depth of each)."""
        keep: dict[str, list] = {}
        for m in self.reader.messages(topics=sorted(self.latched), end_ns=t_start):
            lst = keep.setdefault(m.topic, [])
            lst.append(m)
            depth = self.pubs[m.topic].qos_profile.depth
            if len(lst) > depth:
                del lst[0]
        for topic, msgs in keep.items():
            for m in msgs:
                self._publish(topic, m.data, m.log_time)

    def _finish(self) -> None:
        deadline = time.monotonic() + self.ack_timeout_s
        for name, p in self.pubs.items():
            left = deadline - time.monotonic()
            if left <= 0:
                break
            if p.get_subscription_count() and not p.wait_for_all_acked(
                    Duration(nanoseconds=int(left * 1e9))):
                self.get_logger().warning(f"topic {name}: not every subscriber acknowledged")


def main(args: list[str] | None = None) -> int:
    """Console entry: play the bag (see module docstring)."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rclpy.init(args=args if args is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    stop = {"sig": None}

    def on_signal(signum, _frame):
        stop["sig"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    rc = 0
    ex = None
    spinner = None
    try:
        node = BagPlayer(stop_flag=lambda: stop["sig"] is not None)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        spinner = threading.Thread(target=ex.spin, daemon=True)   # parameter services
        spinner.start()
        node.play()
        if not node.exit_at_end:
            while stop["sig"] is None:
                time.sleep(0.05)
    except ParameterError as exc:
        print(f"bag_player: {exc}", file=sys.stderr)
        rc = 2
    except BagError as exc:
        print(f"bag_player: error: {exc}", file=sys.stderr)
        rc = 2
    except Exception:  # noqa: BLE001
        traceback.print_exc()
        rc = 1
    finally:
        teardown_watchdog(rc)          # the report is printed; DDS teardown must not hang us
        if ex is not None:
            ex.shutdown(timeout_sec=1.0)
        if spinner is not None:
            spinner.join(timeout=2.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return rc


if __name__ == "__main__":
    sys.exit(main())
