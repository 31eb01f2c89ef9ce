"""What every destruction_sim node shares: parameters with ranges, lockstep acks, main().

Contract
--------
* ``declare(node, name, default, description, lo=None, hi=None, choices=None)`` declares a
  parameter up front with its description and range. A value given on the command line
  or in a params file outside the range (or not one of ``choices``) raises
  ``ParameterError`` naming the parameter, the value and the range; ``run_node`` turns it
  into one line on stderr and exit status 2.
* ``overrides(node, prefix)`` returns the parameter overrides the node was started with
  (``--params-file``, ``-p``) under ``prefix`` as a flat ``{dotted.name: value}`` dict:
  the EDEM node hands the scene part of it to ``core.scene``.
* ``FrameAcker`` publishes ``FrameAck(node, frame)`` on /pipeline/ack after a consumer has
  published its own outputs for a frame (offline lockstep).
* ``Lockstep`` (producer side) tracks the acks of the consumers it waits for and answers
  ``may_publish(k)``: frame k may go out once every consumer has acked k - window.
* ``run_node(factory)`` is each console script's ``main()``: discovery pinned to
  loopback unless the caller set it on purpose, clean shutdown on SIGINT/SIGTERM, clear
  exit status on errors.
"""
from __future__ import annotations

import os
import signal
import sys
import time
import traceback
from typing import Any, Callable, Iterable

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rclpy.node import Node
from rclpy.parameter import Parameter

from destruction_sim_msgs.msg import FrameAck

from .qos import qos_for

__all__ = ["ParameterError", "declare", "overrides", "FrameAcker", "Lockstep", "FrameGate",
           "run_node", "ACK_TOPIC", "stamp_seconds", "write_report"]

ACK_TOPIC = "/pipeline/ack"


class ParameterError(ValueError):
    """A node parameter is missing, of the wrong type or out of its range."""


def declare(node: Node, name: str, default: Any, description: str, lo: float | None = None,
            hi: float | None = None, choices: Iterable[str] | None = None) -> Any:
    """Declare ``name`` with a descriptor and return its (validated) value."""
    desc = ParameterDescriptor(description=description)
    if lo is not None or hi is not None:
        if isinstance(default, bool):
            raise TypeError("a range on a bool parameter")
        if isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        else:
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    if choices is not None:
        choices = list(choices)
        desc.additional_constraints = "one of: " + ", ".join(choices)
    # Validate the override ourselves first: rclpy's own range refusal at declare time
    # does not say which range was violated.
    ov = node._parameter_overrides.get(name)  # noqa: SLF001 (the one place we read it)
    if ov is not None:
        _check(name, ov.value, default, lo, hi, choices)
    try:
        value = node.declare_parameter(name, default, desc).value
    except Exception as e:  # rclpy raises several types here (type mismatch, range)
        raise ParameterError(f"parameter '{name}': {e}") from None
    _check(name, value, default, lo, hi, choices)
    return value


def declare_threads(node: Node) -> int:
    """Declare ``threads`` (numba threads for the node's kernels) and return the count to
    use (``core.threads.auto_threads``: 0 = auto, 1 on machines with fewer than 4 cores).
    Call ``use_threads`` with it in the thread that runs the kernels (numba's setting is
    per thread)."""
    from destruction_sim.core.threads import auto_threads

    return auto_threads(declare(node, "threads", 0, "numba threads for this node's kernels (0 = auto: "
                                "all cores on >= 4 cores, 1 on fewer)", 0, 4096))


def use_threads(n: int) -> None:
    """numba.set_num_threads(n) for the calling thread (cheap; call before the kernels)."""
    import numba

    numba.set_num_threads(n)


def _check(name, value, default, lo, hi, choices):
    if isinstance(default, bool) and not isinstance(value, bool):
        raise ParameterError(f"parameter '{name}' must be a bool, got {value!r}")
    if isinstance(default, (int, float)) and not isinstance(default, bool):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ParameterError(f"parameter '{name}' must be a number, got {value!r}")
        if value != value:
            raise ParameterError(f"parameter '{name}' is NaN")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ParameterError(f"parameter '{name}' = {value} is outside its range [{lo}, {hi}]")
    if choices is not None and value not in choices:
        raise ParameterError(f"parameter '{name}' = {value!r} is not one of {', '.join(choices)}")


def overrides(node: Node, prefix: str = "", exclude: Iterable[str] = ()) -> dict[str, Any]:
    """The node's start-up parameter overrides under ``prefix`` (dotted names, prefix removed)."""
    out = {}
    skip = set(exclude)
    for name, p in node._parameter_overrides.items():  # noqa: SLF001
        if name in skip or name in ("use_sim_time",) or not name.startswith(prefix):
            continue
        if p.type_ == Parameter.Type.NOT_SET:
            continue
        v = p.value
        out[name[len(prefix):]] = list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v
    return out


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
    from .qos import TOPICS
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


class Lockstep:
    """Producer side: frame k may be published once every consumer acked k - window.

    ``consumers`` are fully qualified node names (``/debris_node``). An empty list, or
    ``enabled=False`` (realtime mode), disables waiting. ``all_ready()`` is true once every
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

    def __init__(self, node: Node, consumers: Iterable[str], window: int, enabled: bool = True):
        self.node = node
        self.consumers = [c if c.startswith("/") else "/" + c for c in consumers if c]
        self.window = int(window)
        self.enabled = enabled and bool(self.consumers)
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
        self.sub = node.create_subscription(FrameAck, ACK_TOPIC, self._on_ack, qos_for("event"))

    def _on_ack(self, msg: FrameAck) -> None:
        if msg.node not in self.acked:
            return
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
        return (not self.enabled) or len(self.ready) == len(self.consumers)

    def missing(self) -> list[str]:
        return [c for c in self.consumers if c not in self.ready]

    def may_publish(self, frame: int) -> bool:
        if not self.enabled:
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
    from rclpy.clock import Clock, ClockType
    return Clock(clock_type=ClockType.STEADY_TIME)


def stamp_seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def pin_discovery_to_loopback() -> None:
    """Default discovery to this machine; a caller that set the range keeps it."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


TEARDOWN_LIMIT_S = 15.0   # s a node may take to destroy its DDS entities after its data is safe


def teardown_watchdog(rc: int, limit_s: float = TEARDOWN_LIMIT_S) -> None:
    """Exit with ``rc`` if the DDS teardown that follows hangs. Call it once reports, bags and
    videos are written. Fast DDS 2.14 can spin forever at 100 % CPU in delete_participant
    (DomainParticipant::set_listener waits for an in-flight listener callback; seen here:
    a bag_player spun for 52 minutes after its test had gone; eProsima/Fast-DDS#6513)."""
    import threading

    def fire():
        time.sleep(limit_s)
        sys.stderr.write(f"{sys.argv[0].rsplit('/', 1)[-1]}: DDS teardown hung for {limit_s:.0f} s; exiting\n")
        sys.stderr.flush()
        os._exit(rc)

    threading.Thread(target=fire, name="teardown-watchdog", daemon=True).start()


def check_unknown_parameters(node: Node) -> None:
    """Refuse parameters given to ``node`` (params file section, ``-p``) that it does not
    declare: a typo in a YAML key is reported with the closest names, never ignored. Nodes
    that take free-form keys and check them themselves (edem_node: the scene) set
    ``accepts_undeclared_parameters = True``; ``qos_overrides.*`` is rclpy's own."""
    if getattr(node, "accepts_undeclared_parameters", False):
        return
    given = getattr(node, "_parameter_overrides", None) or {}
    bad = sorted(n for n in given if not node.has_parameter(n) and not n.startswith("qos_overrides."))
    if not bad:
        return
    import difflib
    names = sorted(node._parameters)  # declared names (rclpy keeps them here)
    hints = []
    for n in bad:
        close = difflib.get_close_matches(n, names, n=2)
        hints.append(f"'{n}'" + (f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""))
    raise ParameterError(f"{node.get_name()}: unknown parameter{'s' if len(bad) > 1 else ''} {', '.join(hints)}; "
                         f"its parameters: {', '.join(n for n in names if n != 'use_sim_time')}")


def run_node(factory: Callable[[], Node], spin: Callable[[Node, Callable[[], bool]], None] | None = None,
             args: list[str] | None = None) -> int:
    """Shared ``main()``: init, build the node, spin until SIGINT/SIGTERM (or run
    ``spin(node, should_stop)``), then ``node.close()`` and a clean shutdown."""
    pin_discovery_to_loopback()
    from rclpy.signals import SignalHandlerOptions
    # Our own SIGINT/SIGTERM handling: rclpy's would shut the context down under the spin
    # loop, and close() (reports, video, bag) needs a live context.
    rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum     # only a flag: never interrupt a kernel or a write half-way

    old = {sg: signal.signal(sg, on_signal) for sg in (signal.SIGINT, signal.SIGTERM)}
    node = None
    rc = 0
    try:
        node = factory()
        check_unknown_parameters(node)
        should_stop = lambda: stop["signal"] is not None  # noqa: E731
        if spin is not None:
            spin(node, should_stop)
        else:
            from rclpy.executors import SingleThreadedExecutor
            ex = SingleThreadedExecutor(context=node.context)
            ex.add_node(node)
            while not should_stop() and rclpy.ok(context=node.context):
                ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 0
    except ParameterError as e:
        print(f"{sys.argv[0].rsplit('/', 1)[-1]}: {e}", file=sys.stderr)
        rc = 2
    except (ValueError, FileNotFoundError) as e:
        print(f"{sys.argv[0].rsplit('/', 1)[-1]}: error: {e}", file=sys.stderr)
        rc = 2
    except Exception:  # noqa: BLE001 - report and exit non-zero
        traceback.print_exc()
        rc = 1
    finally:
        if node is not None:
            closer = getattr(node, "close", None)
            if closer is not None:
                try:
                    closer()
                except Exception:  # noqa: BLE001
                    traceback.print_exc()
                    rc = rc or 1
            teardown_watchdog(rc)
            node.destroy_node()
        rclpy.try_shutdown()
        for sg, h in old.items():
            signal.signal(sg, h)
    return rc


def write_report(path: str, report: dict) -> None:
    """Write a node's JSON report (``report_file`` parameter) atomically."""
    if not path:
        return
    import json
    p = os.fspath(path)
    tmp = p + ".tmp"
    with open(tmp, "w") as f:
        json.dump(report, f, indent=2)
        f.write("\n")
    os.replace(tmp, p)
