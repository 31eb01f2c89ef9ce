"""The offline lockstep: consumers acknowledge frames, the producer waits for them.

Contract
--------
* ``FrameAcker`` (consumer side) says READY on /pipeline/ack until the producer's first
  frame arrives, then ``FrameAck(node, frame)`` after the node has published its own
  outputs for a frame.
* ``Lockstep`` (producer side) tracks the acks of its consumers and answers
  ``may_publish(k)``: frame k may go out once every consumer has acked k - window; frame 0
  once every consumer said READY. Consumers are named up front, or (``open_join``) join by
  saying READY; a consumer that restarts rejoins (see the class).
* ``FrameGate`` (consumer side) hands a frame on once its marker and every event record
  the marker announces are in, whatever order DDS delivered them in.
* ``steady_clock()``: the clock for housekeeping timers under ``use_sim_time``.
"""
from __future__ import annotations

import time
from typing import Callable, Iterable

from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from destruction_sim_msgs.msg import FrameAck

from .qos import TOPICS, qos_for

__all__ = ["ACK_TOPIC", "FrameAcker", "Lockstep", "FrameGate", "match_report", "parse_match_report",
           "steady_clock", "matching_view", "topics_without", "DELIVERY_WAIT_S", "REJOIN_MARGIN_S", "REJOIN_MATCH_LIMIT_S", "REJOIN_STALL_S"]

ACK_TOPIC = "/pipeline/ack"


class FrameAcker:
    """Consumer side of the offline lockstep.

    ``ready()`` says the node's subscriptions and publishers exist (it is sent until the
    producer's first frame arrives, since the producer may not have been discovered
    yet); ``ack(k)`` says frame k is processed and its outputs published.

    Each READY carries, in ``header.frame_id``, how many peers the node's own endpoints on
    the graph's topics (``qos.TOPICS``) have matched, as seen by this process: ``w:TOPIC=n``
    for a publisher (matched subscriptions), ``r:TOPIC=n`` for a subscription (matched
    publishers), comma-separated (:func:`match_report`). A producer that knows the whole
    graph (``Lockstep``) compares it with the endpoints it sees, so that after a restart it
    holds its frames until the newcomer's writers and readers have actually matched their
    peers, however long Fast DDS takes after a SIGKILL.
    """

    def __init__(self, node: Node, enabled: bool = True):
        self.node = node
        self.enabled = enabled
        self.pub = node.create_publisher(FrameAck, ACK_TOPIC, qos_for("event"))
        self.name = node.get_fully_qualified_name()
        self.got_first_frame = False
        self._timer = node.create_timer(0.2, self._hello, clock=steady_clock()) if enabled else None

    def _hello(self) -> None:
        if self.got_first_frame:
            self.node.destroy_timer(self._timer)
            return
        msg = FrameAck(kind=FrameAck.KIND_READY, node=self.name, frame=0)
        try:
            msg.header.frame_id = match_report(self.node)
        except Exception:  # noqa: BLE001 - a graph query must never stop the READYs
            msg.header.frame_id = ""
        self.pub.publish(msg)

    def ack(self, frame: int, stamp=None, delivered=()) -> None:
        """Ack ``frame``. ``delivered``: publishers of the frame's outputs whose readers must
        have acknowledged them first (at most DELIVERY_WAIT_S each): a node killed after its
        ack then loses none of the frames it acked (reliable samples still in the writer's
        queue die with the process)."""
        self.got_first_frame = True
        if not self.enabled:
            return
        for p in delivered:
            p.wait_for_all_acked(Duration(seconds=DELIVERY_WAIT_S))
        msg = FrameAck(kind=FrameAck.KIND_FRAME, node=self.name, frame=int(frame))
        if stamp is not None:
            msg.header.stamp = stamp
        self.pub.publish(msg)


# FrameAcker.ack: the longest wait (s) for a frame's outputs to be acknowledged by their
# readers before the frame is acked (a dead or stalled reader must not stop the graph)
DELIVERY_WAIT_S = 2.0

MATCH_REPORT_PREFIX = "matched "


def _graph_topics() -> set[str]:
    return {t for t in TOPICS if t != ACK_TOPIC}


def match_report(node: Node) -> str:
    """``"matched w:/dust/grid=2,r:/debris/states=1,..."``: the peers each of ``node``'s
    publishers and subscriptions on the graph's topics has matched, from this process's
    side (acks excluded: a READY that arrives proves its own writer matched)."""
    topics = _graph_topics()
    parts = []
    for p in node.publishers:
        if p.topic_name in topics:
            parts.append(f"w:{p.topic_name}={p.get_subscription_count()}")
    for sb in node.subscriptions:
        if sb.topic_name in topics:
            parts.append(f"r:{sb.topic_name}={sb.get_publisher_count()}")
    return MATCH_REPORT_PREFIX + ",".join(sorted(set(parts)))


def parse_match_report(text: str) -> dict[tuple[str, str], int] | None:
    """``{("w", topic): n, ("r", topic): n}`` from a READY's ``header.frame_id``; None when
    the READY carries no report (a peer that does not send one)."""
    if not text.startswith(MATCH_REPORT_PREFIX):
        return None
    out = {}
    for item in text[len(MATCH_REPORT_PREFIX):].split(","):
        if not item:
            continue
        try:
            kind, rest = item.split(":", 1)
            topic, n = rest.rsplit("=", 1)
            out[(kind, topic)] = int(n)
        except ValueError:
            continue
    return out


REJOIN_MARGIN_S = 0.5       # s after a rejoiner's endpoints matched, for the far side of each match
REJOIN_MATCH_LIMIT_S = 30.0  # s a rejoin waits for matching at most; then it goes on with a warning
REJOIN_STALL_S = 20.0        # s without any ack after a rejoin before the stalled consumer is skipped
START_MATCH_LIMIT_S = 30.0   # s frame 0 waits at most for the consumers' endpoints to match


class Lockstep:
    """Producer side: frame k may be published once every consumer acked k - window.

    ``consumers`` are fully qualified node names (``/debris_node``). ``enabled=False``
    (realtime mode), or an empty list without ``open_join``, disables waiting. With
    ``open_join`` and no names, every node that says READY becomes a consumer: frame 0
    goes out once every node that has a publisher on the ack topic said READY and that set
    has not changed for ``join_wait_s`` (a node that announces itself only once it saw the
    producer's topics, like the recorder, is still in time); a READY from a new node after frame 0 is a late
    join, handled like a rejoin (below) with ``late_join`` in its entry. ``all_ready()`` is true once every
    consumer has said READY (or acked a frame): only then does frame 0 go out, so a
    volatile topic loses nothing to a consumer that was still starting.

    Rejoin: a READY from a consumer that has acked a frame since its last READY is a
    restarted consumer (a node killed and started again). It, and every other consumer, is
    counted as caught up to the last published frame (``published``, which the producer
    keeps current), so the run goes on without waiting for frames that will never be
    processed; the frames it missed are recorded in ``rejoins``. The producer then holds
    its next frame until ``rejoin_settled()``: the newcomer's endpoints have matched their
    peers (after a SIGKILL Fast DDS took from under a second to over 5 s here; frames sent
    before that are lost to a volatile reader and the lockstep would wait for their acks
    forever). Matched means, for every graph topic the newcomer's last READY reports
    (:func:`match_report`, its own side of each match):

    * each of its publishers matched at least as many subscriptions as this node sees on
      that topic from other nodes, and each of its subscriptions at least as many
      publishers (the dead predecessor's endpoints, which linger in discovery until their
      lease runs out, have the newcomer's name and are not counted);
    * each of this node's own publishers on a topic the newcomer reads matched every
      subscription this node sees there;

    then ``REJOIN_MARGIN_S`` more for the far side of each match (discovery exchanges
    endpoints both ways at once). A READY without a report (a foreign peer) settles after
    the margin only. After ``REJOIN_MATCH_LIMIT_S`` the rejoin goes on anyway with a
    warning naming what had not matched (a QoS mismatch never matches; then the ack
    timeout of the producer names the consumer that stalls). Each rejoin entry gets
    ``match_wait_s`` (and ``unmatched`` when the limit was hit).

    Stall after a rejoin: should a frame still be lost (a match complete on this side
    but not yet on the far one), the consumer that waits for it never acks. Until every
    consumer has acked a frame published after the rejoin, a lockstep whose slowest ack
    has not moved for ``REJOIN_STALL_S`` counts the stalled consumers as caught up, logs
    which frames they skip and records each as a ``rejoins`` entry with ``skipped: True``
    (summary.json ``gaps``), instead of waiting for the producer's ack timeout to end the
    run.

    ``rejoin_pending``: None when no rejoin is pending or the producer has handled it
    (assigned None, e.g. after republishing its latched data); not None from a rejoining
    READY until then. The producer holds frames while it is not None and
    ``rejoin_settled()`` is False.
    """

    def __init__(self, node: Node, consumers: Iterable[str], window: int, enabled: bool = True,
                 open_join: bool = False, join_wait_s: float = 2.0):
        self.node = node
        self.consumers = [c if c.startswith("/") else "/" + c for c in consumers if c]
        self.window = int(window)
        self.open_join = bool(open_join and enabled and not self.consumers)
        self.join_wait_s = float(join_wait_s)
        self._seen: set[str] = set()            # open join: consumers known so far (discovery, READY)
        self._t_changed = time.monotonic()      # when that set last changed
        self.enabled = enabled and (bool(self.consumers) or self.open_join)
        self.ready: set[str] = set()
        self.acked = {c: -1 for c in self.consumers}
        self.published = -1                     # last frame the producer published
        self.rejoins: list[dict] = []           # {node, last_acked, resumed_after, frames_missed, match_wait_s}
        self._acked_since_ready = {c: False for c in self.consumers}
        self._reports: dict[str, dict | None] = {}
        self._pending: dict[str, dict] = {}     # rejoining node -> {t0, matched_at, entry}
        self._last_check = 0.0
        self._settled_unhandled = False         # settled, not yet cleared by the producer (rejoin_pending)
        self._probation: dict | None = None      # after a rejoin: {frame, min, t} (see _check_stall)
        self._start_t0: float | None = None      # start_matched: when it was first asked
        self.start_unmatched: list[str] = []     # what had not matched when frame 0 went anyway
        self.start_match_wait_s = 0.0            # how long start_matched held frame 0
        self.sub = node.create_subscription(FrameAck, ACK_TOPIC, self._on_ack, qos_for("event"))

    def _on_ack(self, msg: FrameAck) -> None:
        if msg.node not in self.acked:
            if not (self.open_join and msg.kind == FrameAck.KIND_READY):
                return
            self._join(msg.node)
        elif msg.node not in self.ready:
            self.node.get_logger().info(f"offline lockstep: {msg.node} is READY")
        self.ready.add(msg.node)
        if msg.kind == FrameAck.KIND_READY:
            self._reports[msg.node] = parse_match_report(msg.header.frame_id)
            if self._acked_since_ready[msg.node]:
                last = self.acked[msg.node]
                # every consumer, not only the newcomer: a node downstream of it (dust after
                # debris) waits for the newcomer's outputs of the missed frames, which never
                # come. The frames in flight stay within the state topics' depth (at most
                # 2 windows + 1 <= qos.STATE_DEPTH_OFFLINE, see MAX_LOCKSTEP_WINDOW).
                for c in self.acked:
                    self.acked[c] = max(self.acked[c], self.published)
                entry = {"node": msg.node, "last_acked": last, "resumed_after": self.published,
                         "frames_missed": max(0, self.published - last)}
                self.rejoins.append(entry)
                self._pending[msg.node] = {"t0": time.monotonic(), "matched_at": None, "entry": entry}
            self._acked_since_ready[msg.node] = False
        elif msg.kind == FrameAck.KIND_FRAME:
            self._acked_since_ready[msg.node] = True
            if msg.frame > self.acked[msg.node]:
                self.acked[msg.node] = msg.frame

    # ------------------------------------------------------------------ open join
    def _join(self, name: str) -> None:
        """A node not named up front said READY (open join): before frame 0 it is one more
        consumer; later it is handled like a rejoin (counted as caught up, the next frame
        held until its endpoints matched; a ``rejoins`` entry with ``late_join``)."""
        self.consumers.append(name)
        self._seen.add(name)
        self._t_changed = time.monotonic()      # a join restarts the quiet window
        self.acked[name] = -1
        self._acked_since_ready[name] = False
        if self.published < 0:
            self.node.get_logger().info(f"offline lockstep: {name} joined (READY)")
            return
        self.acked[name] = self.published
        entry = {"node": name, "last_acked": -1, "resumed_after": self.published,
                 "frames_missed": self.published + 1, "late_join": True}
        self.rejoins.append(entry)
        self._pending[name] = {"t0": time.monotonic(), "matched_at": None, "entry": entry}
        self.node.get_logger().info(f"offline lockstep: {name} joined (READY) after frame {self.published}")

    def discovered(self) -> list[str]:
        """Nodes other than this one with a publisher on the ack topic (from discovery)."""
        me = self.node.get_fully_qualified_name()
        out = []
        for i in self.node.get_publishers_info_by_topic(ACK_TOPIC):
            name = f"{i.node_namespace.rstrip('/')}/{i.node_name}"
            if name != me and name not in out:
                out.append(name)
        return out

    # ------------------------------------------------------------------ rejoin
    def _endpoint_counts(self, topic: str, kind: str, exclude: str) -> int:
        infos = (self.node.get_subscriptions_info_by_topic(topic) if kind == "r"
                 else self.node.get_publishers_info_by_topic(topic))
        n = 0
        for i in infos:
            ns = i.node_namespace.rstrip("/")
            if f"{ns}/{i.node_name}" != exclude:
                n += 1
        return n

    def unmatched(self, name: str) -> list[str]:
        """What of ``name``'s endpoints (as its last READY reports them) has not matched yet."""
        report = self._reports.get(name)
        if report is None:
            return []
        out = []
        for (kind, topic), n in sorted(report.items()):
            # the newcomer's writer must reach every reader here, its reader every writer
            peers = self._endpoint_counts(topic, "r" if kind == "w" else "w", exclude=name)
            if n < peers:
                out.append(f"{topic}: its {'publisher' if kind == 'w' else 'subscription'} matched "
                           f"{n} of {peers} {'subscriptions' if kind == 'w' else 'publishers'}")
        reads = {topic for (kind, topic) in report if kind == "r"}
        for p in self.node.publishers:
            if p.topic_name in reads:
                peers = self._endpoint_counts(p.topic_name, "r", exclude="")
                if p.get_subscription_count() < peers:
                    out.append(f"{p.topic_name}: our publisher matched {p.get_subscription_count()} "
                               f"of {peers} subscriptions")
        return out

    def rejoin_settled(self) -> bool:
        """True when no rejoin is pending, or every pending one has settled (see class doc)."""
        if not self._pending:
            return True
        now = time.monotonic()
        if now - self._last_check < 0.05:
            return False
        self._last_check = now
        for name, st in list(self._pending.items()):
            waited = now - st["t0"]
            if st["matched_at"] is None:
                missing = self.unmatched(name)
                if not missing:
                    st["matched_at"] = now
                elif waited <= REJOIN_MATCH_LIMIT_S:
                    if not st.get("told"):
                        st["told"] = True
                        self.node.get_logger().info(f"{name} rejoining: holding the next frame until its "
                                                    f"endpoints match ({'; '.join(missing)})")
                else:
                    st["matched_at"] = now - REJOIN_MARGIN_S
                    st["entry"]["unmatched"] = missing
                    self.node.get_logger().warning(
                        f"{name} rejoined but its endpoints had not matched after {REJOIN_MATCH_LIMIT_S:.0f} s "
                        f"({'; '.join(missing)}); going on: frames may be lost and the lockstep may stall")
            if st["matched_at"] is not None and now - st["matched_at"] >= REJOIN_MARGIN_S:
                st["entry"]["match_wait_s"] = round(st["matched_at"] - st["t0"], 3)
                del self._pending[name]
                self._probation = {"frame": self.published + 1, "min": min(self.acked.values()), "t": now}
                self._settled_unhandled = True
                rep = self._reports.get(name)
                self.node.get_logger().info(
                    f"{name} rejoined: endpoints matched {st['entry']['match_wait_s']:.2f} s after its READY "
                    f"({', '.join(f'{k}:{t}={n}' for (k, t), n in sorted(rep.items())) if rep else 'no report'})")
        return not self._pending

    @property
    def rejoin_pending(self) -> bool | None:
        return True if (self._pending or self._settled_unhandled) else None

    @rejoin_pending.setter
    def rejoin_pending(self, value) -> None:
        if value is None:
            self._pending.clear()
            self._settled_unhandled = False

    # ------------------------------------------------------------------ frames
    def all_ready(self) -> bool:
        """Frame 0 may go out: every consumer said READY; with open join, every node with an
        ack publisher said READY and no new one appeared for ``join_wait_s``."""
        if not self.enabled:
            return True
        if self.open_join:
            seen = set(self.discovered()) | set(self.consumers)
            now = time.monotonic()
            if seen != self._seen:
                self._seen, self._t_changed = seen, now
            if now - self._t_changed < self.join_wait_s:
                return False
        return not self.missing()

    def start_matched(self) -> bool:
        """Frame 0 may go out (asked once ``all_ready()``): every consumer's endpoints, as
        its last READY reports them, matched their peers (``unmatched``), as after a rejoin.
        READY only says a node's endpoints exist; a consumer's input published by another
        consumer before the two matched is lost to a volatile reader (dust_node's frame 0
        grid to render_node), and that consumer never acks frame 0. After
        START_MATCH_LIMIT_S frame 0 goes anyway, with a warning and ``start_unmatched``."""
        if not self.enabled:
            return True
        now = time.monotonic()
        if self._start_t0 is None:
            self._start_t0 = now
        missing = [f"{c}: {m}" for c in self.consumers for m in self.unmatched(c)]
        self.start_match_wait_s = now - self._start_t0
        if not missing:
            return True
        if now - self._start_t0 <= START_MATCH_LIMIT_S:
            return False
        self.start_unmatched = missing
        self.node.get_logger().warning(f"consumers' endpoints not matched {START_MATCH_LIMIT_S:.0f} s after READY "
                                       f"({'; '.join(missing)}); frame 0 goes anyway: the lockstep may stall")
        return True

    def missing(self) -> list[str]:
        out = [c for c in self.consumers if c not in self.ready]
        if self.open_join and self.published < 0:
            out += [c for c in self.discovered() if c not in self.ready and c not in out]
        return out

    def may_publish(self, frame: int) -> bool:
        if not self.enabled or not self.acked:
            return True
        ok = self.all_ready() and min(self.acked.values()) >= frame - self.window
        if not ok and self._probation is not None:
            ok = self._check_stall(frame)
        return ok

    def _check_stall(self, frame: int) -> bool:
        """After a rejoin, until every consumer acked a frame published after it: a consumer
        whose acks stop for REJOIN_STALL_S lost its inputs to a match that was not complete
        on the far side. It is counted as caught up (a ``skipped`` gap) and the run goes on."""
        pr = self._probation
        now = time.monotonic()
        m = min(self.acked.values())
        if m >= pr["frame"]:
            self._probation = None
            return False
        if m > pr["min"]:
            pr["min"], pr["t"] = m, now
            return False
        if now - pr["t"] < REJOIN_STALL_S:
            return False
        for c, k in self.acked.items():
            if k < self.published:
                self.rejoins.append({"node": c, "last_acked": k, "resumed_after": self.published,
                                     "frames_missed": self.published - k, "skipped": True})
                self.node.get_logger().warning(
                    f"{c} acked nothing for {REJOIN_STALL_S:.0f} s after a rejoin (it acked frame {k}): its "
                    f"inputs were lost; frames {k + 1}..{self.published} skipped for it, going on")
                self.acked[c] = self.published
        pr["min"], pr["t"] = min(self.acked.values()), now
        return min(self.acked.values()) >= frame - self.window

    def slowest(self) -> tuple[str, int]:
        if not self.acked:
            return "", self.published
        name = min(self.acked, key=self.acked.get)
        return name, self.acked[name]


class FrameGate:
    """Consumer side: process frame k once its marker and every event it announces are in.

    The marker of frame k (``ElementStates`` / ``DebrisStates``) says how many event
    records of each event topic belong to frame k (``expected``); event messages carry
    ``frame``. DDS orders messages per topic, not across topics, so events of frame k may
    arrive after its marker, or before it: both are buffered here, and ``on_frame(k,
    marker, events)`` runs, in frame order, once the frame is complete. ``events`` maps
    each event topic to the list of messages of frames <= k not yet handed on (a marker
    lost in realtime mode hands its events on with the next one).
    """

    def __init__(self, on_frame: Callable, topics: Iterable[str]):
        self.on_frame = on_frame
        self.topics = list(topics)
        self.events: dict[str, list] = {t: [] for t in self.topics}
        self.markers: list = []          # (frame, msg, expected) waiting for events
        self.done_frame = -1

    def event(self, topic: str, msg) -> None:
        self.events[topic].append(msg)
        self._drain()

    def marker(self, frame: int, msg, expected: dict[str, int]) -> None:
        if frame <= self.done_frame:
            return                      # duplicate or old (e.g. replayed) frame
        self.markers.append((frame, msg, expected))
        self._drain()

    def _have(self, topic: str, frame: int, count: int) -> bool:
        got = sum(int(m.count) for m in self.events[topic] if m.frame == frame)
        return got >= count

    def _drain(self) -> None:
        while self.markers:
            frame, msg, expected = self.markers[0]
            if not all(self._have(t, frame, c) for t, c in expected.items() if c):
                return
            self.markers.pop(0)
            ready = {t: [m for m in self.events[t] if m.frame <= frame] for t in self.topics}
            for t in self.topics:
                self.events[t] = [m for m in self.events[t] if m.frame > frame]
            self.done_frame = frame
            self.on_frame(frame, msg, ready)

    def pending(self) -> int:
        return len(self.markers)


def steady_clock():
    """A wall (steady) clock for a node's housekeeping timers.

    Under ``use_sim_time`` a node's own clock stands still until the first /clock, and
    /clock only starts once every consumer is READY: housekeeping timers (READY hellos,
    discovery, flushing) must run on steady time or the graph never starts.
    """
    return Clock(clock_type=ClockType.STEADY_TIME)


def qos_compatible(offered, requested) -> bool:
    """Can a publisher with ``offered`` QoS match a subscription with ``requested`` (reliability
    and durability, the two our topics differ in)?"""
    if requested.reliability == ReliabilityPolicy.RELIABLE and offered.reliability == ReliabilityPolicy.BEST_EFFORT:
        return False
    if (requested.durability == DurabilityPolicy.TRANSIENT_LOCAL
            and offered.durability == DurabilityPolicy.VOLATILE):
        return False
    return True


def matching_view(node: Node, publishers: dict) -> dict[str, tuple[int, int]]:
    """{name: (subscriptions discovery shows on that publisher's topic that it can match,
    subscriptions it has matched)} for ``publishers`` {name: rclpy publisher} of ``node``."""
    me = node.get_fully_qualified_name()
    view = {}
    for name, pub in publishers.items():
        seen = sum(1 for i in node.get_subscriptions_info_by_topic(pub.topic_name)
                   if f"{i.node_namespace.rstrip('/')}/{i.node_name}" != me
                   and qos_compatible(pub.qos_profile, i.qos_profile))
        view[name] = (seen, pub.get_subscription_count())
    return view


def subscribers_outside(node: Node, pub, names) -> int:
    """Subscriptions to ``pub``'s topic (rclpy publisher of ``node``) that it has matched, of
    nodes whose fully qualified name is not in ``names``: discovery's count of the others,
    less any the publisher has not matched yet (its count is of all it matched)."""
    subs = [f"{i.node_namespace.rstrip('/')}/{i.node_name}"
            for i in node.get_subscriptions_info_by_topic(pub.topic_name)
            if qos_compatible(pub.qos_profile, i.qos_profile)]
    others = sum(1 for s in subs if s not in names)
    return max(0, min(others, pub.get_subscription_count() - (len(subs) - others)))


def topics_without(node: Node, publishers: dict, subscriber: str) -> list[str]:
    """Names of ``publishers`` {name: rclpy publisher} on whose topic discovery shows no
    subscription of node ``subscriber`` (fully qualified, e.g. ``/bag_recorder``)."""
    return [name for name, pub in publishers.items()
            if not any(f"{i.node_namespace.rstrip('/')}/{i.node_name}" == subscriber
                       for i in node.get_subscriptions_info_by_topic(pub.topic_name))]
