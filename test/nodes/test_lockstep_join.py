"""Open join: with no consumers named, the nodes that say READY are the lockstep."""
from types import SimpleNamespace

import pytest

from destruction_sim.nodes import lockstep


class FakeNode:
    """What Lockstep asks of its node: logger, graph (ack publishers), a subscription."""

    def __init__(self):
        self.ack_publishers = []          # node names with a publisher on /pipeline/ack
        self.publishers = []
        self.lines = []
        log = SimpleNamespace(info=lambda s: self.lines.append(s), warning=lambda s: self.lines.append(s))
        self.get_logger = lambda: log

    def create_subscription(self, *a, **k):
        return None

    def get_fully_qualified_name(self):
        return "/edem_node"

    def get_publishers_info_by_topic(self, topic):
        names = self.ack_publishers + ["edem_node"] if topic == lockstep.ACK_TOPIC else []
        return [SimpleNamespace(node_namespace="/", node_name=n) for n in names]

    def get_subscriptions_info_by_topic(self, topic):
        return []


@pytest.fixture
def clock(monkeypatch):
    c = SimpleNamespace(t=1000.0)
    monkeypatch.setattr(lockstep.time, "monotonic", lambda: c.t)
    return c


def _ack(kind, node, frame=0):
    from destruction_sim_msgs.msg import FrameAck
    return FrameAck(kind=getattr(FrameAck, f"KIND_{kind}"), node=node, frame=frame)


def test_frame_0_waits_for_every_discovered_consumer_and_a_quiet_join_window(clock):
    node = FakeNode()
    ls = lockstep.Lockstep(node, [], window=2, open_join=True, join_wait_s=2.0)
    assert ls.enabled and ls.open_join
    node.ack_publishers = ["debris_node", "render_node"]
    ls._on_ack(_ack("READY", "/debris_node"))
    clock.t += 2.5
    assert not ls.all_ready() and ls.missing() == ["/render_node"]       # discovered, not READY
    ls._on_ack(_ack("READY", "/render_node"))
    assert not ls.all_ready()                 # the set just changed: the window starts again
    clock.t += 1.0
    node.ack_publishers.append("bag_recorder")  # announces itself late (after seeing our topics)
    assert not ls.all_ready()
    ls._on_ack(_ack("READY", "/bag_recorder"))
    clock.t += 2.1
    assert ls.all_ready() and sorted(ls.consumers) == ["/bag_recorder", "/debris_node", "/render_node"]
    assert ls.may_publish(0) and not ls.may_publish(3)                   # acks gate frames as usual
    assert any("/bag_recorder joined (READY)" in s for s in node.lines)
    assert node.get_fully_qualified_name() not in ls.consumers


def test_no_consumer_at_all_runs_free(clock):
    ls = lockstep.Lockstep(FakeNode(), [], window=2, open_join=True, join_wait_s=1.0)
    assert not ls.all_ready()
    clock.t += 1.5
    assert ls.all_ready() and ls.may_publish(0) and ls.may_publish(100)
    assert ls.slowest() == ("", -1)


def test_a_node_saying_ready_after_frame_0_joins_like_a_rejoin(clock):
    node = FakeNode()
    node.ack_publishers = ["debris_node"]
    ls = lockstep.Lockstep(node, [], window=2, open_join=True, join_wait_s=0.5)
    ls._on_ack(_ack("READY", "/debris_node"))
    clock.t += 1.0
    assert ls.all_ready()
    for k in range(5):
        ls.published = k
        ls._on_ack(_ack("FRAME", "/debris_node", k))
    ls._on_ack(_ack("READY", "/dust_node"))
    entry = ls.rejoins[-1]
    assert entry["late_join"] and entry["node"] == "/dust_node" and entry["resumed_after"] == 4
    assert ls.acked["/dust_node"] == 4 and ls.rejoin_pending is not None   # caught up; next frame held
    assert not ls.rejoin_settled()            # READY without a match report: matched, then the margin
    clock.t += lockstep.REJOIN_MARGIN_S + 0.1
    assert ls.rejoin_settled()


def test_named_consumers_ignore_strangers(clock):
    ls = lockstep.Lockstep(FakeNode(), ["/debris_node"], window=2, open_join=True)
    assert not ls.open_join                   # names given: the list is closed
    ls._on_ack(_ack("READY", "/viz_node"))
    assert "/viz_node" not in ls.acked and not ls.all_ready()
    ls._on_ack(_ack("READY", "/debris_node"))
    assert ls.all_ready()


class GraphNode(FakeNode):
    """FakeNode with endpoints on the graph's topics: {topic: [node names]}."""

    def __init__(self, pubs, subs):
        super().__init__()
        self.pubs, self.subs = pubs, subs

    def get_publishers_info_by_topic(self, topic):
        if topic == lockstep.ACK_TOPIC:
            return super().get_publishers_info_by_topic(topic)
        return [SimpleNamespace(node_namespace="/", node_name=n) for n in self.pubs.get(topic, [])]

    def get_subscriptions_info_by_topic(self, topic):
        return [SimpleNamespace(node_namespace="/", node_name=n) for n in self.subs.get(topic, [])]


def _ready(node, report):
    m = _ack("READY", node)
    m.header.frame_id = report
    return m


def test_frame_0_waits_until_the_consumers_endpoints_matched_each_other(clock):
    """READY says a node's endpoints exist, not that they matched: dust_node's frame-0 grid
    sent before render_node's subscription matched is lost, and render_node never acks."""
    node = GraphNode(pubs={"/dust/grid": ["dust_node"]}, subs={"/dust/grid": ["render_node", "bag_recorder"]})
    ls = lockstep.Lockstep(node, ["/dust_node", "/render_node"], window=2)
    ls._on_ack(_ready("/dust_node", "matched w:/dust/grid=1"))        # the recorder only, so far
    ls._on_ack(_ready("/render_node", "matched r:/dust/grid=1"))
    assert ls.all_ready() and not ls.start_matched()
    assert ls.unmatched("/dust_node") == ["/dust/grid: its publisher matched 1 of 2 subscriptions"]
    clock.t += 1.0
    ls._on_ack(_ready("/dust_node", "matched w:/dust/grid=2"))
    assert ls.start_matched() and ls.start_unmatched == []


def test_frame_0_goes_with_a_warning_when_endpoints_never_match(clock):
    node = GraphNode(pubs={"/dust/grid": ["dust_node"]}, subs={"/dust/grid": ["render_node"]})
    ls = lockstep.Lockstep(node, ["/render_node"], window=2)
    ls._on_ack(_ready("/render_node", "matched r:/dust/grid=0"))       # e.g. a QoS mismatch
    assert not ls.start_matched()
    clock.t += lockstep.START_MATCH_LIMIT_S + 0.1
    assert ls.start_matched()
    assert ls.start_unmatched == ["/render_node: /dust/grid: its subscription matched 0 of 1 publishers"]
    assert any("frame 0 goes anyway" in s for s in node.lines)
