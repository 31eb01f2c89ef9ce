"""The Lockstep's rejoin logic without DDS (a fake node): after a restarted consumer's
READY the next frame waits until the endpoints its READY reports cover the graph, at most
REJOIN_MATCH_LIMIT_S; a consumer that then stalls is skipped after REJOIN_STALL_S and the
skip is a `gaps` entry. (test_restart.py runs the real thing.)"""
from types import SimpleNamespace

import pytest

from destruction_sim.nodes import lockstep


class _Log:
    def __init__(self):
        self.lines = []

    def warning(self, s):
        self.lines.append(("warn", s))

    def info(self, s):
        self.lines.append(("info", s))


class FakeNode:
    """Graph: endpoint infos per (kind, topic); the producer's own publishers."""

    def __init__(self):
        self.subs_info = {}          # topic -> [(ns, name)]
        self.pubs_info = {}
        self.publishers = []
        self.log = _Log()

    def create_subscription(self, *a, **k):
        return None

    def get_logger(self):
        return self.log

    def _infos(self, table, topic):
        return [SimpleNamespace(node_namespace=ns, node_name=n) for ns, n in table.get(topic, [])]

    def get_subscriptions_info_by_topic(self, topic):
        return self._infos(self.subs_info, topic)

    def get_publishers_info_by_topic(self, topic):
        return self._infos(self.pubs_info, topic)


class FakeClock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def _ack(kind, node, frame=0, report=""):
    from destruction_sim_msgs.msg import FrameAck
    m = FrameAck(kind=kind, node=node, frame=frame)
    m.header.frame_id = report
    return m


@pytest.fixture
def clock(monkeypatch):
    c = FakeClock()
    monkeypatch.setattr(lockstep.time, "monotonic", c)
    return c


def _graph():
    n = FakeNode()
    # dust reads /debris/states; the recorder reads it too; the old (dead) debris_node's
    # endpoints linger under the same name
    n.subs_info["/debris/states"] = [("/", "dust_node"), ("/", "bag_recorder"), ("/", "render_node")]
    n.pubs_info["/debris/states"] = [("/", "debris_node"), ("/", "debris_node")]
    n.subs_info["/edem/element_states"] = [("/", "debris_node"), ("/", "debris_node"), ("/", "bag_recorder")]
    n.pubs_info["/edem/element_states"] = [("/", "edem_node")]
    pub = SimpleNamespace(topic_name="/edem/element_states", count=3)
    pub.get_subscription_count = lambda: pub.count
    n.publishers = [pub]
    return n, pub


def _rejoin(ls, clock):
    from destruction_sim_msgs.msg import FrameAck
    for c in ls.consumers:
        ls._on_ack(_ack(FrameAck.KIND_READY, c))
        ls._on_ack(_ack(FrameAck.KIND_FRAME, c, 5))
    ls.published = 6
    ls._on_ack(_ack(FrameAck.KIND_READY, "/debris_node", report="matched r:/edem/element_states=1,w:/debris/states=2"))
    assert ls.rejoins[-1]["frames_missed"] == 1


def test_report_round_trip():
    assert lockstep.parse_match_report("matched w:/a=2,r:/b=1") == {("w", "/a"): 2, ("r", "/b"): 1}
    assert lockstep.parse_match_report("") is None and lockstep.parse_match_report("matched ") == {}


def test_rejoin_waits_for_the_newcomers_matches_then_the_margin(clock):
    from destruction_sim_msgs.msg import FrameAck
    node, pub = _graph()
    ls = lockstep.Lockstep(node, ["/debris_node", "/dust_node"], 2)
    _rejoin(ls, clock)
    # its writer matched 2 of the 3 readers of /debris/states: held
    assert ls.rejoin_pending is not None
    assert any("matched 2 of 3" in u for u in ls.unmatched("/debris_node"))
    clock.t += 1.0
    ls._on_ack(_ack(FrameAck.KIND_READY, "/debris_node", report="matched r:/edem/element_states=1,w:/debris/states=3"))
    assert not ls.rejoin_settled()             # matched now; the margin follows
    clock.t += lockstep.REJOIN_MARGIN_S + 0.01
    assert ls.rejoin_settled()
    assert ls.rejoin_pending is not None       # settled, until the producer has handled it
    ls.rejoin_pending = None
    assert ls.rejoin_pending is None
    assert ls.rejoins[-1]["match_wait_s"] == pytest.approx(1.0, abs=0.06)


def test_our_own_publisher_must_match_the_newcomers_reader(clock):
    node, pub = _graph()
    pub.count = 2
    ls = lockstep.Lockstep(node, ["/debris_node", "/dust_node"], 2)
    _rejoin(ls, clock)
    node.subs_info["/debris/states"] = node.subs_info["/debris/states"][:2]
    assert ls.unmatched("/debris_node") == ["/edem/element_states: our publisher matched 2 of 3 subscriptions"]


def test_rejoin_goes_on_after_the_limit_with_a_warning(clock):
    node, _ = _graph()
    ls = lockstep.Lockstep(node, ["/debris_node", "/dust_node"], 2)
    _rejoin(ls, clock)
    clock.t += lockstep.REJOIN_MATCH_LIMIT_S + 0.1
    assert ls.rejoin_settled()
    assert "matched 2 of 3" in ls.rejoins[-1]["unmatched"][0]
    assert any(k == "warn" and "had not matched" in s for k, s in node.log.lines)


def test_a_consumer_stalled_after_a_rejoin_is_skipped_and_counted(clock):
    from destruction_sim_msgs.msg import FrameAck
    node, _ = _graph()
    ls = lockstep.Lockstep(node, ["/debris_node", "/dust_node"], 2)
    _rejoin(ls, clock)
    ls._on_ack(_ack(FrameAck.KIND_READY, "/debris_node", report="matched r:/edem/element_states=1,w:/debris/states=3"))
    assert not ls.rejoin_settled()
    clock.t += lockstep.REJOIN_MARGIN_S + 0.1
    assert ls.rejoin_settled()
    # frames 7, 8 go out (window 2); the newcomer acks them, dust never does (its input was lost)
    ls.published = 8
    ls._on_ack(_ack(FrameAck.KIND_FRAME, "/debris_node", 8))
    assert not ls.may_publish(9)
    clock.t += lockstep.REJOIN_STALL_S - 1
    assert not ls.may_publish(9)
    clock.t += 2
    assert ls.may_publish(9)
    skip = ls.rejoins[-1]
    assert skip == {"node": "/dust_node", "last_acked": 6, "resumed_after": 8, "frames_missed": 2, "skipped": True}
    # once everyone acked a frame after the rejoin, slowness is no longer a stall
    ls._on_ack(_ack(FrameAck.KIND_FRAME, "/dust_node", 9))
    ls._on_ack(_ack(FrameAck.KIND_FRAME, "/debris_node", 9))
    assert not ls.may_publish(12)
    assert ls._probation is None
    clock.t += 100
    assert not ls.may_publish(12)
