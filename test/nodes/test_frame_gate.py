"""FrameGate: a frame is processed only when every event it announces is in, in order."""
from types import SimpleNamespace as NS

from destruction_sim.nodes.common import FrameGate

T = "/edem/element_fractures"


def ev(frame, count):
    return NS(frame=frame, count=count)


def test_waits_for_announced_events_that_arrive_after_the_marker():
    done = []
    g = FrameGate(lambda k, m, e: done.append((k, [x.frame for x in e[T]])), [T])
    g.marker(1, "m1", {T: 3})
    assert done == []
    g.event(T, ev(1, 2))
    assert done == []                   # 2 of 3 records
    g.event(T, ev(1, 1))
    assert done == [(1, [1, 1])]


def test_events_before_their_marker_are_kept_for_it():
    done = []
    g = FrameGate(lambda k, m, e: done.append((k, len(e[T]))), [T])
    g.event(T, ev(2, 1))
    g.marker(1, "m1", {T: 0})
    assert done == [(1, 0)]             # frame 2's event is not handed to frame 1
    g.marker(2, "m2", {T: 1})
    assert done == [(1, 0), (2, 1)]


def test_frames_go_out_in_order_and_old_markers_are_ignored():
    done = []
    g = FrameGate(lambda k, m, e: done.append(k), [T])
    g.marker(1, "a", {T: 1})
    g.marker(2, "b", {T: 0})            # complete, but frame 1 is still waiting
    assert done == []
    g.event(T, ev(1, 1))
    assert done == [1, 2]
    g.marker(2, "again", {T: 0})
    assert done == [1, 2] and g.pending() == 0


def test_a_lost_marker_hands_its_events_to_the_next_frame():
    done = []
    g = FrameGate(lambda k, m, e: done.append((k, [x.frame for x in e[T]])), [T])
    g.event(T, ev(3, 1))                # marker 3 lost (best effort in realtime)
    g.marker(4, "m4", {T: 0})
    assert done == [(4, [3])]
