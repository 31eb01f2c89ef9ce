"""The numba thread policy shared by the EDEM, debris and dust cores and their nodes."""
import os

import numba
import pytest

from destruction_sim.core import threads
from destruction_sim.core.edem.sim import EdemSim


def test_auto_threads_policy(monkeypatch):
    top = numba.config.NUMBA_NUM_THREADS
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert threads.auto_threads(0) == 1                      # small machine: one thread
    monkeypatch.setattr(os, "cpu_count", lambda: threads.AUTO_MIN_CORES)
    assert threads.auto_threads(0) == top                    # enough cores: all of numba's
    assert threads.auto_threads(1) == 1
    assert threads.auto_threads(10 ** 6) == top              # capped
    with pytest.raises(ValueError, match="threads must be >= 0"):
        threads.auto_threads(-1)
    assert EdemSim(threads=0).threads == top
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert EdemSim(threads=0).threads == 1


def test_thread_chooser_probes_switches_and_backs_off():
    ch = threads.ThreadChooser((1, 2), period=4, max_period=16, probe_fraction=0.2, margin=0.1)
    assert ch.plan(500) == [(1, 500)]                        # frame 0: no probe
    assert ch.plan(500) == [(2, 100), (1, 100), (1, 300)]    # frame 1: the other count, then as many
    ch.report([(2, 100, 0.5), (1, 100, 1.0), (1, 300, 9.0)])  # 5 ms vs 10 ms a substep: switch
    assert ch.current == 2 and ch.switches == 1 and ch.period == 4
    for _ in range(4):
        assert ch.plan(500) == [(2, 500)]
    assert ch.plan(500) == [(1, 100), (2, 100), (2, 300)]
    ch.report([(1, 100, 0.95), (2, 100, 1.0), (2, 300, 0.1)])  # 9.5 vs 10 ms: inside the margin, stay
    assert ch.current == 2 and ch.period == 8
    for p in (16, 16):                                       # losing probes back off to max_period
        while len(ch.plan(500)) == 1:
            pass
        ch.report([(1, 100, 2.0), (2, 100, 1.0), (2, 300, 3.0)])
        assert ch.period == p and ch.current == 2
    ch.countdown = 0
    assert ch.plan(3) == [(2, 3)]                            # too few substeps to split a probe off
    ch.countdown = 0
    assert ch.plan(10) == [(1, 2), (2, 2), (2, 6)]
    with pytest.raises(ValueError, match="two different thread counts"):
        threads.ThreadChooser((2, 2))


def test_threads_chosen_per_frame_give_the_fixed_thread_state():
    """wall_ball through the impact with a probe (the other thread count for the first
    fifth of the substeps, then three calls in the frame) in every frame: the state, the
    events and the activity counts are those of one thread throughout."""
    import numpy as np
    from destruction_sim.core import scene
    a, b = scene.load("wall_ball"), scene.load("wall_ball")
    a.threads = 1
    b._chooser = threads.ThreadChooser((1, 2), period=0, max_period=0)
    ea = [a.advance_frame() for _ in range(5)]
    eb = [b.advance_frame() for _ in range(5)]
    assert a.springs_broken > 500 and a.elements_fractured > 0
    for f in ("pos", "vel", "quat", "omega", "intact", "active"):
        assert np.array_equal(getattr(a.state, f), getattr(b.state, f)), f
    for x, y in zip(ea, eb):
        assert x.substeps == y.substeps and (x.awake, x.wakeups, x.sleeps) == (y.awake, y.wakeups, y.sleeps)
        assert np.array_equal(x.spring_breaks.spring, y.spring_breaks.spring)
        assert np.array_equal(x.spring_breaks.time, y.spring_breaks.time)
        assert np.array_equal(x.element_fractures.element, y.element_fractures.element)
    assert b._chooser.current in (1, 2)


def test_threads_chosen_per_frame_move_a_kinematic_tool_as_one_thread_does():
    """A kinematic ball driven through a small wall (edem_node's impactor path): frames
    split into probe calls keep the tool's pose advance and the breaks of one call."""
    import numpy as np
    from destruction_sim.core import packing, params
    from destruction_sim.core.shapes import Box

    def make():
        shape = Box([0, 0, 0.1], [0.08, 0.04, 0.08])
        sim = EdemSim(dt=1 / 30000)
        sim.add_floor(0.0)
        sim.add_edem_object("wall", shape, packing.fill(shape, 60, 0.017, seed=2), params.make_material("concrete"))
        tool = sim.spawn_rigid_sphere([0, -0.2, 0.1], 0.03, kinematic=True, name="tool")
        sim.set_kinematic_pose(tool, [0, -0.2, 0.1], [0, 0, 0, 1], linear_velocity=[0, 3.0, 0],
                               angular_velocity=[0, 0, 5.0])
        return sim

    a, b = make(), make()
    a.threads = 1
    b._chooser = threads.ThreadChooser((1, 2), period=0, max_period=0)
    for _ in range(12):
        assert a.advance_frame().substeps == b.advance_frame().substeps
    assert a.springs_broken > 0
    for f in ("pos", "vel", "quat", "omega", "intact", "active"):
        assert np.array_equal(getattr(a.state, f), getattr(b.state, f)), f
